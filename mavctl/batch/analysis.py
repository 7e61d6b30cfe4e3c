"""The per-run analysis of a batch, across vehicles: ``mavctl.metrics.axis_metrics`` and
``mavctl.judge.judge_flight`` for N runs of one time base at once.

Each array operation of the scalar functions is done once on an (N, samples) array, row
by row: element-wise operations are the same operations; the sums (trapezoid integrals,
total variation) reduce each row in the same pairwise order as numpy reduces a 1-D array;
maxima, minima, first and last indices and counts do not depend on the order at all. The
few scalar steps (interpolated crossings, the verdict's reasons) run per vehicle on the
values of its row, through the same helpers. So every number and every verdict is the
scalar function's, which tests/test_batch.py holds on every bundled scenario.

A vehicle whose trace is not finite somewhere (the judge then judges only the part
before) or whose reference has no distinct timeline is analysed with the scalar
functions themselves.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from mavctl import metrics as M
from mavctl.judge import (
    AXES,
    DEFAULT_THRESHOLDS,
    Judgement,
    Thresholds,
    _axis_verdict,
    _band,
    _held,
    _judge_health,
    _previous,
    _Verdict,
    _wrap,
    judge_flight,
)

F64 = npt.NDArray[np.float64]
B = npt.NDArray[np.bool_]


def _row_sums(x: Any) -> Any:
    """``np.sum`` of each row as of a 1-D array: numpy sums a row pairwise only when the
    row is contiguous in memory (a column-major array's rows would be added in sequence)."""
    return np.sum(np.ascontiguousarray(x), axis=1)


def _trapezoid_rows(t: F64, v: F64) -> Any:
    """``metrics._trapezoid`` of every row of ``v``."""
    v = np.ascontiguousarray(v)
    return _row_sums(0.5 * (v[:, 1:] + v[:, :-1]) * np.diff(t))


def _timelines(r: F64) -> list[list[int]]:
    """The rows of ``r`` grouped by their bits (runs of one reference timeline)."""
    groups: dict[bytes, list[int]] = {}
    for v in range(r.shape[0]):
        groups.setdefault(r[v].tobytes(), []).append(v)
    return list(groups.values())


def _unwrap_rows(r: F64, timelines: list[list[int]]) -> F64:
    """``np.unwrap`` of every row, computed once per timeline (equal rows, equal result)."""
    out = np.empty_like(r)
    for ix in timelines:
        out[ix] = np.unwrap(r[ix[0]])
    return out


def _first_true(mask: B) -> tuple[Any, Any]:
    """Per row: whether any is True, and the index of the first True (0 when none)."""
    return mask.any(axis=1), np.argmax(mask, axis=1)


def _last_true(mask: B) -> tuple[Any, Any]:
    """Per row: whether any is True, and the index of the last True."""
    last = mask.shape[1] - 1 - np.argmax(mask[:, ::-1], axis=1)
    return mask.any(axis=1), last


def _last_exit_rows(t: F64, outside: F64, limit: F64 | float) -> list[float | None]:
    """``metrics._last_exit`` per row (``limit`` one value or one per row)."""
    lim = np.asarray(limit, dtype=np.float64)
    above = outside > (lim[:, None] if lim.ndim else lim)
    anyabove, last = _last_true(above)
    out: list[float | None] = []
    for v in range(outside.shape[0]):
        if above[v, -1]:
            out.append(None)
        elif not anyabove[v]:
            out.append(float(t[0]))
        else:
            level = float(lim[v]) if lim.ndim else float(lim)
            out.append(M._crossing_time(t, outside[v], int(last[v]) + 1, level))
    return out


def _first_reach_rows(
    t: F64, z: F64, level: float, start: npt.NDArray[np.intp] | None = None
) -> list[float | None]:
    """``metrics._first_reach`` per row (from index ``start[row]`` on)."""
    hit = z >= level
    if start is not None:
        hit &= np.arange(z.shape[1]) >= start[:, None]
    anyhit, first = _first_true(hit)
    out: list[float | None] = []
    for v in range(z.shape[0]):
        if not anyhit[v]:
            out.append(None)
            continue
        i = int(first[v])
        out.append(float(t[0]) if i == 0 else M._crossing_time(t, z[v], i, level))
    return out


def axis_metrics_rows(
    t: F64,
    angle: F64,
    ref: F64,
    torque: F64,
    *,
    step_time_s: float,
    step_rad: float,
    sigma: F64,
    alpha: F64,
    alpha_ok: B,
    saturated: B,
) -> list[dict[str, float | None]]:
    """``metrics.axis_metrics`` of N runs sharing the time base ``t`` (arrays (N, samples));
    ``alpha`` counts for the rows where ``alpha_ok`` (else None, as ``axes_metrics`` gives
    a non-finite alpha), with ``sigma_threshold`` left to its default."""
    t = M._time(t)
    n = angle.shape[0]
    e = M.wrap_pi_array(ref - angle)
    ref_path = _unwrap_rows(ref, _timelines(ref))
    response = ref_path - e
    i0 = int(np.searchsorted(t, step_time_s, side="left")) - 1
    y0 = ref_path[:, max(i0, 0)]
    y_ref = y0 + step_rad
    has_step = step_rad != 0.0

    # reaching time: the threshold from sigma after the step, then the last exit
    keep = t >= step_time_s
    reaching: list[float | None] = [None] * n
    if np.any(keep):
        s_after = np.abs(sigma[:, keep])
        finite = np.isfinite(s_after)
        has_finite = finite.any(axis=1)
        peak = np.where(finite, s_after, -np.inf).max(axis=1)
        with_threshold = has_finite & (peak > 0.0)
        nan_after: Any = np.isnan(s_after).any(axis=1)
        thr = M.SETTLING_BAND * peak
        exits = _last_exit_rows(t[keep], s_after, np.where(with_threshold, thr, 1.0))
        for v in range(n):
            if not with_threshold[v] or nan_after[v]:
                continue
            x = exits[v]
            reaching[v] = None if x is None else max(x - step_time_s, 0.0)

    rise: list[float | None] = [None] * n
    settle: list[float | None] = [None] * n
    over: list[float | None] = [None] * n
    step = y_ref - y0
    steppable = (step != 0.0) & np.isfinite(step)
    if has_step and np.any(keep) and steppable.any():
        tk = t[keep]
        z = (response[:, keep] - y0[:, None]) / np.where(steppable, step, 1.0)[:, None]
        lows = _first_reach_rows(tk, z, M.RISE_LOW)
        starts = np.array(
            [0 if x is None else int(np.searchsorted(tk, x, side="left")) for x in lows],
            dtype=np.intp,
        )
        highs = _first_reach_rows(tk, z, M.RISE_HIGH, np.maximum(starts, 0))
        exits = _last_exit_rows(tk, np.abs(z - 1.0), M.SETTLING_BAND)
        zmax = np.max(z, axis=1)
        for v in range(n):
            if not steppable[v]:
                continue
            lo, hi = lows[v], highs[v]
            rise[v] = None if lo is None or hi is None else max(hi, lo) - lo
            x = exits[v]
            settle[v] = None if x is None else max(x - step_time_s, 0.0)
            over[v] = max(float(zmax[v]) - 1.0, 0.0) * 100.0

    ee = np.abs(e)
    window = t >= t[-1] - M.STEADY_STATE_WINDOW_S
    tw = t[window]
    if tw.size < 2:
        sse = [float(x) for x in ee[:, window][:, -1]]
    else:
        span = float(tw[-1] - tw[0])
        sse = [float(x) / span for x in _trapezoid_rows(tw, ee[:, window])]
    iae = _trapezoid_rows(t, ee)
    ise = _trapezoid_rows(t, e * e)
    itae = _trapezoid_rows(t, np.clip(t - step_time_s, 0.0, None) * ee)
    peak_torque = np.max(np.abs(torque), axis=1)
    energy = _trapezoid_rows(t, torque * torque)
    chatter = _row_sums(np.abs(np.diff(np.ascontiguousarray(torque), axis=1)))
    duration = float(t[-1] - t[0])
    sat = np.count_nonzero(saturated, axis=1)
    a_min = np.min(alpha, axis=1)
    a_max = np.max(alpha, axis=1)
    size = float(t.size)
    step_deg = math.degrees(step_rad)
    out = []
    for v in range(n):
        a_ok = bool(alpha_ok[v])
        out.append(
            {
                "step_time_s": float(step_time_s),
                "step_deg": step_deg,
                "rise_time_s": rise[v] if has_step else None,
                "settling_time_s": settle[v] if has_step else None,
                "overshoot_pct": over[v] if has_step else None,
                "steady_state_error_deg": math.degrees(sse[v]),
                "iae_rad_s": float(iae[v]),
                "ise_rad2_s": float(ise[v]),
                "itae_rad_s2": float(itae[v]),
                "peak_torque_nm": float(peak_torque[v]),
                "control_energy_nm2_s": float(energy[v]),
                "chattering_nm_s": float(chatter[v]) / duration,
                "saturation_fraction": float(sat[v]) / size,
                "alpha_min": float(a_min[v]) if a_ok else None,
                "alpha_max": float(a_max[v]) if a_ok else None,
                "reaching_time_s": reaching[v],
            }
        )
    return out


def axes_metrics_batch(
    steps: Sequence[tuple[float, float]], arr: Mapping[str, Any], sel: Any = None
) -> list[dict[str, Any]]:
    """``runner.axes_metrics`` of N runs: ``arr`` holds ``time_s`` (samples,) and the trace
    columns as (samples, 3, vehicles) arrays, ``sel`` the N vehicles (indices; None: all);
    ``steps`` the (step time, step size) per axis."""
    t = arr["time_s"]
    sel = _all(arr) if sel is None else np.asarray(sel)
    n = len(sel)
    if len(t) < 2:
        return [{} for _ in range(n)]
    out: list[dict[str, Any]] = [{} for _ in range(n)]
    for i, (name, (step_time, step_rad)) in enumerate(zip(AXES, steps, strict=True)):
        alpha = _rows(arr["alpha"], i, sel)
        rows = axis_metrics_rows(
            t,
            _rows(arr["angle_rad"], i, sel),
            _rows(arr["ref_rad"], i, sel),
            _rows(arr["torque_nm"], i, sel),
            step_time_s=step_time,
            step_rad=step_rad,
            sigma=_rows(arr["sigma"], i, sel),
            alpha=alpha,
            alpha_ok=np.isfinite(alpha).all(axis=1),
            saturated=_rows(arr["saturated"], i, sel),
        )
        for v in range(n):
            out[v][name] = rows[v]
    return out


def _all(arr: Mapping[str, Any]) -> npt.NDArray[np.intp]:
    return np.arange(arr["angle_rad"].shape[2])


def _rows(a: Any, i: int, sel: npt.NDArray[np.intp]) -> Any:
    """Axis ``i`` of a (samples, 3, vehicles) trace column, vehicles ``sel``, as a
    C-contiguous (N, samples) array."""
    rows = a[:, i, :].T
    if len(sel) != rows.shape[0] or not np.array_equal(sel, np.arange(rows.shape[0])):
        return rows[sel]  # gathered into a new C-contiguous array
    return np.ascontiguousarray(rows)


def _argmax_rows(t: F64, v: F64, mask: B | None = None) -> list[tuple[Any, Any]]:
    """``judge._argmax_at`` per row (v >= 0 and finite; ``mask`` (N, samples) or None)."""
    if mask is None:
        idx = np.argmax(v, axis=1)
        some: Any = np.ones(v.shape[0], dtype=bool)
    else:
        idx = np.argmax(np.where(mask, v, -1.0), axis=1)
        some = mask.any(axis=1)
    best = v[np.arange(v.shape[0]), idx]
    out: list[tuple[Any, Any]] = []
    for r in range(v.shape[0]):
        if not some[r]:
            out.append((None, None))
        elif best[r] == 0.0:
            out.append((0.0, None))
        else:
            out.append((math.degrees(float(best[r])), float(t[idx[r]])))
    return out


def judge_batch(
    arr: Mapping[str, Any],
    sel: Any = None,
    *,
    disturbed: Any | None = None,
    thresholds: Sequence[Thresholds] | None = None,
) -> list[Judgement]:
    """``judge.judge_arrays`` of N runs without link health (lockstep): ``arr`` and
    ``sel`` as for ``axes_metrics_batch``, ``disturbed`` (samples, 3, vehicles) bool or
    None, ``thresholds`` one per run of ``sel`` (default thresholds when None)."""
    t = np.asarray(arr["time_s"], dtype=np.float64).reshape(-1)
    sel = _all(arr) if sel is None else np.asarray(sel)
    n_veh = len(sel)
    ths = list(thresholds) if thresholds is not None else [DEFAULT_THRESHOLDS] * n_veh
    names = ("ref_rad", "angle_rad", "rate_rad_s", "torque_nm", "saturated", "alpha")
    finite = np.ones(n_veh, dtype=bool)
    for key in ("angle_rad", "ref_rad", "rate_rad_s", "torque_nm"):
        finite &= np.isfinite(arr[key][:, :, sel]).all(axis=(0, 1))
    result: list[Judgement | None] = [None] * n_veh
    groups: dict[Any, list[int]] = {}
    if t.size >= 2:
        for r in np.flatnonzero(finite).tolist():
            groups.setdefault(ths[r], []).append(r)
    grouped = {r for ix in groups.values() for r in ix}
    for r in range(n_veh):
        if r in grouped:
            continue
        v = int(sel[r])
        cols = {k: arr[k][:, :, v] for k in names}
        result[r] = judge_flight(
            t,
            cols["ref_rad"],
            cols["angle_rad"],
            rate_rad_s=cols["rate_rad_s"],
            torque_nm=cols["torque_nm"],
            saturated=cols["saturated"],
            alpha=cols["alpha"],
            disturbed=disturbed[:, :, v] if disturbed is not None else None,
            health=None,
            thresholds=ths[r],
        )
    for th, ix in groups.items():
        for r, j in zip(ix, _judge_finite(t, arr, sel[ix], disturbed, th), strict=True):
            result[r] = j
    return [j for j in result if j is not None]


def _judge_finite(
    t: F64,
    arr: Mapping[str, Any],
    sel: npt.NDArray[np.intp],
    disturbed: Any | None,
    th: Thresholds,
) -> list[Judgement]:
    """``judge_flight`` of the finite runs ``sel`` (at least 2 samples), one set of
    thresholds."""
    n_veh = len(sel)
    m = int(t.size)
    verdicts = [_Verdict() for _ in range(n_veh)]
    health_env = [_judge_health(None, th, out) for out in verdicts]

    roll = _wrap(_rows(arr["angle_rad"], 0, sel))
    pitch = _wrap(_rows(arr["angle_rad"], 1, sel))
    cos_tilt = np.clip(np.cos(roll) * np.cos(pitch), -1.0, 1.0)
    tilt = np.arccos(cos_tilt)
    tilts = _argmax_rows(t, tilt)
    inv = cos_tilt < 0.0
    any_inv, first_inv = _first_true(inv)
    inverted: list[float | None] = [None] * n_veh
    for v in range(n_veh):
        if any_inv[v]:
            inverted[v] = float(t[int(first_inv[v])])
            verdicts[v].fail(f"inverted: roll or pitch past 90 deg at t = {inverted[v]:.3f} s")

    axes_env: list[dict[str, dict[str, Any]]] = [{} for _ in range(n_veh)]
    flown = t <= t[-1] - th.step_allowance_s
    for i, name in enumerate(AXES):
        r = _rows(arr["ref_rad"], i, sel)
        e = _wrap(r - _rows(arr["angle_rad"], i, sel))
        timelines = _timelines(r)
        ref_path = _unwrap_rows(r, timelines)
        response = ref_path - e
        abs_e = np.abs(e)
        dev = _argmax_rows(t, abs_e)
        # the reference's own pieces, once per distinct reference timeline
        lo = np.empty_like(ref_path)
        hi = np.empty_like(ref_path)
        prev = np.empty_like(ref_path)
        held = np.empty(ref_path.shape, dtype=bool)
        span = np.zeros(n_veh)
        for ix in timelines:
            path = ref_path[ix[0]]
            band_lo, band_hi = _band(t, path, th.step_allowance_s)
            lo[ix] = band_lo
            hi[ix] = band_hi
            prev[ix] = _previous(path)
            held[ix] = _held(t, path, th.step_allowance_s)
            span[ix] = float(np.ptp(path[flown])) if np.any(flown) else 0.0
        outside = np.maximum(np.maximum(lo - response, response - hi), 0.0)
        lo_any = np.minimum(lo, prev)
        hi_any = np.maximum(hi, prev)
        excursion = np.maximum(np.maximum(lo_any - response, response - hi_any), 0.0)
        lag = np.where(excursion > 0.0, 0.0, outside)
        exc = _argmax_rows(t, excursion)
        lags = _argmax_rows(t, lag)
        holds = _argmax_rows(t, abs_e, held)
        if disturbed is not None:
            dists = _argmax_rows(t, abs_e, held & _rows(disturbed, i, sel))
        else:
            dists = [(None, None)] * n_veh
        final = abs_e[:, -1]
        sat_count = np.count_nonzero(_rows(arr["saturated"], i, sel), axis=1)
        peak_rates = np.max(np.abs(_rows(arr["rate_rad_s"], i, sel)), axis=1)
        alpha = _rows(arr["alpha"], i, sel)
        a_fin = np.isfinite(alpha)
        a_any = a_fin.any(axis=1)
        a_max = np.where(a_fin, alpha, -np.inf).max(axis=1)
        r_max = np.max(response, axis=1)
        r_min = np.min(response, axis=1)
        exc_last = excursion[:, -1]
        for v in range(n_veh):
            out = verdicts[v]
            env: dict[str, Any] = {"finite": True}
            env["max_deviation_deg"], env["max_deviation_t_s"] = dev[v]
            env["max_excursion_deg"], env["max_excursion_t_s"] = exc[v]
            env["max_lag_deg"], env["max_lag_t_s"] = lags[v]
            env["hold_deviation_deg"], env["hold_deviation_t_s"] = holds[v]
            env["disturbance_deviation_deg"], env["disturbance_deviation_t_s"] = dists[v]
            env["final_deviation_deg"] = math.degrees(float(final[v]))
            env["saturation_share"] = float(sat_count[v]) / float(m)
            peak_rate = float(peak_rates[v])
            env["peak_rate_deg_s"] = math.degrees(peak_rate)
            env["alpha_max"] = float(a_max[v]) if a_any[v] else None
            sp = float(span[v])
            moved: float | None = None
            if sp >= math.radians(th.reference_move_min_deg):
                moved = float(r_max[v] - r_min[v]) / sp
            env["moved_share"] = moved

            _axis_verdict(
                name,
                env,
                out,
                th,
                state="ok",
                peak_rate=peak_rate,
                last_excursion=float(exc_last[v]),
                inverted=inverted[v] is not None,
                held_last=bool(held[v, -1]),
                span=sp,
            )
            axes_env[v][name] = env

    judgements = []
    for v in range(n_veh):
        out = verdicts[v]
        envelope: dict[str, Any] = {
            "axes": axes_env[v],
            "max_tilt_deg": tilts[v][0],
            "max_tilt_t_s": tilts[v][1],
            "inverted_t_s": inverted[v],
            "diverged_t_s": None,
            "samples": m,
            "duration_s": float(t[-1] - t[0]),
            "health": health_env[v],
            "thresholds": th.as_dict(),
        }
        judgements.append(Judgement(out.verdict, out.failed + out.degraded, envelope))
    return judgements
