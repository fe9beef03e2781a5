"""mrest.models."""
