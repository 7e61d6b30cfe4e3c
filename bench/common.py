"""Timing helpers shared by the benchmarks: medians with spread, machine description."""

from __future__ import annotations

import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from importlib import metadata
from typing import Any


def summary(values: list[float]) -> dict[str, Any]:
    """Median of several runs with its spread (min, max, and max-min relative to the median)."""
    med = statistics.median(values)
    lo, hi = min(values), max(values)
    return {
        "median": med,
        "min": lo,
        "max": hi,
        "spread_pct": (100.0 * (hi - lo) / med) if med else None,
        "runs": len(values),
        "values": values,
    }


def per_call_us(fn: Callable[[], object], calls: int, runs: int) -> dict[str, Any]:
    """µs per call of ``fn`` (``calls`` calls per run, ``runs`` runs), median with spread."""
    fn()  # warm caches
    out = []
    for _ in range(runs):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        out.append((time.perf_counter() - t0) / calls * 1e6)
    return summary(out)


def loop_us(run: Callable[[], int], runs: int) -> dict[str, Any]:
    """µs per item of ``run`` (which does some items and returns how many), median with spread."""
    run()
    out = []
    for _ in range(runs):
        t0 = time.perf_counter()
        n = run()
        out.append((time.perf_counter() - t0) / n * 1e6)
    return summary(out)


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def _cpu_model() -> str | None:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or None


def machine() -> dict[str, Any]:
    load: list[float] | None
    try:
        load = list(os.getloadavg())
    except OSError:
        load = None
    return {
        "platform": platform.platform(),
        "cpu": _cpu_model(),
        "cpus": os.cpu_count(),
        "cpus_usable": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "load_average_at_start": load,
        "python": sys.version.split()[0],
        "implementation": platform.python_implementation(),
        "versions": {name: _version(name) for name in ("mavctl", "pymavlink", "fastcrc", "numpy")},
        # whether the per-step modules ran compiled (mavctl accel) or as sources
        "compiled_hot_path": _accel_state(),
    }


def _accel_state() -> dict[str, Any]:
    from mavctl import accel

    s = accel.state()
    return {"active": s.active, "reason": s.reason, "key": s.key}
