"""The batched closed loop: N lockstep runs of the in-process loop, stepped together.

One control period is what ``mavctl.run.loop.run_inprocess`` does between two telemetry
samples, for every vehicle at once:

1. the vehicle measures its state (``SensorModel``) and sends ATTITUDE + HIGHRES_IMU: the
   angles and the gyro rates are rounded to float32 as the codec does;
2. the bridge checks them for plausibility, runs the controller at the sample's time
   ``t_k = (k * period_us) * 1e-6`` with the reference at that time, and sends the command
   (torque: ``float32(tau / full_scale)``; motors: the nominal mixer with limits, then
   ``float32`` motor outputs);
3. the vehicle clips the command as it does, holds it with the disturbance at the start of
   the period, and integrates one period (RK4, the physics rate).

The run ends at the first sample at or after the scenario's duration, like the session.
Telemetry the session refuses as implausible (a value beyond float32 is sent as ±inf and
refused too) is answered with the last command (``session._hold``): the vehicle is *held*,
its command repeated, while its telemetry stays refused. A held vehicle whose attitude
quaternion then degenerates in RK4 is reported with the very exception the scalar path
raises there (``Flight.raised``; the state up to that step is the scalar path's). A
vehicle the batch cannot follow further (telemetry refused on the first sample, accepted
again after a hold, still held at its end, a non-finite command, sensor noise on a
non-finite attitude) is taken off the batch and reported as ``None``:
``simulate_batch`` then flies it on the message path, so what it says is the scalar
path's, exception included.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mavctl.airframe import _mixing
from mavctl.batch.analysis import axes_metrics_batch, judge_batch
from mavctl.batch.controllers import Blown, batch_controller
from mavctl.batch.plant import F64, BatchPlant, SensorNoiseTable, wrap_pi
from mavctl.control.base import AXES
from mavctl.errors import UsageError
from mavctl.judge import Judgement
from mavctl.link import session as sessionmod
from mavctl.run.runner import RunSpec, _steps, judge_record, make_session, record_head
from sitl_plant.scenario import Scenario
from sitl_plant.vehicle import CONTROL_LIMIT, plant_params_for

OUTPUTS = ("torque", "motors")
# Vehicles analysed together after the flight: the analysis holds about fifteen
# (vehicles, samples) arrays at once, so this bounds its memory (5 MB per array for a
# 5-s flight at 1 kHz) and keeps its temporaries small enough to be reused, not mapped anew.
ANALYSIS_CHUNK = 128


class BatchUnsupported(UsageError):
    """The runs asked for need the per-message path (link faults, realtime timing, ...)."""


def supports(spec: RunSpec) -> str | None:
    """Why ``spec`` cannot be flown batched, or None when it can."""
    if spec.timing != "lockstep":
        return "realtime timing runs on the message path"
    if spec.scenario.link.active:
        return "link faults need the per-message path"
    if spec.output not in OUTPUTS:
        return f"output {spec.output!r} runs on the message path"
    return None


@dataclass(slots=True)
class BatchTrace:
    """What the session's trace holds, one column per vehicle: arrays (samples, 3, N)."""

    time_s: F64
    angle_rad: F64
    rate_rad_s: F64
    ref_rad: F64
    torque_nm: F64
    sigma: F64
    sigma_dot: F64 | None
    alpha: F64
    saturated: np.ndarray


def _f32(a: F64) -> F64:
    with np.errstate(over="ignore", invalid="ignore"):
        return a.astype(np.float32).astype(np.float64)


