"""The realtime closed loop through a faulty link over real UDP, several seeds.

    python -m bench.link_udp                      # 10 seeds of 10 % loss, 5 ms jitter, 1 % dup
    python -m bench.link_udp --seeds 5 --loss 0 0.05 0.1 0.15 --clean
    python -m bench.link_udp --out FILE.json      # default bench/results_link_udp.json

paper-nominal, AQCSM, realtime 1 kHz, the plant a child process on 127.0.0.1
(``mavctl.run.sitl.run_sitl``), the same faults in both directions, seeded with
``--link-seed`` = the seed (the bridge injects on its commands, the plant on its
telemetry). "settles" is docs/link.md's criterion: every axis inside the 2 % band within
2.5 s of its step. Per run: the settling times, control steps, samples the bridge
skipped (older than one it had used, or duplicates), periods with no sample, the stale
setpoints the plant refused, the periods whose telemetry the plant sent a period or more
late (after a stall), and how late the injected copies left against the deadlines drawn
for them on each side. "stalls" counts the runs in which the plant fell more than 50
periods behind (both processes stopped for 50 ms or more: the machine, not the link).

Wall-clock runs on a shared machine: each run records the CPU time the rest of the machine
used while it flew (``background_cpus``, from /proc/stat minus this process and the plant),
and ``--idle-below C`` waits (up to a minute) for the rest of the machine to use less than
C CPUs before each run.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import re
import resource
import statistics
import sys
import time
from pathlib import Path
from typing import Any

from bench.common import machine
from mavctl.flags import FAULT_FLAGS
from mavctl.link.faults import TO_VEHICLE, link_faults_from_table
from mavctl.run.runner import RunSpec, make_session, run_metrics
from mavctl.run.sitl import run_sitl
from mavctl.study.paper import SETTLE_TARGET_S
from sitl_plant.scenario import load_scenario

RESULTS = Path(__file__).with_name("results_link_udp.json")
AXES = ("roll", "pitch", "yaw")
SCENARIO = "paper-nominal"

_STALE = re.compile(r"(\d+) stale, (\d+) future")
_LATE = re.compile(r"(\d+) periods sent late \(caught up\), (\d+) skipped")
_DELIVERED = re.compile(
    r"delivered (\d+) copies, late mean ([\d.]+) ms, max ([\d.]+) ms, (\d+) over 1 ms"
)


def settles(times: dict[str, float | None]) -> bool:
    return all(t is not None and t <= SETTLE_TARGET_S for t in times.values())


def plant_summary(stderr: str) -> dict[str, Any]:
    """The numbers of the plant's exit summary (None where it does not print them)."""
    out: dict[str, Any] = {
        "stale_commands": None,
        "future_commands": None,
        "late_periods": None,
        "skipped_periods": None,
        "delivery": None,
    }
    if m := _STALE.search(stderr):
        out["stale_commands"], out["future_commands"] = int(m[1]), int(m[2])
    if m := _LATE.search(stderr):
        out["late_periods"], out["skipped_periods"] = int(m[1]), int(m[2])
    if m := _DELIVERED.search(stderr):
        out["delivery"] = {
            "sent": int(m[1]),
            "late_mean_ms": float(m[2]),
            "late_max_ms": float(m[3]),
            "late_over_1ms": int(m[4]),
        }
    return out


_FLAG_OF = {name: flag for flag, name in FAULT_FLAGS.items()}


def flags(faults: dict[str, float], seed: int) -> list[str]:
    """The ``sitl-plant`` flags that inject ``faults`` on the plant's side."""
    out = ["--link-seed", str(seed)]
    for key, value in faults.items():
        out += [_FLAG_OF[key], repr(value)]
    return out


