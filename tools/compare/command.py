"""``mavctl compare`` / ``python -m tools.compare``: the command line."""

from __future__ import annotations

import sys
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

from mavctl.exitcodes import ExitCode, for_verdict
from mavctl.judge import worst
from tools.compare import (
    DEFAULT_CONTROLLERS,
    DEFAULT_OUTPUT,
    DEFAULT_RATE_HZ,
    REFERENCE_CHOICES,
    TRANSPORTS,
    CompareError,
)
from tools.compare.comparison import VALIDATION_MAX_RMS_DEG, run_compare
from tools.compare.constants import constants_from_json, default_constants
from tools.logtypes import LogError

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2


def build_parser() -> Any:
    import argparse

    from mavctl.control.registry import REGISTRY
    from mavctl.link.session import OUTPUTS

    class _Parser(argparse.ArgumentParser):
        def error(self, message: str) -> Any:
            self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message}\n")

    def controllers(text: str) -> tuple[str, ...]:
        names = tuple(n.strip() for n in text.split(",") if n.strip())
        bad = [n for n in names if n not in REGISTRY]
        if not names or bad:
            raise argparse.ArgumentTypeError(
                f"unknown controller(s) {', '.join(bad) or '(none)'}; known: {', '.join(REGISTRY)}"
            )
        return names

    p = _Parser(
        prog="mavctl compare",
        description="Fly a logged manoeuvre again on the bundled plant (from the logged "
        "initial attitude, against the logged desired attitude) with each controller, and "
        "compare their tracking with the logged ArduCopter PID on the log's time axis. Writes "
        "compare.json, tracking_errors.png, angles.png, report.md and the scenario TOMLs.",
    )
    p.add_argument("file", type=Path)
    p.add_argument(
        "--manoeuvre",
        type=int,
        required=True,
        metavar="N",
        help="1-based, in the order `mavctl log manoeuvres` lists them",
    )
    p.add_argument(
        "--axis",
        choices=("roll", "pitch", "yaw"),
        default=None,
        help="optional check: manoeuvre N must be on this axis",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="print ratios to the logged PID even when the log's own PID does not reproduce "
        f"the log (validation RMS above {VALIDATION_MAX_RMS_DEG:g} deg)",
    )
    p.add_argument(
        "--controllers",
        type=controllers,
        default=DEFAULT_CONTROLLERS,
        help="comma separated (default aqcsm,smc,pid)",
    )
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument(
        "--reference",
        choices=REFERENCE_CHOICES,
        default="auto",
        help="auto (default): command for pid, shaped for the others",
    )
    p.add_argument(
        "--transport",
        choices=TRANSPORTS,
        default="udp",
        help="udp (default): sitl-plant child, lockstep; inprocess: same, no sockets",
    )
    p.add_argument(
        "--output",
        choices=OUTPUTS,
        default=DEFAULT_OUTPUT,
        help="actuator path (default motors: X mixer, motor limits and lag)",
    )
    p.add_argument(
        "--rate-hz",
        type=float,
        default=DEFAULT_RATE_HZ,
        help="control rate (default 400, the Solo's loop)",
    )
    p.add_argument(
        "--fit",
        action="store_true",
        help="fit yaw_torque_per_thrust_m and motor_time_constant_s first",
    )
    p.add_argument(
        "--fit-evaluations", type=int, default=40, help="simulation budget of the fit (default 40)"
    )
    p.add_argument(
        "--plant",
        type=Path,
        default=None,
        metavar="COMPARE_JSON",
        help="take the plant constants from an earlier compare.json (its fit)",
    )
    p.add_argument("--yaw-torque-per-thrust", type=float, default=None, metavar="M")
    p.add_argument("--motor-time-constant", type=float, default=None, metavar="S")
    p.add_argument("--motor-max-thrust", type=float, default=None, metavar="N")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--quiet", action="store_true")
    p.add_argument(
        "--allow-failed",
        action="store_true",
        help="exit 0 even when the flight judge says a controller's flight failed",
    )
    return p


