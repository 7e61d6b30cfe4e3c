"""``python -m bench``: every benchmark, a table, and ``bench/results.json``.

Sections: controllers, plant, codec, predictor, lockstep, realtime, scaling, batch (the
batched engine: throughput against batch size, memory, scalar against batched), campaign
(paper-robustness 1,000 x 3 on 2 workers) and sitl_speedup (ArduCopter SITL's top
speed-up from ../shared/ardupilot, the same run's yardstick; skipped when absent). Only on
request: ``logs`` (``--with-logs``, the log readers' benchmark in ``bench.bench_logs``,
minutes), ``ardupilot`` (``--with-ardupilot``, ArduCopter SITL against mavctl's controllers
in ``bench.ardupilot``) and ``starvation`` (``--with-starvation``, the realtime loop on one
core among busy processes, ``bench.starvation``: a quarter of an hour, loads the machine).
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

from bench import batch, loops, micro, sitl_speedup
from bench.common import machine

SECTIONS = (
    "controllers",
    "plant",
    "codec",
    "predictor",
    "lockstep",
    "realtime",
    "scaling",
    "batch",
    "campaign",
    "sitl_speedup",
)
RESULTS = Path(__file__).with_name("results.json")

TARGETS = {
    "lockstep_fraction_of_pingpong": 0.60,
    # in-process lockstep at 1 kHz: compiled (mavctl accel), and from sources
    "in_process_realtime_factor": 60.0,
    "in_process_realtime_factor_sources": 20.0,
    "campaign_wall_s": 30.0,  # paper-robustness 1,000 x 3 on 2 workers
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
            if "cpu_fraction_of_pingpong" in v:
                cpu, ping = v["cpu_us_per_step"], v["pingpong_cpu_us_per_round_trip"]
                add(
                    f"   {'':<28} CPU µs per step bridge {_m(cpu['bridge']):.1f} + plant "
                    f"{_m(cpu['plant']):.1f}, per round trip {_m(ping['pinger']):.1f} + "
                    f"{_m(ping['echo']):.1f}  -> {100 * _m(v['cpu_fraction_of_pingpong']):.0f} %"
                )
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
    if "batch" in r:
        b = r["batch"]
        th = b["throughput"]
        add(
            f"7. batched engine, vehicle-steps/s on one core vs batch size "
            f"({th['flight_s']:g}-s flights; stepping / with metrics)"
        )
        for ctl, curve in th["controllers"].items():
            cells = "  ".join(
                f"{n}: {_m(v['vehicle_steps_per_s']):.0f}"
                f"/{_m(v['vehicle_steps_per_s_with_metrics']):.0f}"
                for n, v in curve.items()
            )
            add(f"   {ctl:<6} {cells}")
        mem = b["memory"]
        for k, v in mem.items():
            if isinstance(v, dict):
                add(
                    f"   memory, {mem['vehicles']} vehicles, {k} flight: "
                    f"{v['peak_bytes_per_vehicle'] / 1024:.0f} KiB peak per vehicle "
                    f"({v['trace_bytes_per_vehicle_sample']:.0f} B of trace per sample)"
                )
        for ctl, v in b["scalar_vs_batched"].items():
            src = v["scalar_sources"].get("steps_per_s") if v["scalar_sources"] else None
            comp = v["scalar_compiled"]["steps_per_s"] if v["scalar_compiled"] else None
            add(
                f"   {ctl:<6} 5-s flight, vehicle-steps/s: batch of 1000 "
                f"{v['batched_1000_with_metrics_vehicle_steps_per_s']:.0f} (metrics included); "
                f"scalar sources {_m(src) if src else float('nan'):.0f}, "
                f"compiled {_m(comp) if comp else float('nan'):.0f}"
            )
    if "campaign" in r:
        c = r["campaign"]
        bt, sc = c["batched"], c["scalar"]
        add(
            f"8. campaign {c['spec']} {c['samples']} x 3 on {c['workers']} workers: batched "
            f"{bt['wall_s']:.1f} s ({bt['batched_runs']}/{bt['runs']} runs in the batch); "
            f"message path projected {sc['projected_wall_s'] or float('nan'):.0f} s "
            f"(from {sc['samples']} samples)"
        )
    if "sitl_speedup" in r:
        a = r["sitl_speedup"]
        if "speedup" in a:
            add(
                f"9. ArduCopter SITL (same run): {a['speedup']:.1f}x real time "
                f"(SITL_SPEEDUP={a['requested_speedup']:g}, {a['simulated_s']:.0f} s in "
                f"{a['window_wall_s']:.1f} s)"
            )
        else:
            add(f"9. ArduCopter SITL: {a.get('skipped') or a.get('error')}")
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
        compiled = bool(r.get("_compiled"))
        put(
            "in-process RTF at 1 kHz" + (" (compiled)" if compiled else " (sources)"),
            _m(r["lockstep"]["in-process"]["realtime_factor"]),
            TARGETS[
                "in_process_realtime_factor" if compiled else "in_process_realtime_factor_sources"
            ],
            True,
        )
        a = r.get("sitl_speedup", {})
        if "speedup" in a:
            put(
                "in-process RTF / ArduCopter SITL (same run)",
                _m(r["lockstep"]["in-process"]["realtime_factor"]) / a["speedup"],
                1.0,
                True,
            )
    if "campaign" in r and r["campaign"]["samples"] == 1000:
        put(
            "paper-robustness 1000 x 3 wall s (2 workers)",
            r["campaign"]["batched"]["wall_s"],
            TARGETS["campaign_wall_s"],
            False,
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
        "--campaign-samples",
        type=int,
        default=None,
        help="samples of the campaign section (default: the spec's 1,000)",
    )
    p.add_argument(
        "--with-ardupilot",
        action="store_true",
        help="also run bench.ardupilot (ArduCopter SITL from ../shared/ardupilot; minutes)",
    )
    p.add_argument(
        "--with-starvation", action="store_true", help="also run bench.starvation (10 runs)"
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
        "batch": lambda: batch.batch(max(1, runs - 2)),
        "campaign": lambda: batch.campaign(args.campaign_samples),
        "sitl_speedup": lambda: sitl_speedup.speedup(),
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
    if args.with_starvation:
        starvation_out = args.out.with_name("results_starvation.json")
        runs_arg = ["--runs", "3"] if args.quick else []
        done = subprocess.run(
            [sys.executable, "-m", "bench.starvation", "--out", str(starvation_out), *runs_arg],
            check=False,
        )
        results["starvation"] = {"see": starvation_out.name, "holds": done.returncode == 0}
    hot = results["machine"].get("compiled_hot_path") or {}
    results["targets"] = check_targets({**results["results"], "_compiled": hot.get("active")})
    results["elapsed_s"] = time.time() - started
    args.out.write_text(json.dumps(results, indent=1) + "\n", encoding="utf-8")
    print(table(results))
    print(f"results: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
