"""Campaign wall time and throughput on the bundled ``paper-robustness`` spec.

``python -m bench.bench_campaign [--workers W] [--engine E] [--samples N]``: the whole
campaign (1,000 samples x 3 controllers unless ``--samples``) once, batched engine, on 2
local workers, as ``mavctl campaign`` runs it (pool start-up included). Records the wall
time, the CPU time of this process and of the workers (user + sys), the load average
before and after, and the wall time to expect on a quiet machine,
``max(CPU / cores, this process's CPU + the workers' CPU / workers)``; prints a table and
writes ``bench/results_campaign_full.json``.

``python -m bench.bench_campaign --scaling [--samples N] [--runs R] [--dask]``: samples per
second with 1 and 2 workers (local backend, and Dask when it is installed) on the first
samples; writes ``bench/results_campaign.json``. Each figure is the median of ``runs``
fresh campaigns with its spread, and the projection of the full spec's wall time from it.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import tempfile
import time
from pathlib import Path
from typing import Any

from bench.common import machine, summary
from mavctl.campaign import load_campaign, run_campaign

RESULTS = Path(__file__).with_name("results_campaign.json")
RESULTS_FULL = Path(__file__).with_name("results_campaign_full.json")


def _cpu(who: int) -> float:
    r = resource.getrusage(who)
    return r.ru_utime + r.ru_stime


def full(workers: int, engine: str, samples: int | None) -> dict[str, Any]:
    """The whole campaign once; CPU of the workers from their ended processes' rusage."""
    spec = load_campaign("paper-robustness")
    n = samples or spec.samples
    load_before = list(os.getloadavg())
    self0, kids0 = _cpu(resource.RUSAGE_SELF), _cpu(resource.RUSAGE_CHILDREN)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        result = run_campaign(
            spec, Path(tmp), workers=workers, samples=n, figures=False, engine_name=engine
        )
        wall = time.perf_counter() - t0
    parent = _cpu(resource.RUSAGE_SELF) - self0
    kids = _cpu(resource.RUSAGE_CHILDREN) - kids0  # the pool has ended: its workers count
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    cores = cores or 1
    run = result.summary["run"]
    return {
        "spec": spec.name,
        "samples": n,
        "runs": n * len(spec.controllers),
        "complete": result.complete,
        "engine": engine,
        "batched_runs": run.get("batched_runs"),
        "workers": workers,
        "cores": cores,
        "wall_s": wall,
        "cpu_s": parent + kids,
        "parent_cpu_s": parent,
        "workers_cpu_s": kids,
        "quiet_wall_estimate_s": max((parent + kids) / cores, parent + kids / workers),
        "load_average_before": load_before,
        "load_average_after": list(os.getloadavg()),
        "target_s": 30.0,
    }


def measure(backend: str, workers: int, samples: int, runs: int) -> dict[str, Any]:
    spec = load_campaign("paper-robustness")
    rates = []
    per_sample = []
    for _ in range(runs):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            result = run_campaign(
                spec, Path(tmp), backend=backend, workers=workers, samples=samples, figures=False
            )
            wall = time.perf_counter() - t0
        assert result.complete and result.samples_run == samples
        rates.append(samples / wall)
        per_sample.append(result.summary["run"]["worker_seconds_per_sample"])
    rate = summary(rates)
    return {
        "backend": backend,
        "workers": workers,
        "samples": samples,
        "runs_per_sample": len(spec.controllers),
        "samples_per_s": rate,
        "worker_s_per_sample": summary(per_sample),
        "projected_full_spec_s": spec.samples / rate["median"],
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scaling", action="store_true", help="samples/s with 1 and 2 workers")
    p.add_argument("--samples", type=int, default=None, help="samples (full: the spec's)")
    p.add_argument("--runs", type=int, default=3, help="scaling: campaigns per figure")
    p.add_argument("--dask", action="store_true", help="scaling: also a Dask LocalCluster")
    p.add_argument("--workers", type=int, default=2, help="full: local workers (default 2)")
    p.add_argument("--engine", default="batch", help="full: auto, batch or scalar")
    args = p.parse_args(argv)
    if not args.scaling:
        r = full(args.workers, args.engine, args.samples)
        rows = [
            ("campaign", f"{r['spec']} {r['samples']} x 3 ({r['runs']} runs), {r['engine']}"),
            ("in the batch", f"{r['batched_runs']} runs"),
            ("workers / cores", f"{r['workers']} / {r['cores']}"),
            ("wall", f"{r['wall_s']:.1f} s"),
            (
                "CPU (user+sys)",
                f"{r['cpu_s']:.1f} s (this process {r['parent_cpu_s']:.1f} s, "
                f"workers {r['workers_cpu_s']:.1f} s)",
            ),
            ("quiet wall estimate", f"{r['quiet_wall_estimate_s']:.1f} s (target 30 s)"),
            (
                "load average",
                f"{r['load_average_before'][0]:.2f} before, {r['load_average_after'][0]:.2f} after",
            ),
        ]
        print("| figure | value |\n|---|---|")
        for name, value in rows:
            print(f"| {name} | {value} |")
        full_record: dict[str, Any] = {"machine": machine(), "result": r}
        RESULTS_FULL.write_text(json.dumps(full_record, indent=2) + "\n", encoding="utf-8")
        print(f"written: {RESULTS_FULL}")
        return 0 if r["complete"] else 1
    samples = args.samples or 24
    rows_s = [measure("local", w, samples, args.runs) for w in (1, 2)]
    if args.dask:
        rows_s += [measure("dask", w, samples, args.runs) for w in (1, 2)]
    base = rows_s[0]["samples_per_s"]["median"]
    for row in rows_s:
        row["speedup_vs_1_local_worker"] = row["samples_per_s"]["median"] / base
        print(
            f"{row['backend']:<5} {row['workers']} worker(s): "
            f"{row['samples_per_s']['median']:.3f} samples/s "
            f"(spread {row['samples_per_s']['spread_pct']:.1f} %), "
            f"{row['worker_s_per_sample']['median']:.3f} worker-s/sample, "
            f"x{row['speedup_vs_1_local_worker']:.2f}; full spec ≈ "
            f"{row['projected_full_spec_s'] / 60:.1f} min"
        )
    record = {"machine": machine(), "spec": "paper-robustness", "results": rows_s}
    RESULTS.write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    print(f"written: {RESULTS}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
