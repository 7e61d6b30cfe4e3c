"""``mavctl``: fly a robust attitude controller against a vehicle over MAVLink.

Subcommands:
  sitl         the paper's scenario closed over UDP against the bundled plant (main job)
  run          the bridge against any MAVLink vehicle (HOST:PORT)
  log          read flight logs: info, manoeuvres, export
  replay       play a flight log as a live MAVLink vehicle over UDP (optionally open loop)
  compare      fly a logged manoeuvre on the plant, compare controllers with the logged PID
  recover      rebuild a damaged run.mcap (after a crash) into a valid file
  campaign     robustness campaign: many sampled scenarios per controller, local or Dask
  paper        the paper's whole simulation study: runs, figures, report with verdicts
  plot         draw one run folder into plot.png and plot.html (no Foxglove needed)
  accel        optional compiled hot path (mypyc): build, status, clear
  controllers  list the controllers (--options NAME: the options one takes)
  scenarios    list the bundled scenarios (--show NAME: its TOML, to start your own from)
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import signal
import sys
import time
import traceback
from collections.abc import Awaitable, Callable, Iterator
from pathlib import Path
from typing import Any

from mavctl import accel as _accel

# the compiled hot path (mavctl accel), when built for these sources, goes in front of them
# before the first hot module is imported below
_accel.install()

from mavctl import __version__
from mavctl import flags as link_flags
from mavctl.atomic import write_json_atomic
from mavctl.control.registry import REGISTRY
from mavctl.errors import MavctlError, PeerError, UsageError
from mavctl.exitcodes import ExitCode, for_verdict
from mavctl.link.faults import TO_VEHICLE, FaultInjector
from mavctl.link.session import OUTPUTS
from mavctl.link.transport import Endpoint, TransportError, parse_endpoint
from mavctl.recording import TRUTH_RATE_HZ, RecordingError
from mavctl.recording.folder import RunRecording
from mavctl.recording.manifest import build_manifest
from mavctl.recording.recorder import Recorder
from mavctl.run.autopilot import PROFILES
from mavctl.run.control_loop import BridgeSession
from mavctl.run.runner import (
    LATENCY_COMPENSATION,
    RunSpec,
    format_table,
    make_session,
    run_metrics,
)
from mavctl.run.sitl import default_timeout_s, run_sitl
from sitl_plant.scenario import bundled_scenarios, load_scenario

# The exit status of every command: mavctl.exitcodes (docs/judge.md).
EXIT_OK = ExitCode.OK
EXIT_FAILED = ExitCode.ERROR
EXIT_USAGE = ExitCode.USAGE
EXIT_FLIGHT_FAILED = ExitCode.FLIGHT_FAILED
EXIT_INTERNAL = ExitCode.INTERNAL
EXIT_INTERRUPTED = ExitCode.INTERRUPTED


class CliError(UsageError):
    """A user-facing failure: printed as one line, exit code 2."""


def _address(text: str) -> tuple[str, int]:
    from sitl_plant.cli import parse_address

    return parse_address(text)


def _endpoint(text: str) -> Endpoint:
    try:
        return parse_endpoint(text)
    except TransportError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _triple(text: str) -> tuple[float, float, float]:
    try:
        a, b, c = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected three numbers A,B,C, got {text!r}") from None
    if min(a, b, c) <= 0.0:
        raise argparse.ArgumentTypeError(f"expected positive numbers, got {text!r}")
    return (a, b, c)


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
        "--latency-compensation",
        choices=LATENCY_COMPENSATION,
        default="auto",
        help="predict the attitude and rates at the moment each command will act, from "
        "the sample's age and the torques already sent (docs/link.md). auto (default): "
        "on in realtime timing for controllers with a torque continuous in time (aqcsm, "
        "pid; not the switching smc laws), off in lockstep (nothing is late there); "
        "on: for any controller (realtime only); off",
    )
    p.add_argument(
        "--option",
        type=_option,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="controller option, e.g. epsilon=0.7 or beta=[1,1,1] (repeatable)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="run folder (default runs/<time>-<scenario>-<controller>-<output>); a folder "
        "holding an earlier run is refused unless --overwrite",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="--out may hold an earlier run: its files (metrics, recording, plots) are "
        "removed first, and named on stderr",
    )
    p.add_argument("--json", action="store_true", help="print metrics.json to stdout")
    p.add_argument(
        "--allow-failed",
        action="store_true",
        help="exit 0 even when the flight judge says failed (scripted sweeps); the "
        "verdict is still printed and written to metrics.json (docs/judge.md)",
    )
    p.add_argument(
        "--no-record",
        action="store_true",
        help="do not write run.mcap and traffic.tlog (manifest.json and metrics.json still are)",
    )
    p.add_argument(
        "--foxglove",
        nargs="?",
        const=8765,
        type=int,
        default=None,
        metavar="PORT",
        help="serve the recorded channels live over the Foxglove WebSocket protocol on "
        "127.0.0.1 (default port 8765; needs mavctl[live])",
    )
    p.add_argument(
        "--foxglove-wait",
        type=float,
        default=None,
        metavar="S",
        help="with --foxglove, hold the flight until a client subscribes, at most S seconds "
        f"(default {VIEWER_WAIT_LOCKSTEP_S:g} in lockstep, which is over before a viewer "
        "could connect; 0 in realtime)",
    )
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
        p.add_argument(
            "--no-signing",
            action="store_true",
            help="do not sign the link (by default the bridge and the plant sign with a "
            "fresh random key of this run, handed to the plant through a pipe)",
        )
    link_flags.add_link_arguments(p)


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
            "Connect to a vehicle (UDP out or in, TCP, serial), choose its profile from its "
            "HEARTBEAT and run its flight procedure: negotiate the stream rate, set the "
            "mode, arm (printing the pre-arm reasons), take off or hand over, fly the "
            "scenario's references (relative to the attitude at hand-over) and end safely "
            "(ArduPilot: a holding mode; the plant: disarm). See docs/ardupilot.md."
        ),
    )
    pr.add_argument(
        "--connect",
        type=_endpoint,
        required=True,
        metavar="LINK",
        help="udpout:HOST:PORT (or bare HOST:PORT: send to the vehicle there), "
        "udpin:HOST:PORT (listen; answer the vehicle that speaks), tcp:HOST:PORT, "
        "or a serial port /dev/X[,BAUD]",
    )
    pr.add_argument(
        "--profile",
        choices=PROFILES,
        default="auto",
        help="the vehicle's flight procedure; auto (default): from its HEARTBEAT "
        "(ArduPilot, PX4, this project's plant, generic); docs/ardupilot.md",
    )
    pr.add_argument(
        "--takeoff-m",
        type=float,
        default=3.0,
        help="ArduPilot: climb to this height above home before handing over (default 3)",
    )
    pr.add_argument(
        "--takeoff-timeout",
        type=float,
        default=30.0,
        help="give up the take-off after this many seconds (default 30)",
    )
    pr.add_argument(
        "--prearm-timeout",
        type=float,
        default=90.0,
        help="give up arming after this many seconds of failing pre-arm checks (default 90)",
    )
    pr.add_argument(
        "--absolute",
        action="store_true",
        help="references as written in the scenario (default: relative to the attitude "
        "at hand-over)",
    )
    pr.add_argument(
        "--rate-loop-bw",
        type=_triple,
        default=None,
        metavar="R,P,Y",
        help="attitude-target: the vehicle's rate-loop bandwidth in rad/s per axis, used to "
        "turn torque into a body-rate setpoint (default: the plant's, or for ArduPilot "
        "estimated from its ATC_RAT_*_P and airframe; docs/ardupilot.md)",
    )
    pr.add_argument(
        "--delay-bound",
        choices=("on", "off"),
        default="on",
        help="AQCSM (integral law) against ArduPilot or PX4: bound its gain alpha_max by the "
        "loop's delay (epsilon I / tau^2, tau = period + measured command round trip), but "
        "not under lambda x torque limit (default on; off: the controller's own alpha_max; "
        "docs/ardupilot.md)",
    )
    pr.add_argument(
        "--onboard-target",
        choices=("cancel", "ignore"),
        default="ignore",
        help="attitude-target against ArduPilot, which integrates every body rate it is sent "
        "into an attitude target and adds ATC_ANG_*_P x (target - attitude): ignore "
        "(default) sends the mapped rate as it is; cancel models that target and subtracts "
        "its term, so the rate loop sees the rate the torque mapping means (measured: no "
        "better; docs/ardupilot.md)",
    )
    pr.add_argument(
        "--vehicle-attitude",
        action="store_true",
        help="the yardstick: fly the references with the vehicle's own attitude controller "
        "(quaternion SET_ATTITUDE_TARGET); the chosen controller is only recorded",
    )
    _add_run_options(pr, sitl=False)
    pl = sub.add_parser("log", help="flight logs: info, manoeuvres, export", add_help=False)
    pl.add_argument("args", nargs=argparse.REMAINDER)
    for name, text in (
        ("accel", "optional compiled hot path (mypyc): build | status | clear"),
        ("replay", "play a .tlog/.BIN as a live MAVLink vehicle over UDP"),
        ("compare", "fly a logged manoeuvre again; compare controllers with the logged PID"),
    ):
        sub.add_parser(name, help=text, add_help=False).add_argument(
            "args", nargs=argparse.REMAINDER
        )
    prc = sub.add_parser(
        "recover",
        help="rebuild a damaged run.mcap into a valid file",
        description=(
            "Read a run.mcap that was cut short (the process was killed, the disk filled) "
            "record by record up to the damage and write every message found into a new, "
            "complete MCAP file."
        ),
    )
    prc.add_argument("source", type=Path, help="the damaged file (e.g. runs/.../run.mcap)")
    prc.add_argument("target", type=Path, help="the file to write")
    pp = sub.add_parser(
        "paper", help="the paper's simulation study (see mavctl paper -h)", add_help=False
    )
    pp.add_argument("args", nargs=argparse.REMAINDER)
    pt = sub.add_parser(
        "tune", help="tune a controller by the fair protocol (see mavctl tune -h)", add_help=False
    )
    pt.add_argument("args", nargs=argparse.REMAINDER)
    from mavctl.campaign import add_arguments as add_campaign_arguments

    add_campaign_arguments(
        sub.add_parser(
            "campaign",
            help="robustness campaign over sampled scenarios (local pool or Dask)",
            description="Fly every controller of a campaign spec over scenarios sampled from "
            "its distributions (in-process loop), resumably; write the result table, "
            "summary.json and figures into --out.",
        )
    )
    sub.add_parser(
        "plot", help="draw a run folder into plot.png and plot.html", add_help=False
    ).add_argument("args", nargs=argparse.REMAINDER)
    pc = sub.add_parser(
        "controllers",
        help="list the controllers",
        description="List the controllers; with --options NAME, the options NAME takes "
        "(--option KEY=VALUE), each with its accepted range and default.",
    )
    pc.add_argument("--options", metavar="NAME", choices=list(REGISTRY), default=None)
    psc = sub.add_parser(
        "scenarios",
        help="list the bundled scenarios",
        description="List the bundled scenarios; with --show NAME, print NAME's TOML file "
        "(a starting point for your own: save it, edit it, pass --scenario FILE; the keys "
        "are described in docs/scenarios.md).",
    )
    psc.add_argument("--show", metavar="NAME", default=None)
    return p


def spec_from_args(args: argparse.Namespace, timing: str) -> RunSpec:
    scenario = load_scenario(args.scenario)
    output = args.output or scenario.output or "torque"
    try:
        return RunSpec(
            scenario=scenario,
            controller=args.controller,
            output=output,
            timing=timing,
            control_rate_hz=args.rate_hz,
            physics_rate_hz=getattr(args, "physics_hz", 1000.0),
            controller_options=dict(args.option),
            latency_compensation=args.latency_compensation,
        )
    except ValueError as exc:  # the arguments do not make a run
        raise UsageError(str(exc)) from None


def _session(spec: RunSpec) -> BridgeSession:
    try:
        # the plant is another process: the handshake checks its wire contract
        return make_session(spec, check_full_scale=True)
    except MavctlError:
        raise  # an OptionError names the controller and the option itself
    except ValueError as exc:  # another check of the arguments
        raise UsageError(f"{spec.controller}: {exc}") from None


def verdict_exit(
    record: dict[str, Any], *, allow_failed: bool = False, prog: str = "mavctl"
) -> ExitCode:
    """The exit status of a judged flight; a degraded or failed one says so on stderr."""
    judgement = record.get("judgement") or {}
    verdict = str(judgement.get("verdict", "failed"))
    if verdict != "ok":
        reasons = "; ".join(judgement.get("reasons") or ["not judged"])
        note = " (exit 0: --allow-failed)" if verdict == "failed" and allow_failed else ""
        print(f"{prog}: flight {verdict}: {reasons}{note}", file=sys.stderr)
    return for_verdict(verdict, allow_failed=allow_failed)


def run_folder(args: argparse.Namespace, spec: RunSpec) -> Path:
    from mavctl.outdir import RUN_FILES, fresh_default, prepare_out

    if args.out is not None:
        folder: Path = args.out
    else:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        name = f"{stamp}-{spec.scenario.name}-{spec.controller}-{spec.output}"
        folder = fresh_default(Path("runs") / name)
    removed = prepare_out(folder, RUN_FILES, overwrite=args.overwrite, what="mavctl run")
    if removed:
        names = ", ".join(p.name for p in removed)
        print(
            f"mavctl: --overwrite: removed the earlier run's {names} in {folder}", file=sys.stderr
        )
    return folder


def run_timeout(args: argparse.Namespace, spec: RunSpec) -> float:
    if args.timeout is not None:
        return float(args.timeout)
    return default_timeout_s(spec)


def finish_run(
    args: argparse.Namespace, spec: RunSpec, record: dict[str, Any], folder: Path
) -> None:
    path = folder / "metrics.json"
    try:
        write_json_atomic(path, record)
    finally:
        _print_record(args, record, path)


def _print_record(args: argparse.Namespace, record: dict[str, Any], path: Path) -> None:
    """The table (or JSON) on stdout, also when metrics.json could not be written."""
    try:
        if args.json:
            print(json.dumps(record, indent=2), flush=True)
        else:
            print(format_table(record))
            print(f"metrics: {path}", flush=True)
    except BrokenPipeError:
        # the reader of stdout went away (e.g. `| head`): the files are written; stay quiet
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())


def open_recording(
    args: argparse.Namespace,
    command: str,
    spec: RunSpec,
    folder: Path,
    session: BridgeSession,
    extra: dict[str, Any] | None = None,
) -> RunRecording:
    live = None
    if args.foxglove is not None:
        if args.no_record:
            raise CliError("--foxglove serves what is recorded: drop --no-record")
        from mavctl.recording.live import SUBPROTOCOL, FoxgloveLive, LiveUnavailable

        try:
            live = FoxgloveLive(port=args.foxglove)
        except LiveUnavailable as exc:
            raise CliError(str(exc)) from None
        except RuntimeError as exc:  # the port is taken
            raise CliError(f"cannot serve the live view on port {args.foxglove}: {exc}") from None
        print(
            f"live view: {live.url} (Foxglove WebSocket subprotocol {SUBPROTOCOL} only)",
            file=sys.stderr,
        )
    manifest = build_manifest(
        command=command,
        argv=link_flags.redact_argv(sys.argv),
        spec=spec,
        session_config=session.config,
        extra=extra,
    )
    run = RunRecording(folder, manifest, record=not args.no_record, live=live)
    try:
        run.start()
    except RecordingError as exc:
        if live is not None:
            live.close()
        raise CliError(str(exc)) from None
    return run


def _viewer_wait_s(args: argparse.Namespace, spec: RunSpec) -> float:
    wait = getattr(args, "foxglove_wait", None)
    if wait is not None:
        return float(wait)
    # a lockstep flight is over in a fraction of a second: give a viewer time to connect
    return VIEWER_WAIT_LOCKSTEP_S if spec.timing == "lockstep" else 0.0


async def _wait_for_viewer(live: Any, wait_s: float, stop: asyncio.Event | None) -> None:
    """Hold the flight until a Foxglove client subscribes, at most ``wait_s`` (Ctrl-C flies
    at once)."""
    if wait_s <= 0.0 or live.has_subscriber():
        return
    print(
        f"live view: waiting up to {wait_s:g} s for a Foxglove client to subscribe before "
        f"flying (--foxglove-wait 0 flies at once)",
        file=sys.stderr,
        flush=True,
    )
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline and not live.has_subscriber():
        if stop is not None and stop.is_set():
            return
        await asyncio.sleep(0.05)
    seen = "a client subscribed" if live.has_subscriber() else "no client came"
    print(f"live view: {seen}; flying", file=sys.stderr, flush=True)


VIEWER_WAIT_LOCKSTEP_S = 30.0


async def _fly(
    args: argparse.Namespace,
    command: str,
    spec: RunSpec,
    session: BridgeSession,
    fly: Callable[[Recorder | None], Awaitable[tuple[float, bool]]],
    extra: dict[str, Any] | None = None,
    stop: asyncio.Event | None = None,
) -> int:
    """Fly with the run folder recorded; metrics, manifest, exit code."""
    folder = run_folder(args, spec)
    run = open_recording(args, command, spec, folder, session, extra)
    if run.live is not None:
        await _wait_for_viewer(run.live, _viewer_wait_s(args, spec), stop)
    try:
        wall_s, interrupted = await fly(run.recorder)
    except PeerError as exc:
        # the vehicle's process died mid-flight: the flight failed, and says so with what
        # it flew (metrics.json, the verdict), then the error line and its exit status
        _failed_flight(spec, session, folder, str(exc))
        run.finish(session, status="failed", exit_code=int(exc.exit_code), error=str(exc))
        raise
    except BaseException as exc:
        run.finish(session, status="failed", exit_code=EXIT_FAILED, error=str(exc) or repr(exc))
        raise
    record = run_metrics(spec, session, wall_s)
    record["interrupted"] = interrupted
    verdict = str(record["judgement"]["verdict"])
    run.release_space()  # room for metrics.json and the manifest on a full disk
    try:
        finish_run(args, spec, record, folder)
    except OSError as exc:
        lost = f"metrics.json not written: {exc.strerror or exc} (the table above has them)"
        print(f"mavctl: {lost}", file=sys.stderr)
        run.lost.append(lost)
        code: int = EXIT_FAILED
    else:
        code = verdict_exit(record, allow_failed=args.allow_failed)
    if interrupted:
        code = EXIT_INTERRUPTED
    run.finish(session, status="interrupted" if interrupted else verdict, exit_code=code)
    if run.error:
        print(f"mavctl: the flight completed but {run.error}", file=sys.stderr)
        code = code or EXIT_FAILED
    elif run.recorder is not None:
        print(f"recording: {folder}", file=sys.stderr)
    return code


def _failed_flight(spec: RunSpec, session: BridgeSession, folder: Path, why: str) -> None:
    """metrics.json of a flight cut short by its peer: verdict failed, the reason first."""
    record = run_metrics(spec, session, 0.0)
    judgement = dict(record.get("judgement") or {})
    judgement["verdict"] = "failed"
    judgement["reasons"] = [why, *(judgement.get("reasons") or [])]
    record["judgement"] = judgement
    with contextlib.suppress(OSError):
        write_json_atomic(folder / "metrics.json", record)


def _link(args: argparse.Namespace, spec: RunSpec, session: BridgeSession) -> FaultInjector | None:
    """Signing for the session's own encoder/decoder; the injector of the command way."""
    link_flags.attach_signing(link_flags.signing(args, "bridge"), session.encoder, session.decoder)
    faults = link_flags.link_faults(args, spec.scenario.link)
    return faults.injector(TO_VEHICLE) if faults.to_vehicle.active else None


