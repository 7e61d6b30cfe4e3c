"""``python -m bench``: every benchmark, a table, and ``bench/results.json``.

Sections: controllers, plant, codec, lockstep, realtime, scaling (and ``logs``, the log
readers' benchmark in ``bench.bench_logs``, only with ``--with-logs``: it takes minutes;
``ardupilot``, ArduCopter SITL against mavctl's controllers in ``bench.ardupilot``, only
with ``--with-ardupilot``).
Each figure is the median of several runs with its spread. ``--quick`` shortens the
realtime runs to a few seconds and uses fewer repetitions. The targets of the loop and the
controller are checked at the end of the table.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from bench import loops, micro
from bench.common import machine

SECTIONS = ("controllers", "plant", "codec", "predictor", "lockstep", "realtime", "scaling")
RESULTS = Path(__file__).with_name("results.json")

TARGETS = {
    "lockstep_fraction_of_pingpong": 0.60,
    "in_process_realtime_factor": 50.0,
    "aqcsm_update_us": 20.0,
    "realtime_1khz_missed_pct": 0.1,
    "realtime_1khz_p99_ms": 1.0,
}


def _m(fig: dict[str, Any]) -> float:
    return float(fig["median"])


def _pm(fig: dict[str, Any], fmt: str = ".2f") -> str:
    return f"{fig['median']:{fmt}} ({fig['min']:{fmt}}-{fig['max']:{fmt}})"


def table(results: dict[str, Any]) -> str:
    lines: list[str] = []
    add = lines.append
    r = results["results"]
    hot = results.get("machine", {}).get("compiled_hot_path")
    if hot is not None:
        add(
            "hot path: "
            + ("compiled (mavctl accel)" if hot["active"] else f"sources ({hot['reason']})")
        )
    if "controllers" in r:
        add("1. controller update, µs per 3-axis update  median (min-max)")
        for name, v in r["controllers"].items():
            add(
                f"   {name:<10} update {_pm(v['update_us'])}   "
                f"+diagnostics {_pm(v['update_and_diagnostics_us'])}"
            )
    if "plant" in r:
        add("2. plant, µs per 1 ms control period (RK4 sub-steps included)")
        for name, v in r["plant"].items():
            add(f"   {name:<16} {v['substeps']} sub-step(s)  {_pm(v['period_us'])}")
    if "codec" in r:
        add("3. MAVLink per message, µs: ours encode/decode vs pymavlink encode/decode")
        for name, v in r["codec"].items():
            add(
                f"   {name:<28} {_m(v['ours_encode_us']):5.2f} / {_m(v['ours_decode_us']):5.2f}"
                f"   vs {_m(v['pymavlink_encode_us']):5.2f} / {_m(v['pymavlink_decode_us']):5.2f}"
            )
    if "predictor" in r:
        add("3b. latency compensation, µs per fresh sample (realtime only)")
        for name, v in r["predictor"].items():
            add(f"   {name:<16} {_pm(v['sample_us'])}")
    if "lockstep" in r:
        add("4. lockstep, paper-nominal 1 kHz: steps/s (RTF) vs bare UDP ping-pong round trips/s")
        for name, v in r["lockstep"].items():
            line = f"   {name:<28} RTF {_pm(v['realtime_factor'], '.1f')}"
            if "steps_per_s" in v:
                line += f"  {_pm(v['steps_per_s'], '.0f')} steps/s"
            if "pingpong_round_trips_per_s" in v:
                line += (
                    f"  ping-pong {_m(v['pingpong_round_trips_per_s']):.0f}/s"
                    f"  -> {100 * _m(v['fraction_of_pingpong']):.0f} %"
                )
            if "us_per_step" in v:
                line += f"  {_m(v['us_per_step']):.1f} µs/step"
            add(line)
    if "realtime" in r:
        add("5. realtime, plant in a child process")
        for name, v in r["realtime"].items():
            add(
                f"   {name:<7} {v['duration_s']:g} s: {v['achieved_rate_hz']:.1f} Hz achieved, "
                f"{v['missed_periods']} missed ({v['missed_fraction_pct']:.3f} %), latency ms "
                f"p50 {v['latency_ms_p50']:.3f} p99 {v['latency_ms_p99']:.3f} "
                f"max {v['latency_ms_max']:.3f}"
            )
    if "scaling" in r:
        add("6. scaling: lockstep RTF vs control rate (UDP child / in-process)")
        for name, v in r["scaling"]["rates"].items():
            add(
                f"   {name:<7} UDP {_pm(v['udp_child']['realtime_factor'], '.1f')}  "
                f"in-process {_pm(v['in_process_realtime_factor'], '.1f')}"
            )
        add("   vehicles served by one plant process (one endpoint each)")
        for name, v in r["scaling"]["vehicles"].items():
            add(
                f"   {name} vehicle(s): aggregate {_m(v['aggregate_steps_per_s']):.0f} steps/s, "
                f"slowest vehicle RTF {_m(v['slowest_vehicle_realtime_factor']):.1f}"
            )
    if results.get("targets"):
        if hot is not None and not hot["active"]:
            add(
                "targets (set for the compiled hot path, `mavctl accel build`; this run used "
                "the sources, so a MISS here says little)"
            )
        else:
            add("targets")
        for name, t in results["targets"].items():
            add(
                f"   {'MET ' if t['met'] else 'MISS'} {name}: {t['value']:.3g} "
                f"(target {t['target']})"
            )
    return "\n".join(lines)


def check_targets(r: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}

    def put(name: str, value: float, target: float, higher_is_better: bool) -> None:
        met = value >= target if higher_is_better else value < target
        op = ">=" if higher_is_better else ("<=" if name.endswith("_us") else "<")
        out[name] = {"value": value, "target": f"{op} {target:g}", "met": met}

    if "lockstep" in r:
        for name, v in r["lockstep"].items():
            if "fraction_of_pingpong" in v:
                put(
                    f"lockstep {name} / ping-pong",
                    _m(v["fraction_of_pingpong"]),
                    TARGETS["lockstep_fraction_of_pingpong"],
                    True,
                )
        put(
            "in-process RTF at 1 kHz",
            _m(r["lockstep"]["in-process"]["realtime_factor"]),
            TARGETS["in_process_realtime_factor"],
            True,
        )
    if "controllers" in r:
        value = _m(r["controllers"]["aqcsm"]["update_us"])
        out["aqcsm update µs"] = {
            "value": value,
            "target": f"<= {TARGETS['aqcsm_update_us']:g}",
            "met": value <= TARGETS["aqcsm_update_us"],
        }
    if "realtime" in r:
        v = r["realtime"]["1000Hz"]
        put(
            "realtime 1 kHz missed periods %",
            v["missed_fraction_pct"],
            TARGETS["realtime_1khz_missed_pct"],
            False,
        )
        put(
            "realtime 1 kHz p99 latency ms",
            v["latency_ms_p99"],
            TARGETS["realtime_1khz_p99_ms"],
            False,
        )
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench", description=__doc__)
    p.add_argument("--quick", action="store_true", help="realtime runs of 3 s, fewer repeats")
    p.add_argument("--runs", type=int, default=None, help="repeats per figure (default 5; 3 quick)")
    p.add_argument("--realtime-s", type=float, default=None, help="realtime run length (30; 3)")
    p.add_argument(
        "--only",
        nargs="+",
        choices=SECTIONS,
        default=None,
        metavar="SECTION",
        help=f"run only these sections: {', '.join(SECTIONS)}",
    )
    p.add_argument("--with-logs", action="store_true", help="also run bench.bench_logs")
    p.add_argument(
        "--with-ardupilot",
        action="store_true",
        help="also run bench.ardupilot (ArduCopter SITL from ../shared/ardupilot; minutes)",
    )
    p.add_argument("--out", type=Path, default=RESULTS, help=f"default {RESULTS}")
    p.add_argument(
        "--table", type=Path, default=None, help="only print the table of a results file"
    )
    args = p.parse_args(argv)
    if args.table is not None:
        print(table(json.loads(args.table.read_text(encoding="utf-8"))))
        return 0
    runs = args.runs or (3 if args.quick else 5)
    realtime_s = args.realtime_s or (3.0 if args.quick else 30.0)
    sections = args.only or list(SECTIONS)
    started = time.time()
    results: dict[str, Any] = {
        "machine": machine(),
        "started_unix_s": started,
        "settings": {"runs": runs, "realtime_s": realtime_s, "quick": args.quick},
        "results": {},
    }
    jobs = {
        "controllers": lambda: micro.controllers(runs),
        "plant": lambda: micro.plant(runs),
        "codec": lambda: micro.codec_costs(runs),
        "predictor": lambda: micro.predictor(runs),
        "lockstep": lambda: loops.lockstep(runs),
        "realtime": lambda: loops.realtime(realtime_s),
        "scaling": lambda: loops.scaling(max(1, runs - 2)),
    }
    for name in sections:
        t0 = time.perf_counter()
        print(f"[bench] {name} ...", file=sys.stderr, flush=True)
        results["results"][name] = jobs[name]()
        print(f"[bench] {name} done in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    if args.with_logs:
        logs_out = args.out.with_name("results_logs.json")
        subprocess.run(
            [sys.executable, "-m", "bench.bench_logs", "--out", str(logs_out)], check=False
        )
        results["logs"] = {"see": logs_out.name}
    if args.with_ardupilot:
        ardu_out = args.out.with_name("results_ardupilot.json")
        ardu_cmd = [sys.executable, "-m", "bench.ardupilot", "--out", str(ardu_out)]
        subprocess.run(ardu_cmd + (["--quick"] if args.quick else []), check=False)
        results["ardupilot"] = {"see": ardu_out.name}
    results["targets"] = check_targets(results["results"])
    results["elapsed_s"] = time.time() - started
    args.out.write_text(json.dumps(results, indent=1) + "\n", encoding="utf-8")
    print(table(results))
    print(f"results: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
