"""Tracking on the log's time axis, the logged PID's and each simulated controller's."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tools.compare import DEG, FloatArray
from tools.compare.simulation import SimRun
from tools.compare.window import AXES_INDEX, Window
from tools.manoeuvres import SETTLE_S, Axis


@dataclass(frozen=True, slots=True)
class Tracking:
    """Tracking of the logged demand on one axis, sampled at the log's times."""

    time_s: FloatArray  # relative to the manoeuvre start
    angle_rad: FloatArray
    error_rad: FloatArray  # logged desired - actual
    rate_error_rad_s: FloatArray | None  # d/dt(logged desired yaw) - body yaw rate


def _trapz(y: FloatArray, t: FloatArray) -> float:
    if t.size < 2:
        return 0.0
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def desired_rate(window: Window, t_abs: FloatArray) -> FloatArray:
    """Derivative of the logged desired angle of the window's axis (rad/s) at ``t_abs``."""
    v = window.view
    axis = AXES_INDEX[window.axis]
    des = (v.roll_des_rad, v.pitch_des_rad, v.yaw_des_rad)[axis]
    d = np.gradient(des, v.time_s) if v.time_s.size > 1 else np.zeros_like(des)
    return np.interp(t_abs, v.time_s, d)


def logged_tracking(window: Window) -> Tracking:
    t = window.log_times()
    axis = AXES_INDEX[window.axis]
    actual = window.actual(t)[:, axis]
    err = window.desired(t)[:, axis] - actual
    rate = window.yaw_rate(t) if window.axis == "yaw" else None
    rate_err = None if rate is None else desired_rate(window, t) - rate
    return Tracking(t - window.manoeuvre.start_s, actual, err, rate_err)


def sim_tracking(window: Window, run: SimRun) -> Tracking:
    t = window.log_times()
    tau = t - window.t_start_s
    axis = AXES_INDEX[window.axis]
    actual = np.interp(tau, run.time_s, run.angle_rad[:, axis])
    err = window.desired(t)[:, axis] - actual
    rate_err = None
    if window.axis == "yaw":
        rate_err = desired_rate(window, t) - np.interp(tau, run.time_s, run.rate_rad_s[:, 2])
    return Tracking(t - window.manoeuvre.start_s, actual, err, rate_err)


def own_response(window: Window, run: SimRun) -> dict[str, float | None]:
    """t90 and overshoot of a simulated run on its own time base (every control step, not
    the log's samples), from its own angle at the manoeuvre start: the controller's
    response, not the reference's (on the log's 10 Hz grid every controller tracking the
    same shaped ramp reached 90 % on the same sample)."""
    m = window.manoeuvre
    axis = AXES_INDEX[window.axis]
    rel = run.time_s + window.t_start_s - m.start_s
    mask = (rel >= 0.0) & (rel <= metric_end_s(window) - m.start_s)
    if not bool(mask.any()) or m.magnitude_deg == 0.0:
        return {"time_to_90pct_s": None, "overshoot_pct": None}
    angle = run.angle_rad[mask, axis]
    base = float(np.interp(0.0, rel, run.angle_rad[:, axis]))
    progress = (angle - base) * DEG / m.magnitude_deg
    reached = np.flatnonzero(progress >= 0.9)
    after = rel[mask] >= m.end_s - m.start_s
    return {
        "time_to_90pct_s": float(rel[mask][reached[0]]) if reached.size else None,
        "overshoot_pct": (
            max(0.0, float(progress[after].max() - 1.0) * 100.0) if bool(after.any()) else None
        ),
    }


def metric_end_s(window: Window) -> float:
    """End of the metric interval (log time): the logged response's window (until it
    settled, or its cap), the manoeuvre finder's interval."""
    m = window.manoeuvre
    end = m.window_end_s if math.isfinite(m.window_end_s) else m.end_s + SETTLE_S
    return min(end, window.t_end_s)


def tracking_metrics(window: Window, tr: Tracking) -> dict[str, float | None]:
    """IAE, RMS and peak of the error from the manoeuvre start to SETTLE_S after its end
    (the manoeuvre finder's interval), t90 and overshoot; degrees."""
    m = window.manoeuvre
    mask = (tr.time_s >= 0.0) & (tr.time_s <= metric_end_s(window) - m.start_s)
    t, e = tr.time_s[mask], np.abs(tr.error_rad[mask]) * DEG
    # t90 and overshoot on this response's own change: from its own angle at the start
    base = float(tr.angle_rad[mask][0]) if bool(mask.any()) else 0.0
    progress = (tr.angle_rad[mask] - base) * DEG / m.magnitude_deg
    reached = np.flatnonzero(progress >= 0.9)
    after = t >= m.end_s - m.start_s
    out: dict[str, float | None] = {
        "iae_deg_s": _trapz(e, t),
        "rms_error_deg": float(np.sqrt(np.mean(e**2))) if e.size else None,
        "max_error_deg": float(e.max()) if e.size else None,
        "time_to_90pct_s": float(t[reached[0]]) if reached.size else None,
        "overshoot_pct": (
            max(0.0, float(progress[after].max() - 1.0) * 100.0) if bool(after.any()) else None
        ),
    }
    if tr.rate_error_rad_s is not None:
        re = np.abs(tr.rate_error_rad_s[mask]) * DEG
        out["rate_iae_deg"] = _trapz(re, t)
        out["rate_rms_error_deg_s"] = float(np.sqrt(np.mean(re**2))) if re.size else None
    return out


def rms_difference_deg(logged: Tracking, sim: Tracking) -> float:
    """RMS over the whole window of (logged error - simulated error), deg: plant validation."""
    d = (logged.error_rad - sim.error_rad) * DEG
    return float(np.sqrt(np.mean(d**2))) if d.size else float("nan")


def chattering_per_s(run: SimRun, axis: Axis) -> float:
    """Sign changes per second of the axis torque (ignoring values under 1 % of its peak):
    chattering of a switching law, which IAE does not show."""
    tq = run.torque_nm[:, AXES_INDEX[axis]]
    if tq.size < 2 or run.time_s[-1] <= run.time_s[0]:
        return 0.0
    peak = float(np.abs(tq).max())
    sig = np.sign(np.where(np.abs(tq) >= 0.01 * peak, tq, 0.0))
    sig = sig[sig != 0]
    flips = int(np.count_nonzero(sig[1:] != sig[:-1])) if sig.size > 1 else 0
    return flips / float(run.time_s[-1] - run.time_s[0])