def report_link(session: BridgeSession) -> None:
    for event in session.stats.events:
        print(f"mavctl: link: {event}", file=sys.stderr)


@contextlib.contextmanager
def _stop_on_signals() -> Iterator[asyncio.Event]:
    """SIGINT/SIGTERM set the returned event for the whole command (starting the plant,
    flying, writing the files), so that a signal at any moment ends the run as
    interrupted with its files finished; the process's handlers are restored after."""
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    installed = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, stop.set)
        except (NotImplementedError, RuntimeError, ValueError):
            continue  # no loop signal handlers here (not the main thread, Windows)
        installed.append(sig)
    try:
        yield stop
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)


async def _with_signals(
    command: Callable[[argparse.Namespace, asyncio.Event], Awaitable[int]],
    args: argparse.Namespace,
) -> int:
    with _stop_on_signals() as stop:
        return await command(args, stop)


async def _sitl(args: argparse.Namespace, stop: asyncio.Event) -> int:
    spec = spec_from_args(args, args.timing)
    session = _session(spec)
    try:
        signing = link_flags.sitl_signing(args)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    link_flags.attach_signing(signing.config, session.encoder, session.decoder)
    faults = link_flags.link_faults(args, spec.scenario.link)
    injector = faults.injector(TO_VEHICLE) if faults.to_vehicle.active else None

    async def fly(recorder: Recorder | None) -> tuple[float, bool]:
        result = await run_sitl(
            spec,
            session=session,
            timeout_s=run_timeout(args, spec),
            recorder=recorder,
            truth_hz=TRUTH_RATE_HZ if recorder is not None else 0.0,
            plant_args=[*link_flags.forward_fault_arguments(args), *signing.plant_args],
            faults=injector,
            stop=stop,
            signing_key=signing.config.key if signing.config is not None else None,
        )
        report_link(session)
        return result.wall_s, result.interrupted

    return await _fly(args, "sitl", spec, session, fly, {"signing": signing.manifest()}, stop=stop)


