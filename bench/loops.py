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
                lambda p=place: pingpong.child_process(PING_COUNT, p),
            )
        )
    for name, loop_run, ping_run in topologies:
        loops: list[topology.LoopRun] = []
        pings: list[float] = []
        for _ in range(runs):
            loops.append(asyncio.run(loop_run()))
            pings.append(asyncio.run(ping_run()))
        fig = _lockstep_figures(loops)
        fig["pingpong_round_trips_per_s"] = summary(pings)
        fig["fraction_of_pingpong"] = summary(
            [lp.steps_per_s / pg for lp, pg in zip(loops, pings, strict=True)]
        )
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
