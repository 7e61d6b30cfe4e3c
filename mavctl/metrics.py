"""Step-response and control-effort metrics of a recorded run (pure functions on arrays).

Conventions:
- ``t_s`` is sample time in seconds, strictly increasing; every other array has one value
  per sample. Integrals use the trapezoid rule on the samples as given.
- A step goes from ``y0`` to ``y_ref`` at ``step_time_s``. Step metrics look only at samples
  at or after the step and work on the normalised response ``z = (y - y0) / (y_ref - y0)``,
  so negative steps and any units behave alike.
- Crossing times are interpolated linearly between the two samples around the crossing.
- A metric that does not apply (no step, never reached, never settled) is ``None``.

``axis_metrics`` gathers them into the per-axis record written to ``metrics.json``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mavctl.rows import WINDOW_ROWS, Rows, spans, unwrap_rows

FloatArray = NDArray[np.float64]

RISE_LOW = 0.1
RISE_HIGH = 0.9
SETTLING_BAND = 0.02
STEADY_STATE_WINDOW_S = 0.5

AXIS_METRIC_KEYS: tuple[str, ...] = (
    "step_time_s",
    "step_deg",
    "rise_time_s",
    "settling_time_s",
    "overshoot_pct",
    "steady_state_error_deg",
    "iae_rad_s",
    "ise_rad2_s",
    "itae_rad_s2",
    "peak_torque_nm",
    "control_energy_nm2_s",
    "chattering_nm_s",
    "saturation_fraction",
    "alpha_min",
    "alpha_max",
    "reaching_time_s",
)


# --- input checks -------------------------------------------------------------------------


def _time(t_s: ArrayLike) -> FloatArray:
    t = np.asarray(t_s, dtype=np.float64)
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"time must be a 1-D array of at least 2 samples, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("time contains non-finite values")
    if not np.all(np.diff(t) > 0.0):
        raise ValueError("time must be strictly increasing")
    return t


def _signal(t: FloatArray, values: ArrayLike, name: str) -> FloatArray:
    v = np.asarray(values, dtype=np.float64)
    if v.shape != t.shape:
        raise ValueError(f"{name} has shape {v.shape}, time has {t.shape}")
    return v


def _trapezoid(t: FloatArray, v: FloatArray) -> float:
    return float(np.sum(0.5 * (v[1:] + v[:-1]) * np.diff(t)))


def _normalised(
    t_s: ArrayLike, y: ArrayLike, step_time_s: float, y0: float, y_ref: float
) -> tuple[FloatArray, FloatArray] | None:
    """(t, z) from the step on, or None if the step is empty or lies after the data."""
    t = _time(t_s)
    yy = _signal(t, y, "y")
    step = y_ref - y0
    if step == 0.0 or not math.isfinite(step):
        return None
    keep = t >= step_time_s
    if not np.any(keep):
        return None
    return t[keep], (yy[keep] - y0) / step


def _crossing_time(t: FloatArray, z: FloatArray, i: int, level: float) -> float:
    """Time at which the segment from sample i-1 to sample i crosses ``level``."""
    z0, z1 = z[i - 1], z[i]
    t0, t1 = t[i - 1], t[i]
    if z1 == z0:
        return float(t1)
    return float(t0 + (level - z0) / (z1 - z0) * (t1 - t0))


def _first_reach(t: FloatArray, z: FloatArray, level: float, start: int = 0) -> float | None:
    """First time from index ``start`` on at which z reaches ``level`` (interpolated)."""
    idx = np.flatnonzero(z[start:] >= level)
    if idx.size == 0:
        return None
    i = int(idx[0]) + start
    if i == 0:
        return float(t[0])
    return _crossing_time(t, z, i, level)


def _last_exit(t: FloatArray, outside: FloatArray, limit: float) -> float | None:
    """Time of the last crossing of ``outside`` from above ``limit`` to at or below it.

    Returns ``t[0]`` if ``outside`` is never above the limit and None if it ends above it.
    """
    above = outside > limit
    if above[-1]:
        return None
    idx = np.flatnonzero(above)
    if idx.size == 0:
        return float(t[0])
    i = int(idx[-1]) + 1  # first sample of the final stretch inside
    return _crossing_time(t, outside, i, limit)


# --- step metrics -------------------------------------------------------------------------


def find_step(t_s: ArrayLike, ref: ArrayLike) -> tuple[float, float, float]:
    """(step_time_s, y0, y_ref) of the largest change between consecutive reference samples.

    ``step_time_s`` is the time of the first sample holding the new value. Raises
    ``ValueError`` if the reference never changes.
    """
    t = _time(t_s)
    r = _signal(t, ref, "ref")
    jumps = np.abs(np.diff(r))
    if not np.any(jumps > 0.0):
        raise ValueError("the reference has no step")
    i = int(np.argmax(jumps))
    return float(t[i + 1]), float(r[i]), float(r[i + 1])


def rise_time_s(
    t_s: ArrayLike, y: ArrayLike, step_time_s: float, y0: float, y_ref: float
) -> float | None:
    """10-90 % rise time of the step; None if the response never reaches 90 %."""
    tz = _normalised(t_s, y, step_time_s, y0, y_ref)
    if tz is None:
        return None
    t, z = tz
    t_low = _first_reach(t, z, RISE_LOW)
    if t_low is None:
        return None
    start = int(np.searchsorted(t, t_low, side="left"))
    t_high = _first_reach(t, z, RISE_HIGH, start=max(start, 0))
    if t_high is None:
        return None
    return max(t_high, t_low) - t_low


def settling_time_s(
    t_s: ArrayLike,
    y: ArrayLike,
    step_time_s: float,
    y0: float,
    y_ref: float,
    band: float = SETTLING_BAND,
) -> float | None:
    """Time from the step to the last exit from ``y_ref +- band * |y_ref - y0|``.

    None if the response is outside the band at the end.
    """
    if band <= 0.0:
        raise ValueError(f"band must be positive, got {band}")
    tz = _normalised(t_s, y, step_time_s, y0, y_ref)
    if tz is None:
        return None
    t, z = tz
    exit_time = _last_exit(t, np.abs(z - 1.0), band)
    if exit_time is None:
        return None
    return max(exit_time - step_time_s, 0.0)


def overshoot_pct(
    t_s: ArrayLike, y: ArrayLike, step_time_s: float, y0: float, y_ref: float
) -> float | None:
    """Largest excursion beyond ``y_ref`` in the step's direction, in % of the step (0 if none)."""
    tz = _normalised(t_s, y, step_time_s, y0, y_ref)
    if tz is None:
        return None
    _, z = tz
    return max(float(np.max(z)) - 1.0, 0.0) * 100.0


