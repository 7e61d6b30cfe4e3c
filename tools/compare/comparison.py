"""The whole comparison: validation of the plant against the logged PID, then every
controller, judged."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tools.compare import DEFAULT_CONTROLLERS, DEFAULT_OUTPUT, DEFAULT_RATE_HZ, ReferenceKind
from tools.compare.constants import PlantConstants, airframe_notes, default_constants
from tools.compare.report import jsonable, write_figures, write_report
from tools.compare.simulation import SimRun, resolve_reference, simulate
from tools.compare.tracking import (
    chattering_per_s,
    logged_tracking,
    own_response,
    rms_difference_deg,
    sim_tracking,
    tracking_metrics,
)
from tools.compare.window import AXES_INDEX, Window, load_window
from tools.legacy_params import modern_params
from tools.logtypes import FlightLog
from tools.manoeuvres import Axis


@dataclass(slots=True)
class CompareResult:
    record: dict[str, Any]
    runs: dict[str, SimRun] = field(default_factory=dict)
    validation_runs: dict[str, SimRun] = field(default_factory=dict)
    files: list[Path] = field(default_factory=list)


def validate(
    window: Window,
    constants: PlantConstants,
    *,
    rate_hz: float,
    output: str,
    references: Sequence[ReferenceKind] = ("command", "shaped"),
) -> tuple[dict[str, Any], dict[str, SimRun]]:
    """``pid`` with the log's gains on the plant, in-process: RMS of logged vs simulated
    yaw tracking error for each reference."""
    logged = logged_tracking(window)
    out: dict[str, Any] = {}
    runs: dict[str, SimRun] = {}
    for kind in references:
        run = simulate(window, "pid", constants, reference=kind, rate_hz=rate_hz, output=output)
        runs[kind] = run
        out[kind] = {
            "rms_error_difference_deg": rms_difference_deg(logged, sim_tracking(window, run))
        }
    return out, runs


def run_compare(
    log: FlightLog,
    number: int,
    out_dir: Path,
    *,
    controllers: Sequence[str] = DEFAULT_CONTROLLERS,
    axis: Axis | None = None,
    reference: str = "auto",
    transport: str = "udp",
    rate_hz: float = DEFAULT_RATE_HZ,
    output: str = DEFAULT_OUTPUT,
    constants: PlantConstants | None = None,
    fit: bool = False,
    fit_evaluations: int = 40,
    figures: bool = True,
    progress: Any = None,
    force: bool = False,
) -> CompareResult:
    """Compare ``controllers`` with the logged PID on manoeuvre ``number``; write outputs."""
    from tools import fit as fitting

    def say(text: str) -> None:
        if progress is not None:
            progress(text)

    window = load_window(log, number, axis=axis)
    base = constants if constants is not None else default_constants(log)
    warnings: list[str] = list(airframe_notes(log))
    warnings += modern_params(log.params)[1]
    out_dir.mkdir(parents=True, exist_ok=True)
    used = base
    fit_record: dict[str, Any] | None = None
    say("validating the plant: pid with the log's gains")
    before, _ = validate(window, base, rate_hz=rate_hz, output=output)
    validation: dict[str, Any] = {"before_fit": before, "constants_before": base.to_dict()}
    if fit:
        say(f"fitting plant constants (at most {fit_evaluations} simulations)")
        result = fitting.fit_plant(
            window, base, rate_hz=rate_hz, output=output, max_evaluations=fit_evaluations
        )
        used = result.constants
        fit_record = result.to_dict()
        after, _ = validate(window, used, rate_hz=rate_hz, output=output)
        validation["after_fit"] = after
        for name in result.at_bound():
            warnings.append(
                f"fitted {name} = {getattr(used, name):.4g} sits at its bound "
                f"{fitting.BOUNDS[name]}: the log does not determine it"
            )
    final = validation.get("after_fit", validation["before_fit"])
    ref_kind = resolve_reference(reference, "pid")
    val_rms = float(final[ref_kind]["rms_error_difference_deg"])
    gate_ok = math.isfinite(val_rms) and val_rms <= VALIDATION_MAX_RMS_DEG
    validation["gate"] = {
        "reference": ref_kind,
        "rms_error_difference_deg": val_rms,
        "threshold_deg": VALIDATION_MAX_RMS_DEG,
        "passed": gate_ok,
        "forced": force and not gate_ok,
    }
    if not gate_ok:
        warnings.append(
            f"the log's own PID on the plant does not reproduce the log: RMS {val_rms:.2f} deg "
            f"> {VALIDATION_MAX_RMS_DEG:g} deg; "
            + ("ratios printed anyway (--force)" if force else "no ratios (--force to see them)")
        )
    ratios = gate_ok or force
    logged = logged_tracking(window)
    record: dict[str, Any] = {
        "log": log.path,
        "firmware": log.firmware,
        "frame": log.frame,
        "manoeuvre": {"number": number, **window.manoeuvre.to_dict()},
        "window": {
            "start_s": window.t_start_s,
            "end_s": window.t_end_s,
            "lead_s": window.manoeuvre.start_s - window.t_start_s,
            "log_samples": int(window.log_times().size),
            "command_time_s": window.command_time_s(),
        },
        "control_rate_hz": rate_hz,
        "output": output,
        "transport": transport,
        "interpolation": (
            "logged desired attitude (ATT, about 10 Hz) linearly interpolated to every "
            f"control sample ({rate_hz:g} Hz); simulated signals interpolated back onto the "
            "log's ATT sample times for every metric"
        ),
        "plant": used.to_dict(),
        "validation": validation,
        "fit": fit_record,
        "logged": tracking_metrics(window, logged),
        "controllers": {},
        "warnings": warnings,
        "ratios_shown": ratios,
        "airframe": used.airframe().name,
    }
    if window.view.rate_out is not None:  # the PID emulation against the logged outputs
        from tools.pid_check import pid_check

        record["pid_check"] = pid_check(window, used, window.params)
    res = CompareResult(record)
    for name in controllers:
        kind = resolve_reference(reference, name)
        say(f"flying {name} ({kind} reference, {transport})")
        path = out_dir / f"scenario-{kind}.toml"
        run = simulate(
            window,
            name,
            used,
            reference=kind,
            rate_hz=rate_hz,
            output=output,
            transport=transport,
            scenario_path=path,
        )
        res.runs[name] = run
        tr = sim_tracking(window, run)
        metrics = tracking_metrics(window, tr)
        metrics.update(own_response(window, run))
        logged_iae = record["logged"]["iae_deg_s"]
        record["controllers"][name] = {
            "reference": kind,
            "scenario": path.name,
            "steps": int(run.time_s.size),
            "wall_s": run.wall_s,
            "saturated_fraction": run.saturated_fraction,
            "peak_torque_nm": float(np.abs(run.torque_nm[:, AXES_INDEX[window.axis]]).max()),
            "torque_sign_changes_per_s": chattering_per_s(run, window.axis),
            **metrics,
            "iae_vs_logged_pid": (
                metrics["iae_deg_s"] / logged_iae
                if ratios and logged_iae and metrics["iae_deg_s"] is not None
                else None
            ),
            "rms_difference_to_log_deg": rms_difference_deg(logged, tr),
            "judgement": run.judgement,
        }
    record["generated_s"] = time.time()
    path = out_dir / "compare.json"
    path.write_text(json.dumps(jsonable(record), indent=2) + "\n", encoding="utf-8")
    res.files.append(path)
    if figures:
        say("drawing the figures")
        res.files += write_figures(window, logged, res.runs, out_dir)
    say("writing the report")
    res.files.append(write_report(record, out_dir, res.files))
    return res


VALIDATION_MAX_RMS_DEG = 3.0
"""The validation gate: ``pid`` with the log's own gains must reproduce the logged angle of
the manoeuvre's axis to this RMS (deg) over the window, or compare prints no ratios (the
Solo's turns: 0.8-1.0 deg with the default constants, 0.3-0.6 deg fitted)."""
