"""The flight judge: one verdict on a whole flight, from its trace (pure, numpy only).

Every command that flies (``mavctl sitl``, ``run``, ``paper``, ``compare``, ``campaign``,
``replay --bridge``) judges its flight here and writes the result into its metrics record
as ``record["judgement"] = judgement.as_dict()``::

    {"verdict": "ok" | "degraded" | "failed",
     "reasons": ["roll: 22.4 deg from the reference at t = 0.31 s (limit 15)", ...],
     "envelope": {"axes": {"roll": {...}, "pitch": {...}, "yaw": {...}},
                  "max_tilt_deg": ..., "max_tilt_t_s": ..., "inverted_t_s": ...,
                  "diverged_t_s": ..., "health": {...}, "samples": ..., "duration_s": ...}}

API (stable):

- :class:`Thresholds`: every limit the judge uses, with its default; a scenario overrides
  any of them in a ``[judge]`` table (``Thresholds.with_overrides``, which rejects
  unknown keys and bad values with :class:`JudgeConfigError`).
- :func:`judge_flight`: the verdict of a flight from arrays: ``time_s`` (n,), and (n, 3)
  arrays in roll, pitch, yaw order: ``ref_rad``, ``angle_rad``, and optionally
  ``rate_rad_s``, ``torque_nm``, ``saturated`` (bool), ``alpha``; ``disturbed`` (n,) or
  (n, 3) bool: where an external disturbance acts; ``health``: the link-health mapping
  (keys ``stale_s``, ``failsafe_s``, ``behind_s``, ``dropped_stale_samples``,
  ``dropped_late_samples``,
  ``prediction_suspended_s``, ``requested_rate_hz``, ``granted_rate_hz``, ``events``;
  missing keys mean 0 / none).
- :func:`judge_arrays`: the same from a mapping with those keys (``mavctl.run.runner.
  trace_arrays`` gives one).
- :class:`Judgement`: ``verdict``, ``reasons``, ``envelope``, ``axis_state(axis)``
  (``"ok"``, ``"diverged"`` or ``"inverted"``), ``as_dict()``.

What is measured, per axis (the tracking error is ``e = wrap(ref - angle)``):

- ``max_deviation_deg`` / ``max_deviation_t_s``: the largest |e| over the whole run (a
  step itself counts here: this is a description, not a criterion).
- ``max_excursion_deg`` / ``_t_s``: the largest distance of the attitude from the
  reference, where any value between a reference and the one before it counts as on
  the way (a step being flown): while the reference holds that is |e|; after a step,
  only overshoot beyond the new reference, or motion away from both, counts. This is
  the criterion for tracking (``deviation_degraded_deg``, ``deviation_failed_deg``).
- ``max_lag_deg`` / ``_t_s``: the largest distance still to go to a reference more
  than ``step_allowance_s`` after it changed (a step flown too slowly; degraded past
  ``deviation_degraded_deg``).
- ``hold_deviation_deg`` / ``_t_s``: the largest |e| while the axis's reference has
  held for at least ``step_allowance_s`` (or since the start of the run).
- ``disturbance_deviation_deg`` / ``_t_s``: the same, restricted to samples where a
  disturbance acts: disturbance rejection, before, between and after steps (None when
  no disturbance acts while the reference holds).
- ``final_deviation_deg``: |e| at the last sample (failed past ``deviation_failed_deg``
  when the reference had held for ``step_allowance_s`` by then).
- ``saturation_share``: the share of samples with the axis's torque saturated.
- ``moved_share``: the range the attitude covered over the range the reference covered
  up to ``step_allowance_s`` before the end (0: never moved); None when that is less
  than ``reference_move_min_deg``. Below ``follow_share_min`` the vehicle did not follow.
- ``peak_rate_deg_s``, ``finite``, ``state`` (``ok`` / ``diverged`` / ``inverted``).

Over the whole vehicle: the largest tilt (the angle between body z and the vertical,
``cos(tilt) = cos(roll) cos(pitch)``), inversion (tilt past 90 deg, i.e. roll or pitch
past 90 deg), divergence (non-finite state, a body rate past ``rate_diverged_deg_s``, or
an excursion past ``runaway_deg`` that is still the largest at the end of the run).

Verdict: ``failed`` if any of: no samples; divergence; inversion; an excursion past
``deviation_failed_deg``, or still past it at the end; an axis that did not follow a
moving reference; stale or
failsafe time past ``stale_failed_s`` / ``failsafe_failed_s``. Else ``degraded`` if any
of: an excursion or a lag past ``deviation_degraded_deg``; saturation past
``saturation_degraded``; stale time past ``stale_degraded_s``; any failsafe time; any
time behind, stale or late samples dropped, prediction suspended, or a rate granted
below the rate requested. Else ``ok``. The judge reads only; it never changes a trajectory.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mavctl.errors import ConfigError
from mavctl.rows import WINDOW_ROWS, ArrayRows, Rows, spans, unwrap_rows

AXES = ("roll", "pitch", "yaw")
VERDICTS = ("ok", "degraded", "failed")
_RANK = {v: i for i, v in enumerate(VERDICTS)}

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.intp]


class JudgeConfigError(ConfigError, ValueError):
    """A ``[judge]`` table names an unknown threshold or gives a bad value."""


@dataclass(frozen=True, slots=True)
class Thresholds:
    """The limits of the flight judge (defaults; a scenario's ``[judge]`` table overrides).

    Angles in degrees, times in seconds, shares in [0, 1].
    """

    # An excursion from the allowed band (see the module doc) past this is degraded...
    deviation_degraded_deg: float = 5.0
    # ... and past this, failed.
    deviation_failed_deg: float = 15.0
    # How long after a reference change the response may lie anywhere between the old
    # and the new reference (the time a step is given to be flown).
    step_allowance_s: float = 1.0
    # A body rate past this is divergence (a gyro's usual full scale is 2000 deg/s).
    rate_diverged_deg_s: float = 2000.0
    # An excursion past this that is still the largest at the end of the run: runaway.
    runaway_deg: float = 45.0
    # A share of samples with the torque saturated past this is degraded.
    saturation_degraded: float = 0.5
    # An axis whose reference moves by at least this much ...
    reference_move_min_deg: float = 1.0
    # ... must move over at least this share of the reference's range, or it did not
    # follow (the flight failed).
    follow_share_min: float = 0.5
    # Time with stale telemetry: past the first degraded, past the second failed.
    stale_degraded_s: float = 0.1
    stale_failed_s: float = 1.0
    # Time in failsafe: any is degraded, past this failed.
    failsafe_failed_s: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not math.isfinite(value) or value < 0.0:
                raise JudgeConfigError(f"judge threshold {f.name} must be a finite number >= 0")
        if self.deviation_failed_deg < self.deviation_degraded_deg:
            raise JudgeConfigError("deviation_failed_deg must be at least deviation_degraded_deg")
        if self.stale_failed_s < self.stale_degraded_s:
            raise JudgeConfigError("stale_failed_s must be at least stale_degraded_s")
        if self.saturation_degraded > 1.0:
            raise JudgeConfigError("saturation_degraded is a share, at most 1")

    def with_overrides(self, table: Mapping[str, Any], where: str = "[judge]") -> Thresholds:
        """These thresholds with the entries of ``table`` replaced (JudgeConfigError on an
        unknown key or a value that is not a number)."""
        known = {f.name for f in fields(self)}
        unknown = sorted(set(table) - known)
        if unknown:
            raise JudgeConfigError(f"{where}: unknown key(s) {unknown}; allowed {sorted(known)}")
        values: dict[str, float] = {}
        for key, value in table.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise JudgeConfigError(f"{where}: {key!r} must be a number, not {value!r}")
            values[key] = float(value)
        try:
            return replace(self, **values)
        except JudgeConfigError as exc:
            raise JudgeConfigError(f"{where}: {exc}") from None

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


DEFAULT_THRESHOLDS = Thresholds()


@dataclass(slots=True)
class Judgement:
    """The verdict on a flight, why, and what was measured."""

    verdict: str
    reasons: list[str] = field(default_factory=list)
    envelope: dict[str, Any] = field(default_factory=dict)

    def axis_state(self, axis: str) -> str:
        """``ok``, ``diverged`` or ``inverted`` (inversion is the vehicle's, so it marks the
        roll and pitch axes)."""
        state = self.envelope.get("axes", {}).get(axis, {}).get("state", "ok")
        return str(state)

    def as_dict(self) -> dict[str, Any]:
        return {"verdict": self.verdict, "reasons": list(self.reasons), "envelope": self.envelope}


class _Verdict:
    def __init__(self) -> None:
        self.verdict = "ok"
        self.failed: list[str] = []
        self.degraded: list[str] = []

    def fail(self, reason: str) -> None:
        self.failed.append(reason)
        self.verdict = "failed"

    def degrade(self, reason: str) -> None:
        self.degraded.append(reason)
        if _RANK[self.verdict] < _RANK["degraded"]:
            self.verdict = "degraded"


def _wrap(a: FloatArray) -> FloatArray:
    return np.asarray(np.mod(a + math.pi, 2.0 * math.pi) - math.pi, dtype=np.float64)


class _Best:
    """The largest value of a signal seen so far over windows of rows, and its row: the
    first row holding it, as ``np.argmax`` over the whole signal would give (a NaN wins,
    as there)."""

    __slots__ = ("i", "v")

    def __init__(self) -> None:
        self.i: int | None = None
        self.v = 0.0

    def offer(self, v: FloatArray, offset: int, mask: BoolArray | None = None) -> None:
        if mask is not None:
            if not np.any(mask):
                return
            idx = np.flatnonzero(mask)
            j = int(idx[int(np.argmax(v[idx]))])
        else:
            if v.size == 0:
                return
            j = int(np.argmax(v))
        val = float(v[j])
        if self.i is None or val > self.v or (math.isnan(val) and not math.isnan(self.v)):
            self.i, self.v = offset + j, val

    def at(self, t: FloatArray) -> tuple[Any, Any]:
        """(max in degrees, its time) (v in radians); (None, None) if nothing was offered,
        (0.0, None) if v is 0 throughout."""
        if self.i is None:
            return None, None
        if self.v == 0.0:
            return 0.0, None  # never off: no time to name
        return math.degrees(self.v), float(t[self.i])


def _argmax_at(t: FloatArray, v: FloatArray, mask: BoolArray | None = None) -> tuple[Any, Any]:
    """(max of v in degrees, its time) over ``mask`` (v in radians); (None, None) if the
    mask is empty, (0.0, None) if v is 0 throughout."""
    best = _Best()
    best.offer(v, 0, mask)
    return best.at(t)


def _changes(ref: FloatArray) -> IntArray:
    """Rows at which the reference takes a new value."""
    return np.flatnonzero(np.diff(ref) != 0.0) + 1


def _band(t: FloatArray, ref: FloatArray, allowance_s: float) -> tuple[FloatArray, FloatArray]:
    """(low, high) per sample: the interval the reference spanned over the last
    ``allowance_s`` (the allowed band of the module doc)."""
    changes = _changes(ref)
    ends = np.searchsorted(t, t[changes] + allowance_s, side="right")
    return _band_window(ref, 0, ref.size, changes, ends)


def _band_window(
    ref: FloatArray, a: int, b: int, changes: IntArray, ends: IntArray
) -> tuple[FloatArray, FloatArray]:
    """``_band`` on rows a to b of the whole reference ``ref`` (``changes`` and their
    ``ends`` over the whole)."""
    lo = ref[a:b].copy()
    hi = ref[a:b].copy()
    k = int(np.searchsorted(changes, b, side="left"))
    sel = np.flatnonzero(ends[:k] > a)
    for c, j in zip(changes[sel].tolist(), ends[sel].tolist(), strict=True):
        old = ref[c - 1]
        lo_i, hi_i = max(c, a) - a, min(j, b) - a
        np.minimum(lo[lo_i:hi_i], old, out=lo[lo_i:hi_i])
        np.maximum(hi[lo_i:hi_i], old, out=hi[lo_i:hi_i])
    return lo, hi


def _previous(ref: FloatArray) -> FloatArray:
    """Per sample: the reference value before its last change (its own value before any)."""
    return _previous_window(ref, 0, ref.size, _changes(ref))


def _previous_window(ref: FloatArray, a: int, b: int, changes: IntArray) -> FloatArray:
    seg = np.searchsorted(changes, np.arange(a, b), side="right") - 1
    prev = ref[a:b].copy()
    has = seg >= 0
    prev[has] = ref[changes[seg[has]] - 1]
    return prev


def _held(t: FloatArray, ref: FloatArray, allowance_s: float) -> BoolArray:
    """Samples whose reference has held for at least ``allowance_s`` (or since t[0])."""
    changes = _changes(ref)
    ends = np.searchsorted(t, t[changes] + allowance_s, side="left")
    return _held_window(0, ref.size, changes, ends)


def _held_window(a: int, b: int, changes: IntArray, ends: IntArray) -> BoolArray:
    held = np.ones(b - a, dtype=bool)
    k = int(np.searchsorted(changes, b, side="left"))
    sel = np.flatnonzero(ends[:k] > a)
    for c, j in zip(changes[sel].tolist(), ends[sel].tolist(), strict=True):
        held[max(c, a) - a : min(j, b) - a] = False
    return held


def _num(health: Mapping[str, Any], key: str) -> float:
    value = health.get(key, 0.0)
    if value is None or isinstance(value, bool) or not isinstance(value, (int, float)):
        return 0.0
    return float(value) if math.isfinite(value) else math.inf


def _judge_health(
    health: Mapping[str, Any] | None, th: Thresholds, out: _Verdict
) -> dict[str, Any]:
    if not health:
        return {}
    stale = _num(health, "stale_s")
    failsafe = _num(health, "failsafe_s")
    behind = _num(health, "behind_s")
    dropped = _num(health, "dropped_stale_samples")
    suspended = _num(health, "prediction_suspended_s")
    requested = _num(health, "requested_rate_hz")
    granted = _num(health, "granted_rate_hz")
    if stale > th.stale_failed_s:
        out.fail(f"telemetry stale for {stale:.2f} s (limit {th.stale_failed_s:g} s)")
    elif stale > th.stale_degraded_s:
        out.degrade(f"telemetry stale for {stale:.2f} s")
    if failsafe > th.failsafe_failed_s:
        out.fail(f"in failsafe for {failsafe:.2f} s (limit {th.failsafe_failed_s:g} s)")
    elif failsafe > 0.0:
        out.degrade(f"in failsafe for {failsafe:.2f} s")
    if behind > 0.0:
        out.degrade(f"the bridge fell behind for {behind:.2f} s")
    if dropped > 0:
        out.degrade(f"{int(dropped)} stale samples dropped")
    late = _num(health, "dropped_late_samples")
    if late > 0:
        out.degrade(f"{int(late)} late samples dropped")
    if suspended > 0.0:
        out.degrade(f"latency compensation suspended for {suspended:.2f} s")
    if requested > 0.0 and 0.0 < granted < requested:
        out.degrade(f"telemetry rate reduced to {granted:g} Hz of {requested:g} Hz requested")
    return {
        "stale_s": stale,
        "failsafe_s": failsafe,
        "behind_s": behind,
        "dropped_stale_samples": int(dropped) if math.isfinite(dropped) else dropped,
        "dropped_late_samples": int(late) if math.isfinite(late) else late,
        "prediction_suspended_s": suspended,
        "requested_rate_hz": requested,
        "granted_rate_hz": granted,
        "events": len(health.get("events") or ()),
    }


def _axis_verdict(
    name: str,
    env: dict[str, Any],
    out: _Verdict,
    th: Thresholds,
    *,
    state: str,
    peak_rate: float,
    last_excursion: float,
    inverted: bool,
    held_last: bool,
    span: float,
) -> None:
    """One axis's part of the verdict, from its envelope ``env`` (which gets its
    ``state``): divergence, inversion, excursion, following, lag and saturation (the
    scalar judge's and the batched engine's, ``mavctl.batch.analysis``)."""
    exc_deg = env["max_excursion_deg"]
    if peak_rate > math.radians(th.rate_diverged_deg_s):
        state = "diverged"
        out.fail(
            f"{name}: diverged, body rate {math.degrees(peak_rate):.0f} deg/s "
            f"(limit {th.rate_diverged_deg_s:g})"
        )
    elif exc_deg >= th.runaway_deg and math.degrees(last_excursion) >= 0.9 * exc_deg:
        state = "diverged"
        out.fail(
            f"{name}: diverged, {math.degrees(last_excursion):.1f} deg from the "
            "reference and growing at the end of the run"
        )
    if inverted and name in ("roll", "pitch") and state == "ok":
        state = "inverted"
    env["state"] = state
    moved = env["moved_share"]
    if state == "ok":
        exc_t = env["max_excursion_t_s"]
        where = "" if exc_t is None else f"at t = {exc_t:.2f} s"
        if exc_deg > th.deviation_failed_deg:
            out.fail(
                f"{name}: {exc_deg:.1f} deg from the reference {where} "
                f"(limit {th.deviation_failed_deg:g})"
            )
        elif exc_deg > th.deviation_degraded_deg:
            out.degrade(
                f"{name}: {exc_deg:.1f} deg from the reference {where} "
                f"(limit {th.deviation_degraded_deg:g})"
            )
        final_deg = env["final_deviation_deg"]
        if moved is not None and moved < th.follow_share_min:
            out.fail(
                f"{name}: did not follow the reference (moved {moved:.0%} of the "
                f"reference's {math.degrees(span):.1f} deg, at least "
                f"{th.follow_share_min:.0%})"
            )
        elif held_last and final_deg > th.deviation_failed_deg:
            out.fail(
                f"{name}: still {final_deg:.1f} deg from the reference at the end of "
                f"the run (limit {th.deviation_failed_deg:g})"
            )
        lag_deg = env["max_lag_deg"]
        if exc_deg <= th.deviation_degraded_deg and lag_deg > th.deviation_degraded_deg:
            out.degrade(
                f"{name}: {lag_deg:.1f} deg short of the reference "
                f"{th.step_allowance_s:g} s after it changed (t = "
                f"{env['max_lag_t_s']:.2f} s, limit {th.deviation_degraded_deg:g})"
            )
    share = env["saturation_share"]
    if share is not None and share > th.saturation_degraded:
        out.degrade(
            f"{name}: torque saturated {share:.0%} of the time (limit {th.saturation_degraded:.0%})"
        )


def judge_flight(
    time_s: ArrayLike,
    ref_rad: ArrayLike,
    angle_rad: ArrayLike,
    *,
    rate_rad_s: ArrayLike | None = None,
    torque_nm: ArrayLike | None = None,
    saturated: ArrayLike | None = None,
    alpha: ArrayLike | None = None,
    disturbed: ArrayLike | None = None,
    health: Mapping[str, Any] | None = None,
    thresholds: Thresholds = DEFAULT_THRESHOLDS,
) -> Judgement:
    """The verdict on a whole flight (see the module doc for what is measured and how)."""
    n = int(np.asarray(time_s).size)
    columns: dict[str, ArrayLike | None] = {"ref_rad": ref_rad, "angle_rad": angle_rad}
    if n >= 2:
        columns |= {
            "rate_rad_s": rate_rad_s,
            "torque_nm": torque_nm,
            "saturated": saturated,
            "alpha": alpha,
            "disturbed": disturbed,
        }
    else:
        columns = {}
    return judge_rows(ArrayRows(time_s, columns), health=health, thresholds=thresholds)


def judge_rows(
    src: Rows,
    *,
    health: Mapping[str, Any] | None = None,
    thresholds: Thresholds = DEFAULT_THRESHOLDS,
    window: int = WINDOW_ROWS,
) -> Judgement:
    """``judge_flight`` of a trace read by windows of ``window`` rows: the same verdict,
    reasons and envelope, bit for bit, whatever the window (every quantity is a maximum,
    a first or last row, a count, or elementwise), in memory of a few whole columns of
    one axis at most."""
    th = thresholds
    out = _Verdict()
    t = src.time()
    n = int(t.size)
    health_env = _judge_health(health, th, out)
    if n < 2:
        out.fail("no samples" if n == 0 else "only one sample")
        return Judgement(
            out.verdict,
            out.failed + out.degraded,
            {"axes": {}, "samples": n, "duration_s": 0.0, "health": health_env},
        )
    has_rate = src.has("rate_rad_s")
    has_torque = src.has("torque_nm")
    finite_keys = ["angle_rad", "ref_rad"] + ["rate_rad_s"] * has_rate + ["torque_nm"] * has_torque

    # Where the state stops being finite, the flight diverged; judge the rest before it.
    first_bad = n
    for a, b in spans(n, window):
        bad = np.zeros(b - a, dtype=bool)
        for key in finite_keys:
            bad |= ~np.isfinite(src.rows(key, a, b)).all(axis=1)
        if np.any(bad):
            first_bad = a + int(np.argmax(bad))
            break
    diverged_t: float | None = float(t[first_bad]) if first_bad < n else None
    diverged_axes: set[str] = set()
    if diverged_t is not None:
        row_bad = ~np.isfinite(src.rows("angle_rad", first_bad, first_bad + 1)[0])
        for key in finite_keys[2:]:
            row_bad |= ~np.isfinite(src.rows(key, first_bad, first_bad + 1)[0])
        diverged_axes |= {AXES[i] for i in range(3) if row_bad[i]} or set(AXES)
        out.fail(f"diverged: non-finite state at t = {diverged_t:.3f} s")
    m = first_bad  # samples judged below
    tt = t[:m]

    # Tilt and inversion (the vehicle's, from roll and pitch).
    max_tilt_deg = max_tilt_t = inverted_t = None
    if m:
        tilt_best = _Best()
        inv_row: int | None = None
        for a, b in spans(m, window):
            ang = src.rows("angle_rad", a, b)
            cos_tilt = np.clip(np.cos(_wrap(ang[:, 0])) * np.cos(_wrap(ang[:, 1])), -1.0, 1.0)
            tilt_best.offer(np.arccos(cos_tilt), a)
            inv = cos_tilt < 0.0
            if inv_row is None and np.any(inv):
                inv_row = a + int(np.argmax(inv))
        max_tilt_deg, max_tilt_t = tilt_best.at(tt)
        if inv_row is not None:
            inverted_t = float(tt[inv_row])
            out.fail(f"inverted: roll or pitch past 90 deg at t = {inverted_t:.3f} s")

    axes_env: dict[str, dict[str, Any]] = {}
    allow = th.step_allowance_s
    has_sat, has_alpha, has_dist = src.has("saturated"), src.has("alpha"), src.has("disturbed")
    for i, name in enumerate(AXES):
        env: dict[str, Any] = {"finite": name not in diverged_axes}
        if m < 2:
            env["state"] = "diverged"
            axes_env[name] = env
            continue

        def ref_axis(a: int, b: int, i: int = i) -> FloatArray:
            return np.asarray(src.rows("ref_rad", a, b)[:, i], dtype=np.float64)

        ref_path = unwrap_rows(ref_axis, m, window)
        changes = _changes(ref_path)
        band_ends = np.searchsorted(tt, tt[changes] + allow, side="right")
        held_ends = np.searchsorted(tt, tt[changes] + allow, side="left")
        flown_until = tt[-1] - allow
        dev, exc, lag_best, hold, dist_best = _Best(), _Best(), _Best(), _Best(), _Best()
        sat_count = 0
        peak_rate = 0.0
        alpha_hi: float | None = None
        resp_hi = resp_lo = span_hi = span_lo = None
        final_abs_e = last_excursion = 0.0
        held_last = True
        for a, b in spans(m, window):
            e = _wrap(src.rows("ref_rad", a, b)[:, i] - src.rows("angle_rad", a, b)[:, i])
            rp = ref_path[a:b]
            response = rp - e
            abs_e = np.abs(e)
            dev.offer(abs_e, a)
            lo, hi = _band_window(ref_path, a, b, changes, band_ends)
            outside = np.maximum(np.maximum(lo - response, response - hi), 0.0)
            prev = _previous_window(ref_path, a, b, changes)
            excursion = np.maximum(
                np.maximum(np.minimum(lo, prev) - response, response - np.maximum(hi, prev)), 0.0
            )
            exc.offer(excursion, a)
            lag_best.offer(np.where(excursion > 0.0, 0.0, outside), a)
            held = _held_window(a, b, changes, held_ends)
            hold.offer(abs_e, a, held)
            if has_dist:
                dist_best.offer(abs_e, a, held & src.rows("disturbed", a, b)[:, i])
            if has_sat:
                sat_count += int(np.count_nonzero(src.rows("saturated", a, b)[:, i]))
            if has_rate:
                peak_rate = max(
                    peak_rate, float(np.max(np.abs(src.rows("rate_rad_s", a, b)[:, i])))
                )
            if has_alpha:
                al = src.rows("alpha", a, b)[:, i]
                al = al[np.isfinite(al)]
                if al.size:
                    top = float(np.max(al))
                    alpha_hi = top if alpha_hi is None else max(alpha_hi, top)
            r_hi, r_lo = float(np.max(response)), float(np.min(response))
            resp_hi = r_hi if resp_hi is None else max(resp_hi, r_hi)
            resp_lo = r_lo if resp_lo is None else min(resp_lo, r_lo)
            flown = rp[tt[a:b] <= flown_until]
            if flown.size:
                f_hi, f_lo = float(np.max(flown)), float(np.min(flown))
                span_hi = f_hi if span_hi is None else max(span_hi, f_hi)
                span_lo = f_lo if span_lo is None else min(span_lo, f_lo)
            final_abs_e, last_excursion = float(abs_e[-1]), float(excursion[-1])
            held_last = bool(held[-1])
        env["max_deviation_deg"], env["max_deviation_t_s"] = dev.at(tt)
        env["max_excursion_deg"], env["max_excursion_t_s"] = exc.at(tt)
        env["max_lag_deg"], env["max_lag_t_s"] = lag_best.at(tt)
        env["hold_deviation_deg"], env["hold_deviation_t_s"] = hold.at(tt)
        if has_dist:
            env["disturbance_deviation_deg"], env["disturbance_deviation_t_s"] = dist_best.at(tt)
        else:
            env["disturbance_deviation_deg"] = env["disturbance_deviation_t_s"] = None
        env["final_deviation_deg"] = math.degrees(final_abs_e)
        env["saturation_share"] = float(sat_count) / float(m) if has_sat else None
        env["peak_rate_deg_s"] = math.degrees(peak_rate) if has_rate else None
        if has_alpha:
            env["alpha_max"] = alpha_hi
        # the reference's range as far as it had step_allowance_s to be flown
        span = (span_hi - span_lo) if span_hi is not None and span_lo is not None else 0.0
        moved: float | None = None
        if span >= math.radians(th.reference_move_min_deg):
            assert resp_hi is not None and resp_lo is not None
            moved = (resp_hi - resp_lo) / span
        env["moved_share"] = moved
        _axis_verdict(
            name,
            env,
            out,
            th,
            state="diverged" if name in diverged_axes else "ok",
            peak_rate=peak_rate,
            last_excursion=last_excursion,
            inverted=inverted_t is not None,
            held_last=held_last,
            span=span,
        )
        axes_env[name] = env

    envelope: dict[str, Any] = {
        "axes": axes_env,
        "max_tilt_deg": max_tilt_deg,
        "max_tilt_t_s": max_tilt_t,
        "inverted_t_s": inverted_t,
        "diverged_t_s": diverged_t,
        "samples": n,
        "duration_s": float(t[-1] - t[0]),
        "health": health_env,
        "thresholds": th.as_dict(),
    }
    return Judgement(out.verdict, out.failed + out.degraded, envelope)


def judge_arrays(
    arrays: Mapping[str, Any],
    *,
    disturbed: ArrayLike | None = None,
    health: Mapping[str, Any] | None = None,
    thresholds: Thresholds = DEFAULT_THRESHOLDS,
) -> Judgement:
    """``judge_flight`` of a mapping with keys ``time_s``, ``ref_rad``, ``angle_rad`` and
    optionally ``rate_rad_s``, ``torque_nm``, ``saturated``, ``alpha``."""
    return judge_flight(
        arrays["time_s"],
        arrays["ref_rad"],
        arrays["angle_rad"],
        rate_rad_s=arrays.get("rate_rad_s"),
        torque_nm=arrays.get("torque_nm"),
        saturated=arrays.get("saturated"),
        alpha=arrays.get("alpha"),
        disturbed=disturbed,
        health=health,
        thresholds=thresholds,
    )


def worst(verdicts: Sequence[str]) -> str:
    """The worst of several verdicts (``ok`` for none)."""
    return max(verdicts, key=lambda v: _RANK[v], default="ok")


def verdict_line(judgement: Mapping[str, Any]) -> str:
    """One line for a results table: ``verdict: failed -- reason; reason``."""
    reasons = judgement.get("reasons") or []
    line = f"verdict: {judgement.get('verdict', '?')}"
    return line + (" -- " + "; ".join(reasons) if reasons else "")