def reaching_time_s(
    t_s: ArrayLike, sigma: ArrayLike, step_time_s: float, threshold: float
) -> float | None:
    """Time from the step until |sigma| enters ``threshold`` for good (interpolated).

    0 if |sigma| stays below the threshold throughout; None if it is above at the end, no
    sample lies after the step, or sigma is NaN after the step.
    """
    if threshold <= 0.0:
        raise ValueError(f"threshold must be positive, got {threshold}")
    t = _time(t_s)
    s = _signal(t, sigma, "sigma")
    keep = t >= step_time_s
    if not np.any(keep):
        return None
    s_after = np.abs(s[keep])
    if np.any(np.isnan(s_after)):
        return None
    exit_time = _last_exit(t[keep], s_after, threshold)
    if exit_time is None:
        return None
    return max(exit_time - step_time_s, 0.0)


# --- error integrals and effort -----------------------------------------------------------


def steady_state_error(
    t_s: ArrayLike, e: ArrayLike, window_s: float = STEADY_STATE_WINDOW_S
) -> float:
    """Time-averaged |e| over the last ``window_s`` of the run (trapezoid rule)."""
    if window_s <= 0.0:
        raise ValueError(f"window_s must be positive, got {window_s}")
    t = _time(t_s)
    ee = np.abs(_signal(t, e, "e"))
    keep = t >= t[-1] - window_s
    tw, ew = t[keep], ee[keep]
    if tw.size < 2:
        return float(ew[-1])
    return _trapezoid(tw, ew) / float(tw[-1] - tw[0])


def iae(t_s: ArrayLike, e: ArrayLike) -> float:
    """Integral of |e| dt."""
    t = _time(t_s)
    return _trapezoid(t, np.abs(_signal(t, e, "e")))


def ise(t_s: ArrayLike, e: ArrayLike) -> float:
    """Integral of e^2 dt."""
    t = _time(t_s)
    ee = _signal(t, e, "e")
    return _trapezoid(t, ee * ee)


def itae(t_s: ArrayLike, e: ArrayLike, step_time_s: float | None = None) -> float:
    """Integral of (t - step_time) |e| dt over the samples after the step (default: t[0])."""
    t = _time(t_s)
    ee = np.abs(_signal(t, e, "e"))
    t_step = float(t[0]) if step_time_s is None else step_time_s
    weight = np.clip(t - t_step, 0.0, None)
    return _trapezoid(t, weight * ee)