async def _run(args: argparse.Namespace, stop: asyncio.Event) -> int:
    from mavctl.vehicle_run import run_vehicle

    return await run_vehicle(args, stop)


def _recover(args: argparse.Namespace) -> int:
    from mavctl.recording.recover import RecoverError, recover

    try:
        res = recover(args.source, args.target)
    except RecoverError as exc:
        raise CliError(str(exc)) from None
    state = f"stopped at damage: {res.damage}" if res.damage else "the file was whole"
    print(
        f"recovered {res.messages} messages on {res.channels} channels from {res.chunks} "
        f"chunks ({res.bytes_read} of {res.file_bytes} bytes; {state}) -> {args.target}"
    )
    return EXIT_OK


def run_command(prog: str, command: Callable[[], int]) -> int:
    """Run a command's body with the one error policy of every entry point: a
    ``MavctlError`` is one line on stderr and its exit code; Ctrl-C exits 130; any other
    exception is a bug: its traceback, exit 70 (mavctl.exitcodes)."""
    try:
        return int(command())
    except MavctlError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return int(exc.exit_code)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return int(EXIT_INTERRUPTED)
    except BrokenPipeError:
        # the reader of stdout went away (`mavctl log info X | head`): what was asked for was
        # read; end quietly, and keep the interpreter's last flush from complaining
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return int(EXIT_OK)
    except Exception:
        traceback.print_exc()
        print(f"{prog}: internal error (a bug; the traceback is above)", file=sys.stderr)
        return int(EXIT_INTERNAL)


