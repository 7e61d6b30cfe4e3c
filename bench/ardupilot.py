"""ArduCopter SITL: the same steps flown by ArduCopter's own attitude controller and by
each mavctl controller (``python -m bench.ardupilot``, or ``python -m bench --with-ardupilot``).

One ArduCopter V4.7.0-dev SITL (../shared/ardupilot, real time, TCP) for the whole
benchmark. The first flight takes off; every flight then sets GUIDED_NOGPS, waits until
the vehicle holds level, hands over and flies one step relative to the hand-over attitude
(``ardupilot-roll``: roll +10 deg; ``ardupilot-yaw``: yaw +30 deg), and ends in a
holding mode. The yardstick (``vehicle-attitude``) sends the reference as a quaternion
SET_ATTITUDE_TARGET; the mavctl controllers send body rates through ``attitude-target``,
at the stream rate ArduCopter grants (200 Hz). A controller may also be named by a study
label (mavctl/study/paper.py), e.g. ``aqcsm[tuned]`` or ``pid[tuned]``: the controller with
the options of that row, for ``[tuned]`` those ``mavctl tune`` found on its training
scenarios (mavctl/study/tuned.json; the same flight budget for every controller, none of
them these steps), flown with ``--option KEY=VALUE``. Flights alternate controllers within each
repetition, so a drift of the machine's speed touches all of them alike.

Per flight: rise, settle (2 % band), overshoot, residual (mean |error| over the last
0.5 s: the run's steady-state error), the judge's verdict, and what the round trip costs:
the control period against ArduCopter's 400 Hz loop, and the sample age at the moment a
command acts as the latency compensation measured it (``horizon_ms_mean``). Medians over
the repetitions go to the table and ``bench/results_ardupilot.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from bench.common import machine
from mavctl.run.arducopter import ArduCopterSitl, available, sitl_dir

SITL_DIR = sitl_dir()
RESULTS = Path(__file__).with_name("results_ardupilot.json")
LIMITS_RESULTS = Path(__file__).with_name("results_ardupilot_limits.json")
# What limits a controller through body rates (--limits): the same steps at the stream
# rates ArduCopter's 400 Hz loop divides evenly, and at 200 Hz with a one-way delay added
# to every command (mavctl's --delay-ms; the latency compensation sees it as command delay)
LIMITS_VARIANTS: dict[str, tuple[str, ...]] = {
    "50Hz": ("--rate-hz", "50"),
    "100Hz": ("--rate-hz", "100"),
    "200Hz": ("--rate-hz", "200"),
    "200Hz+10ms": ("--rate-hz", "200", "--delay-ms", "10"),
    "200Hz+20ms": ("--rate-hz", "200", "--delay-ms", "20"),
}
YARDSTICK = "vehicle-attitude"
CONTROLLERS = (
    YARDSTICK,
    "aqcsm",
    "aqcsm-integral",
    "aqcsm-tde",
    "aqcsm-direct",
    "smc",
    "smc-bl",
    "pid",
)
QUICK_CONTROLLERS = (YARDSTICK, "aqcsm", "pid")
STEPS = {"roll": "ardupilot-roll", "yaw": "ardupilot-yaw"}
KEYS = ("rise_time_s", "settling_time_s", "overshoot_pct", "steady_state_error_deg")
GOAL_FACTOR = 1.5  # AQCSM within 1.5x the yardstick's settling and residual


def controller_args(label: str) -> tuple[str, tuple[str, ...]]:
    """The registry controller and the ``mavctl run`` options a cell's label flies with:
    a bare controller name as it is; a study label (``aqcsm[tuned]``) as its study row
    sets it (``--option KEY=VALUE`` per option)."""
    if "[" not in label:
        return label, ()
    from mavctl.study.paper import ENTRY_BY_LABEL

    entry = ENTRY_BY_LABEL.get(label)
    if entry is None:
        known = ", ".join(k for k in ENTRY_BY_LABEL if "[" in k)
        raise ValueError(f"unknown controller label {label!r} (known: {known})")
    if entry.printed_sign:
        raise ValueError(f"{label}: the printed sign is not a `mavctl run` option")
    extra: list[str] = []
    for key, value in entry.options.items():
        text = json.dumps(list(value)) if isinstance(value, (list, tuple)) else repr(value)
        extra += ["--option", f"{key}={text}"]
    return entry.controller, tuple(extra)


def _fly(
    port: int, controller: str, scenario: str, out: Path, extra: tuple[str, ...] = ()
) -> dict[str, Any]:
    cmd = [
        sys.executable,
        "-c",
        "import sys; from mavctl.cli import main; sys.exit(main())",
        "run",
        "--connect",
        f"tcp:127.0.0.1:{port}",
        "--scenario",
        scenario,
        "--timeout",
        "60",
        "--prearm-timeout",
        "120",
        "--no-record",
        "--allow-failed",
        "--out",
        str(out),
    ]
    name, options = controller_args("aqcsm" if controller == YARDSTICK else controller)
    cmd += ["--controller", name, *options]
    cmd += extra if "--rate-hz" in extra else ("--rate-hz", "200", *extra)
    if controller == YARDSTICK:
        cmd.append("--vehicle-attitude")
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=240, check=False)
    row: dict[str, Any] = {"exit": proc.returncode}
    out.mkdir(parents=True, exist_ok=True)
    (out / "stderr.txt").write_text(proc.stderr, encoding="utf-8")
    path = out / "metrics.json"
    if not path.exists():
        row["error"] = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        return row
    record = json.loads(path.read_text())
    axis = "roll" if scenario.endswith("roll") else "yaw"
    m = record["axes"][axis]
    row.update({k: m.get(k) for k in KEYS})
    row["verdict"] = record["judgement"]["verdict"]
    row["granted_rate_hz"] = record["procedure"]["granted_rate_hz"]
    lc = record["link"].get("latency_compensation") or {}
    row["horizon_ms_mean"] = lc.get("horizon_ms_mean")
    row["command_delay_ms"] = lc.get("command_delay_ms")
    row["bridge_latency_ms_p50"] = record["loop"]["latency_ms_p50"]
    row["bridge_latency_ms_p99"] = record["loop"]["latency_ms_p99"]
    return row


def _median(values: list[Any]) -> float | None:
    vals = [float(v) for v in values if v is not None]
    return statistics.median(vals) if vals else None


def run(
    reps: int,
    controllers: tuple[str, ...],
    variants: dict[str, tuple[str, ...]] | None = None,
    axes: tuple[str, ...] = tuple(STEPS),
) -> dict[str, Any]:
    """Every (axis, controller, variant) flown once per repetition, in turn. A variant is
    a label and the extra ``mavctl run`` arguments it flies with (default: none, 200 Hz);
    its cells are named ``controller @label``."""
    variants = variants or {"": ()}
    if not available(SITL_DIR):
        return {"skipped": f"ArduCopter SITL not found in {SITL_DIR}"}
    work = Path(tempfile.mkdtemp(prefix="bench-ardupilot-"))
    sitl = ArduCopterSitl(work, home=SITL_DIR)
    port = sitl.tcp_port
    flights: list[dict[str, Any]] = []
    t0 = time.perf_counter()

    def label(controller: str, variant: str) -> str:
        return f"{controller} @{variant}" if variant else controller

    with sitl:
        for rep in range(reps):
            for axis in axes:
                scenario = STEPS[axis]
                for variant, extra in variants.items():
                    for controller in controllers:
                        name = label(controller, variant).replace(" @", "-").replace(" ", "")
                        out = work / f"{rep}-{axis}-{name}"
                        row = _fly(port, controller, scenario, out, extra)
                        row.update(rep=rep, axis=axis, controller=controller, variant=variant)
                        flights.append(row)
                        print(
                            f"[ardupilot] {rep} {axis:<4} {label(controller, variant):<24} "
                            + ", ".join(
                                f"{k}={row.get(k)}" for k in (*KEYS, "verdict", "horizon_ms_mean")
                            )
                            + f" load {os.getloadavg()[0]:.1f}",
                            file=sys.stderr,
                            flush=True,
                        )
    summary: dict[str, dict[str, Any]] = {}
    for axis in axes:
        for variant in variants:
            for controller in controllers:
                rows = [
                    f
                    for f in flights
                    if f["axis"] == axis
                    and f["controller"] == controller
                    and f["variant"] == variant
                ]
                cell: dict[str, Any] = {k: _median([r.get(k) for r in rows]) for k in KEYS}
                cell["verdicts"] = [r.get("verdict", "error") for r in rows]
                cell["residuals"] = [r.get("steady_state_error_deg") for r in rows]
                cell["horizon_ms_mean"] = _median([r.get("horizon_ms_mean") for r in rows])
                summary.setdefault(axis, {})[label(controller, variant)] = cell
    return {
        "flights": flights,
        "summary": summary,
        "goal": goal(summary),
        "reps": reps,
        "variants": {k: list(v) for k, v in variants.items()},
        "elapsed_s": time.perf_counter() - t0,
    }


def goal(summary: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """AQCSM's settling and residual over the yardstick's, per axis; met when <= 1.5.
    ``aqcsm`` under ``out[axis]``; every other AQCSM cell (``aqcsm[tuned]``, ``aqcsm @V``)
    under ``out[axis]["cells"][label]``."""
    out: dict[str, Any] = {}
    for axis, cells in summary.items():
        ref = cells.get(YARDSTICK)
        if ref is None:
            continue
        per: dict[str, Any] = {}
        for label, ours in cells.items():
            if label.split(" @")[0].split("[")[0] != "aqcsm":
                continue
            ratios: dict[str, float | None] = {}
            for key in ("settling_time_s", "steady_state_error_deg"):
                a, b = ours.get(key), ref.get(key)
                ratios[key] = None if a is None or b is None or b <= 0 else a / b
            met = all(r is not None and r <= GOAL_FACTOR for r in ratios.values())
            per[label] = {"ratios": ratios, "met": met}
        if not per:
            continue
        out[axis] = dict(per.get("aqcsm", {})) | {"cells": per}
    return out


def table(result: dict[str, Any]) -> str:
    if "skipped" in result:
        return f"ardupilot: skipped: {result['skipped']}"
    lines = [
        "step  controller                rise s  settle s  overshoot %  residual deg  verdicts     "
        "sample age ms"
    ]

    def f(v: Any, d: int) -> str:
        return "-" if v is None else f"{v:.{d}f}"

    for axis, cells in result["summary"].items():
        for controller, c in cells.items():
            lines.append(
                f"{axis:<5} {controller:<24} {f(c['rise_time_s'], 3):>7} "
                f"{f(c['settling_time_s'], 3):>9} {f(c['overshoot_pct'], 1):>12} "
                f"{f(c['steady_state_error_deg'], 3):>13}  {','.join(c['verdicts']):<12} "
                f"{f(c['horizon_ms_mean'], 1):>6}"
            )
    for axis, g in result["goal"].items():
        for label, c in g.get("cells", {}).items():
            r = c["ratios"]
            lines.append(
                f"goal {axis}: {label}/ArduCopter settling {f(r['settling_time_s'], 2)}x, "
                f"residual {f(r['steady_state_error_deg'], 2)}x (goal <= {GOAL_FACTOR}x): "
                + ("met" if c["met"] else "NOT met")
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.ardupilot", description=__doc__)
    p.add_argument("--reps", type=int, default=3, help="repetitions (default 3; quick 1)")
    p.add_argument("--quick", action="store_true", help="1 repetition; ArduCopter, aqcsm, pid")
    p.add_argument(
        "--limits",
        action="store_true",
        help="what limits the body-rate path: ArduCopter and aqcsm at 50/100/200 Hz and at "
        f"200 Hz with 10 and 20 ms added command delay (default --out {LIMITS_RESULTS.name})",
    )
    p.add_argument(
        "--controllers",
        help="comma-separated subset (default: all, or the mode's); a study label flies "
        "that row's options, e.g. aqcsm[tuned],pid[tuned] (as tuned by mavctl tune)",
    )
    p.add_argument("--axes", default="roll,yaw", help="comma-separated: roll, yaw")
    p.add_argument(
        "--variant",
        action="append",
        default=[],
        metavar="LABEL=ARGS",
        help="fly also with these extra `mavctl run` arguments (space-separated), cells "
        "named 'controller @LABEL' (repeatable)",
    )
    p.add_argument(
        "--with",
        dest="with_args",
        default="",
        metavar="ARGS",
        help="extra `mavctl run` arguments (space-separated) for every flight, e.g. "
        "'--delay-bound off'",
    )
    p.add_argument("--out", type=Path, help=f"default {RESULTS}")
    args = p.parse_args(argv)
    reps = 1 if args.quick else args.reps
    controllers: tuple[str, ...] = QUICK_CONTROLLERS if args.quick else CONTROLLERS
    variants: dict[str, tuple[str, ...]] = {"": ()}
    if args.limits:
        controllers, variants = (YARDSTICK, "aqcsm"), dict(LIMITS_VARIANTS)
    for v in args.variant:
        name, _, extra = v.partition("=")
        variants[name] = tuple(extra.split())
    if args.with_args:
        extra = tuple(args.with_args.split())
        variants = {k: (*v, *extra) for k, v in variants.items()}
    if args.controllers:
        controllers = tuple(c.strip() for c in args.controllers.split(",") if c.strip())
        for c in controllers:
            if c != YARDSTICK:
                try:
                    controller_args(c)
                except ValueError as exc:
                    p.error(str(exc))
    axes = tuple(a.strip() for a in args.axes.split(",") if a.strip())
    out = args.out or (LIMITS_RESULTS if args.limits else RESULTS)
    started = time.time()
    result: dict[str, Any] = {
        "machine": machine(),
        "result": run(reps, controllers, variants, axes),
    }
    result["machine"]["load_after"] = os.getloadavg()
    result["elapsed_s"] = time.time() - started
    out.write_text(json.dumps(result, indent=1) + "\n", encoding="utf-8")
    print(table(result["result"]))
    print(f"results: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
