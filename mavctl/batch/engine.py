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
A vehicle the scalar path would treat specially (telemetry refused as implausible, a
non-finite or overflowing value, pitch at ±90°) is taken off the batch and reported as
``None``: ``simulate_batch`` then flies it on the message path, so what it says is the
scalar path's, exception included.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mavctl.airframe import _mixing
from mavctl.batch.controllers import Blown, batch_controller
from mavctl.batch.plant import F64, BatchPlant, SensorNoiseTable, wrap_pi
from mavctl.control.base import AXES
from mavctl.errors import UsageError
from mavctl.judge import judge_arrays
from mavctl.link import session as sessionmod
from mavctl.run.runner import RunSpec, axes_metrics, judge_record, make_session, record_head
from sitl_plant.scenario import Scenario
from sitl_plant.vehicle import CONTROL_LIMIT, plant_params_for

FLOAT32_MAX = float(np.finfo(np.float32).max)
OUTPUTS = ("torque", "motors")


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


def _representable(a: F64) -> np.ndarray:
    """Finite and within float32 (``struct.pack('<f')`` refuses the rest)."""
    return np.isfinite(a) & (np.abs(a) <= FLOAT32_MAX)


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

    def at(self, t_s: float) -> F64:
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

    def at(self, t_s: float) -> tuple[F64, F64]:
        if self.single:
            sc = self.groups[0][0]
            ref = np.array(sc.reference_at(t_s), dtype=np.float64)[:, None]
            rate = np.array(sc.reference_rate_at(t_s), dtype=np.float64)[:, None]
            return np.broadcast_to(ref, (3, self.n)), np.broadcast_to(rate, (3, self.n))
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


def fly(specs: Sequence[RunSpec], *, keep_rates: bool = False) -> Flight:
    """Fly ``specs`` (one controller, output and rates for all) together; see the module."""
    for spec in specs:
        why = supports(spec)
        if why is not None:
            raise BatchUnsupported(why)
    first = specs[0]
    for spec in specs:
        if (
            (spec.controller, spec.output, spec.control_rate_hz, spec.physics_rate_hz)
            != (
                first.controller,
                first.output,
                first.control_rate_hz,
                first.physics_rate_hz,
            )
            or spec.torque_full_scale_nm != first.torque_full_scale_nm
            or spec.airframe != first.airframe
        ):
            raise BatchUnsupported("a batch flies one controller, output and rate")
    wall0 = time.perf_counter()
    n = len(specs)
    scenarios = [s.scenario for s in specs]
    sessions = [make_session(s) for s in specs]
    ctl = batch_controller([s.controller for s in sessions])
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
    hover_n = np.array([s._hover_thrust_n for s in sessions])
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
    a_lim = sessionmod.ANGLE_LIMIT_RAD
    r_lim = sessionmod.RATE_LIMIT_RAD_S
    limits = np.array([a_lim, sessionmod.PITCH_LIMIT_RAD, a_lim, r_lim, r_lim, r_lim])[:, None]
    with np.errstate(all="ignore"):  # vehicles that left the batch may overflow
        for k, t in enumerate(times):
            if k > 0:
                plant.step()
            if noise.active:
                reading = noise.reading(plant, k)
            else:
                reading = plant.true_reading()
            roll, pitch, yaw, p, q, r = reading
            raw = np.array((roll, pitch, wrap_pi(yaw), p, q, r))
            # what the codec can pack, then the session's plausibility limits (NaN fails)
            ok = _representable(raw).all(axis=0)
            m6 = _f32(raw)
            ok &= (np.abs(m6) <= limits).all(axis=0)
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
            if k == samples - 1 or not active.any():
                break  # the end, or every vehicle has left the batch
            # the command, through the link and the vehicle
            tq = np.where(active, torque_rows, 0.0)
            if use_motors:
                thrusts = _mix(airframe, [tq[0], tq[1], tq[2]], hover_n)
                outputs = _f32(np.minimum(np.maximum(thrusts * inv_fmax_nominal, 0.0), 1.0))
                plant.motor_cmd = np.minimum(np.maximum(outputs, 0.0), 1.0) * plant.fmax
            else:
                c = _f32(tq / fs)
                active &= (np.abs(c) <= CONTROL_LIMIT).all(axis=0)
                c = np.where(c > 1.0, 1.0, np.where(c < -1.0, -1.0, c))
                plant.torque = c * fs
            plant.disturbance = dist_now
    wall = time.perf_counter() - wall0
    loop_s = wall
    metrics: list[dict[str, Any] | None] = []
    for v, spec in enumerate(specs):
        if not active[v]:
            metrics.append(None)
            continue
        end = int(last_k[v]) + 1
        arr = {
            "time_s": t_arr[:end],
            "angle_rad": tr.angle_rad[:end, :, v],
            "ref_rad": tr.ref_rad[:end, :, v],
            "torque_nm": tr.torque_nm[:end, :, v],
            "sigma": tr.sigma[:end, :, v],
            "alpha": tr.alpha[:end, :, v],
            "saturated": tr.saturated[:end, :, v],
            "rate_rad_s": tr.rate_rad_s[:end, :, v],
        }
        mask = disturbed[:end, :, v] if spec.scenario.disturbances else None
        metrics.append(_record(spec, arr, mask, wall / n))
    return Flight(metrics, tr, active, time.perf_counter() - wall0, loop_s)


def _record(
    spec: RunSpec, arr: Mapping[str, Any], disturbed: np.ndarray | None, wall_s: float
) -> dict[str, Any]:
    """The metrics record ``run_metrics`` makes, for the parts a batched run has: the axes
    and the flight judge's verdict (``runner.judge_run`` with the disturbance mask computed
    in the batch, the same booleans as ``runner.disturbed_mask``; no link health in
    lockstep)."""
    steps = len(arr["time_s"])
    duration = float(arr["time_s"][-1]) if steps else 0.0
    record: dict[str, Any] = {
        **record_head(spec, duration, steps, wall_s),
        "engine": "batch",
        "axes": axes_metrics(spec.scenario, arr),
        "link": {"rejected_values": 0},
    }
    judgement = judge_arrays(
        arr, disturbed=disturbed, health=None, thresholds=spec.scenario.judge_thresholds()
    )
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
        for v, rec in zip(ix, flight.metrics, strict=True):
            results[v] = VehicleResult(rec, None, "batch") if rec is not None else _scalar(specs[v])
    return [r for r in results if r is not None]


def _shape_key(spec: RunSpec) -> Any:
    """Runs with the same key share one batch (one variant, kinematics, ... of the law)."""
    ctl = make_session(spec).controller
    prm = getattr(ctl, "params", None)
    fields = tuple(getattr(prm, f, None) for f in ("variant", "kinematics", "adapt"))
    return (type(ctl).__name__, fields)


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
