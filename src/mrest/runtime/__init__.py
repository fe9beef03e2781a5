"""mrest.runtime."""
