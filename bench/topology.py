"""Closed-loop topologies over UDP on 127.0.0.1, beyond ``mavctl.run.sitl``'s child process.

- ``run_same_process``: the plant's ``serve()`` and the bridge's ``run_bridge()`` in one
  event loop, each on its own socket (real datagrams, one process).
- ``run_child`` : ``mavctl.run.sitl.start_plant`` (the bundled plant in a child process),
  optionally pinned to the same or another core.
- ``run_many``: N bridges against one plant process that serves N vehicles, each vehicle on
  its own port (``sitl_plant.server`` serves one vehicle per endpoint, so "one plant
  process, N vehicles" is N endpoints in one child's event loop:
  ``python -m bench.topology serve-many N SCENARIO TIMING``).
"""

from __future__ import annotations

import asyncio
import os
import sys
import time
from dataclasses import dataclass

from bench import placement
from mavctl.run.bridge import run_bridge
from mavctl.run.control_loop import BridgeSession
from mavctl.run.loop import make_vehicle
from mavctl.run.runner import RunSpec, make_session
from mavctl.run.sitl import default_timeout_s, start_plant, stop_plant
from sitl_plant.scenario import load_scenario
from sitl_plant.server import Address, serve
from sitl_plant.vehicle import Vehicle, VehicleConfig, plant_params_for


@dataclass(slots=True)
class LoopRun:
    steps: int  # control steps the bridge took
    wall_s: float  # first to last control step
    scenario_s: float  # scenario time flown
    session: BridgeSession
    # CPU µs per control step of the bridge's and the plant's process during the flight
    # (``placement.on_cpu_s``; None where unknown or both ends share a process)
    cpu_us_per_step: tuple[float | None, float | None] = (None, None)

    @property
    def steps_per_s(self) -> float:
        return self.steps / self.wall_s

    @property
    def realtime_factor(self) -> float:
        return self.scenario_s / self.wall_s


def _run(
    session: BridgeSession,
    wall_s: float,
    cpu_s: tuple[float | None, float | None, float | None, float | None] | None = None,
) -> LoopRun:
    """The run's figures; ``cpu_s``: (bridge before, after, plant before, after)."""
    tr = session.trace
    n = len(tr.time_s)
    cpu: tuple[float | None, float | None] = (None, None)
    if cpu_s is not None:
        cpu = (
            placement.cpu_delta_us(cpu_s[0], cpu_s[1], n),
            placement.cpu_delta_us(cpu_s[2], cpu_s[3], n),
        )
    return LoopRun(n, wall_s, tr.time_s[-1] if tr.time_s else 0.0, session, cpu)


async def run_same_process(spec: RunSpec) -> LoopRun:
    """Plant and bridge in this process and event loop, over real UDP sockets."""
    vehicle = make_vehicle(spec) if spec.timing == "lockstep" else _realtime_vehicle(spec)
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    ready: asyncio.Future[Address] = loop.create_future()
    server = asyncio.create_task(serve(vehicle, ("127.0.0.1", 0), stop=stop, ready=ready))
    try:
        addr = await asyncio.wait_for(ready, 10.0)
        session = make_session(spec)
        result = await run_bridge(session, addr, timeout_s=default_timeout_s(spec))
    finally:
        stop.set()
        await server
    return _run(session, result.wall_s)


def _realtime_vehicle(spec: RunSpec) -> Vehicle:
    config = VehicleConfig(timing="realtime", torque_full_scale_nm=spec.torque_full_scale_nm)
    return Vehicle(spec.scenario, plant_params_for(spec.scenario, spec.physics_rate_hz), config)


async def run_child(spec: RunSpec, place: str = placement.ANY) -> LoopRun:
    """The bundled plant in a child process (as ``mavctl sitl`` runs it)."""
    proc, addr = await start_plant(spec)
    try:
        with placement.placed(place, proc.pid):
            session = make_session(spec)
            ours, theirs = placement.on_cpu_s(), placement.on_cpu_s(proc.pid)
            result = await run_bridge(session, addr, timeout_s=default_timeout_s(spec))
            cpu = (ours, placement.on_cpu_s(), theirs, placement.on_cpu_s(proc.pid))
    finally:
        await stop_plant(proc)
    return _run(session, result.wall_s, cpu)


async def run_many(spec: RunSpec, vehicles: int) -> tuple[float, list[LoopRun]]:
    """``vehicles`` bridges in this process against one plant process serving them all.

    Returns the wall time from the first bridge's first step to the last bridge's last step
    and each bridge's own run.
    """
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "bench.topology",
        "serve-many",
        str(vehicles),
        str(spec.scenario.source).removeprefix("bundled:"),
        spec.timing,
        str(spec.physics_rate_hz),
        stdin=asyncio.subprocess.PIPE,
        stdout=asyncio.subprocess.PIPE,
    )
    assert proc.stdout is not None and proc.stdin is not None
    try:
        line = await asyncio.wait_for(proc.stdout.readline(), 30.0)
        ports = [int(p) for p in line.decode().split()]
        sessions = [make_session(spec) for _ in ports]
        timeout = default_timeout_s(spec) * vehicles
        t0 = time.perf_counter()
        results = await asyncio.gather(
            *(
                run_bridge(s, ("127.0.0.1", p), timeout_s=timeout)
                for s, p in zip(sessions, ports, strict=True)
            )
        )
        total = time.perf_counter() - t0
    finally:
        proc.stdin.close()
        await proc.wait()
    runs = [_run(s, r.wall_s) for s, r in zip(sessions, results, strict=True)]
    return total, runs


async def _serve_many(vehicles: int, scenario_name: str, timing: str, physics_hz: float) -> None:
    scenario = load_scenario(scenario_name)
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    readies: list[asyncio.Future[Address]] = []
    tasks = []
    for _ in range(vehicles):
        v = Vehicle(scenario, plant_params_for(scenario, physics_hz), VehicleConfig(timing=timing))
        ready: asyncio.Future[Address] = loop.create_future()
        readies.append(ready)
        tasks.append(asyncio.create_task(serve(v, ("127.0.0.1", 0), stop=stop, ready=ready)))
    addrs = [await r for r in readies]
    print(" ".join(str(a[1]) for a in addrs), flush=True)

    def readable() -> None:
        if not os.read(sys.stdin.fileno(), 4096):
            stop.set()

    loop.add_reader(sys.stdin.fileno(), readable)
    await asyncio.gather(*tasks)


if __name__ == "__main__":
    if len(sys.argv) == 6 and sys.argv[1] == "serve-many":
        asyncio.run(_serve_many(int(sys.argv[2]), sys.argv[3], sys.argv[4], float(sys.argv[5])))
    else:
        print("usage: python -m bench.topology serve-many N SCENARIO TIMING PHYSICS_HZ")
        sys.exit(2)
