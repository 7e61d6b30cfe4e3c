"""Identify the plant constants a log does not give, by least squares on a logged manoeuvre.

The model flown is ``pid`` with the log's own ATC_* gains on the plant, against the
reconstructed command (see :mod:`tools.compare`), in-process (same trajectory as over UDP,
much faster). The residual is the simulated minus the logged angle of the manoeuvre's axis
at every log sample of the window (equal to the logged minus the simulated tracking error,
since both are measured against the same logged demand), in degrees.

Parameters are fitted in log space inside bounds (:data:`BOUNDS`) with
``scipy.optimize.least_squares`` (trust region reflective, forward differences). Every
simulation counts against ``max_evaluations`` (Jacobian columns included); when the budget
is spent the best point seen is returned.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from tools.compare import DEG, CompareError
from tools.compare.constants import PlantConstants
from tools.compare.simulation import simulate
from tools.compare.window import AXES_INDEX, Window

FloatArray = npt.NDArray[np.float64]
FITTED = ("yaw_torque_per_thrust_m", "motor_time_constant_s")
"""What is fitted by default: the yaw torque coefficient c and the motor time constant."""
AT_BOUND_REL = 0.02
"""A fitted value within 2 % of a bound is reported as at the bound."""
BOUNDS: Mapping[str, tuple[float, float]] = {
    "yaw_torque_per_thrust_m": (0.002, 0.08),
    "motor_time_constant_s": (0.005, 0.25),
    "motor_max_thrust_n": (4.0, 30.0),
}
"""Physically plausible ranges (m, s, N) for a 1.5 kg quadcopter with 10-inch propellers."""
DIFF_STEP = 0.05
"""Relative finite-difference step (in log space): large enough to see through the 2.5 ms
discretisation of the loop."""


class _Budget(Exception):
    pass


@dataclass(frozen=True, slots=True)
class FitResult:
    constants: PlantConstants
    initial: PlantConstants
    rms_before_deg: float
    rms_after_deg: float
    evaluations: int
    fitted: tuple[str, ...]
    message: str

    @property
    def improvement_pct(self) -> float:
        if not self.rms_before_deg > 0.0:
            return 0.0
        return 100.0 * (1.0 - self.rms_after_deg / self.rms_before_deg)

    def at_bound(self, rel: float = AT_BOUND_REL) -> list[str]:
        """Fitted names whose value sits within ``rel`` (relative) of a bound: the data do
        not determine them, and they are reported as such."""
        out = []
        for k in self.fitted:
            lo, hi = BOUNDS[k]
            v = float(getattr(self.constants, k))
            if v <= lo * (1.0 + rel) or v >= hi * (1.0 - rel):
                out.append(k)
        return out

    def to_dict(self) -> dict[str, Any]:
        return {
            "method": "scipy.optimize.least_squares (trf, log-space, bounded)",
            "fitted_names": list(self.fitted),
            "initial": self.initial.to_dict(),
            "fitted": self.constants.to_dict(),
            "bounds": {k: list(BOUNDS[k]) for k in self.fitted},
            "at_bound": self.at_bound(),
            "rms_before_deg": self.rms_before_deg,
            "rms_after_deg": self.rms_after_deg,
            "improvement_pct": self.improvement_pct,
            "evaluations": self.evaluations,
            "message": self.message,
        }


def residual_deg(
    window: Window, constants: PlantConstants, *, rate_hz: float, output: str
) -> FloatArray:
    """Simulated minus logged angle (deg) of the window's axis at the log's sample times."""
    run = simulate(window, "pid", constants, reference="command", rate_hz=rate_hz, output=output)
    t = window.log_times()
    axis = AXES_INDEX[window.axis]
    sim = np.interp(t - window.t_start_s, run.time_s, run.angle_rad[:, axis])
    return np.asarray((sim - window.actual(t)[:, axis]) * DEG, dtype=np.float64)


def _rms(r: FloatArray) -> float:
    return float(np.sqrt(np.mean(r**2))) if r.size else float("nan")


def fit_plant(
    window: Window,
    initial: PlantConstants,
    *,
    rate_hz: float,
    output: str,
    fitted: Sequence[str] = FITTED,
    max_evaluations: int = 40,
) -> FitResult:
    """Least-squares estimate of ``fitted`` constants on ``window`` (bounded, budgeted)."""
    from scipy.optimize import least_squares

    names = tuple(fitted)
    for n in names:
        if n not in BOUNDS:
            raise CompareError(f"cannot fit {n!r}; choose from {sorted(BOUNDS)}")
    if max_evaluations < len(names) + 2:
        raise CompareError(f"a fit needs at least {len(names) + 2} evaluations")
    lo = np.log([BOUNDS[n][0] for n in names])
    hi = np.log([BOUNDS[n][1] for n in names])
    x0 = np.clip(np.log([getattr(initial, n) for n in names]), lo + 1e-9, hi - 1e-9)
    best: dict[str, Any] = {"rms": math.inf, "x": x0}
    count = 0

    def constants_at(x: FloatArray) -> PlantConstants:
        values: dict[str, Any] = {n: float(math.exp(v)) for n, v in zip(names, x, strict=True)}
        return replace(initial, **values, source="fitted")

    def fun(x: FloatArray) -> FloatArray:
        nonlocal count
        if count >= max_evaluations:
            raise _Budget
        count += 1
        r = residual_deg(window, constants_at(x), rate_hz=rate_hz, output=output)
        rms = _rms(r)
        if rms < best["rms"]:
            best.update(rms=rms, x=np.array(x, dtype=np.float64))
        return r

    r0 = fun(x0)
    rms_before = _rms(r0)
    message = "budget spent"
    try:
        sol = least_squares(
            fun,
            x0,
            bounds=(lo, hi),
            method="trf",
            diff_step=DIFF_STEP,
            max_nfev=max_evaluations,
            xtol=1e-3,
            ftol=1e-4,
        )
        message = str(sol.message)
    except _Budget:
        pass
    fitted_constants = constants_at(best["x"])
    return FitResult(
        constants=fitted_constants,
        initial=initial,
        rms_before_deg=rms_before,
        rms_after_deg=float(best["rms"]),
        evaluations=count,
        fitted=names,
        message=message,
    )