def _busy_s() -> float | None:
    """CPU seconds the whole machine has been busy (Linux /proc/stat), or None."""
    try:
        with open("/proc/stat", encoding="ascii") as fh:
            fields = [int(v) for v in fh.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)
    return (sum(fields[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def _ours_s() -> float:
    """CPU seconds of this process and its waited-for children (the plants)."""
    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def background_cpus(seconds: float = 1.0) -> float | None:
    """CPUs the rest of the machine uses now (measured over ``seconds``)."""
    b0, o0, t0 = _busy_s(), _ours_s(), time.perf_counter()
    time.sleep(seconds)
    b1, o1, t1 = _busy_s(), _ours_s(), time.perf_counter()
    if b0 is None or b1 is None:
        return None
    return max(0.0, (b1 - b0) - (o1 - o0)) / (t1 - t0)


def wait_until_idle(limit_cpus: float, max_wait_s: float = 60.0) -> float | None:
    """Wait until the rest of the machine uses less than ``limit_cpus``; the last reading."""
    deadline = time.perf_counter() + max_wait_s
    while True:
        bg = background_cpus()
        if bg is None or bg < limit_cpus or time.perf_counter() > deadline:
            return bg
        print(f"  waiting: the rest of the machine uses {bg:.2f} CPUs", file=sys.stderr)


def run_one(faults: dict[str, float], seed: int, compensation: str = "auto") -> dict[str, Any]:
    """One realtime run over UDP with ``faults`` in both directions."""
    spec = RunSpec(load_scenario(SCENARIO), timing="realtime", latency_compensation=compensation)
    session = make_session(spec)
    link = link_faults_from_table({**faults, "seed": seed}, "faults")
    injector = link.injector(TO_VEHICLE) if link.to_vehicle.active else None
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    busy0, ours0, t0 = _busy_s(), _ours_s(), time.perf_counter()
    result = asyncio.run(
        run_sitl(spec, session=session, plant_args=flags(faults, seed), faults=injector)
    )
    busy1, ours1, t1 = _busy_s(), _ours_s(), time.perf_counter()
    background = None
    if busy0 is not None and busy1 is not None:
        background = max(0.0, (busy1 - busy0) - (ours1 - ours0)) / (t1 - t0)
    m = run_metrics(spec, session, result.wall_s)
    times = {a: m["axes"][a]["settling_time_s"] if a in m["axes"] else None for a in AXES}
    st = session.stats
    delivery = injector.delivery if injector is not None else None
    return {
        "seed": seed,
        "faults": faults,
        "settling_s": times,
        "settles": settles(times),
        "steps": m["steps"],
        "samples_skipped": st.stale_samples_skipped,
        "missed_periods": st.missed_periods,
        "commands_resent": st.commands_resent,
        "stale_events": st.stale_events,
        "latency_ms_p99": m["loop"]["latency_ms_p99"],
        "latency_compensation": m["link"].get("latency_compensation"),
        "bridge_delivery": delivery.as_dict() if delivery is not None and delivery.sent else None,
        "plant": plant_summary(result.plant_stderr),
        "load_average_1min": load,
        "background_cpus": background,
        "our_cpus": (ours1 - ours0) / (t1 - t0),
        "run_s": t1 - t0,
    }


def _median(values: list[float]) -> float | None:
    return statistics.median(values) if values else None


def summarise(runs: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {"runs": len(runs), "settled": sum(r["settles"] for r in runs)}
    for a in AXES:
        vals = [r["settling_s"][a] for r in runs]
        known = [v for v in vals if v is not None]
        out[a] = {
            "median_s": _median(known),
            "worst_s": None if None in vals or not vals else max(known),
            "never_settled": len(vals) - len(known),
        }
    for key in ("steps", "samples_skipped", "missed_periods"):
        out[f"{key}_median"] = _median([r[key] for r in runs])
    stale = [r["plant"]["stale_commands"] for r in runs if r["plant"]["stale_commands"] is not None]
    out["stale_commands_median"] = _median(stale)
    late = [r["plant"]["late_periods"] for r in runs]
    out["late_periods_median"] = _median([p for p in late if p is not None])
    # a stall of both processes longer than MAX_LAG_PERIODS periods (the plant skipped ahead)
    stalled = [r for r in runs if (r["plant"]["skipped_periods"] or 0) > 0]
    out["stalled_runs"] = len(stalled)
    out["stalled_runs_settled"] = sum(r["settles"] for r in stalled)
    for side, found in (
        ("bridge", [r["bridge_delivery"] for r in runs]),
        ("plant", [r["plant"]["delivery"] for r in runs]),
    ):
        d = [x for x in found if x is not None]
        out[f"{side}_late_mean_ms"] = _median([x["late_mean_ms"] for x in d])
        out[f"{side}_late_max_ms"] = max((x["late_max_ms"] for x in d), default=None)
    bg = [r["background_cpus"] for r in runs if r["background_cpus"] is not None]
    out["background_cpus_median"] = _median(bg)
    out["background_cpus_max"] = max(bg, default=None)
    return out


def largest_settling_loss(summary: dict[str, dict[str, Any]]) -> float | None:
    """The largest loss at which every seed settled, every smaller loss tried too."""
    best = None
    for loss in sorted(summary, key=float):
        row = summary[loss]
        if row["settled"] != row["runs"]:
            break
        best = float(loss)
    return best


def _f(x: float | None, fmt: str = ".2f") -> str:
    return "-" if x is None else f"{x:{fmt}}"


def table(results: dict[str, Any]) -> str:
    lines = [
        f"{SCENARIO}, AQCSM, realtime 1 kHz over UDP; {results['case']}",
        "case              settled  roll med/worst s  pitch med/worst s  yaw med/worst s"
        "  steps  skipped  stale    late  late ms bridge/plant  stalls  background CPUs",
    ]
    for name, s in results["summary"].items():
        axes = "  ".join(
            f"{_f(s[a]['median_s']):>5}/{_f(s[a]['worst_s']):<5}".ljust(17) for a in AXES
        )
        lines.append(
            f"{name:<17} {s['settled']:>2}/{s['runs']:<2}    {axes}"
            f"{_f(s['steps_median'], '.0f'):>6} {_f(s['samples_skipped_median'], '.0f'):>8}"
            f" {_f(s['stale_commands_median'], '.0f'):>6} "
            f"{_f(s['late_periods_median'], '.0f'):>6}  "
            f"{_f(s['bridge_late_mean_ms'], '.3f')}/{_f(s['plant_late_mean_ms'], '.3f')}"
            f"         {s['stalled_runs']:>2}     {_f(s['background_cpus_median'])}"
        )
    if "largest_settling_loss" in results:
        best = results["largest_settling_loss"]
        lines.append(
            "largest loss at which every seed settles: "
            + ("none of those tried" if best is None else f"{best:g}")
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.link_udp", description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, default=10, help="seeds per case (default 10)")
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument(
        "--loss", type=float, nargs="+", default=[0.1], help="losses to fly (default 0.1)"
    )
    p.add_argument("--jitter-ms", type=float, default=5.0)
    p.add_argument("--duplicate", type=float, default=0.01)
    p.add_argument("--clean", action="store_true", help="also fly the fault-free realtime run")
    p.add_argument(
        "--latency-compensation",
        choices=("auto", "off"),
        default="auto",
        help="the bridge's latency compensation (default auto: on, as `mavctl sitl --timing "
        "realtime` flies); off: act on each sample as it arrives",
    )
    p.add_argument("--out", type=Path, default=RESULTS)
    p.add_argument(
        "--idle-below",
        type=float,
        default=None,
        metavar="CPUS",
        help="before each run, wait (up to 60 s) until the rest of the machine uses less",
    )
    args = p.parse_args(argv)
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    cases: dict[str, dict[str, float]] = {}
    if args.clean:
        cases["clean"] = {}
    for loss in args.loss:
        faults = {"loss": loss, "jitter_ms": args.jitter_ms, "duplicate": args.duplicate}
        cases[f"loss {loss:g}"] = {k: v for k, v in faults.items() if v}
    results: dict[str, Any] = {
        "machine": machine(),
        "case": (
            f"loss as listed + {args.jitter_ms:g} ms jitter + {args.duplicate:g} duplication, "
            f"both ways, seeds {seeds.start}-{seeds.stop - 1}, latency compensation "
            f"{'on' if args.latency_compensation == 'auto' else 'off'}"
        ),
        "latency_compensation": args.latency_compensation,
        "runs": {},
        "summary": {},
    }
    for name, faults in cases.items():
        runs = []
        for seed in seeds:
            if args.idle_below is not None:
                wait_until_idle(args.idle_below)
            r = run_one(faults, seed, args.latency_compensation)
            runs.append(r)
            s = r["settling_s"]
            print(
                f"{name} seed {seed}: "
                + " ".join(f"{a} {_f(s[a])}" for a in AXES)
                + f"  steps {r['steps']} skipped {r['samples_skipped']} "
                f"stale {r['plant']['stale_commands']} "
                f"background {_f(r['background_cpus'])} CPUs",
                file=sys.stderr,
                flush=True,
            )
        results["runs"][name] = runs
        results["summary"][name] = summarise(runs)
    by_loss = {
        str(f.get("loss", 0.0)): results["summary"][name]
        for name, f in cases.items()
        if name != "clean"
    }
    if len(by_loss) > 1:
        results["largest_settling_loss"] = largest_settling_loss(by_loss)
    args.out.write_text(json.dumps(results, indent=1) + "\n")
    print(table(results))
    print(f"results: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
