"""Throughput of the log readers against pymavlink on the shared flight logs.

Run as ``python -m bench.bench_logs``; writes ``bench/results_logs.json`` and prints a table.
Each reader decodes every message of every type (pymavlink: ``recv_msg``/``recv_match`` plus
``to_dict`` of each message; ours: the whole columnar read). Median of several runs.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import statistics
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from pymavlink import DFReader, mavutil

from tools.dataflash import read_dataflash
from tools.tlog import read_tlog

LOG_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "flightlogs"
LOGS = (
    "solo_opensolo-4.0.1_guided_yaw_turns.BIN",
    "arducopter-3.2.1_quad_multimode.BIN",
    "arducopter-3.3dev_quad_flight.tlog",
)


@contextlib.contextmanager
def _quiet_stderr() -> Iterator[None]:
    """Silence file descriptor 2 (pymavlink's C indexer prints "bad header" lines there)."""
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


def _pymavlink(path: Path) -> int:
    count = 0
    with _quiet_stderr():
        if path.suffix == ".BIN":
            df = DFReader.DFReader_binary(str(path))
            while (m := df.recv_msg()) is not None:
                m.to_dict()
                count += 1
        else:
            conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
            while (m := conn.recv_match()) is not None:
                if m.get_type() != "BAD_DATA":
                    m.to_dict()
                    count += 1
    return count


def _ours(path: Path) -> int:
    log = read_dataflash(path) if path.suffix == ".BIN" else read_tlog(path)
    return log.message_count


def _time(fn: Callable[[Path], int], path: Path, runs: int) -> dict[str, Any]:
    seconds: list[float] = []
    count = 0
    for _ in range(runs):
        t0 = time.perf_counter()
        count = fn(path)
        seconds.append(time.perf_counter() - t0)
    med = statistics.median(seconds)
    return {
        "messages": count,
        "median_s": med,
        "min_s": min(seconds),
        "max_s": max(seconds),
        "messages_per_s": count / med,
        "runs": runs,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.bench_logs", description=__doc__)
    parser.add_argument("--runs", type=int, default=5, help="runs of our reader (default 5)")
    parser.add_argument("--pymavlink-runs", type=int, default=3, help="default 3")
    parser.add_argument("--out", type=Path, default=Path(__file__).with_name("results_logs.json"))
    args = parser.parse_args(argv)
    if not LOG_DIR.is_dir():
        print(f"flight logs not found at {LOG_DIR}")
        return 2
    results: list[dict[str, Any]] = []
    for name in LOGS:
        path = LOG_DIR / name
        ref = _time(_pymavlink, path, args.pymavlink_runs)
        ours = _time(_ours, path, args.runs)
        results.append(
            {
                "log": name,
                "bytes": path.stat().st_size,
                "pymavlink": ref,
                "mavctl": ours,
                "speedup": ours["messages_per_s"] / ref["messages_per_s"],
            }
        )
    header = (
        f"| {'log':<42} | {'msgs':>7} | {'pymavlink msg/s':>15} | {'mavctl msg/s':>12} | "
        f"{'mavctl median (min-max) ms':>26} | {'speedup':>7} |"
    )
    print(header)
    print("|" + "|".join("-" * (len(c)) for c in header.split("|")[1:-1]) + "|")
    for r in results:
        ours = r["mavctl"]
        spread = (
            f"{ours['median_s'] * 1e3:.1f} ({ours['min_s'] * 1e3:.1f}-{ours['max_s'] * 1e3:.1f})"
        )
        print(
            f"| {r['log']:<42} | {ours['messages']:>7} | "
            f"{r['pymavlink']['messages_per_s']:>15,.0f} | {ours['messages_per_s']:>12,.0f} | "
            f"{spread:>26} | {r['speedup']:>6.1f}x |"
        )
    meta = {"python": platform.python_version(), "machine": platform.machine()}
    args.out.write_text(json.dumps({"meta": meta, "results": results}, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
