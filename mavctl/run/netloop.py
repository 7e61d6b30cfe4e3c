"""The closed loop in one process through a simulated, faulty network.

The bridge session and the simulated vehicle exchange the datagrams they would send over
UDP, but every datagram goes through a ``FaultInjector`` for its direction and arrives at
the time the injector says, on a simulated clock (a discrete-event loop). Both timings:

- lockstep: the vehicle steps when its latest sample is answered, exactly as
  ``sitl_plant.server`` does; a lost datagram is recovered by the vehicle's resend timer
  (``Vehicle.on_timer``) and the bridge's repeated answer, so the run never deadlocks;
- realtime: the vehicle advances one control period per period of simulated time and
  holds the last command (with its setpoint-loss failsafe), the bridge answers each sample
  the moment it arrives (zero computation time), unless ``Processes`` says otherwise.

``Processes`` makes the two processes part of the simulation: the bridge's computation
time per sample (it handles one datagram at a time; what arrives meanwhile waits in its
queue, and the session is told how long), and stalls (a process paused for a while: it
handles nothing, its timers do not run, what arrives waits until it resumes; a stalled
vehicle then advances over the gap at once, as ``sitl_plant.server`` skips ahead).

The simulated clock is vehicle time (seconds since the vehicle booted), which is also the
clock of the fault injectors (their outage windows) and the session's link timers.
Deterministic: the same spec and faults give the same run. Frames the vehicle emits for
one step share one datagram, as over UDP.
"""

from __future__ import annotations

import dataclasses
import heapq
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from mavctl.link.faults import TO_BRIDGE, TO_VEHICLE, FaultInjector, LinkFaults
from mavctl.run.control_loop import BridgeSession
from mavctl.run.runner import RunSpec, make_session, run_metrics
from sitl_plant.server import pack_datagrams
from sitl_plant.vehicle import Vehicle, VehicleConfig, plant_params_for

VEHICLE_TIMER_S = 0.01  # lockstep resend checks
_TO_VEHICLE, _TO_BRIDGE, _TICK, _SESSION_TIMER, _VEHICLE_TIMER, _BRIDGE_RUN = range(6)


@dataclass(frozen=True, slots=True)
class Processes:
    """The cost and the pauses of the two processes, in simulated seconds."""

    bridge_compute_s: float = 0.0  # the bridge's time per sample it answers
    bridge_other_s: float = 0.0  # ... per other datagram (a dropped sample, an ACK)
    bridge_stall: tuple[float, float] | None = None  # (start, length): bridge paused
    plant_stall: tuple[float, float] | None = None  # (start, length): plant paused
    bridge_sees_queue: bool = True  # the adapter measures queue waits (Linux) or not

    def __post_init__(self) -> None:
        if self.bridge_compute_s < 0.0 or self.bridge_other_s < 0.0:
            raise ValueError("computation times must not be negative")
        for stall in (self.bridge_stall, self.plant_stall):
            if stall is not None and (stall[0] < 0.0 or stall[1] <= 0.0):
                raise ValueError("a stall is (start >= 0, length > 0) seconds")


def _resumes_at(stall: tuple[float, float] | None, t: float) -> float | None:
    """The end of ``stall`` if ``t`` falls inside it, else None."""
    if stall is None:
        return None
    end = stall[0] + stall[1]
    return end if stall[0] <= t < end else None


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
    processes: Processes | None = None,
) -> NetLoopResult:
    """Fly ``spec`` (lockstep or realtime) through ``faults`` on a simulated clock;
    ``processes``: the bridge's computation time and process stalls (default: none)."""
    session = session if session is not None else make_session(spec)
    vehicle = vehicle if vehicle is not None else vehicle_for(spec)
    lockstep = spec.timing == "lockstep"
    budget = max_sim_s if max_sim_s is not None else 60.0 + 20.0 * spec.scenario.duration_s
    inj = {TO_VEHICLE: faults.injector(TO_VEHICLE), TO_BRIDGE: faults.injector(TO_BRIDGE)}
    push_v = inj[TO_VEHICLE].push
    push_b = inj[TO_BRIDGE].push
    heap: list[tuple[float, int, int, bytes]] = []
    seq = 0
    procs = processes
    bridge_stall = procs.bridge_stall if procs is not None else None
    plant_stall = procs.plant_stall if procs is not None else None
    bridge_queue: deque[tuple[float, bytes]] = deque()  # (arrival, datagram)
    bridge_busy = False  # a _BRIDGE_RUN is scheduled
    bridge_free_s = 0.0  # the bridge finishes its current datagram then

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
    at(session.next_timer(), _SESSION_TIMER)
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
        if plant_stall is not None and kind in (_TO_VEHICLE, _TICK, _VEHICLE_TIMER):
            resume = _resumes_at(plant_stall, t)
            if resume is not None:  # the plant is paused: all of it waits until it resumes
                at(resume, kind, data)
                continue
        if procs is not None and kind in (_TO_BRIDGE, _SESSION_TIMER, _BRIDGE_RUN):
            resume = _resumes_at(bridge_stall, t)
            if kind == _TO_BRIDGE:  # into the bridge's receive queue
                bridge_queue.append((t, data))
                if not bridge_busy:
                    bridge_busy = True
                    at(max(t if resume is None else resume, bridge_free_s), _BRIDGE_RUN)
                continue
            if resume is not None:
                at(resume, kind, data)
                continue
            if kind == _BRIDGE_RUN:
                arrival, datagram = bridge_queue.popleft()
                if procs.bridge_sees_queue:
                    out = session.on_datagram(datagram, t, t - arrival, bool(bridge_queue))
                else:
                    out = session.on_datagram(datagram, t)
                answered = session.answered
                cost = procs.bridge_compute_s if answered else procs.bridge_other_s
                if answered:
                    session.record_latency(t - arrival + cost)
                to_vehicle(out, t + cost)
                bridge_free_s = t + cost
                if bridge_queue:
                    at(t + cost, _BRIDGE_RUN)
                else:
                    bridge_busy = False
                continue
        if kind == _TO_VEHICLE:
            out = vehicle.on_datagram(data, t)
            if lockstep and vehicle.lockstep_ready:
                out += vehicle.step_lockstep()
            to_bridge(out, t)
        elif kind == _TO_BRIDGE:
            out = session.on_datagram(data, t)
            if session.answered:
                session.record_latency(0.0)
            to_vehicle(out, t)
        elif kind == _TICK:
            to_bridge(vehicle.advance_to(t), t)
            at(vehicle.time_s + vehicle.period_us * 1e-6, _TICK)
        elif kind == _SESSION_TIMER:
            to_vehicle(session.handle_timer(t), t)
            at(session.next_timer(), _SESSION_TIMER)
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
    if session.failure is not None:
        raise session.failure  # the handshake refused the vehicle (its wire contract)
    wall = time.perf_counter() - wall0
    # the vehicle's own failsafe time (its clock) is better than its STATUSTEXT's timing
    session.vehicle_failsafe_s = vehicle.link.failsafe_seconds
    metrics = run_metrics(spec, session, wall)
    report = link_report(session, vehicle, inj)
    metrics["link"]["endpoints"] = report
    return NetLoopResult(spec, session, vehicle, wall, t, metrics, report.get("faults", {}))
