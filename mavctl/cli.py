"""``mavctl``: fly a robust attitude controller against a vehicle over MAVLink.

Subcommands:
  sitl         the paper's scenario closed over UDP against the bundled plant (main job)
  run          the bridge against any MAVLink vehicle (HOST:PORT)
  log          read flight logs: info, manoeuvres, export
  controllers  list the controllers
  scenarios    list the bundled scenarios
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

from mavctl import __version__
from mavctl.bridge import BridgeError, run_bridge
from mavctl.control.registry import REGISTRY
from mavctl.link.session import OUTPUTS
from mavctl.runner import RunSpec, format_table, make_session, run_metrics
from mavctl.sitl import default_timeout_s, run_sitl
from sitl_plant.scenario import ScenarioError, bundled_scenarios, load_scenario

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


class CliError(Exception):
    """A user-facing failure: printed as one line, exit code 2."""


def _address(text: str) -> tuple[str, int]:
    from sitl_plant.cli import parse_address

    return parse_address(text)


def _option(text: str) -> tuple[str, Any]:
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    parsed: Any
    try:
        parsed = json.loads(value)
    except json.JSONDecodeError:
        parsed = value
    return key, parsed


def _add_run_options(p: argparse.ArgumentParser, *, sitl: bool) -> None:
    p.add_argument(
        "--scenario",
        default="paper-nominal",
        help="bundled scenario name or a TOML file (default paper-nominal); "
        "bundled: " + ", ".join(bundled_scenarios()),
    )
    p.add_argument(
        "--controller",
        default="aqcsm",
        choices=list(REGISTRY),
        help="controller (default aqcsm); see `mavctl controllers`",
    )
    p.add_argument(
        "--output",
        choices=OUTPUTS,
        default=None,
        help="torque: SET_ACTUATOR_CONTROL_TARGET (ideal torque, the paper's setting); "
        "motors: HIL_ACTUATOR_CONTROLS after the inverse mixer with roll/pitch priority; "
        "attitude-target: SET_ATTITUDE_TARGET body rates + thrust. "
        "Default: the scenario's own, else torque",
    )
    p.add_argument("--rate-hz", type=float, default=1000.0, help="control rate (default 1000 Hz)")
    p.add_argument(
        "--option",
        type=_option,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="controller option, e.g. epsilon=0.7 or beta=[1,1,1] (repeatable)",
    )
    p.add_argument("--out", type=Path, default=None, help="run folder (default runs/<time>-...)")
    p.add_argument("--json", action="store_true", help="print metrics.json to stdout")
    p.add_argument(
        "--timeout",
        type=float,
        default=None,
        help="give up after this many wall seconds (default: generous, from the duration)",
    )
    if sitl:
        p.add_argument(
            "--timing",
            choices=("lockstep", "realtime"),
            default="lockstep",
            help="lockstep (deterministic, as fast as the loop allows) or realtime",
        )
        p.add_argument("--physics-hz", type=float, default=1000.0, help="plant RK4 rate")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="mavctl",
        description=(
            "MAVLink attitude-controller bridge: the paper's adaptive quasi-continuous "
            "sliding-mode controller (AQCSM), first-order SMC and an ArduCopter-style PID, "
            "flown against a vehicle over MAVLink 2."
        ),
    )
    p.add_argument("--version", action="version", version=f"mavctl {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    ps = sub.add_parser(
        "sitl",
        help="run a scenario against the bundled plant over UDP (main job)",
        description=(
            "Start the bundled plant (sitl-plant) as a child process on 127.0.0.1, fly the "
            "scenario against it over MAVLink 2/UDP, stop both, print a per-axis table and "
            "write metrics.json into the run folder."
        ),
    )
    _add_run_options(ps, sitl=True)
    pr = sub.add_parser(
        "run",
        help="run the bridge against any MAVLink vehicle",
        description=(
            "Connect to a vehicle at HOST:PORT over UDP, wait for its HEARTBEAT, request "
            "ATTITUDE and HIGHRES_IMU at the control rate, arm, fly the scenario's references "
            "and disarm at the end."
        ),
    )
    pr.add_argument("--connect", type=_address, required=True, metavar="HOST:PORT")
    _add_run_options(pr, sitl=False)
    pl = sub.add_parser("log", help="flight logs: info, manoeuvres, export", add_help=False)
    pl.add_argument("args", nargs=argparse.REMAINDER)
    sub.add_parser("controllers", help="list the controllers")
    sub.add_parser("scenarios", help="list the bundled scenarios")
    return p


def _spec(args: argparse.Namespace, timing: str) -> RunSpec:
    scenario = load_scenario(args.scenario)
    output = args.output or scenario.output or "torque"
    return RunSpec(
        scenario=scenario,
        controller=args.controller,
        output=output,
        timing=timing,
        control_rate_hz=args.rate_hz,
        physics_rate_hz=getattr(args, "physics_hz", 1000.0),
        controller_options=dict(args.option),
    )


def _run_folder(args: argparse.Namespace, spec: RunSpec) -> Path:
    if args.out is not None:
        folder: Path = args.out
    else:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        folder = Path("runs") / f"{stamp}-{spec.scenario.name}-{spec.controller}-{spec.output}"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise CliError(f"cannot write the run folder {folder}: {exc.strerror or exc}") from None
    return folder


def _timeout(args: argparse.Namespace, spec: RunSpec) -> float:
    if args.timeout is not None:
        return float(args.timeout)
    return default_timeout_s(spec)


def _finish(args: argparse.Namespace, spec: RunSpec, record: dict[str, Any], folder: Path) -> None:
    path = folder / "metrics.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    if args.json:
        print(json.dumps(record, indent=2))
    else:
        print(format_table(record))
        print(f"metrics: {path}")


async def _sitl(args: argparse.Namespace) -> int:
    spec = _spec(args, args.timing)
    folder = _run_folder(args, spec)
    result = await run_sitl(spec, timeout_s=_timeout(args, spec))
    record = run_metrics(spec, result.session, result.wall_s)
    _finish(args, spec, record, folder)
    return EXIT_INTERRUPTED if result.interrupted else EXIT_OK


async def _run(args: argparse.Namespace) -> int:
    spec = _spec(args, "realtime")
    folder = _run_folder(args, spec)
    session = make_session(spec)
    result = await run_bridge(session, args.connect, timeout_s=_timeout(args, spec))
    record = run_metrics(spec, session, result.wall_s)
    _finish(args, spec, record, folder)
    return EXIT_INTERRUPTED if result.interrupted else EXIT_OK


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    if argv and argv[0] == "log":
        from tools.logcli import main as log_main

        return log_main(argv[1:])
    args = parser.parse_args(argv)
    try:
        if args.command == "sitl":
            return asyncio.run(_sitl(args))
        if args.command == "run":
            return asyncio.run(_run(args))
        if args.command == "controllers":
            for name, (_, text) in REGISTRY.items():
                print(f"{name:<16} {text}")
            return EXIT_OK
        if args.command == "scenarios":
            for name in bundled_scenarios():
                print(f"{name:<28} {load_scenario(name).description}")
            return EXIT_OK
        parser.print_help()
        return EXIT_USAGE
    except (CliError, BridgeError, ScenarioError, ValueError) as exc:
        print(f"mavctl: {exc}", file=sys.stderr)
        return EXIT_USAGE if not isinstance(exc, BridgeError) else EXIT_FAILED
    except KeyboardInterrupt:
        print("mavctl: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
