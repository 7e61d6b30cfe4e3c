"""A log time base that repairs damaged timestamps instead of discarding what follows them.

Both readers hand the record times **in file order** to :func:`repair_times`. A timestamp
is taken as damaged when it is far (more than ``tolerance_s``) from the running median of
its neighbours in file order (:data:`NEIGHBOURS` on each side): one flipped bit in a 64-bit
microsecond counter gives a value days or centuries away from both its neighbours, while
a real discontinuity (a logging gap, a stale block left from an earlier log, two logs
spliced together) is a *step* that a running median follows. A damaged time is replaced by
linear interpolation, by record position, between the nearest good times before and after
it (record order is the order the autopilot wrote them), or by a better estimate supplied
by the caller (a tlog frame's own MAVLink boot time).

:func:`segments` then numbers the time-continuous segments: a new one starts where time
goes back by more than ``back_s`` or forward by more than ``forward_s``.

Pure functions on numpy arrays; the readers turn their results into :class:`Damage`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
NEIGHBOURS = 4
"""Half width of the running median: a run of up to this many damaged times in a row is
repaired; a longer run is taken as a real step of the clock (a segment)."""
DEFAULT_TOLERANCE_S = 1.0
"""A time further than this from the running median of its neighbours is repaired."""


@dataclass(frozen=True, slots=True)
class Repair:
    """One run of consecutive repaired times (indices into the array given)."""

    first: int
    last: int
    count: int
    largest_error_s: float  # largest |original - repaired|


def _median_at(t: FloatArray, at: npt.NDArray[np.intp], half: int) -> FloatArray:
    """Running median of ``t`` (NaN ignored; past the ends, fewer neighbours) at ``at``."""
    n = t.size
    if n <= 2 * half + 1:
        finite = t[np.isfinite(t)]
        return np.full(at.size, float(np.median(finite)) if finite.size else np.nan)
    padded = np.concatenate([np.full(half, np.nan), t, np.full(half, np.nan)])
    windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * half + 1)[at]
    out = np.full(at.size, np.nan)
    some = np.isfinite(windows).any(axis=1)
    if bool(some.any()):
        out[some] = np.nanmedian(windows[some], axis=1)
    return out


def repair_times(
    t: FloatArray,
    *,
    tolerance_s: float = DEFAULT_TOLERANCE_S,
    estimate: FloatArray | None = None,
) -> tuple[FloatArray, list[Repair]]:
    """Times with isolated damaged values replaced; the runs that were replaced.

    ``t`` is in file order. ``estimate`` (same shape, NaN where unknown) is a per-record
    estimate of the true time used instead of interpolation where it is finite and itself
    agrees with the running median.
    """
    t = np.asarray(t, dtype=np.float64)
    n = t.size
    if n == 0:
        return t.copy(), []
    # only a time next to a jump can be damaged: look at those alone (fast on clean logs)
    finite = np.isfinite(t)
    with np.errstate(invalid="ignore"):
        step = ~(np.abs(np.diff(t)) <= tolerance_s)
    near = ~finite
    near[1:] |= step
    near[:-1] |= step
    cand = np.flatnonzero(near)
    if cand.size == 0:
        return t, []
    med_c = _median_at(np.where(finite, t, np.nan), cand, NEIGHBOURS)
    with np.errstate(invalid="ignore"):
        bad_c = ~(np.abs(t[cand] - med_c) <= tolerance_s)
    if not bool(bad_c.any()):
        return t, []
    bad = np.zeros(n, dtype=bool)
    bad[cand[bad_c]] = True
    med = np.full(n, np.nan)
    med[cand] = med_c
    good = np.flatnonzero(~bad)
    out = t.copy()
    idx = np.flatnonzero(bad)
    if good.size == 0:
        out[idx] = np.where(np.isfinite(med[idx]), med[idx], 0.0)
    else:
        out[idx] = np.interp(idx.astype(np.float64), good.astype(np.float64), t[good])
    if estimate is not None:
        est = np.asarray(estimate, dtype=np.float64)[idx]
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(est) & (np.abs(est - med[idx]) <= tolerance_s)
        out[idx[ok]] = est[ok]
    runs: list[Repair] = []
    starts = np.flatnonzero(np.r_[True, np.diff(idx) > 1])
    ends = np.r_[starts[1:], idx.size] - 1
    with np.errstate(invalid="ignore"):
        err = np.abs(t[idx] - out[idx])
    err = np.where(np.isfinite(err), err, np.inf)
    for s, e in zip(starts.tolist(), ends.tolist(), strict=True):
        runs.append(Repair(int(idx[s]), int(idx[e]), e - s + 1, float(err[s : e + 1].max())))
    return out, runs


def segments(
    t: FloatArray, *, back_s: float, forward_s: float = float("inf")
) -> tuple[npt.NDArray[np.int16], list[int]]:
    """Segment number of each time (file order) and the indices where a segment starts."""
    seg = np.zeros(t.size, dtype=np.int16)
    if t.size < 2:
        return seg, []
    d = np.diff(t)
    jumps = np.flatnonzero((d < -back_s) | (d > forward_s)) + 1
    jumps = jumps[: np.iinfo(np.int16).max - 1]
    for j, pos in enumerate(jumps.tolist(), start=1):
        seg[pos:] = j
    return seg, jumps.tolist()


def describe_repairs(runs: list[Repair], names: list[str] | None = None) -> str:
    """One line: how many times were repaired, in how many runs, the largest correction."""
    total = sum(r.count for r in runs)
    largest = max((r.largest_error_s for r in runs), default=0.0)
    text = f"{total} record times replaced from their neighbours in {len(runs)} runs"
    text += f" (largest correction {largest:.6g} s"
    if names:
        uniq = sorted(set(names))
        text += ", types " + ", ".join(uniq[:6]) + (" ..." if len(uniq) > 6 else "")
    return text + ")"