class _Disturbances:
    """Every vehicle's ``Scenario.disturbance_at`` as arrays (the same sums, in order)."""

    def __init__(self, scenarios: Sequence[Scenario]) -> None:
        n = len(scenarios)
        slots = max((len(s.disturbances) for s in scenarios), default=0)
        self.slots = []
        for j in range(slots):
            kind = np.zeros(n, dtype=np.int8)  # 0 none, 1 constant, 2 step, 3 sine
            torque = np.zeros((3, n))
            start = np.zeros(n)
            end = np.full(n, np.inf)
            has_end = np.zeros(n, dtype=bool)
            freq = np.zeros(n)
            phase = np.zeros(n)
            for v, sc in enumerate(scenarios):
                if j >= len(sc.disturbances):
                    continue
                d = sc.disturbances[j]
                kind[v] = {"constant": 1, "step": 2, "sine": 3}[d.kind]
                torque[:, v] = d.torque_nm
                start[v] = d.start_s
                if d.end_s is not None:
                    end[v] = d.end_s
                    has_end[v] = True
                freq[v] = d.frequency_hz
                phase[v] = d.phase_rad
            self.slots.append((kind, torque, start, end, has_end, freq, phase))
        self.n = n
        # Without sines the sum is constant between two consecutive start/end times: it is
        # computed once per such stretch (the same sum; every off/on test answers alike
        # throughout the stretch).
        self.steady = all(not (slot[0] == 3).any() for slot in self.slots)
        times = [slot[2] for slot in self.slots] + [slot[3][slot[4]] for slot in self.slots]
        self.breaks = np.unique(np.concatenate(times)) if times else np.zeros(0)
        self._stretch = -1
        self._value = np.zeros((3, n))

    def at(self, t_s: float) -> F64:
        if self.steady:
            stretch = int(np.searchsorted(self.breaks, t_s, side="right"))
            if stretch != self._stretch:
                self._stretch = stretch
                self._value = self._sum(t_s)
            return self._value
        return self._sum(t_s)

    def _sum(self, t_s: float) -> F64:
        x = np.zeros((3, self.n))
        for kind, torque, start, end, has_end, freq, phase in self.slots:
            off = (t_s < start) | (has_end & (t_s >= end))
            s = np.sin(2.0 * math.pi * freq * (t_s - start) + phase)
            value = np.where(kind == 3, torque * s, torque)
            value = np.where((kind == 1) | ((kind != 0) & ~off), value, 0.0)
            x = x + value
        return x


class _References:
    """Reference angles (and rates) per vehicle, looked up once per distinct timeline."""

    def __init__(self, scenarios: Sequence[Scenario]) -> None:
        groups: dict[Any, list[int]] = {}
        self.first: dict[Any, Scenario] = {}
        for v, sc in enumerate(scenarios):
            key = (sc.initial_rad, sc.references)
            groups.setdefault(key, []).append(v)
            self.first.setdefault(key, sc)
        self.groups = [(self.first[k], np.array(ix)) for k, ix in groups.items()]
        self.n = len(scenarios)
        self.single = len(self.groups) == 1
        self._last_key: Any = None
        self._last: tuple[F64, F64] = (np.zeros((3, 0)), np.zeros((3, 0)))

    def at(self, t_s: float) -> tuple[F64, F64]:
        if self.single:
            sc = self.groups[0][0]
            both = np.array((sc.reference_at(t_s), sc.reference_rate_at(t_s)), dtype=np.float64)
            key = both.tobytes()  # bit for bit (-0.0 is not 0.0)
            if key != self._last_key:  # steps: the arrays change only at a step
                self._last_key = key
                ref = both[0][:, None]
                rate = both[1][:, None]
                self._last = (
                    np.broadcast_to(ref, (3, self.n)),
                    np.broadcast_to(rate, (3, self.n)),
                )
            return self._last
        ref = np.zeros((3, self.n))
        rate = np.zeros((3, self.n))
        for sc, ix in self.groups:
            ref[:, ix] = np.array(sc.reference_at(t_s))[:, None]
            rate[:, ix] = np.array(sc.reference_rate_at(t_s))[:, None]
        return ref, rate


