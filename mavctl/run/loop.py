"""The closed loop in one process, without sockets.

The bridge session and the simulated vehicle exchange the very datagrams they would send
over UDP (same encoder, same float32 rounding), in the same order, so a lockstep run here
gives the same trajectory as ``mavctl sitl`` over UDP. Used for tests, campaigns, and
anywhere speed matters more than a real socket.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

from mavctl.run.control_loop import BridgeSession
from mavctl.run.runner import RunSpec, make_session, run_metrics
from sitl_plant.vehicle import Vehicle, VehicleConfig, plant_params_for


@dataclass(slots=True)
class LoopResult:
    spec: RunSpec
    session: BridgeSession
    vehicle: Vehicle
    wall_s: float
    metrics: dict[str, Any]


def make_vehicle(spec: RunSpec) -> Vehicle:
    config = VehicleConfig(timing="lockstep", torque_full_scale_nm=spec.torque_full_scale_nm)
    return Vehicle(spec.scenario, plant_params_for(spec.scenario, spec.physics_rate_hz), config)


class LoopStalled(Exception):
    """The in-process loop stopped making progress (a protocol bug, never a timeout)."""


def run_inprocess(
    spec: RunSpec,
    max_exchanges: int | None = None,
    *,
    session: BridgeSession | None = None,
    vehicle: Vehicle | None = None,
) -> LoopResult:
    """Run a lockstep scenario to the end in this process.

    ``session`` and ``vehicle`` default to the ones ``spec`` describes; pass your own to
    fly prepared endpoints (signing keys, instrumented codecs).
    """
    if spec.scenario.link.active:
        # link faults: the same loop through a simulated network (mavctl.run.netloop)
        from mavctl.run.netloop import run_simulated

        r = run_simulated(spec, spec.scenario.link, session=session, vehicle=vehicle)
        return LoopResult(spec, r.session, r.vehicle, r.wall_s, r.metrics)
    if spec.timing != "lockstep":
        raise ValueError("the in-process loop runs lockstep only (or with [link] faults)")
    session = session if session is not None else make_session(spec)
    vehicle = vehicle if vehicle is not None else make_vehicle(spec)
    clock = 0.0  # a simulated monotonic clock for the session's link timers
    limit = max_exchanges or int(spec.scenario.duration_s * spec.control_rate_hz * 4 + 1000)
    clock_s = time.perf_counter  # looked up once (the latency of every step is measured)
    wall0 = clock_s()
    to_vehicle = session.start(clock)
    to_bridge = vehicle.greet()
    exchanges = 0
    while not session.done:
        exchanges += 1
        if exchanges > limit:
            raise LoopStalled(f"no end after {limit} exchanges (state {session.state})")
        # (each extend only when there is something to add: most answers are empty)
        for d in to_vehicle:
            answer = vehicle.on_datagram(d, clock)
            if answer:
                to_bridge.extend(answer)
        to_vehicle = []
        if vehicle.lockstep_ready:
            sample = vehicle.step_lockstep()
            if to_bridge:
                to_bridge.extend(sample)
            else:
                to_bridge = sample
        if not to_bridge:
            # nothing in flight: the clock jumps to the session's next timer, which resends
            # what is unanswered
            clock = session.next_timer()
            to_vehicle = session.handle_timer(clock)
            if not to_vehicle:
                raise LoopStalled(f"deadlock in state {session.state}")
            continue
        for d in to_bridge:
            t_rx = clock_s()
            out = session.on_datagram(d, clock)
            if session.answered:
                session.record_latency(clock_s() - t_rx)
            if out:
                to_vehicle.extend(out)
        to_bridge = []
    for d in to_vehicle:  # deliver the final disarm
        vehicle.on_datagram(d, clock)
    if session.failure is not None:
        raise session.failure  # the handshake refused the vehicle (its wire contract)
    wall = clock_s() - wall0
    return LoopResult(spec, session, vehicle, wall, run_metrics(spec, session, wall))
