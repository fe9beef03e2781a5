"""mrest.data."""
