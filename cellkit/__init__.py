"""cellkit: calibrate and inspect a multi-camera collaborative-robot cell in a browser or notebook."""

__version__ = "0.1.0"