def peak_abs(u: ArrayLike) -> float:
    """Largest |u|."""
    uu = np.asarray(u, dtype=np.float64)
    if uu.size == 0:
        raise ValueError("peak_abs of an empty signal")
    return float(np.max(np.abs(uu)))


def control_energy(t_s: ArrayLike, u: ArrayLike) -> float:
    """Integral of u^2 dt."""
    t = _time(t_s)
    uu = _signal(t, u, "u")
    return _trapezoid(t, uu * uu)


def chattering_index(t_s: ArrayLike, u: ArrayLike) -> float:
    """Total variation of u divided by the duration (units of u per second)."""
    t = _time(t_s)
    uu = _signal(t, u, "u")
    return float(np.sum(np.abs(np.diff(uu)))) / float(t[-1] - t[0])


def saturation_fraction(flags: ArrayLike) -> float:
    """Fraction of samples flagged saturated."""
    f = np.asarray(flags, dtype=bool)
    if f.size == 0:
        raise ValueError("saturation_fraction of an empty signal")
    return float(np.count_nonzero(f)) / float(f.size)


def alpha_range(alpha: ArrayLike) -> tuple[float, float] | None:
    """(min, max) of an adaptive gain, ignoring NaN; None if there is no finite value."""
    a = np.asarray(alpha, dtype=np.float64)
    finite = a[np.isfinite(a)]
    if finite.size == 0:
        return None
    return float(np.min(finite)), float(np.max(finite))


# --- the per-axis record ------------------------------------------------------------------


def wrap_pi_array(angle_rad: ArrayLike) -> FloatArray:
    """Wrap angles to [-pi, pi)."""
    a = np.asarray(angle_rad, dtype=np.float64)
    return np.asarray(np.mod(a + math.pi, 2.0 * math.pi) - math.pi, dtype=np.float64)


def _value_before(t: FloatArray, v: FloatArray, time_s: float) -> float:
    """The last value strictly before ``time_s`` (the first value if there is none)."""
    i = int(np.searchsorted(t, time_s, side="left")) - 1
    return float(v[max(i, 0)])


def axis_metrics(
    t_s: ArrayLike,
    angle_rad: ArrayLike,
    ref_rad: ArrayLike,
    torque_nm: ArrayLike,
    *,
    step_time_s: float,
    step_rad: float,
    sigma: ArrayLike | None = None,
    alpha: ArrayLike | None = None,
    saturated: Sequence[bool] | ArrayLike | None = None,
    sigma_threshold: float | None = None,
) -> dict[str, float | None]:
    """The metrics of one axis, keyed as in ``AXIS_METRIC_KEYS`` (JSON-ready).

    The tracking error is ``e = wrap(ref - angle)`` and the response used for the step
    metrics is ``unwrap(ref) - e``, so yaw wrapping at +-pi is handled (a reference jump
    larger than pi is read as the shorter way round, as the controllers take it). The step
    runs from the reference value just before ``step_time_s`` by ``step_rad``; step
    metrics are None when ``step_rad`` is 0. Error integrals cover the whole run; ITAE
    weights time from the step.
    ``reaching_time_s`` needs ``sigma``: the threshold is ``sigma_threshold`` if given, else
    2 % of the largest |sigma| after the step.
    """
    t = _time(t_s)
    angle = _signal(t, angle_rad, "angle_rad")
    ref = _signal(t, ref_rad, "ref_rad")
    torque = _signal(t, torque_nm, "torque_nm")
    e = wrap_pi_array(ref - angle)
    ref_path = np.unwrap(ref)
    response = ref_path - e

    y0 = _value_before(t, ref_path, step_time_s)
    y_ref = y0 + step_rad
    has_step = step_rad != 0.0

    reaching: float | None = None
    if sigma is not None:
        s = _signal(t, sigma, "sigma")
        after = np.abs(s[t >= step_time_s])
        after = after[np.isfinite(after)]
        if sigma_threshold is not None:
            threshold: float | None = sigma_threshold
        elif after.size and float(np.max(after)) > 0.0:
            threshold = SETTLING_BAND * float(np.max(after))
        else:
            threshold = None
        if threshold is not None:
            reaching = reaching_time_s(t, s, step_time_s, threshold)

    a_range = alpha_range(_signal(t, alpha, "alpha")) if alpha is not None else None
    sat = None
    if saturated is not None:
        flags = np.asarray(saturated, dtype=bool)
        if flags.shape != t.shape:
            raise ValueError(f"saturated has shape {flags.shape}, time has {t.shape}")
        sat = saturation_fraction(flags)

    return {
        "step_time_s": float(step_time_s),
        "step_deg": math.degrees(step_rad),
        "rise_time_s": rise_time_s(t, response, step_time_s, y0, y_ref) if has_step else None,
        "settling_time_s": (
            settling_time_s(t, response, step_time_s, y0, y_ref) if has_step else None
        ),
        "overshoot_pct": overshoot_pct(t, response, step_time_s, y0, y_ref) if has_step else None,
        "steady_state_error_deg": math.degrees(steady_state_error(t, e)),
        "iae_rad_s": iae(t, e),
        "ise_rad2_s": ise(t, e),
        "itae_rad_s2": itae(t, e, step_time_s),
        "peak_torque_nm": peak_abs(torque),
        "control_energy_nm2_s": control_energy(t, torque),
        "chattering_nm_s": chattering_index(t, torque),
        "saturation_fraction": sat,
        "alpha_min": a_range[0] if a_range is not None else None,
        "alpha_max": a_range[1] if a_range is not None else None,
        "reaching_time_s": reaching,
    }


