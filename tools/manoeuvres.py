"""Find airborne attitude manoeuvres in a log and measure the logged response.

Rule (stated, and tested on the Solo log):

* **airborne** = armed (from arming events) **and** the throttle output is at least
  :data:`AIRBORNE_HOVER_FRACTION` of the hover throttle (MOT_THST_HOVER, or THR_MID/1000 on
  older firmware, else the median armed throttle); where no throttle is logged, altitude
  above :data:`AIRBORNE_MIN_ALT_M` is used instead;
* a **manoeuvre** is a run of samples where the demanded angle of the axis moves faster
  than :data:`MOVING_RATE_DEG_S` (runs closer than :data:`MERGE_GAP_S` are merged), whose
  net change is at least ``min_deg`` and which lies entirely in airborne time.

For each manoeuvre: start and end time (s, log time and relative to the first attitude
sample), magnitude (deg, signed), peak demanded rate (deg/s), mode at the start, and the
response: time for the actual angle to cover 90 % of the change, overshoot (% of the
change), and the integral of absolute tracking error (deg·s) from the start to
:data:`SETTLE_S` after the end.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from tools.attitude_view import AttitudeView

Axis = Literal["roll", "pitch", "yaw"]
AXES: tuple[Axis, ...] = ("roll", "pitch", "yaw")
AIRBORNE_HOVER_FRACTION = 0.5
AIRBORNE_MIN_ALT_M = 0.3
MOVING_RATE_DEG_S = 2.0
MERGE_GAP_S = 0.35
SETTLE_S = 1.5
DEFAULT_MIN_DEG = 20.0

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Manoeuvre:
    axis: Axis
    start_s: float
    end_s: float
    start_rel_s: float
    end_rel_s: float
    magnitude_deg: float
    peak_demanded_rate_deg_s: float
    mode: str
    time_to_90pct_s: float | None
    overshoot_pct: float | None
    tracking_iae_deg_s: float

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def airborne_mask(view: AttitudeView, time_s: FloatArray) -> npt.NDArray[np.bool_]:
    """True where the vehicle is armed and flying, by the rule in the module docstring."""
    armed = view.is_armed(time_s)
    if view.throttle is not None and view.throttle_time_s is not None and view.throttle.size:
        thr_t, thr = view.throttle_time_s, view.throttle
        hover = view.hover_throttle
        if hover is None or not np.isfinite(hover) or hover <= 0:
            on = view.is_armed(thr_t)
            hover = float(np.median(thr[on])) if bool(on.any()) else float("nan")
        idx = np.clip(np.searchsorted(thr_t, time_s, side="right") - 1, 0, thr_t.size - 1)
        flying = thr[idx] >= AIRBORNE_HOVER_FRACTION * hover
        return armed & flying
    if view.altitude_m is not None and view.altitude_time_s is not None:
        alt_t, alt = view.altitude_time_s, view.altitude_m
        idx = np.clip(np.searchsorted(alt_t, time_s, side="right") - 1, 0, alt_t.size - 1)
        return armed & (alt[idx] >= AIRBORNE_MIN_ALT_M)
    return armed


def _signals(view: AttitudeView, axis: Axis) -> tuple[FloatArray, FloatArray]:
    deg = 180.0 / np.pi
    actual = {"roll": view.roll_rad, "pitch": view.pitch_rad, "yaw": view.yaw_rad}[axis]
    desired = {"roll": view.roll_des_rad, "pitch": view.pitch_des_rad, "yaw": view.yaw_des_rad}[
        axis
    ]
    return actual * deg, desired * deg


def find_manoeuvres(
    view: AttitudeView,
    *,
    axes: tuple[Axis, ...] = AXES,
    min_deg: float = DEFAULT_MIN_DEG,
    airborne_only: bool = True,
) -> list[Manoeuvre]:
    """All manoeuvres on ``axes`` of at least ``min_deg``, in time order.

    With ``airborne_only`` false the airborne rule is not applied (for diagnosis).
    """
    found: list[Manoeuvre] = []
    t = view.time_s
    if t.size < 3:
        return found
    flying = airborne_mask(view, t) if airborne_only else np.ones(t.shape, dtype=bool)
    for axis in axes:
        actual, desired = _signals(view, axis)
        valid = np.isfinite(desired) & np.isfinite(actual)
        rate = np.zeros_like(desired)
        dt = np.diff(t)
        with np.errstate(divide="ignore", invalid="ignore"):
            step_rate = np.where(dt > 0, np.diff(desired) / dt, 0.0)
        rate[1:] = np.nan_to_num(step_rate)
        moving = (np.abs(rate) > MOVING_RATE_DEG_S) & valid
        for i0, i1 in _runs(moving, t):
            start = max(i0 - 1, 0)  # the sample before the first moving step
            if not bool(flying[start : i1 + 1].all()):
                continue
            magnitude = float(desired[i1] - desired[start])
            if abs(magnitude) < min_deg:
                continue
            found.append(_measure(view, axis, start, i1, magnitude, rate, actual, desired))
    found.sort(key=lambda m: m.start_s)
    return found


def _runs(moving: npt.NDArray[np.bool_], t: FloatArray) -> list[tuple[int, int]]:
    idx = np.flatnonzero(moving)
    runs: list[tuple[int, int]] = []
    for i in idx.tolist():
        if runs and t[i] - t[runs[-1][1]] <= MERGE_GAP_S:
            runs[-1] = (runs[-1][0], i)
        else:
            runs.append((i, i))
    return runs


def _measure(
    view: AttitudeView,
    axis: Axis,
    start: int,
    end: int,
    magnitude: float,
    rate: FloatArray,
    actual: FloatArray,
    desired: FloatArray,
) -> Manoeuvre:
    t = view.time_s
    t_start, t_end = float(t[start]), float(t[end])
    window = (t >= t_start) & (t <= t_end + SETTLE_S)
    base = float(desired[start])
    progress = (actual[window] - base) / magnitude
    tw = t[window]
    reached = np.flatnonzero(progress >= 0.9)
    t90 = float(tw[reached[0]] - t_start) if reached.size else None
    after = t[window] >= t_end
    overshoot = None
    if bool(after.any()):
        overshoot = max(0.0, float(np.max(progress[after]) - 1.0) * 100.0)
    err = np.abs(desired[window] - actual[window])
    iae = float(np.sum(0.5 * (err[1:] + err[:-1]) * np.diff(tw))) if tw.size > 1 else 0.0
    return Manoeuvre(
        axis=axis,
        start_s=t_start,
        end_s=t_end,
        start_rel_s=t_start - view.t0_s,
        end_rel_s=t_end - view.t0_s,
        magnitude_deg=magnitude,
        peak_demanded_rate_deg_s=float(np.max(np.abs(rate[start + 1 : end + 1]))),
        mode=view.mode_at(t_start),
        time_to_90pct_s=t90,
        overshoot_pct=overshoot,
        tracking_iae_deg_s=iae,
    )
