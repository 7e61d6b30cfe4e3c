"""Closed-loop benchmarks: lockstep over UDP and in-process, realtime, scaling (sections 4-6)."""

from __future__ import annotations

import asyncio
import dataclasses
from typing import Any

from bench import pingpong, placement, topology
from bench.common import summary
from mavctl.run.loop import run_inprocess
from mavctl.run.runner import RunSpec, run_metrics
from sitl_plant.scenario import load_scenario

PING_COUNT = 20000


def _spec(**kw: Any) -> RunSpec:
    return RunSpec(scenario=load_scenario("paper-nominal"), **kw)


def _lockstep_figures(runs: list[topology.LoopRun]) -> dict[str, Any]:
    return {
        "steps": runs[0].steps,
        "steps_per_s": summary([r.steps_per_s for r in runs]),
        "realtime_factor": summary([r.realtime_factor for r in runs]),
    }


def _cpu_figures(
    loops: list[topology.LoopRun], pings: list[tuple[float | None, float | None]]
) -> dict[str, Any]:
    """CPU time per step of both ends and per ping-pong round trip of both ends, and their
    ratio: the fraction of ping-pong the wall clock shows when the two processes take turns
    on one otherwise idle core. Unlike the wall-clock fraction it does not count the time
    either end waits for a core, so it moves much less with the machine's other load
    (a loaded machine still inflates it somewhat: caches and the branch predictor)."""
    if not pings or len(pings) != len(loops):
        return {}  # the same-process topology: one process, no split
    full: list[tuple[float, float, float, float]] = []
    for lp, (pinger, echo) in zip(loops, pings, strict=True):
        bridge, plant = lp.cpu_us_per_step
        if bridge is None or plant is None or pinger is None or echo is None:
            return {}  # no /proc/PID/schedstat here
        full.append((bridge, plant, pinger, echo))
    return {
        "cpu_us_per_step": {
            "bridge": summary([r[0] for r in full]),
            "plant": summary([r[1] for r in full]),
        },
        "pingpong_cpu_us_per_round_trip": {
            "pinger": summary([r[2] for r in full]),
            "echo": summary([r[3] for r in full]),
        },
        "cpu_fraction_of_pingpong": summary([(c + d) / (a + b) for a, b, c, d in full]),
    }


def lockstep(runs: int) -> dict[str, Any]:
    """Lockstep at 1 kHz on paper-nominal, each topology next to its own ping-pong yardstick.

    Loop runs and ping-pong runs alternate so that both see the same background load.
    """
    spec = _spec()
    out: dict[str, Any] = {}
    topologies: list[tuple[str, Any, Any]] = [
        (
            "same-process",
            lambda: topology.run_same_process(spec),
            lambda: pingpong.same_process(PING_COUNT),
        ),
    ]
    for place in placement.available():
        topologies.append(
            (
                f"child-process/{place}",
                lambda p=place: topology.run_child(spec, p),
                lambda p=place: pingpong.child_process_cpu(PING_COUNT, p),
            )
        )
    for name, loop_run, ping_run in topologies:
        loops: list[topology.LoopRun] = []
        pings: list[float] = []
        ping_cpu: list[tuple[float | None, float | None]] = []
        for _ in range(runs):
            loops.append(asyncio.run(loop_run()))
            got = asyncio.run(ping_run())
            if isinstance(got, tuple):
                pings.append(got[0])
                ping_cpu.append((got[1], got[2]))
            else:
                pings.append(got)
        fig = _lockstep_figures(loops)
        fig["pingpong_round_trips_per_s"] = summary(pings)
        fig["fraction_of_pingpong"] = summary(
            [lp.steps_per_s / pg for lp, pg in zip(loops, pings, strict=True)]
        )
        fig.update(_cpu_figures(loops, ping_cpu))
        out[name] = fig
    inproc = [run_inprocess(spec) for _ in range(runs)]
    n = len(inproc[0].session.trace.time_s)
    dur = inproc[0].session.trace.time_s[-1]
    out["in-process"] = {
        "steps": n,
        "steps_per_s": summary([n / r.wall_s for r in inproc]),
        "realtime_factor": summary([dur / r.wall_s for r in inproc]),
        "us_per_step": summary([r.wall_s / n * 1e6 for r in inproc]),
    }
    for output in ("motors", "attitude-target"):
        s = _spec(output=output)
        rs = [run_inprocess(s) for _ in range(runs)]
        out[f"in-process/{output}"] = {
            "steps": n,
            "realtime_factor": summary([dur / r.wall_s for r in rs]),
            "us_per_step": summary([r.wall_s / n * 1e6 for r in rs]),
        }
    return out


def realtime(duration_s: float) -> dict[str, Any]:
    """Realtime closed loop (plant in a child process, wall clock) at 1 kHz and 400 Hz."""
    out: dict[str, Any] = {}
    scenario = dataclasses.replace(load_scenario("paper-nominal"), duration_s=duration_s)
    for rate in (1000.0, 400.0):
        spec = RunSpec(scenario=scenario, timing="realtime", control_rate_hz=rate)
        run = asyncio.run(topology.run_child(spec))
        record = run_metrics(spec, run.session, run.wall_s)
        loop = record["loop"]
        expected = round(run.scenario_s * rate)
        missed = run.session.stats.missed_periods
        out[f"{rate:g}Hz"] = {
            "duration_s": duration_s,
            "steps": run.steps,
            "achieved_rate_hz": loop["achieved_rate_hz"],
            "missed_periods": missed,
            "missed_fraction_pct": 100.0 * missed / expected if expected else None,
            "stale_samples_skipped": run.session.stats.stale_samples_skipped,
            "latency_ms_p50": loop["latency_ms_p50"],
            "latency_ms_p99": loop["latency_ms_p99"],
            "latency_ms_max": loop["latency_ms_max"],
        }
    return out


def scaling(runs: int) -> dict[str, Any]:
    """Lockstep RTF against the control rate, and against the number of vehicles."""
    out: dict[str, Any] = {"rates": {}, "vehicles": {}}
    for rate in (250.0, 500.0, 1000.0, 2000.0):
        spec = _spec(control_rate_hz=rate, physics_rate_hz=max(rate, 1000.0))
        child = [asyncio.run(topology.run_child(spec)) for _ in range(runs)]
        inproc = [run_inprocess(spec) for _ in range(runs)]
        dur = inproc[0].session.trace.time_s[-1]
        out["rates"][f"{rate:g}Hz"] = {
            "physics_rate_hz": spec.physics_rate_hz,
            "udp_child": _lockstep_figures(child),
            "in_process_realtime_factor": summary([dur / r.wall_s for r in inproc]),
        }
    spec = _spec()
    for n in (1, 2, 4):
        totals: list[float] = []
        aggregate: list[float] = []
        per_vehicle: list[float] = []
        for _ in range(runs):
            total, rs = asyncio.run(topology.run_many(spec, n))
            totals.append(total)
            aggregate.append(sum(r.steps for r in rs) / total)
            per_vehicle.append(min(r.realtime_factor for r in rs))
        out["vehicles"][str(n)] = {
            "topology": "one plant process, one UDP endpoint per vehicle; bridges in one process",
            "aggregate_steps_per_s": summary(aggregate),
            "slowest_vehicle_realtime_factor": summary(per_vehicle),
            "wall_s": summary(totals),
        }
    return out