def _controllers(name: str | None) -> int:
    if name is None:
        for key, (_, text) in REGISTRY.items():
            print(f"{key:<16} {text}")
        print("options of one: mavctl controllers --options NAME")
        return EXIT_OK
    from mavctl.control.registry import option_specs

    specs = option_specs(name)
    width = max(len(s.name) for s in specs)
    print(f"{name} options (--option KEY=VALUE):")
    for s in specs:
        print(f"  {s.name:<{width}}  default {s.default:<22} {s.accepted}")
    return EXIT_OK


def _scenarios(show: str | None) -> int:
    if show is None:
        for key in bundled_scenarios():
            print(f"{key:<28} {load_scenario(key).description}")
        print("the TOML of one: mavctl scenarios --show NAME")
        return EXIT_OK
    from sitl_plant.scenario import bundled_scenario_text

    print(bundled_scenario_text(show), end="")
    return EXIT_OK


def realtime_sitl_command(scenario: Path, out: Path, *extra: str) -> list[str]:
    """The command line of a realtime ``mavctl sitl`` run of ``scenario`` recording into
    ``out``, as a child of this interpreter (soak runs, the recording's kill tests)."""
    return [
        sys.executable,
        "-m",
        "mavctl.cli",
        "sitl",
        "--timing",
        "realtime",
        "--scenario",
        str(scenario),
        "--out",
        str(out),
        *extra,
    ]


