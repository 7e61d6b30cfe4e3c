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

import itertools
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
NEIGHBOURS = 4
"""Half width of the running median: a run of up to this many damaged times in a row is
repaired; a longer run is taken as a real step of the clock (a segment)."""
DEFAULT_TOLERANCE_S = 1.0
"""A time further than this from the running median of its neighbours is repaired."""
MAX_LOST_FRAMES = 32
"""Across a jump of the reception clock, a sender's sequence number may run on by this
many frames more than the frames recorded from it (frames lost on the link) and still
count as continuing."""
MAX_CLOCK_GAP_S = 10.0
"""... and its own clock (time_boot_ms / time_usec) may move on by up to this much."""
REBUILD_MIN_S = 60.0
"""A run of reception times is rebuilt from the senders' clocks only when it is off by more
than this: below it, link latency (a radio link buffering at connection, frames sent in
bursts) and clocks that are not the send time (GPS_RAW_INT's time_usec is the time of the
last fix) move reception-minus-sender offsets by seconds on healthy logs. Smaller damage is
left to :func:`repair_times` (isolated runs of up to :data:`NEIGHBOURS` records)."""


@dataclass(frozen=True, slots=True)
class Repair:
    """One run of consecutive repaired times (indices into the array given)."""

    first: int
    last: int
    count: int
    largest_error_s: float  # largest |original - repaired|


STEP_CHUNK = 1 << 14  # 128 KiB of float64 differences a step


def _steps(t: FloatArray, test: Callable[[FloatArray], npt.NDArray[np.bool_]]) -> Any:
    """``test(np.diff(t))`` as a bool array, in chunks (no float array as long as ``t``)."""
    out = np.empty(max(t.size - 1, 0), dtype=bool)
    for i in range(0, out.size, STEP_CHUNK):
        with np.errstate(invalid="ignore"):
            out[i : i + STEP_CHUNK] = test(np.diff(t[i : i + STEP_CHUNK + 1]))
    return out


def _median_at(t: FloatArray, at: npt.NDArray[np.intp], half: int) -> FloatArray:
    """Running median of ``t`` (non-finite values ignored; past the ends, fewer
    neighbours) at the positions ``at``."""
    n = t.size
    if n <= 2 * half + 1:
        finite = t[np.isfinite(t)]
        return np.full(at.size, float(np.median(finite)) if finite.size else np.nan)
    index = at[:, None] + np.arange(-half, half + 1)
    inside = (index >= 0) & (index < n)
    windows = t[np.clip(index, 0, n - 1)]
    windows[~inside | ~np.isfinite(windows)] = np.nan
    out = np.full(at.size, np.nan)
    some = np.isfinite(windows).any(axis=1)
    if bool(some.any()):
        out[some] = _row_nanmedian(windows[some])
    return out


