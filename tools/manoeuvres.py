"""Find airborne attitude manoeuvres in a log and measure the logged response.

Rule (stated, and tested on the shared logs and on synthesised ones):

* **airborne** = armed (from arming events) **and** in the air by the best evidence the
  log has: the firmware's land detector (DataFlash EV NOT_LANDED .. LAND_COMPLETE, tlog
  EXTENDED_SYS_STATE landed_state) where logged; otherwise height: above the height at
  arming by :data:`AIRBORNE_MIN_ALT_M`, in an armed interval that climbed at least
  :data:`AIRBORNE_MIN_CLIMB_M` (a vehicle that sat on the ground at full throttle never
  counts), and throttle at least :data:`AIRBORNE_HOVER_FRACTION` of hover where throttle is
  logged; only a log with neither flags nor height falls back to throttle alone;
* a **manoeuvre** is a run of samples where the demanded angle of the axis moves faster
  than :data:`MOVING_RATE_DEG_S` (runs closer than :data:`MERGE_GAP_S` are merged), whose
  net change is at least ``min_deg`` and which lies entirely in airborne time outside every
  anomaly (:mod:`tools.anomalies`); a run reaching into an anomaly is cut at its start;
* its **response window** runs from the start until the response has **settled**: the
  actual angle within :data:`SETTLE_BAND_FRACTION` of the change (at least
  :data:`SETTLE_BAND_MIN_DEG`) of the final demand for :data:`SETTLE_HOLD_S`; it ends at a
  cap instead (:data:`SETTLE_CAP_S` after the demand stops, the next manoeuvre's start, the
  first anomaly or the end of airborne time), and then ``settled`` is false.

For each manoeuvre: start and end time (s, log time and relative to the first attitude
sample), magnitude (deg, signed), peak demanded rate (deg/s), mode at the start, and the
response over its window: time for the actual angle to cover 90 % of the change, overshoot
(% of the change, after the demand stops), settling time, and the integral of absolute
tracking error (deg·s).

Response metrics need the attitude at :data:`MIN_RATE_HZ` or more: below it
:func:`find_manoeuvres` refuses (:class:`LowRateError`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from tools.anomalies import Anomaly, find_anomalies, first_anomaly_in
from tools.attitude_view import AttitudeView, Interval
from tools.logtypes import LogError

Axis = Literal["roll", "pitch", "yaw"]
AXES: tuple[Axis, ...] = ("roll", "pitch", "yaw")
AIRBORNE_HOVER_FRACTION = 0.5
AIRBORNE_MIN_ALT_M = 0.3
AIRBORNE_MIN_CLIMB_M = 1.0
MOVING_RATE_DEG_S = 2.0
MERGE_GAP_S = 0.35
SETTLE_S = 1.5
"""Lead-out the comparison flies after a manoeuvre's response window (s)."""
SETTLE_BAND_FRACTION = 0.05
SETTLE_BAND_MIN_DEG = 1.0
SETTLE_HOLD_S = 0.5
SETTLE_CAP_S = 8.0
MIN_RATE_HZ = 5.0
"""Response metrics need the attitude at least this often."""
DEFAULT_MIN_DEG = 20.0


class LowRateError(LogError):
    """The attitude is sampled too slowly for response metrics."""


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
    window_end_s: float = float("nan")
    """End of the response window (log time): settled, or the cap."""
    settled: bool = True
    settling_time_s: float | None = None
    """From the start until the response stays in the settling band."""
    ended_by: str | None = None
    """The anomaly kind that cut the manoeuvre or its window, if any."""
    sample_rate_hz: float = float("nan")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def airborne_evidence(view: AttitudeView) -> str:
    """Which rule :func:`airborne_mask` applies to this log."""
    if view.landed_flags is not None:
        return "land detector flags"
    if view.altitude_m is not None and view.altitude_time_s is not None:
        return "height and climb" + (" and throttle" if view.throttle is not None else "")
    if view.throttle is not None:
        return "throttle only (no land flags or height in the log)"
    return "armed only (no land flags, height or throttle in the log)"