def main(argv: list[str] | None = None) -> int:
    """The ``mavctl`` entry point: every subcommand, one error policy, one exit status."""
    args = list(sys.argv[1:] if argv is None else argv)
    return run_command("mavctl", lambda: _main(args))


def _main(argv: list[str]) -> int:
    parser = build_parser()
    if argv and argv[0] == "log":
        from tools.logcli import main as log_main

        return log_main(argv[1:])
    if argv and argv[0] == "replay":
        from tools.replay import main as replay_main

        return replay_main(argv[1:])
    if argv and argv[0] == "paper":
        from mavctl.study.paper import main as paper_main

        return paper_main(argv[1:])
    if argv and argv[0] == "tune":
        from mavctl.study.tune import main as tune_main

        return tune_main(argv[1:])
    if argv and argv[0] == "compare":
        from tools.compare.command import main as compare_main

        return compare_main(argv[1:])
    if argv and argv[0] == "plot":
        from mavctl.recording.plot import main as plot_main

        return plot_main(argv[1:])
    if argv and argv[0] == "accel":
        from mavctl.accel_build import main as accel_main

        return accel_main(argv[1:])
    args = parser.parse_args(argv)
    if args.command == "sitl":
        return asyncio.run(_with_signals(_sitl, args))
    if args.command == "run":
        return asyncio.run(_with_signals(_run, args))
    if args.command == "campaign":
        from mavctl.campaign import command as campaign_command

        return campaign_command(args)
    if args.command == "recover":
        return _recover(args)
    if args.command == "controllers":
        return _controllers(args.options)
    if args.command == "scenarios":
        return _scenarios(args.show)
    parser.print_help()
    return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