def _mix(airframe: Any, tq: list[F64], thrust_n: F64) -> F64:
    """``mavctl.airframe.mix_with_limits`` element-wise: the motor thrusts, (4, N)."""
    mixing = _mixing(airframe)
    fmax = mixing.fmax
    tx, ty, tz = tq
    inv = mixing.inverse
    rp = [inv[i][0] * tx + inv[i][1] * ty for i in range(4)]
    yw = [inv[i][2] * tz for i in range(4)]
    spread = np.maximum(np.maximum(rp[0], rp[1]), np.maximum(rp[2], rp[3])) - np.minimum(
        np.minimum(rp[0], rp[1]), np.minimum(rp[2], rp[3])
    )
    over = spread > fmax
    k_rp = fmax / np.where(over, spread, 1.0)
    rp = [np.where(over, v * k_rp, v) for v in rp]
    k_yaw = np.ones_like(tx)
    for pairs, sel in ((mixing.yaw_up, tz > 0.0), (mixing.yaw_down, tz < 0.0)):
        for i, j in pairs:
            dy = yw[i] - yw[j]
            pos = sel & (dy > 0.0)
            room = fmax - (rp[i] - rp[j])
            with np.errstate(divide="ignore", invalid="ignore"):
                cand = np.maximum(room, 0.0) / dy
            k_yaw = np.where(pos, np.minimum(k_yaw, cand), k_yaw)
    w = [rp[i] + k_yaw * yw[i] for i in range(4)]
    c = [inv[i][3] for i in range(4)]
    lo = np.maximum(np.maximum(-w[0] / c[0], -w[1] / c[1]), np.maximum(-w[2] / c[2], -w[3] / c[3]))
    hi = np.minimum(
        np.minimum((fmax - w[0]) / c[0], (fmax - w[1]) / c[1]),
        np.minimum((fmax - w[2]) / c[2], (fmax - w[3]) / c[3]),
    )
    total = np.where(lo > hi, 0.5 * (lo + hi), np.minimum(np.maximum(thrust_n, lo), hi))
    return np.array([np.minimum(np.maximum(w[i] + total * c[i], 0.0), fmax) for i in range(4)])


@dataclass(slots=True)
class Flight:
    """A batch's outcome: per vehicle the metrics record, or None when it left the batch."""

    metrics: list[dict[str, Any] | None]
    trace: BatchTrace
    active: np.ndarray  # True: the vehicle flew to the end in the batch
    wall_s: float  # the whole flight, metrics included
    loop_s: float  # the stepping alone
    # per vehicle that left the batch: the exception its scalar run raises at the step it
    # left, when the batch knows it for certain (the RK4 quaternion check), else None
    raised: list[Exception | None] = dataclasses.field(default_factory=list)


class _Mixed:
    """Several batched controllers over consecutive runs of one batch (one plant for all):
    each updates its own slice of the vehicles, views of the batch's arrays."""

    def __init__(self, parts: list[tuple[slice, Any]], n: int) -> None:
        self.parts = parts
        self.n = n

    def update(
        self, now_s: float, m: Sequence[F64], ref: F64, ref_rate: F64, blown: np.ndarray
    ) -> tuple[list[F64], list[F64]]:
        torque = [np.empty(self.n) for _ in range(3)]
        sigma = [np.empty(self.n) for _ in range(3)]
        for sl, ctl in self.parts:
            tq, sg = ctl.update(now_s, [x[sl] for x in m], ref[:, sl], ref_rate[:, sl], blown[sl])
            for i in range(3):
                torque[i][sl] = tq[i]
                sigma[i][sl] = sg[i]
        return torque, sigma

    def columns(self) -> tuple[list[F64], list[np.ndarray]]:
        alpha = [np.empty(self.n) for _ in range(3)]
        sat = [np.empty(self.n, dtype=bool) for _ in range(3)]
        for sl, ctl in self.parts:
            a, s = ctl.columns()
            for i in range(3):
                alpha[i][sl] = a[i]
                sat[i][sl] = s[i]
        return alpha, sat

    @property
    def sigma_dot(self) -> list[F64]:
        out = [np.full(self.n, np.nan) for _ in range(3)]
        for sl, ctl in self.parts:
            sd = getattr(ctl, "sigma_dot", None)
            if sd is not None:
                for i in range(3):
                    out[i][sl] = sd[i]
        return out


def _controller_key(ctl: Any) -> Any:
    """Controllers with the same key form one batched controller (one law and variant)."""
    prm = getattr(ctl, "params", None)
    fields = tuple(getattr(prm, f, None) for f in ("variant", "kinematics", "adapt"))
    return (type(ctl).__name__, fields)


def _batched_controllers(controllers: Sequence[Any]) -> Any:
    """One batched controller, or a ``_Mixed`` one per run of consecutive equal keys."""
    keys = [_controller_key(c) for c in controllers]
    parts: list[tuple[slice, Any]] = []
    start = 0
    for v in range(1, len(keys) + 1):
        if v == len(keys) or keys[v] != keys[start]:
            parts.append((slice(start, v), batch_controller(controllers[start:v])))
            start = v
    return parts[0][1] if len(parts) == 1 else _Mixed(parts, len(keys))


