"""mrest: multi-resolution sensing for real-time, language-conditioned robot control."""

__version__ = "0.1.0"