# --- the per-axis record of a long trace, by windows of rows ------------------------------

WHOLE_ROWS = 1 << 18  # up to this many rows a trace's metrics use the whole arrays


def axis_metrics_rows(
    src: Rows,
    axis: int,
    *,
    step_time_s: float,
    step_rad: float,
    window: int = WINDOW_ROWS,
) -> dict[str, float | None]:
    """``axis_metrics`` of axis ``axis`` of a trace read by windows of rows (``src``: the
    keys ``angle_rad``, ``ref_rad``, ``torque_nm`` and, where it has them, ``sigma``,
    ``alpha``, ``saturated``), holding two whole columns of one axis at most.

    Every value is the one ``axis_metrics`` gives over the whole arrays, bit for bit,
    except the integrals (``iae_rad_s``, ``ise_rad2_s``, ``itae_rad_s2``,
    ``control_energy_nm2_s``, ``chattering_nm_s``): those are sums of per-window sums, which
    round differently from one sum over the whole (a relative difference of the order of
    1e-15 times the number of windows).
    """
    t = src.time()
    n = int(t.size)
    if n < 2:
        raise ValueError(f"time must be a 1-D array of at least 2 samples, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("time contains non-finite values")
    if not np.all(np.diff(t) > 0.0):
        raise ValueError("time must be strictly increasing")

    def ref_axis(a: int, b: int) -> FloatArray:
        return np.asarray(src.rows("ref_rad", a, b)[:, axis], dtype=np.float64)

    ref_path = unwrap_rows(ref_axis, n, window)

    def e_of(a: int, b: int) -> FloatArray:
        return wrap_pi_array(ref_axis(a, b) - src.rows("angle_rad", a, b)[:, axis])

    y0 = _value_before(t, ref_path, step_time_s)
    y_ref = y0 + step_rad
    step = y_ref - y0
    k0 = int(np.searchsorted(t, step_time_s, side="left"))  # first sample of the step
    normalised = step_rad != 0.0 and step != 0.0 and math.isfinite(step) and k0 < n

    def z_of(a: int, b: int) -> FloatArray:
        return np.asarray(((ref_path[a:b] - e_of(a, b)) - y0) / step, dtype=np.float64)

    def first_reach(level: float, start: int) -> float | None:
        for a, b in spans(n - start, window):
            z = z_of(start + a, start + b)
            idx = np.flatnonzero(z >= level)
            if idx.size:
                i = start + a + int(idx[0])
                if i == k0:
                    return float(t[k0])
                return _crossing_time(t[i - 1 : i + 1], z_of(i - 1, i + 1), 1, level)
        return None

    rise = settle = overshoot = None
    if normalised:
        t_low = first_reach(RISE_LOW, k0)
        if t_low is not None:
            start = k0 + int(np.searchsorted(t[k0:], t_low, side="left"))
            t_high = first_reach(RISE_HIGH, start)
            if t_high is not None:
                rise = max(t_high, t_low) - t_low
        top: float | None = None
        last_above: int | None = None
        end_above = False
        for a, b in spans(n - k0, window):
            z = z_of(k0 + a, k0 + b)
            zmax = float(np.max(z))
            top = zmax if top is None else float(np.max([top, zmax]))
            above = np.abs(z - 1.0) > SETTLING_BAND
            idx = np.flatnonzero(above)
            if idx.size:
                last_above = k0 + a + int(idx[-1])
            end_above = bool(above[-1])
        assert top is not None
        overshoot = max(top - 1.0, 0.0) * 100.0
        if not end_above:
            if last_above is None:
                exit_time = float(t[k0])
            else:
                i = last_above + 1
                outside = np.abs(z_of(i - 1, i + 1) - 1.0)
                exit_time = _crossing_time(t[i - 1 : i + 1], outside, 1, SETTLING_BAND)
            settle = max(exit_time - step_time_s, 0.0)

    # the integrals: sums of per-window trapezoids (each window starts on the last row of
    # the one before it, so every interval is counted once)
    iae_s = ise_s = itae_s = energy_s = chatter_s = 0.0
    peak = None
    for a, b in spans(n - 1, window):
        lo, hi = a, b + 1
        tw = t[lo:hi]
        ew = e_of(lo, hi)
        uw = np.asarray(src.rows("torque_nm", lo, hi)[:, axis], dtype=np.float64)
        abs_e = np.abs(ew)
        iae_s += _trapezoid(tw, abs_e)
        ise_s += _trapezoid(tw, ew * ew)
        itae_s += _trapezoid(tw, np.clip(tw - step_time_s, 0.0, None) * abs_e)
        energy_s += _trapezoid(tw, uw * uw)
        chatter_s += float(np.sum(np.abs(np.diff(uw))))
        u_peak = float(np.max(np.abs(uw)))
        peak = u_peak if peak is None else float(np.max([peak, u_peak]))

    k_tail = int(np.searchsorted(t, t[-1] - STEADY_STATE_WINDOW_S, side="left"))
    sse = steady_state_error(t[k_tail:], e_of(k_tail, n)) if n - k_tail >= 2 else None
    if sse is None:
        sse = float(np.abs(e_of(n - 1, n))[-1])

    reaching = None
    if src.has("sigma") and k0 < n:
        s_top: float | None = None
        has_nan = False
        for a, b in spans(n - k0, window):
            s_after = np.abs(np.asarray(src.rows("sigma", k0 + a, k0 + b)[:, axis], dtype=float))
            has_nan = has_nan or bool(np.any(np.isnan(s_after)))
            fin = s_after[np.isfinite(s_after)]
            if fin.size:
                m = float(np.max(fin))
                s_top = m if s_top is None else max(s_top, m)
        if s_top is not None and s_top > 0.0 and not has_nan:
            threshold = SETTLING_BAND * s_top
            last_above = None
            end_above = False
            for a, b in spans(n - k0, window):
                s_after = np.abs(np.asarray(src.rows("sigma", k0 + a, k0 + b)[:, axis]))
                above = s_after > threshold
                idx = np.flatnonzero(above)
                if idx.size:
                    last_above = k0 + a + int(idx[-1])
                end_above = bool(above[-1])
            if not end_above:
                if last_above is None:
                    exit_time = float(t[k0])
                else:
                    i = last_above + 1
                    pair = np.abs(np.asarray(src.rows("sigma", i - 1, i + 1)[:, axis]))
                    exit_time = _crossing_time(t[i - 1 : i + 1], pair, 1, threshold)
                reaching = max(exit_time - step_time_s, 0.0)

    a_min = a_max = None
    if src.has("alpha"):
        all_finite = True
        for a, b in spans(n, window):
            al = np.asarray(src.rows("alpha", a, b)[:, axis], dtype=np.float64)
            if not np.all(np.isfinite(al)):
                all_finite = False
                break
            lo_a, hi_a = float(np.min(al)), float(np.max(al))
            a_min = lo_a if a_min is None else min(a_min, lo_a)
            a_max = hi_a if a_max is None else max(a_max, hi_a)
        if not all_finite:
            a_min = a_max = None
    sat = None
    if src.has("saturated"):
        count = sum(
            int(np.count_nonzero(src.rows("saturated", a, b)[:, axis])) for a, b in spans(n, window)
        )
        sat = float(count) / float(n)

    duration = float(t[-1] - t[0])
    return {
        "step_time_s": float(step_time_s),
        "step_deg": math.degrees(step_rad),
        "rise_time_s": rise,
        "settling_time_s": settle,
        "overshoot_pct": overshoot,
        "steady_state_error_deg": math.degrees(sse),
        "iae_rad_s": iae_s,
        "ise_rad2_s": ise_s,
        "itae_rad_s2": itae_s,
        "peak_torque_nm": peak,
        "control_energy_nm2_s": energy_s,
        "chattering_nm_s": chatter_s / duration,
        "saturation_fraction": sat,
        "alpha_min": a_min,
        "alpha_max": a_max,
        "reaching_time_s": reaching,
    }