def fly(specs: Sequence[RunSpec], *, keep_rates: bool = False) -> Flight:
    """Fly ``specs`` (one output and rate for all; any controllers, each law's runs best
    consecutive) together, one plant for all; see the module."""
    for spec in specs:
        why = supports(spec)
        if why is not None:
            raise BatchUnsupported(why)
    first = specs[0]
    for spec in specs:
        if (
            (spec.output, spec.control_rate_hz, spec.physics_rate_hz)
            != (first.output, first.control_rate_hz, first.physics_rate_hz)
            or spec.torque_full_scale_nm != first.torque_full_scale_nm
            or spec.airframe != first.airframe
        ):
            raise BatchUnsupported("a batch flies one output and rate")
    wall0 = time.perf_counter()
    n = len(specs)
    scenarios = [s.scenario for s in specs]
    sessions = [make_session(s) for s in specs]
    ctl = _batched_controllers([s.controller for s in sessions])
    period_us = round(1e6 / first.control_rate_hz)
    period_s = period_us * 1e-6
    use_motors = first.output == "motors"
    plant = BatchPlant(
        [plant_params_for(sc, s.physics_rate_hz) for sc, s in zip(scenarios, specs, strict=True)],
        scenarios,
        use_motors,
        period_s,
    )
    durations = np.array([sc.duration_s for sc in scenarios])
    duration = float(durations.max())
    times = []
    k = 0
    while True:
        t = (k * period_us) * 1e-6
        times.append(t)
        if t >= duration:
            break
        k += 1
    # per vehicle: the sample at which its session stops (t >= its duration)
    t_arr = np.array(times)
    last_k = np.searchsorted(t_arr, durations, side="left")
    samples = len(times)
    noise = SensorNoiseTable(scenarios, samples)
    dist = _Disturbances(scenarios)
    refs = _References(scenarios)
    fs = np.array(first.torque_full_scale_nm)[:, None]
    airframe = first.airframe
    hover_n = np.array([s.control.hover_thrust_n for s in sessions])
    inv_fmax_nominal = 1.0 / airframe.motor_max_thrust_n
    shape = (samples, 3, n)
    disturbed = np.zeros(shape, dtype=bool)
    tr = BatchTrace(
        time_s=t_arr,
        angle_rad=np.zeros(shape),
        rate_rad_s=np.zeros(shape),
        ref_rad=np.zeros(shape),
        torque_nm=np.zeros(shape),
        sigma=np.zeros(shape),
        sigma_dot=np.zeros(shape) if keep_rates else None,
        alpha=np.zeros(shape),
        saturated=np.zeros(shape, dtype=bool),
    )
    active = np.ones(n, dtype=bool)
    raised: list[Exception | None] = [None] * n
    held = np.zeros(n, dtype=bool)  # flying on a repeated command (refused telemetry)
    a_lim = sessionmod.ANGLE_LIMIT_RAD
    r_lim = sessionmod.RATE_LIMIT_RAD_S
    limits = np.array([a_lim, sessionmod.PITCH_LIMIT_RAD, a_lim, r_lim, r_lim, r_lim])[:, None]
    with np.errstate(all="ignore"):  # vehicles that left the batch may overflow
        for k, t in enumerate(times):
            live = k <= last_k  # vehicles whose session has not ended
            if k > 0:
                plant.step()
                gone = (active | held) & live & plant.degenerated
                if gone.any():
                    # the scalar path's RK4 raises here, on the same state: say what it says
                    for v in np.flatnonzero(gone).tolist():
                        norm = float(plant.degenerate_norm[v])
                        raised[v] = ValueError(
                            f"attitude quaternion degenerated during integration (norm {norm!r})"
                        )
                    held &= ~gone
            if noise.active:
                reading = noise.reading(plant, k)
            else:
                reading = plant.true_reading()
            roll, pitch, yaw, p, q, r = reading
            raw = np.array((roll, pitch, wrap_pi(yaw), p, q, r))
            # the codec's float32 (a value beyond float32 goes out as +-inf), then the
            # session's plausibility limits (NaN and inf fail)
            m6 = _f32(raw)
            ok = (np.abs(m6) <= limits).all(axis=0)
            if k > 0:
                # Telemetry the session refuses is answered with the last command again and
                # never reaches the controller (session._hold). Such a vehicle is held: its
                # command stays, and it stays held while refused; telemetry accepted again
                # (the controller resumes) or its session's end while held take it off the
                # batch (the message path flies it).
                refused = ~ok & ~plant.blown & live
                held &= refused
                held |= active & refused
            m = [m6[0], m6[1], m6[2], m6[3], m6[4], m6[5]]
            ref, ref_rate = refs.at(t)
            dist_now = dist.at(t)  # also what the period from this sample on is flown with
            disturbed[k] = dist_now != 0.0
            blown = plant.blown
            try:
                torque, sigma = ctl.update(t, m, ref, ref_rate, blown)
            except Blown:
                blown[:] = True
                torque, sigma = [np.zeros(n)] * 3, [np.zeros(n)] * 3
            torque_rows = np.array(torque)
            ok &= np.isfinite(torque_rows).all(axis=0)
            alpha, sat = ctl.columns()
            active &= ok & ~blown
            tr.angle_rad[k] = m6[0:3]
            tr.rate_rad_s[k] = m6[3:6]
            tr.ref_rad[k] = ref
            tr.torque_nm[k] = torque_rows
            tr.sigma[k] = sigma
            tr.alpha[k] = alpha
            tr.saturated[k] = sat
            if tr.sigma_dot is not None:
                sd = getattr(ctl, "sigma_dot", None)
                tr.sigma_dot[k] = sd if sd is not None else np.nan
            held &= k < last_k  # held at its session's end: the message path flies it
            if k == samples - 1 or not (active | held).any():
                break  # the end, or every vehicle has left the batch
            # the command, through the link and the vehicle
            tq = np.where(active, torque_rows, 0.0)
            if use_motors:
                thrusts = _mix(airframe, [tq[0], tq[1], tq[2]], hover_n)
                outputs = _f32(np.minimum(np.maximum(thrusts * inv_fmax_nominal, 0.0), 1.0))
                cmd = np.minimum(np.maximum(outputs, 0.0), 1.0) * plant.fmax
                plant.motor_cmd = np.where(held, plant.motor_cmd, cmd) if held.any() else cmd
            else:
                c = _f32(tq / fs)
                active &= (np.abs(c) <= CONTROL_LIMIT).all(axis=0)
                c = np.where(c > 1.0, 1.0, np.where(c < -1.0, -1.0, c))
                if held.any():
                    plant.torque = np.where(held, plant.torque, c * fs)
                else:
                    plant.torque = c * fs
            plant.disturbance = dist_now
    loop_s = time.perf_counter() - wall0
    metrics: list[dict[str, Any] | None] = [None] * n
    # the analysis across vehicles, per group of one time base and one step per axis
    groups: dict[Any, list[int]] = {}
    for v in np.flatnonzero(active).tolist():
        key = (int(last_k[v]) + 1, tuple(_steps(scenarios[v])))
        groups.setdefault(key, []).append(v)
    for (end, steps), members in groups.items():
        for c0 in range(0, len(members), ANALYSIS_CHUNK):
            ix = members[c0 : c0 + ANALYSIS_CHUNK]
            _analyse(specs, ix, end, steps, t_arr, tr, disturbed, loop_s / n, metrics)
    return Flight(metrics, tr, active, time.perf_counter() - wall0, loop_s, raised)


