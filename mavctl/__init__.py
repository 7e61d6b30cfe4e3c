"""mavctl: MAVLink SITL attitude-controller bridge.

Importing mavctl changes nothing in the process. The optional compiled hot path (``mavctl
accel``) is put in front of the sources by the entry points (``mavctl``, ``sitl-plant``,
``python -m bench``, the worker processes they start); a program of your own that wants it
calls ``mavctl.accel.install()`` before it imports anything else of mavctl.
"""

__version__ = "0.1.0"
