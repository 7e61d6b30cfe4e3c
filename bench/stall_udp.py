"""Stalled processes: the realtime closed loop over UDP while a process stops for a while.

    python -m bench.stall_udp                           # 30 ms, plant / bridge / both, 4 runs
    python -m bench.stall_udp --stall-ms 30 100 --runs 4 --out FILE.json

paper-nominal, AQCSM, realtime 1 kHz, the plant a child process on 127.0.0.1, a clean link.
In each run, once the bridge has flown ``--at-s`` seconds of the scenario, the plant, the
bridge or both are stopped with SIGSTOP for the given time and continued with SIGCONT (a
machine that pauses processes: a loaded or virtual machine does that for 10-50 ms now and
then). Run with latency compensation on (the default) and off. "settles" is docs/link.md's
criterion (every axis inside the 2 % band within 2.5 s of its step). Linux/POSIX only.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

from bench.common import machine
from bench.link_udp import AXES, plant_summary, settles
from mavctl.run.runner import RunSpec, make_session, run_metrics
from mavctl.run.sitl import run_sitl
from sitl_plant.scenario import load_scenario

RESULTS = Path(__file__).with_name("results_stall_udp.json")
WHO = ("plant", "bridge", "both")


class _StallAt:
    """A recorder that stops the chosen processes once, at a scenario time (never blocks:
    a shell does the stopping, so the bridge can be stopped too)."""

    def __init__(self, pids: list[int], at_s: float, stall_s: float) -> None:
        self.pids, self.at_s, self.stall_s = pids, at_s, stall_s
        self.done = False

    def on_rx(self, datagram: bytes, t_s: float) -> None:
        pass

    def on_tx(self, datagrams: list[bytes], t_s: float) -> None:
        pass

    def on_timer(self, session: Any) -> None:
        times = session.trace.time_s
        if self.done or not times or times[-1] < self.at_s:
            return
        self.done = True
        ids = " ".join(str(p) for p in self.pids)
        subprocess.Popen(
            ["sh", "-c", f"kill -STOP {ids}; sleep {self.stall_s:.4f}; kill -CONT {ids}"]
        )


def _fly(compensation: str, who: str, stall_ms: float, at_s: float) -> dict[str, Any]:
    spec = RunSpec(
        load_scenario("paper-nominal"), timing="realtime", latency_compensation=compensation
    )
    session = make_session(spec)
    staller = _StallAt([os.getpid()] if who != "plant" else [], at_s, stall_ms / 1000.0)

    def stall_the_plant_too(proc: asyncio.subprocess.Process) -> None:
        if who != "bridge":
            staller.pids.append(proc.pid)

    result = asyncio.run(
        run_sitl(spec, session=session, recorder=staller, on_plant=stall_the_plant_too)
    )
    m = run_metrics(spec, session, result.wall_s)
    times = {a: m["axes"][a]["settling_time_s"] if a in m["axes"] else None for a in AXES}
    return {
        "settling_s": times,
        "settles": settles(times),
        "stalled": staller.done,
        "latency_compensation": m["link"].get("latency_compensation"),
        "plant": plant_summary(result.plant_stderr),
    }


def _or_inf(t: float | None) -> float:
    return math.inf if t is None else t  # never settled


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m bench.stall_udp", description=__doc__.split("\n")[0]
    )
    p.add_argument("--stall-ms", type=float, nargs="+", default=[30.0])
    p.add_argument("--who", nargs="+", choices=WHO, default=list(WHO))
    p.add_argument("--runs", type=int, default=4, help="runs per case (default 4)")
    p.add_argument("--at-s", type=float, default=3.0, help="scenario time of the stall")
    p.add_argument("--out", type=Path, default=RESULTS)
    args = p.parse_args(argv)
    results: dict[str, Any] = {"machine": machine(), "at_s": args.at_s, "cases": {}}
    lines = ["stall            who     compensation  settled  worst roll/pitch/yaw s"]
    for stall_ms in args.stall_ms:
        for who in args.who:
            for comp in ("auto", "off"):
                runs = [_fly(comp, who, stall_ms, args.at_s) for _ in range(args.runs)]
                name = f"{stall_ms:g} ms {who} {'on' if comp == 'auto' else 'off'}"
                results["cases"][name] = runs
                ok = sum(r["settles"] for r in runs)
                worst = [max(_or_inf(r["settling_s"][a]) for r in runs) for a in AXES]
                line = (
                    f"{stall_ms:>5g} ms         {who:<7} {'on' if comp == 'auto' else 'off':<12}"
                    f"  {ok:>2}/{len(runs):<2}    " + " / ".join(f"{w:.2f}" for w in worst)
                )
                lines.append(line)
                print(line, file=sys.stderr, flush=True)
    args.out.write_text(json.dumps(results, indent=1) + "\n")
    print("\n".join(lines))
    print(f"results: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