def main(argv: list[str] | None = None) -> int:

    from mavctl.run.bridge import BridgeError
    from sitl_plant.scenario import ScenarioError
    from tools.logtypes import read_log

    args = build_parser().parse_args(argv)
    try:
        if not args.rate_hz > 0.0:
            raise CompareError("--rate-hz must be positive")
        log = read_log(args.file)
        constants = default_constants(log)
        if args.plant is not None:
            constants = constants_from_json(args.plant, constants)
        given = {
            "yaw_torque_per_thrust_m": args.yaw_torque_per_thrust,
            "motor_time_constant_s": args.motor_time_constant,
            "motor_max_thrust_n": args.motor_max_thrust,
        }
        given = {k: v for k, v in given.items() if v is not None}
        if given:
            constants = replace(constants, **given, source=constants.source + "; command line")
        constants.airframe()  # validates

        def say(text: str) -> None:
            if not args.quiet:
                print(f"mavctl compare: {text}", file=sys.stderr, flush=True)

        result = run_compare(
            log,
            args.manoeuvre,
            args.out,
            controllers=args.controllers,
            axis=args.axis,
            reference=args.reference,
            transport=args.transport,
            rate_hz=args.rate_hz,
            output=args.output,
            constants=constants,
            fit=args.fit,
            fit_evaluations=args.fit_evaluations,
            figures=not args.no_figures,
            progress=say,
            force=args.force,
        )
    except (LogError, CompareError, ScenarioError, ValueError) as exc:
        print(f"mavctl compare: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BridgeError as exc:
        print(f"mavctl compare: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except OSError as exc:
        print(f"mavctl compare: {exc.strerror or exc}: {exc.filename or ''}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("mavctl compare: interrupted", file=sys.stderr)
        return 130
    rec = result.record
    print(_summary(rec))
    for w in rec.get("warnings", []):
        print(f"mavctl compare: warning: {w}", file=sys.stderr)
    code = _judged_exit(rec, allow_failed=args.allow_failed)
    if code == ExitCode.OK and not rec["validation"]["gate"]["passed"]:
        return int(ExitCode.ERROR)  # the comparison is not valid: the log's PID misses it
    return code


def _judged_exit(rec: Mapping[str, Any], *, allow_failed: bool) -> int:
    """Exit 3 when the flight judge says a controller's flight failed (mavctl.exitcodes);
    every flight that was not ok is named on stderr."""
    verdicts = []
    for name, c in rec["controllers"].items():
        j = c.get("judgement") or {}
        verdict = str(j.get("verdict", "failed"))
        verdicts.append(verdict)
        if verdict != "ok":
            reasons = "; ".join(j.get("reasons") or ["not judged"])
            print(f"mavctl compare: {name}: flight {verdict}: {reasons}", file=sys.stderr)
    return int(for_verdict(worst(verdicts), allow_failed=allow_failed))


def _summary(rec: Mapping[str, Any]) -> str:
    m = rec["manoeuvre"]
    lines = [
        f"{Path(rec['log']).name} {m['axis']} manoeuvre {m['number']} ({m['magnitude_deg']:+.1f} "
        f"deg at {m['start_rel_s']:.2f} s), {rec['output']}, {rec['control_rate_hz']:g} Hz, "
        f"{rec['transport']}",
    ]
    val = rec["validation"]
    for key in ("before_fit", "after_fit"):
        if key in val:
            lines.append(
                f"plant validation ({key.replace('_', ' ')}): pid vs log, RMS of the error "
                f"difference {val[key]['command']['rms_error_difference_deg']:.3f} deg "
                f"(command reference), {val[key]['shaped']['rms_error_difference_deg']:.3f} "
                "deg (shaped)"
            )
    if rec.get("pid_check"):
        from tools.pid_check import summary_lines

        lines += summary_lines(rec["pid_check"])
    fit = rec.get("fit")
    if fit:
        vals = ", ".join(f"{k} = {fit['fitted'][k]:.5g}" for k in fit["fitted_names"])
        lines.append(
            f"fit: {vals}; RMS {fit['rms_before_deg']:.3f} -> {fit['rms_after_deg']:.3f} deg "
            f"({fit['evaluations']} simulations)"
        )
    lg = rec["logged"]
    gate = rec["validation"]["gate"]
    lines.append(
        f"validation gate: RMS {gate['rms_error_difference_deg']:.2f} deg "
        f"({'within' if gate['passed'] else 'ABOVE'} {gate['threshold_deg']:g} deg)"
        + ("" if rec.get("ratios_shown", True) else "; ratios withheld (--force shows them)")
    )

    def num(v: Any, width: int, digits: int = 2) -> str:
        return f"{'-':>{width}}" if v is None else f"{v:{width}.{digits}f}"

    lines.append(
        f"{'controller':<12} {'ref':<8} {'IAE deg·s':>10} {'x logged':>9} {'RMS deg':>8} "
        f"{'t90 s':>6} {'over %':>7} {'sat %':>6} {'flips/s':>8} verdict"
    )
    lines.append(
        f"{'logged PID':<12} {'-':<8} {lg['iae_deg_s']:10.2f} "
        f"{num(1.0 if rec.get('ratios_shown', True) else None, 9)} "
        f"{num(lg['rms_error_deg'], 8)} {num(lg['time_to_90pct_s'], 6)} "
        f"{num(lg['overshoot_pct'], 7, 1)} {'-':>6} {'-':>8}"
    )
    for name, c in rec["controllers"].items():
        lines.append(
            f"{name:<12} {c['reference']:<8} {c['iae_deg_s']:10.2f} "
            f"{num(c['iae_vs_logged_pid'], 9)} {num(c['rms_error_deg'], 8)} "
            f"{num(c['time_to_90pct_s'], 6)} {num(c['overshoot_pct'], 7, 1)} "
            f"{100.0 * c['saturated_fraction']:6.1f} {c['torque_sign_changes_per_s']:8.1f} "
            f"{(c.get('judgement') or {}).get('verdict', '-')}"
        )
    return "\n".join(lines)