def _analyse(
    specs: Sequence[RunSpec],
    ix: list[int],
    end: int,
    steps: Any,
    t_arr: F64,
    tr: BatchTrace,
    disturbed: np.ndarray,
    wall_s: float,
    metrics: list[dict[str, Any] | None],
) -> None:
    """The records of vehicles ``ix`` (one time base, one step per axis), into ``metrics``."""
    sel = np.array(ix, dtype=np.intp)
    arr = {
        "time_s": t_arr[:end],
        "angle_rad": tr.angle_rad[:end],
        "ref_rad": tr.ref_rad[:end],
        "torque_nm": tr.torque_nm[:end],
        "sigma": tr.sigma[:end],
        "alpha": tr.alpha[:end],
        "saturated": tr.saturated[:end],
        "rate_rad_s": tr.rate_rad_s[:end],
    }
    axes = axes_metrics_batch(steps, arr, sel)
    # where no disturbance acts the mask is all False: the judge reads that as it
    # reads no mask (no disturbance deviation)
    judgements = judge_batch(
        arr,
        sel,
        disturbed=disturbed[:end],
        thresholds=[specs[v].scenario.judge_thresholds() for v in ix],
    )
    for row, v in enumerate(ix):
        metrics[v] = _record(specs[v], t_arr[:end], axes[row], judgements[row], wall_s)