def _at(t_src: FloatArray, values: FloatArray, t: FloatArray) -> FloatArray:
    idx = np.clip(np.searchsorted(t_src, t, side="right") - 1, 0, t_src.size - 1)
    return values[idx]


def _in(intervals: tuple[Interval, ...], t: FloatArray) -> npt.NDArray[np.bool_]:
    out = np.zeros(t.shape, dtype=bool)
    for a in intervals:
        out |= (t >= a.start_s) & (t <= a.end_s)
    return out


def airborne_mask(view: AttitudeView, time_s: FloatArray) -> npt.NDArray[np.bool_]:
    """True where the vehicle is armed and flying, by the rule in the module docstring."""
    armed = view.is_armed(time_s)
    if view.landed_flags is not None:
        return armed & _in(view.landed_flags, time_s)
    thr_ok = np.ones(time_s.shape, dtype=bool)
    if view.throttle is not None and view.throttle_time_s is not None and view.throttle.size:
        thr_t, thr = view.throttle_time_s, view.throttle
        hover = view.hover_throttle
        if hover is None or not np.isfinite(hover) or hover <= 0:
            on = view.is_armed(thr_t)
            hover = float(np.median(thr[on])) if bool(on.any()) else float("nan")
        with np.errstate(invalid="ignore"):
            thr_ok = _at(thr_t, thr, time_s) >= AIRBORNE_HOVER_FRACTION * hover
    if view.altitude_m is not None and view.altitude_time_s is not None and view.altitude_m.size:
        alt_t, alt = view.altitude_time_s, view.altitude_m
        flying = np.zeros(time_s.shape, dtype=bool)
        for a in view.armed:
            inside = (alt_t >= a.start_s) & (alt_t <= a.end_s)
            if not bool(inside.any()):
                continue
            h = alt[inside]
            ground = float(h[0])
            if not float(np.nanmax(h)) - ground >= AIRBORNE_MIN_CLIMB_M:
                continue  # never climbed: on the ground all along
            sel = (time_s >= a.start_s) & (time_s <= a.end_s)
            with np.errstate(invalid="ignore"):
                flying[sel] = _at(alt_t, alt, time_s[sel]) - ground >= AIRBORNE_MIN_ALT_M
        return armed & flying & thr_ok
    return armed & thr_ok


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
    anomalies: list[Anomaly] | None = None,
    min_rate_hz: float = MIN_RATE_HZ,
) -> list[Manoeuvre]:
    """All manoeuvres on ``axes`` of at least ``min_deg``, in time order (the numbering
    ``mavctl log manoeuvres`` and ``mavctl compare --manoeuvre`` share).

    With ``airborne_only`` false the airborne rule is not applied (for diagnosis). Raises
    :class:`LowRateError` when the attitude is sampled slower than ``min_rate_hz``.
    """
    found: list[Manoeuvre] = []
    raw: list[_Raw] = []
    t = view.time_s
    if t.size < 3:
        return found
    rate_hz = view.attitude_rate_hz
    if rate_hz < min_rate_hz:
        raise LowRateError(
            f"attitude ({view.attitude_source}) is logged at {rate_hz:.1f} Hz, below the "
            f"{min_rate_hz:g} Hz response metrics need; no manoeuvres measured"
        )
    if anomalies is None:
        anomalies = find_anomalies(view)
    flying = airborne_mask(view, t) if airborne_only else np.ones(t.shape, dtype=bool)
    bad = np.zeros(t.shape, dtype=bool)
    for an in anomalies:
        bad |= (t >= an.start_s) & (t <= an.end_s)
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
            ended_by = None
            hit = np.flatnonzero(bad[start : i1 + 1])
            if hit.size:
                if hit[0] < 2:
                    continue  # starts inside an anomaly
                cut = first_anomaly_in(anomalies, float(t[start]), float(t[i1]))
                ended_by = cut.kind if cut is not None else "anomaly"
                i1 = start + int(hit[0]) - 1
            if not bool(flying[start : i1 + 1].all()):
                continue
            magnitude = float(desired[i1] - desired[start])
            if not abs(magnitude) >= min_deg:
                continue
            raw.append(_Raw(axis, start, i1, magnitude, rate, actual, desired, ended_by))
    raw.sort(key=lambda r: (float(t[r.start]), AXES.index(r.axis)))
    for k, r in enumerate(raw):
        later = [float(t[q.start]) for q in raw[k + 1 :] if q.axis == r.axis]
        found.append(_measure(view, r, later[0] if later else np.inf, anomalies, flying, rate_hz))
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


