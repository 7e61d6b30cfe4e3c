"""Assembling a run: controller, session, vehicle, and the metrics of what happened.

Shared by the UDP loop (``mavctl sitl``), the in-process loop (``mavctl.run.loop``) and the
bridge against any vehicle (``mavctl run``), so that all of them build the same objects
from the same specification.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mavctl import metrics
from mavctl.airframe import SOLO, Airframe, normalised_full_scale_nm, torque_authority_nm
from mavctl.control.base import AXES, ControllerContext
from mavctl.control.registry import make_controller
from mavctl.frames import Vec3
from mavctl.judge import Judgement, judge_arrays, judge_rows, verdict_line
from mavctl.link import contract
from mavctl.link.predict import PredictorConfig
from mavctl.link.session import SessionConfig
from mavctl.rows import WINDOW_ROWS
from mavctl.run.control_loop import BridgeSession, StepReference, Trace
from sitl_plant.scenario import Scenario

TIMINGS = ("lockstep", "realtime")
# Latency compensation (mavctl.link.predict): "auto" predicts in realtime timing for the
# controllers whose torque is continuous in time, and is off in lockstep, where the plant
# waits for every command and nothing is late.
LATENCY_COMPENSATION = ("auto", "on", "off")


@dataclass(frozen=True, slots=True)
class RunSpec:
    """Everything that defines a run (the manifest of what was asked for)."""

    scenario: Scenario
    controller: str = "aqcsm"
    output: str = "torque"
    timing: str = "lockstep"
    control_rate_hz: float = contract.CONTROL_RATE_HZ
    physics_rate_hz: float = 1000.0
    controller_options: dict[str, Any] = field(default_factory=dict)
    torque_full_scale_nm: Vec3 = contract.TORQUE_FULL_SCALE_NM
    airframe: Airframe = SOLO
    latency_compensation: str = "auto"

    def __post_init__(self) -> None:
        check_timing(self.timing, self.latency_compensation)
        if not (0.0 < self.control_rate_hz <= 10_000.0):
            raise ValueError("control rate must be in (0, 10000] Hz")
        if self.physics_rate_hz < self.control_rate_hz:
            raise ValueError("the physics rate must be at least the control rate")


def check_timing(timing: str, latency_compensation: str) -> None:
    """ValueError unless the timing and the latency compensation go together."""
    if timing not in TIMINGS:
        raise ValueError(f"timing must be one of {TIMINGS}, not {timing!r}")
    if latency_compensation not in LATENCY_COMPENSATION:
        raise ValueError(
            f"latency_compensation must be one of {LATENCY_COMPENSATION}, "
            f"not {latency_compensation!r}"
        )
    if latency_compensation == "on" and timing == "lockstep":
        raise ValueError(
            "latency_compensation = 'on' needs timing = 'realtime': in lockstep the plant "
            "waits for every command, so nothing arrives late"
        )


def compensates_latency(spec: RunSpec, *, smooth_torque: bool) -> bool:
    """Whether the bridge of this run predicts the state its command acts on: "on", or
    "auto" in realtime for a controller whose torque is continuous in time (a switching
    law flies worse with it, docs/link.md)."""
    mode = spec.latency_compensation
    return mode == "on" or (mode == "auto" and spec.timing == "realtime" and smooth_torque)


def hover_thrust_n(spec: RunSpec) -> float:
    """Collective thrust the bridge commands: the vehicle's weight with its payload.

    The plant is attitude-only, so the bridge stands in for an ideal altitude loop that
    holds the (known) take-off weight; the payload therefore also shrinks the torque the
    motors have left (decisions.md, point 6).
    """
    af = spec.airframe
    return (af.mass_kg + spec.scenario.plant.payload_kg) * af.gravity_m_s2


def authority_for(spec: RunSpec) -> Vec3:
    """The airframe's torque authority at hover with the scenario's payload."""
    return torque_authority_nm(spec.airframe, hover_thrust_n(spec))


def torque_limit_for(spec: RunSpec) -> Vec3:
    """What the output path can deliver: full scale for ideal torque, motor authority else."""
    if spec.output == "torque":
        return spec.torque_full_scale_nm
    return authority_for(spec)


def make_session(
    spec: RunSpec,
    *,
    session_type: type[BridgeSession] = BridgeSession,
    torque_limit_nm: Vec3 | None = None,
    **fields: Any,
) -> BridgeSession:
    """The bridge session of a run; ``fields``: further ``SessionConfig`` fields (e.g.
    what a vehicle profile sets: ``use_highres_imu``, ``attitude_thrust``);
    ``torque_limit_nm``: a tighter limit than the output path's (a vehicle's own)."""
    limit = torque_limit_for(spec)
    if torque_limit_nm is not None:
        limit = (
            min(limit[0], torque_limit_nm[0]),
            min(limit[1], torque_limit_nm[1]),
            min(limit[2], torque_limit_nm[2]),
        )
    context = ControllerContext(
        inertia_kgm2=spec.airframe.inertia_diag(),
        torque_limit_nm=limit,
        control_rate_hz=spec.control_rate_hz,
        normalised_full_scale_nm=normalised_full_scale_nm(spec.airframe),
    )
    controller = make_controller(spec.controller, context, spec.controller_options)
    config = SessionConfig(
        output=spec.output,
        control_rate_hz=spec.control_rate_hz,
        duration_s=spec.scenario.duration_s,
        torque_full_scale_nm=spec.torque_full_scale_nm,
        hover_thrust_n=hover_thrust_n(spec),
        realtime=spec.timing == "realtime",
        latency_compensation=(
            PredictorConfig()
            if compensates_latency(spec, smooth_torque=controller.smooth_torque)
            else None
        ),
        **fields,
    )
    scenario = spec.scenario
    return session_type(
        config,
        controller,
        StepReference(scenario.initial_rad, *scenario.reference_timeline()),
        spec.airframe,
        limit,
        scenario.reference_rate_at if scenario.has_reference_rates else None,
    )


def _steps(scenario: Scenario) -> list[tuple[float, float]]:
    """(step time, step size) per axis: the largest reference change of each axis."""
    out = []
    for i in range(3):
        best = (0.0, 0.0)
        prev = scenario.initial_rad[i]
        for step in scenario.references:
            value = (step.roll_rad, step.pitch_rad, step.yaw_rad)[i]
            if value is None:
                continue
            if abs(value - prev) > abs(best[1]):
                best = (step.time_s, value - prev)
            prev = value
        out.append(best)
    return out


def _rows(rows: list[Any], dtype: type) -> np.ndarray:
    """An (n, 3) array of a list of 3-tuples, read flat (much faster than np.asarray)."""
    flat: np.ndarray = np.fromiter(
        itertools.chain.from_iterable(rows), dtype=dtype, count=3 * len(rows)
    )
    return flat.reshape(-1, 3)


def trace_arrays(trace: Trace) -> dict[str, np.ndarray]:
    return {
        "time_s": trace.time_s.to_numpy(),
        "angle_rad": trace.angle_rad.to_numpy(),
        "rate_rad_s": trace.rate_rad_s.to_numpy(),
        "ref_rad": trace.ref_rad.to_numpy(),
        "torque_nm": trace.torque_nm.to_numpy(),
        "sigma": trace.sigma.to_numpy(),
        "sigma_dot": trace.sigma_dot.to_numpy(),
        "alpha": trace.alpha.to_numpy(),
        "saturated": trace.saturated.to_numpy(),
    }


class TraceRows:
    """``mavctl.rows.Rows`` over a bridge's trace: the time column whole, the others read a
    window of rows at a time (chunks spilled to the trace's file read back as needed), and
    ``disturbed`` computed from the scenario for the rows asked. What the metrics and the
    judge of a long run read, so an hour at 1 kHz never holds its trace as arrays."""

    def __init__(self, trace: Trace, scenario: Scenario) -> None:
        self._t = trace.time_s.to_numpy()
        self._scenario = scenario
        self._columns = {
            "angle_rad": trace.angle_rad,
            "rate_rad_s": trace.rate_rad_s,
            "ref_rad": trace.ref_rad,
            "torque_nm": trace.torque_nm,
            "sigma": trace.sigma,
            "alpha": trace.alpha,
            "saturated": trace.saturated,
        }

    def time(self) -> np.ndarray:
        return self._t

    def has(self, key: str) -> bool:
        if key == "disturbed":
            return bool(self._scenario.disturbances)
        return key in self._columns

    def rows(self, key: str, start: int, stop: int) -> np.ndarray:
        if key == "disturbed":
            times = self._t[start:stop]
            torques = np.array([self._scenario.disturbance_at(float(t)) for t in times])
            return np.asarray(torques.reshape(-1, 3) != 0.0)
        return self._columns[key].rows_numpy(start, stop)


def analyse_trace(
    spec: RunSpec,
    trace: Trace,
    health: dict[str, Any] | None = None,
    *,
    whole_rows: int = metrics.WHOLE_ROWS,
    window: int = WINDOW_ROWS,
) -> tuple[dict[str, Any], Judgement]:
    """The per-axis metrics and the flight judge's verdict of a run's trace. Up to
    ``whole_rows`` rows from the whole arrays (``trace_arrays``); a longer trace (an hour at
    1 kHz is 3.6 million rows, 0.7 GB as arrays) by windows of ``window`` rows
    (``TraceRows``): the same verdict and metrics (the integrals to rounding, see
    ``metrics.axis_metrics_rows``) in memory of a few columns of one axis."""
    if len(trace.time_s) <= whole_rows:
        arr = trace_arrays(trace)
        return axes_metrics(spec.scenario, arr), judge_run(spec, arr, health)
    src = TraceRows(trace, spec.scenario)
    axes: dict[str, Any] = {}
    if len(trace.time_s) >= 2:
        for i, (name, (step_time, step_rad)) in enumerate(
            zip(AXES, _steps(spec.scenario), strict=True)
        ):
            axes[name] = metrics.axis_metrics_rows(
                src, i, step_time_s=step_time, step_rad=step_rad, window=window
            )
    judgement = judge_rows(
        src, health=health, thresholds=spec.scenario.judge_thresholds(), window=window
    )
    return axes, judgement


def judge_trace(spec: RunSpec, trace: Trace, health: dict[str, Any] | None = None) -> Judgement:
    """The flight judge's verdict on a run's trace, read by windows (``TraceRows``: the
    verdict of ``judge_run`` on the whole arrays, bit for bit, in bounded memory)."""
    return judge_rows(
        TraceRows(trace, spec.scenario), health=health, thresholds=spec.scenario.judge_thresholds()
    )


def _clean(value: float | None) -> float | None:
    if value is None or not math.isfinite(value):
        return None
    return float(value)


def axes_metrics(scenario: Scenario, arr: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """The per-axis metrics of a trace (``trace_arrays``; the batched engine's too)."""
    axes: dict[str, Any] = {}
    if len(arr["time_s"]) < 2:
        return axes
    for i, (name, (step_time, step_rad)) in enumerate(zip(AXES, _steps(scenario), strict=True)):
        alpha = arr["alpha"][:, i]
        axes[name] = metrics.axis_metrics(
            arr["time_s"],
            arr["angle_rad"][:, i],
            arr["ref_rad"][:, i],
            arr["torque_nm"][:, i],
            step_time_s=step_time,
            step_rad=step_rad,
            sigma=arr["sigma"][:, i],
            alpha=alpha if np.all(np.isfinite(alpha)) else None,
            saturated=arr["saturated"][:, i],
        )
    return axes


def record_head(spec: RunSpec, duration_s: float, steps: int, wall_s: float) -> dict[str, Any]:
    """The fields a metrics record starts with, whichever engine flew the run: what was
    flown, for how long, and how fast."""
    return {
        "scenario": spec.scenario.name,
        "controller": spec.controller,
        "output": spec.output,
        "timing": spec.timing,
        "control_rate_hz": spec.control_rate_hz,
        "duration_s": duration_s,
        "scenario_duration_s": spec.scenario.duration_s,
        "steps": steps,
        "wall_s": wall_s,
        "realtime_factor": (duration_s / wall_s) if wall_s > 0 else None,
    }


def run_metrics(spec: RunSpec, session: BridgeSession, wall_s: float) -> dict[str, Any]:
    """The metrics.json record of a finished run."""
    trace = session.trace
    n = len(trace.time_s)
    duration = float(trace.time_s[-1]) if n else 0.0
    lat = trace.latency_s.to_numpy()
    lat *= 1e3
    loop = {
        "achieved_rate_hz": (n / wall_s) if wall_s > 0 else None,
        "missed_periods": session.stats.missed_periods,
        "latency_ms_p50": _clean(float(np.percentile(lat, 50))) if lat.size else None,
        "latency_ms_p99": _clean(float(np.percentile(lat, 99))) if lat.size else None,
        "latency_ms_max": _clean(float(lat.max())) if lat.size else None,
    }
    record: dict[str, Any] = {
        **record_head(spec, duration, n, wall_s),
        "loop": loop,
        "axes": {},
        "link": {
            "decoder": session.decoder.stats.as_dict(),
            "stale_events": session.stats.stale_events,
            "samples_skipped": session.stats.stale_samples_skipped,
            "rejected_values": session.stats.rejected_values,
            "vehicle_messages": list(session.stats.statustexts),
            **_robustness(session),
            **_prediction(session),
        },
    }
    health = health_record(spec, session)
    if health is not None:
        record["health"] = health
    record["axes"], judgement = analyse_trace(spec, trace, record.get("health"))
    judge_record(record, judgement)
    return record


def health_record(spec: RunSpec, session: BridgeSession) -> dict[str, Any] | None:
    """``record["health"]`` (the flight judge reads it, docs/link.md "The health record"):
    always for realtime runs, for lockstep only when something happened (a clean lockstep
    record stays as it was)."""
    health = session.health
    out = health.as_dict()
    if spec.timing != "realtime" and not (
        health.stale_s or health.failsafe_s or health.behind_s or health.dropped_stale_samples
    ):
        return None
    return out


# Step metrics that describe a response; on a diverged or inverted axis there is none, so
# the table says which instead of a number (metrics.json keeps the numbers beside
# judgement.envelope.axes[axis].state).
STEP_METRIC_KEYS = ("rise_time_s", "settling_time_s", "overshoot_pct", "steady_state_error_deg")


def disturbed_mask(spec: RunSpec, time_s: np.ndarray) -> np.ndarray | None:
    """(n, 3) bool: where the scenario's disturbance torque acts on each axis (None when
    the scenario has none)."""
    scenario = spec.scenario
    if not scenario.disturbances:
        return None
    torques = np.array([scenario.disturbance_at(float(t)) for t in time_s], dtype=float)
    return np.asarray(torques.reshape(-1, 3) != 0.0)


def judge_run(
    spec: RunSpec, arrays: dict[str, np.ndarray], health: dict[str, Any] | None = None
) -> Judgement:
    """The flight judge's verdict on a run's trace (thresholds from the scenario)."""
    return judge_arrays(
        arrays,
        disturbed=disturbed_mask(spec, arrays["time_s"]),
        health=health,
        thresholds=spec.scenario.judge_thresholds(),
    )


def judge_record(record: dict[str, Any], judgement: Judgement) -> None:
    """Put ``judgement`` into a metrics record (``record["judgement"]``)."""
    record["judgement"] = judgement.as_dict()


def axis_state(record: dict[str, Any], axis: str) -> str:
    """``ok``, ``diverged`` or ``inverted``: the judge's word on one axis of a record."""
    env = (record.get("judgement") or {}).get("envelope", {})
    return str(env.get("axes", {}).get(axis, {}).get("state", "ok"))


def shown_axis_metrics(record: dict[str, Any], axis: str) -> dict[str, Any]:
    """The metrics of one axis as a table shows them: the step metrics of a diverged or
    inverted axis replaced by that word."""
    m = dict(record["axes"][axis])
    state = axis_state(record, axis)
    if state != "ok":
        for key in STEP_METRIC_KEYS:
            m[key] = state
    return m


def _prediction(session: BridgeSession) -> dict[str, Any]:
    """What latency compensation did (absent when it was off)."""
    pred = session.predictor
    if pred is None:
        return {}
    st = pred.stats
    return {
        "latency_compensation": {
            "samples": st.samples,
            "predicted": st.predicted,
            "horizon_ms_mean": st.horizon_mean_s * 1e3,
            "horizon_ms_max": st.horizon_max_s * 1e3,
            "horizon_clipped": st.clipped,
            "command_delay_ms": pred.command_delay_s() * 1e3,
        }
    }


def _robustness(session: BridgeSession) -> dict[str, Any]:
    """The bridge's link-robustness counters, listed only when something happened (a clean
    run's record stays as it was)."""
    st = session.stats
    counts = {
        "resumes": st.resumes,
        "longest_gap_s": st.longest_gap_s,
        "commands_resent": st.commands_resent,
        "unpaired_samples": st.unpaired_samples,
        "foreign_sender": st.foreign_sender,
        "duplicate_acks": st.duplicate_acks,
        "config_rounds": st.config_rounds,
        "future_samples": st.future_samples,
    }
    verifier = session.decoder.verifier
    signing = getattr(verifier, "stats", None)
    if not any(counts.values()) and not st.events and signing is None:
        return {}
    out: dict[str, Any] = {"robustness": counts | {"events": list(st.events)}}
    if signing is not None:
        out["robustness"]["signing"] = signing.as_dict()
    return out


def format_table(record: dict[str, Any]) -> str:
    """A per-axis summary table for the terminal."""
    head = (
        f"{record['scenario']} | {record['controller']} | output {record['output']} | "
        f"{record['timing']} {record['control_rate_hz']:g} Hz | {record['steps']} steps in "
        f"{record['wall_s']:.2f} s ({record['realtime_factor'] or 0:.1f}x real time)"
    )
    cols = [
        ("axis", "{:<5}"),
        ("step deg", "{:>8}"),
        ("rise s", "{:>7}"),
        ("settle s", "{:>8}"),
        ("overshoot %", "{:>11}"),
        ("sse deg", "{:>8}"),
        ("IAE", "{:>7}"),
        ("peak N·m", "{:>8}"),
        ("chatter N·m/s", "{:>13}"),
    ]
    lines = [head, "  ".join(f.format(c) for c, f in cols)]
    if record.get("interrupted"):
        lines.insert(
            1,
            f"INTERRUPTED at {record['duration_s']:.2f} s of the scenario's "
            f"{record.get('scenario_duration_s', float('nan')):.2f} s: the numbers below "
            "cover the part flown",
        )

    def fmt(v: Any, digits: int) -> str:
        if isinstance(v, str):
            return v
        return "-" if v is None else f"{v:.{digits}f}"

    for name in record["axes"]:
        m = shown_axis_metrics(record, name)
        row = [
            name,
            fmt(m["step_deg"], 1),
            fmt(m["rise_time_s"], 3),
            fmt(m["settling_time_s"], 3),
            fmt(m["overshoot_pct"], 2),
            fmt(m["steady_state_error_deg"], 4),
            fmt(m["iae_rad_s"], 4),
            fmt(m["peak_torque_nm"], 3),
            fmt(m["chattering_nm_s"], 2),
        ]
        lines.append("  ".join(f.format(v) for v, (_, f) in zip(row, cols, strict=True)))
    loop = record["loop"]
    if record["timing"] == "realtime":
        lines.append(
            f"loop: {fmt(loop['achieved_rate_hz'], 1)} Hz achieved, "
            f"{loop['missed_periods']} missed periods, latency p50 "
            f"{fmt(loop['latency_ms_p50'], 3)} ms, p99 {fmt(loop['latency_ms_p99'], 3)} ms, "
            f"max {fmt(loop['latency_ms_max'], 3)} ms"
        )
    lc = record.get("link", {}).get("latency_compensation")
    if lc is not None:
        lines.append(
            f"latency compensation: {lc['predicted']} of {lc['samples']} samples predicted, "
            f"horizon mean {lc['horizon_ms_mean']:.3f} ms, max {lc['horizon_ms_max']:.3f} ms "
            f"(command delay taken as {lc['command_delay_ms']:.3f} ms)"
        )
    judgement = record.get("judgement")
    if judgement is not None:
        env = judgement.get("envelope", {})
        parts = []
        for name, a in env.get("axes", {}).items():
            d = a.get("max_excursion_deg")
            if d is None:
                continue
            extra = []
            if a.get("max_lag_deg"):
                extra.append(f"lag {a['max_lag_deg']:.1f}")
            dist = a.get("disturbance_deviation_deg")
            if dist is not None:
                extra.append(f"disturbed hold {dist:.1f}")
            parts.append(f"{name} {d:.1f}" + (f" ({', '.join(extra)})" if extra else ""))
        if parts:
            tilt = env.get("max_tilt_deg")
            tilt_s = f"; tilt max {tilt:.1f} deg" if tilt is not None else ""
            lines.append("excursion from the reference deg: " + ", ".join(parts) + tilt_s)
        lines.append(verdict_line(judgement))
    return "\n".join(lines)
