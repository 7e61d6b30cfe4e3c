"""CPU starvation: the realtime closed loop with bridge and plant on one core among busy
processes.

    python -m bench.starvation                       # 10 runs each of auto / on / off
    python -m bench.starvation --runs 3 --busy 12 --out FILE.json

paper-nominal, AQCSM, realtime 1 kHz over UDP on 127.0.0.1 (the plant a child process).
This process (the bridge) is pinned to one core with ``os.sched_setaffinity``; the plant
inherits the affinity; ``--busy`` processes spin on any core (``--busy-on same``: on that
core only, which starves the loop far harder); each is bounded: it exits when this process
is gone or after ``--busy-limit-s``, and all are killed at the end.
The runs of the three compensation modes are interleaved (run i: auto, on, off), so a
change of the machine's load hits all three alike.

Per mode: the upright count (|roll| and |pitch| under 30 deg over the whole run, from
the samples the bridge received), the achieved rate, the verdicts of the flight judge, and
what the link-health record says (time behind, rate granted, samples dropped). The case
to hold: every run upright, and none judged ``ok`` with a flipped vehicle (exit 1 if one
is). The machine's load (``os.getloadavg``) is recorded before and after every run.
Linux only (CPU affinity).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from bench.common import machine
from mavctl import accel
from mavctl.run import sitl
from mavctl.run.runner import RunSpec, make_session, run_metrics
from sitl_plant.scenario import load_scenario

RESULTS = Path(__file__).with_name("results_starvation.json")
MODES = ("auto", "on", "off")
UPRIGHT_DEG = 30.0
# a busy process: spin, and stop when the parent is gone or the time limit is reached
_SPIN = (
    "import os,sys,time\n"
    "parent=os.getppid(); end=time.monotonic()+float(sys.argv[1])\n"
    "while time.monotonic()<end and os.getppid()==parent:\n"
    "    for _ in range(100000): pass\n"
)


def start_busy(n: int, cpu: int | None, limit_s: float) -> list[subprocess.Popen[bytes]]:
    procs = []
    for _ in range(n):
        p = subprocess.Popen(
            [sys.executable, "-c", _SPIN, f"{limit_s:.0f}"],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        if cpu is not None:
            os.sched_setaffinity(p.pid, {cpu})
        procs.append(p)
    return procs


def stop_busy(procs: list[subprocess.Popen[bytes]]) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGKILL)
    for p in procs:
        p.wait()


def fly(mode: str, scenario: str, timeout_s: float) -> dict[str, Any]:
    spec = RunSpec(load_scenario(scenario), timing="realtime", latency_compensation=mode)
    session = make_session(spec)
    load_before = os.getloadavg()
    t0 = time.perf_counter()
    error = None
    try:
        result = asyncio.run(sitl.run_sitl(spec, session=session, timeout_s=timeout_s))
        wall = result.wall_s
    except Exception as exc:  # a run that did not finish is counted as such, not hidden
        error = f"{type(exc).__name__}: {exc}"
        wall = 0.0
    m = run_metrics(spec, session, wall)
    angles = session.trace.angle_rad
    tilt = max((max(abs(a[0]), abs(a[1])) for a in angles), default=math.nan)
    tilt_deg = math.degrees(tilt)
    lc = m["link"].get("latency_compensation")
    health = m.get("health", {})
    return {
        "mode": mode,
        "error": error,
        "verdict": m["judgement"]["verdict"],
        "reasons": m["judgement"]["reasons"],
        # None: it never flew (the plant did not start, ...): neither upright nor flipped
        "upright": (tilt_deg < UPRIGHT_DEG) if angles else None,
        "max_tilt_deg": tilt_deg,
        "steps": m["steps"],
        "achieved_rate_hz": m["loop"]["achieved_rate_hz"],
        "missed_periods": m["loop"]["missed_periods"],
        "latency_ms_p99": m["loop"]["latency_ms_p99"],
        "command_delay_ms": lc["command_delay_ms"] if lc else None,
        "horizon_ms_max": lc["horizon_ms_max"] if lc else None,
        "health": {k: v for k, v in health.items() if k != "events"},
        "health_events": [e["kind"] for e in health.get("events", [])],
        "elapsed_s": time.perf_counter() - t0,
        "load_before": load_before,
        "load_after": os.getloadavg(),
    }


def summarise(runs: list[dict[str, Any]]) -> dict[str, Any]:
    rates = sorted(r["achieved_rate_hz"] or 0.0 for r in runs)
    verdicts: dict[str, int] = {}
    for r in runs:
        verdicts[r["verdict"]] = verdicts.get(r["verdict"], 0) + 1
    return {
        "runs": len(runs),
        "flown": sum(r["upright"] is not None for r in runs),
        "upright": sum(r["upright"] is True for r in runs),
        "ok_but_flipped": sum(r["verdict"] == "ok" and r["upright"] is False for r in runs),
        "errors": sum(r["error"] is not None for r in runs),
        "verdicts": verdicts,
        "rate_hz_median": rates[len(rates) // 2] if rates else None,
        "rate_hz_min": rates[0] if rates else None,
        "rate_hz_max": rates[-1] if rates else None,
        "max_tilt_deg_worst": max(
            (r["max_tilt_deg"] for r in runs if r["upright"] is not None), default=math.nan
        ),
        "granted_rate_hz": sorted({r["health"].get("granted_rate_hz") for r in runs}, key=str),
    }


def table(results: dict[str, Any]) -> str:
    s = results["settings"]
    lines = [
        f"starvation: {s['scenario']} aqcsm realtime 1 kHz, bridge + plant on cpu {s['cpu']} "
        f"with {s['busy']} busy processes on {s['busy_on']} core(s); "
        f"{'compiled' if s['compiled'] else 'sources'}; {results['machine'].get('cpu')}; "
        f"load {results['load_start'][0]:.2f} at start, {results['load_end'][0]:.2f} at end",
        "mode  flown  upright  ok+flipped  not run  verdicts                  "
        "rate Hz median (min-max)  worst tilt deg",
    ]
    for mode, v in results["summary"].items():
        verdicts = ", ".join(f"{k} {n}" for k, n in sorted(v["verdicts"].items()))
        lines.append(
            f"{mode:<5} {v['flown']:>2}/{v['runs']:<3} {v['upright']:>3}/{v['flown']:<3}  "
            f"{v['ok_but_flipped']:>6}      {v['errors']:>3}     {verdicts:<24}  "
            f"{v['rate_hz_median'] or 0:7.1f} ({v['rate_hz_min'] or 0:.0f}-"
            f"{v['rate_hz_max'] or 0:.0f})   {v['max_tilt_deg_worst']:.1f}"
        )
    lines.append("holds" if results["holds"] else "DOES NOT HOLD: a flipped vehicle judged ok")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m bench.starvation", description=__doc__.split("\n")[0]
    )
    p.add_argument("--runs", type=int, default=10, help="runs per mode (default 10)")
    p.add_argument("--busy", type=int, default=12, help="busy processes (default 12)")
    p.add_argument("--cpu", type=int, default=None, help="the core (default: the last one)")
    p.add_argument("--busy-on", choices=("any", "same"), default="any")
    p.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES))
    p.add_argument("--scenario", default="paper-nominal")
    p.add_argument("--busy-limit-s", type=float, default=3600.0)
    p.add_argument(
        "--timeout-s", type=float, default=160.0, help="a run not ended by then is an error"
    )
    p.add_argument("--out", type=Path, default=RESULTS)
    args = p.parse_args(argv)
    if not hasattr(os, "sched_setaffinity"):
        print("bench.starvation: needs os.sched_setaffinity (Linux)", file=sys.stderr)
        return 2
    if args.runs < 1 or args.busy < 0:
        print("bench.starvation: --runs must be >= 1 and --busy >= 0", file=sys.stderr)
        return 2
    allowed = sorted(os.sched_getaffinity(0))
    cpu = allowed[-1] if args.cpu is None else args.cpu
    if cpu not in allowed:
        print(f"bench.starvation: cpu {cpu} is not one of {allowed}", file=sys.stderr)
        return 2
    results: dict[str, Any] = {
        "machine": machine(),
        "settings": {
            "runs": args.runs,
            "busy": args.busy,
            "cpu": cpu,
            "busy_on": args.busy_on,
            "modes": args.modes,
            "scenario": args.scenario,
            "timeout_s": args.timeout_s,
            "compiled": accel.state().active,
        },
        "load_start": os.getloadavg(),
        "runs": [],
    }
    # a starved core takes long to start a Python process: give the plant 120 s, not 30
    sitl.PLANT_START_TIMEOUT_S = 120.0
    os.sched_setaffinity(0, {cpu})  # the plant child inherits it
    busy = start_busy(args.busy, cpu if args.busy_on == "same" else None, args.busy_limit_s)
    try:
        for i in range(args.runs):
            for mode in args.modes:
                r = fly(mode, args.scenario, args.timeout_s)
                r["run"] = i
                results["runs"].append(r)
                print(
                    f"[starvation] run {i + 1}/{args.runs} {mode}: {r['verdict']}, "
                    f"tilt {r['max_tilt_deg']:.1f} deg, {r['achieved_rate_hz'] or 0:.0f} Hz, "
                    f"load {r['load_after'][0]:.2f}" + (f", {r['error']}" if r["error"] else ""),
                    file=sys.stderr,
                    flush=True,
                )
    finally:
        stop_busy(busy)
        os.sched_setaffinity(0, set(allowed))
    results["load_end"] = os.getloadavg()
    results["summary"] = {
        mode: summarise([r for r in results["runs"] if r["mode"] == mode]) for mode in args.modes
    }
    results["holds"] = all(v["ok_but_flipped"] == 0 for v in results["summary"].values())
    args.out.write_text(json.dumps(results, indent=1) + "\n", encoding="utf-8")
    print(table(results))
    print(f"results: {args.out}")
    return 0 if results["holds"] else 1


if __name__ == "__main__":
    sys.exit(main())
