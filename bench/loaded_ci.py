"""The whole test suite under CPU load: ``.ci/run`` repeated while busy processes spin.

    python -m bench.loaded_ci                       # 3 runs of .ci/run, 12 busy processes
    python -m bench.loaded_ci --times 1 --busy 12 --pin-busy 1 -- -x
    python -m bench.loaded_ci --lane udp            # only the realtime/socket tests (pytest -m udp)

The suite must not depend on the machine's load: no test asserts a wall-clock rate or a step
count, and the realtime tests judge the flight instead. This checks it from outside. It
starts ``--busy`` spinning processes (the same ones as bench/starvation.py: each exits when
this process is gone or after ``--busy-limit-s``), runs the suite ``--times`` times in a row
from this checkout and records, per run, the exit status, the wall time, the load average
before and after, and the summary lines of ``.ci/run``. ``--pin-busy CPU`` keeps the busy
processes on one core (the suite then shares that core and has the other mostly to itself;
the default lets them run anywhere, which slows a 2-core machine several times over).
``--lane udp`` runs only ``pytest -m udp`` (the tests that use real sockets and realtime
timing) instead of the whole ``.ci/run``: much shorter, and the part that load could break.

Output: a JSON file (``--json``, default bench/results/loaded-ci.json) and a table on
stdout. Exit 0 only when every run passed.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from bench.common import machine
from bench.starvation import start_busy, stop_busy

ROOT = Path(__file__).resolve().parent.parent
RESULTS = Path(__file__).with_name("results") / "loaded-ci.json"


def command(lane: str, extra: list[str]) -> list[str]:
    if lane == "all":
        return ["bash", str(ROOT / ".ci" / "run"), *extra]
    python = ROOT / ".venv" / "bin" / "python"
    return [
        str(python if python.exists() else sys.executable),
        "-m",
        "pytest",
        "-q",
        "-m",
        "udp",
        *extra,
    ]


def run_once(cmd: list[str], log: Path) -> dict[str, Any]:
    load_before = os.getloadavg()
    t0 = time.perf_counter()
    env = dict(os.environ)
    if cmd[0] != "bash":
        env["MAVCTL_PURE"] = "1"
    with log.open("w") as out:
        rc = subprocess.call(cmd, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT, env=env)
    wall = time.perf_counter() - t0
    text = log.read_text(errors="replace").splitlines()
    summary = [
        line
        for line in text
        if line.startswith(("FAILED", "every stage", "== "))
        or " passed" in line
        or " failed" in line
    ]
    return {
        "rc": rc,
        "wall_s": round(wall, 1),
        "load_before": load_before,
        "load_after": os.getloadavg(),
        "summary": summary[-40:],
        "log": str(log),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m bench.loaded_ci",
        description="Run the test suite repeatedly while busy processes load the machine.",
    )
    p.add_argument("--times", type=int, default=3, help="runs in a row (default 3)")
    p.add_argument("--busy", type=int, default=12, help="busy processes (default 12)")
    p.add_argument(
        "--pin-busy",
        type=int,
        default=None,
        metavar="CPU",
        help="keep them on one core",
    )
    p.add_argument(
        "--lane",
        choices=("all", "udp"),
        default="all",
        help="what to run",
    )
    p.add_argument("--busy-limit-s", type=float, default=4 * 3600.0)
    p.add_argument("--json", type=Path, default=RESULTS)
    p.add_argument("extra", nargs="*", help="arguments passed on to .ci/run or pytest (after --)")
    a = p.parse_args(argv)
    if a.times < 1 or a.busy < 0:
        p.error("--times must be >= 1 and --busy >= 0")
    a.json.parent.mkdir(parents=True, exist_ok=True)
    cmd = command(a.lane, a.extra)
    runs: list[dict[str, Any]] = []
    busy = start_busy(a.busy, a.pin_busy, a.busy_limit_s)
    try:
        for i in range(a.times):
            log = a.json.with_name(f"{a.json.stem}-run{i + 1}.log")
            print(
                f"run {i + 1}/{a.times}: {' '.join(cmd)} (log {log})", file=sys.stderr, flush=True
            )
            r = run_once(cmd, log)
            runs.append(r)
            print(
                f"run {i + 1}: rc {r['rc']} in {r['wall_s']:.0f} s, load "
                f"{r['load_before'][0]:.1f} -> {r['load_after'][0]:.1f}",
                file=sys.stderr,
                flush=True,
            )
    finally:
        stop_busy(busy)
    result: dict[str, Any] = {
        "settings": {
            "times": a.times,
            "busy": a.busy,
            "pin_busy": a.pin_busy,
            "lane": a.lane,
            "command": cmd,
        },
        "machine": machine(),
        "runs": runs,
        "passed": all(r["rc"] == 0 for r in runs),
    }
    a.json.write_text(json.dumps(result, indent=2) + "\n")
    print(
        f"loaded suite: {a.lane}, {a.busy} busy processes"
        f"{f' on cpu {a.pin_busy}' if a.pin_busy is not None else ' on any core'}; "
        f"{result['machine'].get('cpu')}"
    )
    print("run  rc  wall s  load before -> after")
    for i, r in enumerate(runs, 1):
        print(
            f"{i:>3} {r['rc']:>3} {r['wall_s']:>7.0f}  "
            f"{r['load_before'][0]:5.1f} -> {r['load_after'][0]:5.1f}"
        )
    print("every run passed" if result["passed"] else "NOT every run passed")
    return 0 if result["passed"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
