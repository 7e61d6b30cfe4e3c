"""Throughput of the log readers against pymavlink on the shared flight logs.

Run as ``python -m bench.bench_logs``; writes ``bench/results_logs.json`` and prints a table.
Each reader decodes every message of every type (pymavlink: ``recv_msg``/``recv_match`` plus
``to_dict`` of each message; ours: the whole columnar read, then every column of every table
made, since columns are converted on first use). Median of several runs, wall and CPU time
(user + system of this process: on a loaded machine the CPU time is the steadier figure).

Memory: peak resident set (VmHWM) of one read in a fresh interpreter, above its baseline
after the imports (and, for ours, the dialect's metadata), for our read alone, our read with
every column made, and pymavlink.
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


def _ours(path: Path, *, every_column: bool = True) -> int:
    log = read_dataflash(path) if path.suffix == ".BIN" else read_tlog(path)
    if every_column:
        for table in log.messages.values():
            for name in table.columns:
                table.columns[name]
    return log.message_count


def _cpu_model() -> str:
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor()


def _time(fn: Callable[[Path], int], path: Path, runs: int) -> dict[str, Any]:
    seconds: list[float] = []
    cpu: list[float] = []
    count = 0
    for _ in range(runs):
        t0, c0 = time.perf_counter(), time.process_time()
        count = fn(path)
        cpu.append(time.process_time() - c0)
        seconds.append(time.perf_counter() - t0)
    med = statistics.median(seconds)
    cpu_med = statistics.median(cpu)
    return {
        "messages": count,
        "median_s": med,
        "min_s": min(seconds),
        "max_s": max(seconds),
        "cpu_median_s": cpu_med,
        "messages_per_s": count / med,
        "messages_per_cpu_s": count / cpu_med,
        "runs": runs,
    }


def _status_kb(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    return -1


def rss_child(kind: str, path: Path) -> dict[str, int]:
    """In this (fresh) process: resident memory after imports, then the peak while reading
    ``path`` with ``kind`` ('mavctl', 'mavctl-all': every column made, or 'pymavlink'); kB
    from /proc/self/status."""
    import gc

    if kind.startswith("mavctl"):  # the dialect's metadata: built once, like an import
        from tools.tlog import _message_specs

        _message_specs()
    gc.collect()
    base = _status_kb("VmRSS")
    if kind.startswith("mavctl"):
        count = _ours(path, every_column=kind == "mavctl-all")
    else:
        count = _pymavlink(path)
    return {"baseline_kb": base, "peak_kb": _status_kb("VmHWM"), "messages": count}


def peak_rss(kind: str, path: Path) -> dict[str, Any]:
    """Peak resident memory of one read in a fresh interpreter, above its baseline."""
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-m", "bench.bench_logs", "--rss-child", kind, str(path)],
        check=True,
        capture_output=True,
        text=True,
        cwd=Path(__file__).resolve().parents[1],
    ).stdout
    rec: dict[str, Any] = json.loads(out.strip().splitlines()[-1])
    rec["read_mb"] = (rec["peak_kb"] - rec["baseline_kb"]) / 1024.0
    rec["file_mb"] = path.stat().st_size / (1 << 20)
    rec["ratio_to_file"] = rec["read_mb"] / rec["file_mb"]
    return rec


def big_logs(folder: Path) -> list[Path]:
    """Larger logs for the memory figures: the 3.2 log 5 times over (15 MB, later copies
    are stale segments) and the tlog 11 times (30 MB)."""
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for name, times in (("arducopter-3.2.1_quad_multimode.BIN", 5), (LOGS[2], 11)):
        dst = folder / f"x{times}_{name}"
        if not dst.exists():
            dst.write_bytes((LOG_DIR / name).read_bytes() * times)
        out.append(dst)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.bench_logs", description=__doc__)
    parser.add_argument("--rss-child", nargs=2, metavar=("KIND", "PATH"), help=argparse.SUPPRESS)
    parser.add_argument("--no-rss", action="store_true", help="skip the memory figures")
    parser.add_argument("--runs", type=int, default=5, help="runs of our reader (default 5)")
    parser.add_argument("--pymavlink-runs", type=int, default=3, help="default 3")
    parser.add_argument("--out", type=Path, default=Path(__file__).with_name("results_logs.json"))
    args = parser.parse_args(argv)
    if args.rss_child:
        print(json.dumps(rss_child(args.rss_child[0], Path(args.rss_child[1]))))
        return 0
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
                "cpu_speedup": ref["cpu_median_s"] / ours["cpu_median_s"],
            }
        )
    header = (
        f"| {'log':<42} | {'msgs':>7} | {'pymavlink msg/s':>15} | {'mavctl msg/s':>12} | "
        f"{'mavctl median (min-max) ms':>26} | {'speedup':>7} | {'pymavlink CPU s':>15} | "
        f"{'mavctl CPU ms':>13} | {'CPU speedup':>11} |"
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
            f"{spread:>26} | {r['speedup']:>6.1f}x | {r['pymavlink']['cpu_median_s']:>15.2f} | "
            f"{ours['cpu_median_s'] * 1e3:>13.1f} | {r['cpu_speedup']:>10.1f}x |"
        )
    memory: list[dict[str, Any]] = []
    if not args.no_rss:
        import tempfile

        paths = [LOG_DIR / n for n in LOGS]
        paths += big_logs(Path(tempfile.gettempdir()) / "mavctl-bench-logs")
        print()
        print(
            "| log | MB | mavctl read MB (x file) | mavctl, every column made MB (x file) "
            "| pymavlink MB (x file) |"
        )
        print("|---|---|---|---|---|")
        for path in paths:
            ours_m, all_m = peak_rss("mavctl", path), peak_rss("mavctl-all", path)
            ref_m = peak_rss("pymavlink", path)
            memory.append(
                {"log": path.name, "mavctl": ours_m, "mavctl_all": all_m, "pymavlink": ref_m}
            )
            print(
                f"| {path.name} | {ours_m['file_mb']:.1f} | {ours_m['read_mb']:.1f} "
                f"({ours_m['ratio_to_file']:.2f}x) | {all_m['read_mb']:.1f} "
                f"({all_m['ratio_to_file']:.2f}x) | {ref_m['read_mb']:.1f} "
                f"({ref_m['ratio_to_file']:.2f}x) |"
            )
    meta = {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpu": _cpu_model(),
        "load_1_5_15": list(os.getloadavg()),
    }
    args.out.write_text(
        json.dumps({"meta": meta, "results": results, "memory": memory}, indent=2) + "\n"
    )
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
