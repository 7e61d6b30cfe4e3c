"""sitl_plant: a quadcopter attitude plant (3DR Solo by default) that speaks MAVLink."""

import mavctl as _mavctl  # noqa: F401  (installs the compiled hot path when one is built)
