"""The closed loop in one process through a simulated, faulty network.

The bridge session and the simulated vehicle exchange the datagrams they would send over
UDP, but every datagram goes through a ``FaultInjector`` for its direction and arrives at
the time the injector says, on a simulated clock (a discrete-event loop). Both timings:

- lockstep: the vehicle steps when its latest sample is answered, exactly as
  ``sitl_plant.server`` does; a lost datagram is recovered by the vehicle's resend timer
  (``Vehicle.on_timer``) and the bridge's repeated answer, so the run never deadlocks;
- realtime: the vehicle advances one control period per period of simulated time and
  holds the last command (with its setpoint-loss failsafe), the bridge answers each sample
  the moment it arrives (zero computation time).

The simulated clock is vehicle time (seconds since the vehicle booted), which is also the
clock of the fault injectors (their outage windows) and the session's link timers.
Deterministic: the same spec and faults give the same run. Frames the vehicle emits for
one step share one datagram, as over UDP.
"""

from __future__ import annotations

import dataclasses
import heapq
import time
from dataclasses import dataclass, field
from typing import Any

from mavctl.link.faults import TO_BRIDGE, TO_VEHICLE, FaultInjector, LinkFaults
from mavctl.link.session import BridgeSession
from mavctl.runner import RunSpec, make_session, run_metrics
from sitl_plant.server import pack_datagrams
from sitl_plant.vehicle import Vehicle, VehicleConfig, plant_params_for

SESSION_TIMER_S = 0.05  # as mavctl.bridge
VEHICLE_TIMER_S = 0.01  # lockstep resend checks
_TO_VEHICLE, _TO_BRIDGE, _TICK, _SESSION_TIMER, _VEHICLE_TIMER = range(5)


class SimulationStalled(RuntimeError):
    """The simulated loop ran past its time budget without finishing."""


@dataclass(slots=True)
class NetLoopResult:
    spec: RunSpec
    session: BridgeSession
    vehicle: Vehicle
    wall_s: float
    sim_s: float
    metrics: dict[str, Any]
    faults: dict[str, dict[str, int]] = field(default_factory=dict)


def vehicle_for(spec: RunSpec, **config: Any) -> Vehicle:
    cfg = VehicleConfig(
        timing=spec.timing, torque_full_scale_nm=spec.torque_full_scale_nm, **config
    )
    return Vehicle(spec.scenario, plant_params_for(spec.scenario, spec.physics_rate_hz), cfg)


def link_report(
    session: BridgeSession, vehicle: Vehicle, injectors: dict[str, FaultInjector] | None = None
) -> dict[str, Any]:
    """The robustness counters of both endpoints (for metrics.json and the docs)."""
    st = session.stats
    out: dict[str, Any] = {
        "bridge": {
            "stale_events": st.stale_events,
            "resumes": st.resumes,
            "longest_gap_s": st.longest_gap_s,
            "commands_resent": st.commands_resent,
            "samples_skipped": st.stale_samples_skipped,
            "unpaired_samples": st.unpaired_samples,
            "rejected_values": st.rejected_values,
            "foreign_sender": st.foreign_sender,
            "missed_periods": st.missed_periods,
            "decoder": session.decoder.stats.as_dict(),
            "events": list(st.events),
        },
        "vehicle": {
            "failsafe_events": vehicle.stats.failsafe_events,
            "commands_rejected": vehicle.stats.commands_rejected,
            **{f.name: getattr(vehicle.link, f.name) for f in dataclasses.fields(vehicle.link)},
            "decoder": vehicle.decoder.stats.as_dict(),
        },
    }
    if injectors:
        out["faults"] = {name: inj.stats.as_dict() for name, inj in injectors.items()}
    return out


def run_simulated(
    spec: RunSpec,
    faults: LinkFaults,
    *,
    session: BridgeSession | None = None,
    vehicle: Vehicle | None = None,
    max_sim_s: float | None = None,
) -> NetLoopResult:
    """Fly ``spec`` (lockstep or realtime) through ``faults`` on a simulated clock."""
    session = session if session is not None else make_session(spec)
    vehicle = vehicle if vehicle is not None else vehicle_for(spec)
    lockstep = spec.timing == "lockstep"
    budget = max_sim_s if max_sim_s is not None else 60.0 + 20.0 * spec.scenario.duration_s
    inj = {TO_VEHICLE: faults.injector(TO_VEHICLE), TO_BRIDGE: faults.injector(TO_BRIDGE)}
    push_v = inj[TO_VEHICLE].push
    push_b = inj[TO_BRIDGE].push
    heap: list[tuple[float, int, int, bytes]] = []
    seq = 0

    def at(t: float, kind: int, data: bytes = b"") -> None:
        nonlocal seq
        seq += 1
        heapq.heappush(heap, (t, seq, kind, data))

    def to_vehicle(datagrams: list[bytes], t: float) -> None:
        for d in datagrams:
            for t_rx, data in push_v(d, t):
                at(t_rx, _TO_VEHICLE, data)

    def to_bridge(frames: list[bytes], t: float) -> None:
        if frames:
            for d in pack_datagrams(frames):
                for t_rx, data in push_b(d, t):
                    at(t_rx, _TO_BRIDGE, data)

    wall0 = time.perf_counter()
    to_vehicle(session.start(0.0), 0.0)
    to_bridge(vehicle.greet(), 0.0)
    at(SESSION_TIMER_S, _SESSION_TIMER)
    if lockstep:
        at(VEHICLE_TIMER_S, _VEHICLE_TIMER)
    else:
        at(vehicle.period_us * 1e-6, _TICK)
    t = 0.0
    while not session.done:
        t, _, kind, data = heapq.heappop(heap)
        if t > budget:
            raise SimulationStalled(
                f"no end after {budget:g} s of simulated time (state {session.state}, "
                f"{session.stats.samples} samples)"
            )
        if kind == _TO_VEHICLE:
            out = vehicle.on_datagram(data, t)
            if lockstep and vehicle.lockstep_ready:
                out += vehicle.step_lockstep()
            to_bridge(out, t)
        elif kind == _TO_BRIDGE:
            before = session.stats.commands_sent
            out = session.on_datagram(data, t)
            if session.stats.commands_sent != before:
                session.record_latency(0.0)
            to_vehicle(out, t)
        elif kind == _TICK:
            to_bridge(vehicle.advance_to(t), t)
            at(vehicle.time_s + vehicle.period_us * 1e-6, _TICK)
        elif kind == _SESSION_TIMER:
            to_vehicle(session.on_timer(t), t)
            at(t + SESSION_TIMER_S, _SESSION_TIMER)
        else:
            out = vehicle.on_timer(t)
            if not vehicle.armed and int(t / VEHICLE_TIMER_S) % 100 == 0:
                out += vehicle.idle_heartbeat()
            to_bridge(out, t)
            at(t + VEHICLE_TIMER_S, _VEHICLE_TIMER)
    # deliver what is still in flight to the vehicle (the final disarm)
    while heap:
        t_rx, _, kind, data = heapq.heappop(heap)
        if kind == _TO_VEHICLE and t_rx <= t + 1.0:
            vehicle.on_datagram(data, t_rx)
    wall = time.perf_counter() - wall0
    metrics = run_metrics(spec, session, wall)
    report = link_report(session, vehicle, inj)
    metrics["link"]["endpoints"] = report
    return NetLoopResult(spec, session, vehicle, wall, t, metrics, report.get("faults", {}))
