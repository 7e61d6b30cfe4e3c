"""mavctl: MAVLink SITL attitude-controller bridge."""

from mavctl import accel as _accel

__version__ = "0.1.0"

# Load the compiled hot path if one was built for exactly these sources (mavctl accel).
_accel.install()
