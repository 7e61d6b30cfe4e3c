"""The Solo airframe calibration: what the Solo's own flight log says about its propulsion.

One set of numbers, used by the ``-solo`` scenarios (through :data:`mavctl.airframe.SOLO`),
the PID's output mapping, ``mavctl paper`` and ``mavctl compare`` alike. The log is
``../shared/flightlogs/solo_opensolo-4.0.1_guided_yaw_turns.BIN`` (OpenSolo ArduCopter
4.0.1, three GUIDED yaw turns); docs/plant.md shows the evidence.

- ``MOT_THST_HOVER = 0.24``: ArduCopter's learnt hover throttle, a fraction of the maximum
  thrust once MOT_THST_EXPO has linearised the thrust curve. Four motors carry m·g at that
  fraction, so one motor's maximum is ``m g / (4 · 0.24)`` = 15.33 N (thrust/weight 4.2).
- The yaw torque per newton of thrust ``c`` is not in the log; it was fitted
  (``tools/fit.py``: least squares of the simulated against the logged yaw angle, the PID
  flying the log's own ATC_* gains against the logged desired attitude, motor output at
  400 Hz) on each of the three yaw turns separately. The value is the mean of the three
  fits, the uncertainty their sample standard deviation (n = 3: a spread, not a
  confidence interval).
- The motor time constant is *not identified* by this log: fitted jointly with ``c``, it
  runs to the lower bound of the fit (5 ms) on all three turns while the RMS changes by
  less than 0.12°, because ATT is logged at 10 Hz and a yaw turn at 60 °/s hardly excites
  the motors' lag. It stays the assumption of 30 ms; the joint fits are kept below.

Regenerate: ``python -m tools.calibrate`` prints both fits per turn (about 1 min).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

SOLO_MASS_KG = 1.50
STANDARD_GRAVITY_M_S2 = 9.81


@dataclass(frozen=True, slots=True)
class Estimate:
    """A fitted value and the spread of its fits (same unit)."""

    value: float
    spread: float
    fits: tuple[float, ...]

    @staticmethod
    def of(fits: tuple[float, ...]) -> Estimate:
        n = len(fits)
        mean = sum(fits) / n
        var = sum((f - mean) ** 2 for f in fits) / (n - 1) if n > 1 else math.nan
        return Estimate(mean, math.sqrt(var), fits)


# The log's PARM record (float32 in the log; 0.24 is its shortest decimal).
SOLO_HOVER_THROTTLE = 0.24
SOLO_MOTOR_MAX_THRUST_N = SOLO_MASS_KG * STANDARD_GRAVITY_M_S2 / (4.0 * SOLO_HOVER_THROTTLE)
"""15.33 N per motor, from MOT_THST_HOVER."""

# Fits of c alone on the three yaw turns (manoeuvres 1, 2, 3), F_max as above, the motor
# time constant at 30 ms; RMS of the yaw difference before -> after: 0.331 -> 0.326,
# 0.677 -> 0.603, 0.516 -> 0.515 deg (10, 10, 11 simulations).
SOLO_YAW_TORQUE_PER_THRUST_M = Estimate.of((0.014545, 0.010810, 0.016986))
# Not identified (see above): the assumption, with the joint fits (c, T_m) that ran to the
# 5 ms bound: c = 0.013961, 0.010005, 0.016620 m; T_m = 0.0050147, 0.0050235, 0.005 s.
SOLO_MOTOR_TIME_CONSTANT_S = Estimate(0.03, math.nan, ())
SOLO_MOTOR_TIME_CONSTANT_JOINT_FITS_S = (0.0050147, 0.0050235, 0.005)

SOURCE_LOG = "solo_opensolo-4.0.1_guided_yaw_turns.BIN"
