"""mavctl: MAVLink SITL attitude-controller bridge."""

__version__ = "0.1.0"
