"""The one place fiberlab's version is defined (a leaf module: imports nothing)."""
__version__ = "0.7.0"
