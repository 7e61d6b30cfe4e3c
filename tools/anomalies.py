"""Flight anomalies in a log: the stretches where the attitude loop is not in control.

Kinds (each a time interval, log time), all judged only while armed:

* ``motor_saturation`` -- a motor output pinned at its limit while another motor is pinned
  at the opposite limit, for at least :data:`PINNED_MIN_S` (a failed motor: the mixer
  drives one motor to full and its opposite to zero). Limits: MOT_PWM_MIN/MOT_PWM_MAX, else
  RC3_MIN/RC3_MAX, else 1000/2000 µs; "at a limit" is within :data:`PINNED_FRACTION` of
  the range.
* ``loss_of_authority`` -- the achieved body rate stays more than
  :data:`AUTHORITY_RATE_ERROR_DEG_S` from the commanded rate (logged RATE demand), or the
  attitude more than :data:`AUTHORITY_ANGLE_ERROR_DEG` from the demand (roll/pitch), for at
  least :data:`AUTHORITY_MIN_S`.
* ``uncontrolled_rotation`` -- a body rate above :data:`ROTATION_RATE_DEG_S` for at least
  :data:`ROTATION_MIN_S`, or tilt past :data:`TILT_LIMIT_DEG` outside ACRO/FLIP/SPORT.
* ``free_fall`` -- specific force below :data:`FREE_FALL_G` g for at least
  :data:`FREE_FALL_MIN_S`, or height falling faster than :data:`FALL_RATE_M_S` for at least
  :data:`FALL_MIN_S`.
* ``crash`` -- specific force above :data:`CRASH_G` g with tilt past :data:`CRASH_TILT_DEG`
  within :data:`CRASH_TILT_WINDOW_S` of it (an upright hard touchdown is not a crash).

Intervals of one kind closer than :data:`MERGE_S` are merged. Pure functions on an
:class:`~tools.attitude_view.AttitudeView`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from tools.attitude_view import AttitudeView

AnomalyKind = Literal[
    "motor_saturation", "loss_of_authority", "uncontrolled_rotation", "free_fall", "crash"
]
PINNED_FRACTION = 0.03
PINNED_MIN_S = 0.5
AUTHORITY_RATE_ERROR_DEG_S = 90.0
AUTHORITY_ANGLE_ERROR_DEG = 30.0
AUTHORITY_MIN_S = 1.0
ROTATION_RATE_DEG_S = 400.0
ROTATION_MIN_S = 0.3
TILT_LIMIT_DEG = 75.0
ACROBATIC_MODES = frozenset({"ACRO", "FLIP", "SPORT"})
FREE_FALL_G = 0.3
FREE_FALL_MIN_S = 0.3
FALL_RATE_M_S = 6.0
FALL_MIN_S = 0.5
CRASH_G = 5.0
CRASH_TILT_DEG = 45.0
CRASH_TILT_WINDOW_S = 2.0
MERGE_S = 0.5
G = 9.80665

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True, slots=True)
class Anomaly:
    kind: AnomalyKind
    start_s: float
    end_s: float
    detail: str

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _intervals(t: FloatArray, on: BoolArray, min_s: float) -> list[tuple[float, float]]:
    """Runs of ``on`` lasting at least ``min_s`` (a single sample counts when min_s is 0)."""
    if t.size == 0:
        return []
    edges = np.flatnonzero(np.diff(np.r_[0, on.astype(np.int8), 0]))
    out: list[tuple[float, float]] = []
    for a, b in zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True):
        t0, t1 = float(t[a]), float(t[b - 1])
        if t1 - t0 >= min_s:
            out.append((t0, t1))
    return out


def _merge(found: list[Anomaly]) -> list[Anomaly]:
    found.sort(key=lambda a: (a.kind, a.start_s))
    out: list[Anomaly] = []
    for a in found:
        if out and out[-1].kind == a.kind and a.start_s - out[-1].end_s <= MERGE_S:
            prev = out[-1]
            out[-1] = Anomaly(a.kind, prev.start_s, max(prev.end_s, a.end_s), prev.detail)
        else:
            out.append(a)
    out.sort(key=lambda a: a.start_s)
    return out


def _limits(view: AttitudeView) -> tuple[float, float]:
    p = view.params or {}
    for lo_key, hi_key in (("MOT_PWM_MIN", "MOT_PWM_MAX"), ("RC3_MIN", "RC3_MAX")):
        lo, hi = p.get(lo_key, 0.0), p.get(hi_key, 0.0)
        if 500.0 < lo < hi < 2500.0:
            return lo, hi
    return 1000.0, 2000.0


def _wrap_deg(x: FloatArray) -> FloatArray:
    return (x + 180.0) % 360.0 - 180.0


def find_anomalies(view: AttitudeView) -> list[Anomaly]:
    """Every anomaly of the log, in time order."""
    found: list[Anomaly] = []
    deg = 180.0 / np.pi
    t = view.time_s
    armed_att = view.is_armed(t)
    # motors pinned at opposite limits
    if view.motor_pwm_us is not None and view.motor_time_s is not None:
        mt, pwm = view.motor_time_s, view.motor_pwm_us
        if mt.size and pwm.ndim == 2 and pwm.shape[1] >= 2:
            lo, hi = _limits(view)
            band = PINNED_FRACTION * (hi - lo)
            at_max, at_min = pwm >= hi - band, pwm <= lo + band
            pinned = at_max.any(axis=1) & at_min.any(axis=1) & ~at_min.all(axis=1)
            pinned &= view.is_armed(mt)
            for a, b in _intervals(mt, pinned, PINNED_MIN_S):
                sel = (mt >= a) & (mt <= b)
                hi_m = sorted({int(k) + 1 for k in np.flatnonzero(at_max[sel].any(axis=0))})
                lo_m = sorted({int(k) + 1 for k in np.flatnonzero(at_min[sel].any(axis=0))})
                found.append(
                    Anomaly(
                        "motor_saturation",
                        a,
                        b,
                        f"motor(s) {hi_m} at maximum and {lo_m} at minimum "
                        f"({lo:.0f}-{hi:.0f} µs) for {b - a:.1f} s",
                    )
                )
    # loss of authority: rate demand not achieved, or attitude far from the demand
    if (
        view.rate_time_s is not None
        and view.roll_rate_rad_s is not None
        and view.roll_rate_des_rad_s is not None
        and view.pitch_rate_rad_s is not None
        and view.pitch_rate_des_rad_s is not None
        and view.yaw_rate_rad_s is not None
        and view.yaw_rate_des_rad_s is not None
    ):
        rt = view.rate_time_s
        err = np.column_stack(
            [
                view.roll_rate_des_rad_s - view.roll_rate_rad_s,
                view.pitch_rate_des_rad_s - view.pitch_rate_rad_s,
                view.yaw_rate_des_rad_s - view.yaw_rate_rad_s,
            ]
        )
        with np.errstate(invalid="ignore"):
            bad = (np.abs(err) * deg > AUTHORITY_RATE_ERROR_DEG_S).any(axis=1)
        bad &= view.is_armed(rt)
        for a, b in _intervals(rt, bad, AUTHORITY_MIN_S):
            found.append(
                Anomaly(
                    "loss_of_authority",
                    a,
                    b,
                    f"achieved rate more than {AUTHORITY_RATE_ERROR_DEG_S:g} deg/s from the "
                    f"commanded rate for {b - a:.1f} s",
                )
            )
    with np.errstate(invalid="ignore"):
        ang_err = np.maximum(
            np.abs(_wrap_deg((view.roll_des_rad - view.roll_rad) * deg)),
            np.abs(_wrap_deg((view.pitch_des_rad - view.pitch_rad) * deg)),
        )
        far = (ang_err > AUTHORITY_ANGLE_ERROR_DEG) & armed_att
    for a, b in _intervals(t, far, AUTHORITY_MIN_S):
        found.append(
            Anomaly(
                "loss_of_authority",
                a,
                b,
                f"roll/pitch more than {AUTHORITY_ANGLE_ERROR_DEG:g} deg from the demand for "
                f"{b - a:.1f} s",
            )
        )
    # uncontrolled rotation: body rates (logged, else from the attitude) and tilt
    if view.rate_time_s is not None and view.yaw_rate_rad_s is not None:
        rt = view.rate_time_s
        rates = [view.roll_rate_rad_s, view.pitch_rate_rad_s, view.yaw_rate_rad_s]
        mag = np.max(np.abs(np.column_stack([r for r in rates if r is not None])), axis=1) * deg
    else:
        rt = t
        dt = np.diff(t)
        with np.errstate(divide="ignore", invalid="ignore"):
            d = [np.abs(np.diff(np.unwrap(x)) / dt) for x in (view.roll_rad, view.pitch_rad)]
            d.append(np.abs(np.diff(view.yaw_rad) / dt))
        mag = np.r_[0.0, np.max(np.column_stack(d), axis=1)] * deg
    with np.errstate(invalid="ignore"):
        spin = (mag > ROTATION_RATE_DEG_S) & view.is_armed(rt)
    for a, b in _intervals(rt, spin, ROTATION_MIN_S):
        peak = float(np.nanmax(mag[(rt >= a) & (rt <= b)]))
        found.append(
            Anomaly(
                "uncontrolled_rotation",
                a,
                b,
                f"body rate above {ROTATION_RATE_DEG_S:g} deg/s for {b - a:.1f} s (peak "
                f"{peak:.0f} deg/s)",
            )
        )
    acro_full = np.zeros(t.shape, dtype=bool)
    for m in view.modes:
        if m.label in ACROBATIC_MODES:
            acro_full |= (t >= m.start_s) & (t < m.end_s)
    with np.errstate(invalid="ignore"):
        tilt = np.degrees(np.arccos(np.clip(np.cos(view.roll_rad) * np.cos(view.pitch_rad), -1, 1)))
        over = (tilt > TILT_LIMIT_DEG) & armed_att & ~acro_full
    for a, b in _intervals(t, over, 0.0):
        found.append(
            Anomaly(
                "uncontrolled_rotation",
                a,
                b,
                f"tilt {float(np.nanmax(tilt[(t >= a) & (t <= b)])):.0f} deg, past "
                f"{TILT_LIMIT_DEG:g} deg",
            )
        )
    # free fall and crash from the accelerometers, falls from the height
    if view.accel_m_s2 is not None and view.accel_time_s is not None and view.accel_time_s.size:
        at = view.accel_time_s
        g = np.linalg.norm(view.accel_m_s2, axis=1) / G
        armed_acc = view.is_armed(at)
        with np.errstate(invalid="ignore"):
            for a, b in _intervals(at, (g < FREE_FALL_G) & armed_acc, FREE_FALL_MIN_S):
                found.append(
                    Anomaly(
                        "free_fall",
                        a,
                        b,
                        f"specific force under {FREE_FALL_G:g} g for {b - a:.1f} s",
                    )
                )
            for a, b in _intervals(at, (g > CRASH_G) & armed_acc, 0.0):
                near = (t >= a - CRASH_TILT_WINDOW_S) & (t <= b + CRASH_TILT_WINDOW_S)
                tilt_near = float(np.nanmax(tilt[near])) if bool(near.any()) else 0.0
                if tilt_near < CRASH_TILT_DEG:
                    continue  # a hard touchdown, upright
                peak = float(np.nanmax(g[(at >= a) & (at <= b)]))
                found.append(
                    Anomaly("crash", a, b, f"impact of {peak:.1f} g with tilt {tilt_near:.0f} deg")
                )
    if view.altitude_m is not None and view.altitude_time_s is not None:
        ht, h = view.altitude_time_s, view.altitude_m
        if ht.size > 2:
            dt = np.diff(ht)
            with np.errstate(divide="ignore", invalid="ignore"):
                vz = np.r_[0.0, np.where(dt > 0, np.diff(h) / dt, 0.0)]
                falling = (vz < -FALL_RATE_M_S) & view.is_armed(ht)
            for a, b in _intervals(ht, falling, FALL_MIN_S):
                found.append(
                    Anomaly(
                        "free_fall",
                        a,
                        b,
                        f"height falling faster than {FALL_RATE_M_S:g} m/s for {b - a:.1f} s",
                    )
                )
    return _merge(found)


def first_anomaly_in(anomalies: list[Anomaly], start_s: float, end_s: float) -> Anomaly | None:
    """The first anomaly overlapping [start_s, end_s], or None."""
    hits = [a for a in anomalies if a.end_s >= start_s and a.start_s <= end_s]
    return min(hits, key=lambda a: a.start_s) if hits else None
