"""Campaign throughput: samples per second with 1 and 2 workers (local backend, and Dask
when it is installed), on the first samples of the bundled ``paper-robustness`` spec.

``python -m bench.bench_campaign [--samples N] [--runs R] [--dask]`` writes
``bench/results_campaign.json``. Each figure is the median of ``runs`` fresh campaigns
(pool start-up included, as a user sees it), with its spread, and the projection of the
full spec's wall time from it.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

from bench.common import machine, summary
from mavctl.campaign import load_campaign, run_campaign

RESULTS = Path(__file__).with_name("results_campaign.json")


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
    p.add_argument("--samples", type=int, default=24, help="samples per campaign (default 24)")
    p.add_argument("--runs", type=int, default=3, help="campaigns per figure (default 3)")
    p.add_argument("--dask", action="store_true", help="also measure a Dask LocalCluster")
    args = p.parse_args(argv)
    rows = [measure("local", w, args.samples, args.runs) for w in (1, 2)]
    if args.dask:
        rows += [measure("dask", w, args.samples, args.runs) for w in (1, 2)]
    base = rows[0]["samples_per_s"]["median"]
    for r in rows:
        r["speedup_vs_1_local_worker"] = r["samples_per_s"]["median"] / base
        print(
            f"{r['backend']:<5} {r['workers']} worker(s): "
            f"{r['samples_per_s']['median']:.3f} samples/s "
            f"(spread {r['samples_per_s']['spread_pct']:.1f} %), "
            f"{r['worker_s_per_sample']['median']:.3f} worker-s/sample, "
            f"x{r['speedup_vs_1_local_worker']:.2f}; full spec ≈ "
            f"{r['projected_full_spec_s'] / 60:.1f} min"
        )
    record = {"machine": machine(), "spec": "paper-robustness", "results": rows}
    RESULTS.write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    print(f"written: {RESULTS}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
