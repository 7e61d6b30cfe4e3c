"""The batched engine (mavctl.batch): throughput against batch size, memory per vehicle,
scalar against batched, and the paper-robustness campaign's wall time.

Sections of ``python -m bench``: ``batch`` and ``campaign``. One process is one core: the
vehicle-steps per second of a batch flown in this process are per core.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path
from typing import Any

from bench.common import summary
from mavctl import accel
from mavctl.batch.engine import fly
from mavctl.run.runner import RunSpec
from sitl_plant.scenario import Disturbance, load_scenario

SIZES = (1, 10, 100, 1000, 10000)
# Short flights so that 10,000 vehicles' traces fit in memory (about 150 bytes per vehicle
# per sample); every figure counts samples actually flown.
FLIGHT_S = 0.3


def _specs(n: int, controller: str, duration_s: float) -> list[RunSpec]:
    """``n`` variations of paper-disturbance (a different disturbance per vehicle)."""
    base = dataclasses.replace(load_scenario("paper-disturbance"), duration_s=duration_s)
    out = []
    for k in range(n):
        d = 0.1 + 0.8 * (k % 97) / 96.0
        sc = dataclasses.replace(base, disturbances=(Disturbance("step", (d, d, d)),))
        out.append(RunSpec(sc, controller=controller))
    return out


def throughput(runs: int, sizes: tuple[int, ...] = SIZES) -> dict[str, Any]:
    """Vehicle-steps per second (one core) against the batch size, per controller."""
    out: dict[str, Any] = {"flight_s": FLIGHT_S, "controllers": {}}
    for controller in ("aqcsm", "pid"):
        curve: dict[str, Any] = {}
        for n in sizes:
            specs = _specs(n, controller, FLIGHT_S)
            reps = runs if n <= 1000 else 1
            loop, whole = [], []
            for _ in range(reps):
                f = fly(specs)
                steps = len(f.trace.time_s) * n
                loop.append(steps / f.loop_s)
                whole.append(steps / f.wall_s)
            curve[str(n)] = {
                "vehicle_steps_per_s": summary(loop),
                "vehicle_steps_per_s_with_metrics": summary(whole),
                "us_per_period": summary([n / v * 1e6 for v in loop]),
            }
        out["controllers"][controller] = curve
    return out


def memory_per_vehicle(n: int = 1000) -> dict[str, Any]:
    """Peak Python-heap bytes (numpy included, tracemalloc) of a flight, per vehicle."""
    out: dict[str, Any] = {"vehicles": n}
    for duration in (FLIGHT_S, 5.0):
        specs = _specs(n, "aqcsm", duration)
        tracemalloc.start()
        f = fly(specs)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        samples = len(f.trace.time_s)
        out[f"{duration:g}s"] = {
            "samples": samples,
            "peak_bytes_per_vehicle": peak / n,
            "trace_bytes_per_vehicle_sample": _trace_bytes(f) / (n * samples),
        }
    return out


def _trace_bytes(f: Any) -> int:
    tr = f.trace
    return sum(
        getattr(tr, name).nbytes
        for name in (
            "angle_rad",
            "rate_rad_s",
            "ref_rad",
            "torque_nm",
            "sigma",
            "alpha",
            "saturated",
        )
        if getattr(tr, name) is not None
    )


_SCALAR_CHILD = """
import json, sys, time
from mavctl import accel
accel.install()  # an entry point: the compiled build when one matches (MAVCTL_PURE: never)
from mavctl.run.loop import run_inprocess
from mavctl.run.runner import RunSpec
from sitl_plant.scenario import load_scenario
spec = RunSpec(load_scenario("paper-disturbance"), controller=sys.argv[1])
run_inprocess(spec)
out = []
for _ in range(int(sys.argv[2])):
    r = run_inprocess(spec)
    out.append(r.metrics["steps"] / r.wall_s)
print(json.dumps({"compiled": accel.state().active, "steps_per_s": out}))
"""


def _scalar_child(controller: str, runs: int, pure: bool) -> dict[str, Any]:
    env = dict(os.environ)
    if pure:
        env["MAVCTL_PURE"] = "1"
    else:
        env.pop("MAVCTL_PURE", None)
    proc = subprocess.run(
        [sys.executable, "-c", _SCALAR_CHILD, controller, str(runs)],
        capture_output=True,
        text=True,
        env=env,
        check=False,
    )
    if proc.returncode != 0:
        return {"error": proc.stderr.strip().splitlines()[-1:]}
    data = json.loads(proc.stdout)
    return {"compiled": data["compiled"], "steps_per_s": summary(data["steps_per_s"])}


def scalar_vs_batched(runs: int) -> dict[str, Any]:
    """The in-process loop (sources, and compiled when built) against a batch of 1,000, on
    the same 5-s paper-disturbance flight; the batch is numpy, the same either way."""
    out: dict[str, Any] = {}
    for controller in ("aqcsm", "pid"):
        specs = _specs(1000, controller, 5.0)
        f = fly(specs)
        steps = len(f.trace.time_s) * len(specs)
        batched = steps / f.loop_s
        batched_all = steps / f.wall_s
        sources = _scalar_child(controller, runs, pure=True)
        compiled = _scalar_child(controller, runs, pure=False)
        row: dict[str, Any] = {
            "batched_1000_vehicle_steps_per_s": batched,
            "batched_1000_with_metrics_vehicle_steps_per_s": batched_all,
            "scalar_sources": sources,
            "scalar_compiled": compiled if compiled.get("compiled") else None,
        }
        for name in ("scalar_sources", "scalar_compiled"):
            v = row[name]
            if v and "steps_per_s" in v:
                row[f"batched_over_{name}"] = batched_all / v["steps_per_s"]["median"]
        out[controller] = row
    return out


def batch(runs: int) -> dict[str, Any]:
    return {
        "throughput": throughput(runs),
        "memory": memory_per_vehicle(),
        "scalar_vs_batched": scalar_vs_batched(runs),
    }


def campaign(samples: int | None = None, workers: int = 2) -> dict[str, Any]:
    """paper-robustness (1,000 samples x 3 controllers unless ``samples``) on ``workers``
    local workers with the batched engine, and the message path's worker seconds per sample
    measured on a few samples in the same run (its full wall time projected from them)."""
    from mavctl.campaign import load_campaign, run_campaign

    spec = load_campaign("paper-robustness")
    n = samples or spec.samples
    out: dict[str, Any] = {"spec": spec.name, "samples": n, "workers": workers}
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        result = run_campaign(
            spec, Path(tmp) / "b", workers=workers, samples=n, figures=False, engine_name="batch"
        )
        wall = time.perf_counter() - t0
        run = result.summary["run"]
        out["batched"] = {
            "wall_s": wall,
            "complete": result.complete,
            "batched_runs": run.get("batched_runs"),
            "runs": n * len(spec.controllers),
            "worker_cpu_seconds_per_sample": run.get("worker_cpu_seconds_per_sample"),
        }
        few = min(n, 2 * workers)
        t0 = time.perf_counter()
        scalar = run_campaign(
            spec, Path(tmp) / "s", workers=workers, samples=few, figures=False, engine_name="scalar"
        )
        swall = time.perf_counter() - t0
        per = scalar.summary["run"]["worker_seconds_per_sample"]
        out["scalar"] = {
            "samples": few,
            "wall_s": swall,
            "worker_seconds_per_sample": per,
            "projected_wall_s": per * n / workers if per else None,
            "compiled_hot_path": accel.state().active,
        }
    return out
