"""mrest.envs."""
