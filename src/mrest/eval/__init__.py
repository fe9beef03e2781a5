"""mrest.eval."""