@dataclass(frozen=True, slots=True)
class _Raw:
    axis: Axis
    start: int
    end: int
    magnitude: float
    rate: FloatArray
    actual: FloatArray
    desired: FloatArray
    ended_by: str | None


def _measure(
    view: AttitudeView,
    r: _Raw,
    next_start_s: float,
    anomalies: list[Anomaly],
    flying: npt.NDArray[np.bool_],
    rate_hz: float,
) -> Manoeuvre:
    t = view.time_s
    t_start, t_end = float(t[r.start]), float(t[r.end])
    final = float(r.desired[r.end])
    # the cap: demand stopped + SETTLE_CAP_S, next manoeuvre, first anomaly, landing
    cap = min(t_end + SETTLE_CAP_S, next_start_s, float(t[-1]))
    an = first_anomaly_in(anomalies, t_end, cap)
    ended_by = r.ended_by
    if an is not None:
        cap = min(cap, an.start_s)
        ended_by = ended_by or an.kind
    grounded = np.flatnonzero(~flying & (t > t_end) & (t <= cap))
    if grounded.size:
        cap = min(cap, float(t[grounded[0]]))
    if r.ended_by is not None:
        cap = t_end
    band = max(SETTLE_BAND_FRACTION * abs(r.magnitude), SETTLE_BAND_MIN_DEG)
    after = np.flatnonzero((t >= t_end) & (t <= cap))
    window_end, settled = cap, False
    if after.size:
        inside = np.abs(r.actual[after] - final) <= band
        # first sample after which the response stays in the band for SETTLE_HOLD_S
        out_idx = np.flatnonzero(~inside)
        for j in range(after.size):
            if not inside[j]:
                continue
            nxt_out = out_idx[out_idx > j]
            t_leave = float(t[after[nxt_out[0]]]) if nxt_out.size else np.inf
            if min(t_leave, cap) - float(t[after[j]]) >= SETTLE_HOLD_S and (
                t_leave < np.inf or cap - float(t[after[j]]) >= SETTLE_HOLD_S
            ):
                window_end, settled = float(t[after[j]]) + SETTLE_HOLD_S, True
                break
    if r.ended_by is not None:
        settled = False
    window = (t >= t_start) & (t <= window_end)
    base = float(r.desired[r.start])
    progress = (r.actual[window] - base) / r.magnitude
    tw = t[window]
    reached = np.flatnonzero(progress >= 0.9)
    t90 = float(tw[reached[0]] - t_start) if reached.size else None
    post = tw >= t_end
    overshoot = None
    if bool(post.any()):
        overshoot = max(0.0, float(np.max(progress[post]) - 1.0) * 100.0)
    err = np.abs(r.desired[window] - r.actual[window])
    iae = float(np.sum(0.5 * (err[1:] + err[:-1]) * np.diff(tw))) if tw.size > 1 else 0.0
    return Manoeuvre(
        axis=r.axis,
        start_s=t_start,
        end_s=t_end,
        start_rel_s=t_start - view.t0_s,
        end_rel_s=t_end - view.t0_s,
        magnitude_deg=r.magnitude,
        peak_demanded_rate_deg_s=float(np.max(np.abs(r.rate[r.start + 1 : r.end + 1]))),
        mode=view.mode_at(t_start),
        time_to_90pct_s=t90,
        overshoot_pct=overshoot,
        tracking_iae_deg_s=iae,
        window_end_s=window_end,
        settled=settled,
        settling_time_s=(window_end - SETTLE_HOLD_S - t_start) if settled else None,
        ended_by=ended_by,
        sample_rate_hz=rate_hz,
    )
