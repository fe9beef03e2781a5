"""mrest.train."""