def _row_nanmedian(windows: FloatArray) -> FloatArray:
    """``np.nanmedian(windows, axis=1)`` for rows with at least one finite value: the rows
    sorted (NaN last), the mean of the middle one or two finite values, as ``np.median``
    takes it. Written out because numpy's own imports ``numpy.ma`` for small arrays (about
    1.2 MB resident, once per process)."""
    ordered = np.sort(windows, axis=1)
    count = np.isfinite(ordered).sum(axis=1)
    rows = np.arange(ordered.shape[0])
    lo = ordered[rows, (count - 1) // 2]
    hi = ordered[rows, count // 2]
    out: FloatArray = (lo + hi) / 2.0
    return out


def repair_times(
    t: FloatArray,
    *,
    tolerance_s: float = DEFAULT_TOLERANCE_S,
    estimate: FloatArray | None = None,
    in_place: bool = False,
) -> tuple[FloatArray, list[Repair]]:
    """Times with isolated damaged values replaced; the runs that were replaced.

    ``t`` is in file order. ``estimate`` (same shape, NaN where unknown) is a per-record
    estimate of the true time used instead of interpolation where it is finite and itself
    agrees with the running median. With ``in_place`` the repaired values are written into
    ``t`` itself (a float64 array), which is returned (no copy of a long array).
    """
    t = np.asarray(t, dtype=np.float64)
    n = t.size
    if n == 0:
        return t.copy(), []
    # only a time next to a jump can be damaged: look at those alone (fast on clean logs)
    finite = np.isfinite(t)
    step = _steps(t, lambda d: ~(np.abs(d) <= tolerance_s))
    near = ~finite
    near[1:] |= step
    near[:-1] |= step
    cand = np.flatnonzero(near)
    if cand.size == 0:
        return t, []
    med_c = _median_at(t, cand, NEIGHBOURS)
    with np.errstate(invalid="ignore"):
        bad_c = ~(np.abs(t[cand] - med_c) <= tolerance_s)
    if not bool(bad_c.any()):
        return t, []
    bad = np.zeros(n, dtype=bool)
    bad[cand[bad_c]] = True
    med = np.full(n, np.nan)
    med[cand] = med_c
    good = np.flatnonzero(~bad)
    idx = np.flatnonzero(bad)
    original = t[idx]
    out = t if in_place else t.copy()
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
        err = np.abs(original - out[idx])
    err = np.where(np.isfinite(err), err, np.inf)
    for s, e in zip(starts.tolist(), ends.tolist(), strict=True):
        runs.append(Repair(int(idx[s]), int(idx[e]), e - s + 1, float(err[s : e + 1].max())))
    return out, runs


def rebuild_from_sender_clock(
    t: FloatArray,
    clocks: Iterable[tuple[npt.NDArray[np.intp], FloatArray]],
    stream: npt.NDArray[np.integer[Any]],
    seq: npt.NDArray[np.integer[Any]],
    *,
    min_error_s: float = REBUILD_MIN_S,
) -> tuple[FloatArray, list[Repair]]:
    """Reception times (a tlog's 8-byte stamps, outside the frames' checksum) rebuilt where
    they disagree with the senders' own clocks, however long the damaged run.

    ``t`` is the reception time (s) of every frame in file order, ``stream`` its sender
    (sysid << 8 | compid) and ``seq`` its MAVLink sequence number. ``clocks`` gives, for
    each message of one sender that carries its own time field (``time_boot_ms`` /
    ``time_usec``), the positions of its frames (ascending) and that field in seconds. For
    such frames, reception time minus sender time is a constant plus link latency. Where it
    jumps by more than half of ``min_error_s``, the jump is damage of the reception clock
    only if the sender's clock (moving on by 0 to :data:`MAX_CLOCK_GAP_S`) and its sequence
    numbers (losing at most :data:`MAX_LOST_FRAMES`) both run on across it; otherwise it is
    a real discontinuity (a reboot, two logs spliced) and is left alone. Between continuous
    jumps, the stretches whose offset agrees (within half of ``min_error_s``) with most of
    the frames keep their times; the others are rebuilt from the nearest good frame of the
    same message, moved by the difference of the two frames' own times. Frames without a
    clock inside a rebuilt stretch are then interpolated, by position, between the frames
    with one.
    """
    t = np.asarray(t, dtype=np.float64)
    tolerance_s = min_error_s / 2.0
    has = np.zeros(t.size, dtype=bool)
    broken: list[tuple[npt.NDArray[np.intp], FloatArray, npt.NDArray[np.intp]]] = []
    for p, c in clocks:
        has[p] = True
        if p.size < 2:
            continue
        with np.errstate(invalid="ignore"):
            br = np.flatnonzero(~(np.abs(np.diff(t[p] - c)) <= tolerance_s)) + 1
        if br.size:
            broken.append((p, c, br))
    if not broken:
        return t, []
    out = t  # copied, with the marks below, at the first rebuilt stretch
    fixed = span_mark = np.zeros(0, dtype=bool)
    for p, c, br in broken:
        o = t[p] - c
        a, b = p[br - 1], p[br]
        dc = c[br] - c[br - 1]
        sender = stream[b]
        recorded = np.array(  # frames of the same sender from a (excluded) to b (included)
            [
                np.count_nonzero(stream[i + 1 : j + 1] == s)
                for i, j, s in zip(a.tolist(), b.tolist(), sender.tolist(), strict=True)
            ],
            dtype=np.int64,
        )
        lost = (seq[b].astype(np.int64) - seq[a].astype(np.int64) - recorded) % 256
        cont = (dc >= 0.0) & (dc <= MAX_CLOCK_GAP_S) & (lost <= MAX_LOST_FRAMES)
        stretches = list(itertools.pairwise([0, *br.tolist(), int(p.size)]))
        chain_start = 0
        for k in range(len(stretches)):
            if k < len(stretches) - 1 and bool(cont[k]):
                continue  # the chain of continuous stretches goes on
            chain = stretches[chain_start : k + 1]
            chain_start = k + 1
            if len(chain) < 2:
                continue
            levels = np.array([np.median(o[lo:hi]) for lo, hi in chain])
            sizes = np.array([hi - lo for lo, hi in chain])
            agree = np.abs(levels[:, None] - levels[None, :]) <= tolerance_s
            true = levels[int(np.argmax(agree @ sizes))]
            good = np.abs(levels - true) <= tolerance_s
            if bool(good.all()):
                continue
            good_idx = np.flatnonzero(good)
            for j in np.flatnonzero(~good).tolist():
                lo, hi = chain[j]
                before, after = good_idx[good_idx < j], good_idx[good_idx > j]
                if before.size and (not after.size or j - before[-1] <= after[0] - j):
                    ref = chain[int(before[-1])][1] - 1  # last frame of the good stretch
                else:
                    ref = chain[int(after[0])][0]  # first frame of the good stretch
                if out is t:
                    out = t.copy()
                    fixed = np.zeros(t.size, dtype=bool)
                    span_mark = np.zeros(t.size + 1, dtype=np.int32)  # +1/-1: rebuilt spans
                out[p[lo:hi]] = t[p[ref]] + (c[lo:hi] - c[ref])
                fixed[p[lo:hi]] = True
                span_mark[(p[lo - 1] + 1) if lo > 0 else 0] += 1
                span_mark[p[hi] if hi < p.size else t.size] -= 1
    # frames without a clock inside a rebuilt span: interpolated between those with one
    if out is t:
        return t, []
    in_span = np.cumsum(span_mark[:-1], dtype=np.int32) > 0
    del span_mark
    loose = np.flatnonzero(in_span & ~has)
    if loose.size:
        pos_c = np.flatnonzero(has)
        est = np.interp(loose.astype(np.float64), pos_c.astype(np.float64), out[pos_c])
        with np.errstate(invalid="ignore"):
            off_by = ~(np.abs(t[loose] - est) <= tolerance_s)  # smaller: repair_times
        out[loose[off_by]] = est[off_by]
        fixed[loose[off_by]] = True
    idx = np.flatnonzero(fixed)
    if idx.size == 0:
        return t, []
    good_clocked = np.cumsum(has & ~fixed, dtype=np.int32)
    split = np.flatnonzero(good_clocked[idx[1:]] - good_clocked[idx[:-1]] > 0) + 1
    with np.errstate(invalid="ignore"):
        err = np.abs(t[idx] - out[idx])
    err = np.where(np.isfinite(err), err, np.inf)
    runs = [
        Repair(int(idx[s]), int(idx[e - 1]), e - s, float(err[s:e].max()))
        for s, e in itertools.pairwise([0, *split.tolist(), int(idx.size)])
    ]
    return out, runs


def segment_dtype(jumps: int) -> type[np.int8] | type[np.int16]:
    """The dtype of segment numbers with ``jumps`` segment starts: int8 (one byte a
    record) below 127 segments, else int16."""
    return np.int8 if jumps < np.iinfo(np.int8).max else np.int16


def segments(
    t: FloatArray, *, back_s: float, forward_s: float = float("inf")
) -> tuple[npt.NDArray[np.signedinteger[Any]], list[int]]:
    """Segment number of each time (file order; see :func:`segment_dtype`) and the indices
    where a segment starts."""
    if t.size < 2:
        return np.zeros(t.size, dtype=np.int8), []
    jumps = np.flatnonzero(_steps(t, lambda d: (d < -back_s) | (d > forward_s))) + 1
    jumps = jumps[: np.iinfo(np.int16).max - 1]
    seg = np.zeros(t.size, dtype=segment_dtype(jumps.size))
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
