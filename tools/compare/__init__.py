"""Fly a logged manoeuvre again on the plant and compare controllers with the logged PID.

For one manoeuvre of a flight log (:func:`tools.manoeuvres.find_manoeuvres`):

1. a **window** from :data:`LEAD_S` before its start to :data:`tools.manoeuvres.SETTLE_S`
   after its end (the manoeuvre finder's IAE interval, plus a lead-in);
2. the plant starts from the logged attitude at the window start (body rates zero);
3. the reference is the logged desired attitude, **linearly interpolated from the log's
   samples (about 10 Hz on the Solo) to every control sample** (400 Hz by default), written
   into a scenario TOML as one step per control period, each step half a period before its
   sample so that no sample falls on a step edge;
4. each controller flies it (UDP lockstep against ``sitl-plant`` via
   :func:`mavctl.run.sitl.run_sitl`, or in-process via :func:`mavctl.run.loop.run_inprocess`, which
   gives the same trajectory);
5. tracking is measured against the **logged** desired attitude on the **log's time axis**
   (simulated signals are interpolated onto the log's sample times), exactly like the
   logged PID's own tracking.

Two references exist because ArduCopter logs its attitude *target* after input shaping
(``ATT.DesYaw`` is the shaped target: slew- and acceleration-limited). A controller without
input shaping (AQCSM, SMC) is given that shaped trajectory (``shaped``). The ``pid``
controller shapes its input itself, as ArduCopter does, so feeding it the shaped target
shapes twice; it is given the **command** that produced it instead (``command``): the
logged demand held at its value before the manoeuvre, stepping to its final value at the
reconstructed command time (the first moving sample minus the time the shaper needs to
cover the first logged change at ``ATC_ACCEL_Y_MAX``). ``auto`` picks ``command`` for
``pid`` and ``shaped`` for every other controller. Only the manoeuvre's axis is
reconstructed; the other two axes always follow the logged (shaped) demand.

The modules, one concept each: ``constants`` (the plant constants: defaults, the log's,
fitted), ``window`` (the logged manoeuvre and its references), ``scenario`` (the window as
a scenario TOML), ``simulation`` (each controller flown on the plant), ``tracking`` (the
metrics on the log's time axis), ``comparison`` (validation, then every controller),
``report`` (figures, report.md, compare.json) and ``command`` (the command line).
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
import numpy.typing as npt

from mavctl.errors import UsageError

FloatArray = npt.NDArray[np.float64]
ReferenceKind = Literal["shaped", "command"]
REFERENCE_CHOICES = ("auto", "shaped", "command")
TRANSPORTS = ("udp", "inprocess")
LEAD_S = 1.0
"""Seconds of the log flown before the manoeuvre starts (the plant settles into hover)."""
DEFAULT_RATE_HZ = 400.0
"""Control rate: ArduCopter's main loop on the Solo (SCHED_LOOP_RATE 400)."""
DEFAULT_OUTPUT = "motors"
"""Output path closest to the real vehicle: X mixer, motor limits and lag."""
DEFAULT_CONTROLLERS = ("aqcsm", "smc", "pid")
SHAPER_MIN_ACCEL_RAD_S2 = math.radians(10.0)
DEG = 180.0 / math.pi


class CompareError(UsageError):
    """The comparison cannot be made (no such manoeuvre, unusable log, bad constants)."""
