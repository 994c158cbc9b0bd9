"""CAD-free tactile coordinate measuring machine."""

__version__ = "0.1.0"