def _record(
    spec: RunSpec, t: F64, axes: dict[str, Any], judgement: Judgement, wall_s: float
) -> dict[str, Any]:
    """The metrics record ``run_metrics`` makes, for the parts a batched run has: the axes
    and the flight judge's verdict (``runner.judge_run`` with the disturbance mask computed
    in the batch, the same booleans as ``runner.disturbed_mask``; no link health in
    lockstep)."""
    steps = len(t)
    duration = float(t[-1]) if steps else 0.0
    record: dict[str, Any] = {
        **record_head(spec, duration, steps, wall_s),
        "engine": "batch",
        "axes": axes,
        "link": {"rejected_values": 0},
    }
    judge_record(record, judgement)
    return record


@dataclass(slots=True)
class VehicleResult:
    """One run of ``simulate_batch``: its metrics record, or the error its run raised."""

    metrics: dict[str, Any] | None
    error: str | None
    engine: str  # "batch", or "scalar" for a run that left the batch


def simulate_batch(
    scenario: Scenario | Sequence[Scenario],
    controller: str,
    params_list: Sequence[Mapping[str, Any]] | None = None,
    *,
    output: str = "torque",
    control_rate_hz: float = 1000.0,
    physics_rate_hz: float = 1000.0,
) -> list[VehicleResult]:
    """Fly ``controller`` once per entry of ``params_list`` (its options, as
    ``RunSpec.controller_options``) on ``scenario`` (one for all, or one per run), all in one
    batch; per run the metrics ``run_inprocess`` would record (``axes`` equal to its).

    Runs that leave the batch are flown on the message path; an exception there is returned
    as ``error`` (for example a blown-up attitude). Raises ``BatchUnsupported`` for runs that
    need the message path throughout (link faults).
    """
    if isinstance(scenario, Scenario):
        count = len(params_list) if params_list is not None else 1
        scenarios = [scenario] * count
    else:
        scenarios = list(scenario)
    options = list(params_list) if params_list is not None else [{}] * len(scenarios)
    if len(options) != len(scenarios):
        raise ValueError(
            f"{len(scenarios)} scenarios but {len(options)} parameter sets: "
            "give one of each per run"
        )
    if not scenarios:
        return []
    specs = [
        RunSpec(
            sc,
            controller=controller,
            output=output,
            control_rate_hz=control_rate_hz,
            physics_rate_hz=physics_rate_hz,
            controller_options=dict(opt),
        )
        for sc, opt in zip(scenarios, options, strict=True)
    ]
    groups: dict[Any, list[int]] = {}
    for v, spec in enumerate(specs):
        groups.setdefault(_shape_key(spec), []).append(v)
    results: list[VehicleResult | None] = [None] * len(specs)
    for ix in groups.values():
        flight = fly([specs[v] for v in ix])
        for j, (v, rec) in enumerate(zip(ix, flight.metrics, strict=True)):
            if rec is not None:
                results[v] = VehicleResult(rec, None, "batch")
            elif (exc := flight.raised[j]) is not None:
                results[v] = VehicleResult(None, f"{type(exc).__name__}: {exc}", "batch")
            else:
                results[v] = _scalar(specs[v])
    return [r for r in results if r is not None]


def _shape_key(spec: RunSpec) -> Any:
    """Runs with the same key share one batch (one variant, kinematics, ... of the law)."""
    return _controller_key(make_session(spec).controller)


def _scalar(spec: RunSpec) -> VehicleResult:
    from mavctl.run.loop import run_inprocess

    try:
        return VehicleResult(run_inprocess(spec).metrics, None, "scalar")
    except Exception as exc:
        return VehicleResult(None, f"{type(exc).__name__}: {exc}", "scalar")


__all__ = [
    "AXES",
    "BatchUnsupported",
    "Flight",
    "VehicleResult",
    "fly",
    "simulate_batch",
    "supports",
]
