"""mecflight: plan multi-UAV MEC missions with JTORATC and fly them over MAVLink."""

__version__ = "0.1.0"

__all__ = ["__version__"]
