"""The comparison's figures and report (report.md, compare.json)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tools.compare import DEG
from tools.compare.simulation import SimRun
from tools.compare.tracking import Tracking, desired_rate, sim_tracking
from tools.compare.window import AXES_INDEX, Window

_COLOURS = {"aqcsm": "tab:blue", "smc": "tab:orange", "pid": "tab:green"}


def write_figures(
    window: Window, logged: Tracking, runs: Mapping[str, SimRun], out_dir: Path
) -> list[Path]:
    """tracking_errors.png (rate and angle errors, as in the paper's last figure) and
    angles.png (roll, pitch, yaw: logged desired, logged actual, each controller)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = window.manoeuvre
    axis = window.axis
    files: list[Path] = []
    sims = {name: sim_tracking(window, run) for name, run in runs.items()}
    fig, axes = plt.subplots(2, 1, figsize=(8.0, 6.0), sharex=True)
    ax_rate, ax_err = axes
    if logged.rate_error_rad_s is not None:
        ax_rate.plot(
            logged.time_s, logged.rate_error_rad_s * DEG, "k.-", label="logged (ArduCopter PID)"
        )
    ax_err.plot(logged.time_s, logged.error_rad * DEG, "k.-", label="logged (ArduCopter PID)")
    for name, run in runs.items():
        colour = _COLOURS.get(name)
        t_rel = run.time_s + window.t_start_s - m.start_s
        des = window.desired(run.time_s + window.t_start_s)[:, AXES_INDEX[axis]]
        err = (des - run.angle_rad[:, AXES_INDEX[axis]]) * DEG
        label = f"{name} (sim, {run.reference} ref)"
        ax_err.plot(t_rel, err, color=colour, lw=1.0, label=label)
        tr = sims[name]
        if tr.rate_error_rad_s is not None and axis == "yaw":
            rate_des = desired_rate(window, run.time_s + window.t_start_s)
            ax_rate.plot(
                t_rel, (rate_des - run.rate_rad_s[:, 2]) * DEG, color=colour, lw=1.0, label=label
            )
    ax_rate.set_ylabel(f"{axis}-rate error (deg/s)")
    ax_err.set_ylabel(f"{axis} error (deg)")
    ax_err.set_xlabel("time since manoeuvre start (s)")
    for a in axes:
        a.axvspan(0.0, m.end_s - m.start_s, color="0.9", zorder=0)
        a.grid(True, lw=0.3)
    ax_rate.legend(fontsize=7, loc="best", framealpha=0.6)
    ax_rate.set_title(
        f"{Path(window.log_path).name}: {axis} manoeuvre {window.index} "
        f"({m.magnitude_deg:+.1f} deg); errors vs the logged demand",
        fontsize=9,
    )
    fig.tight_layout()
    path = out_dir / "tracking_errors.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    files.append(path)

    fig, axes = plt.subplots(3, 1, figsize=(8.0, 7.5), sharex=True)
    t_log = window.log_times()
    t_rel_log = t_log - m.start_s
    act = window.actual(t_log) * DEG
    des = window.desired(t_log) * DEG
    for i, name in enumerate(("roll", "pitch", "yaw")):
        a = axes[i]
        a.plot(t_rel_log, des[:, i], "k--", lw=1.0, label="logged desired")
        a.plot(t_rel_log, act[:, i], "k.-", lw=1.0, label="logged actual")
        for cname, run in runs.items():
            t_rel = run.time_s + window.t_start_s - m.start_s
            a.plot(
                t_rel,
                run.angle_rad[:, i] * DEG,
                color=_COLOURS.get(cname),
                lw=1.0,
                label=f"{cname} (sim)",
            )
        a.set_ylabel(f"{name} (deg)")
        a.grid(True, lw=0.3)
    axes[0].legend(fontsize=7, loc="best", framealpha=0.6)
    axes[2].set_xlabel("time since manoeuvre start (s)")
    fig.tight_layout()
    path = out_dir / "angles.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    files.append(path)
    return files


def _fmt(v: Any, digits: int = 2) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def write_report(record: Mapping[str, Any], out_dir: Path, files: Sequence[Path]) -> Path:
    """report.md: what was flown, plant validation, fit, and each controller's tracking."""
    m = record["manoeuvre"]
    axis = m["axis"]
    lines = [
        f"# {Path(record['log']).name}: {axis} manoeuvre {m['number']}",
        "",
        f"Firmware {record.get('firmware') or 'unknown'}, "
        f"frame {record.get('frame') or 'unknown'}. "
        f"Manoeuvre {m['magnitude_deg']:+.1f} deg from {m['start_rel_s']:.2f} s to "
        f"{m['end_rel_s']:.2f} s (mode {m['mode']}); window from "
        f"{record['window']['lead_s']:.2f} s before its start to 1.5 s after its end, "
        f"{record['window']['log_samples']} log samples.",
        "",
        f"Plant: output `{record['output']}`, control {record['control_rate_hz']:g} Hz, "
        f"{record['transport']} lockstep. Timing: {record['interpolation']}.",
        "",
        "## Plant validation",
        "",
        "`pid` with the log's own ATC_* gains against the logged reference; RMS over the "
        "window of (logged tracking error - simulated tracking error), i.e. of the difference "
        "between the logged and the simulated angle:",
        "",
        "| constants | command reference (deg) | shaped reference (deg) |",
        "|---|---|---|",
    ]
    val = record["validation"]
    for key, label in (("before_fit", "before fit"), ("after_fit", "after fit")):
        if key in val:
            v = val[key]
            lines.append(
                f"| {label} | {_fmt(v['command']['rms_error_difference_deg'])} | "
                f"{_fmt(v['shaped']['rms_error_difference_deg'])} |"
            )
    lines += [
        "",
        "The command reference is the step that ArduCopter's input shaper turned into the logged "
        "(shaped) demand; feeding `pid` the shaped demand shapes it twice.",
        "",
        "Constants used for the comparison: "
        + ", ".join(
            f"{k} = {record['plant'][k]:.5g}"
            for k in ("yaw_torque_per_thrust_m", "motor_time_constant_s", "motor_max_thrust_n")
        )
        + f" ({record['plant']['source']}).",
        "",
    ]
    fit = record.get("fit")
    if fit:
        lines += [
            "## Fit",
            "",
            f"Least squares ({fit['method']}) on the yaw residual of `pid` (command "
            f"reference), {fit['evaluations']} simulations: RMS {fit['rms_before_deg']:.3f} -> "
            f"{fit['rms_after_deg']:.3f} deg ({fit['improvement_pct']:.1f} % lower).",
            "",
            "| constant | start | fitted | bounds |",
            "|---|---|---|---|",
        ]
        for k in fit["fitted_names"]:
            v = fit["fitted"][k]
            lo, hi = fit["bounds"][k]
            lines.append(f"| {k} | {fit['initial'][k]:.5g} | {v:.5g} | [{lo:g}, {hi:g}] |")
        lines.append("")
    lg = record["logged"]
    lines += [
        "## Tracking of the logged demand",
        "",
        "From the manoeuvre start to 1.5 s after its end, on the log's sample times "
        f"(errors vs the logged desired {axis}; rate error vs its time derivative):",
        "",
        "| controller | reference | IAE deg·s | IAE / logged | RMS deg | max deg | t90 s | "
        "overshoot % | rate IAE deg | saturated % |",
        "|---|---|---|---|---|---|---|---|---|---|",
        f"| logged ArduCopter PID | - | {_fmt(lg['iae_deg_s'])} | 1.00 | "
        f"{_fmt(lg['rms_error_deg'])} | {_fmt(lg['max_error_deg'])} | "
        f"{_fmt(lg['time_to_90pct_s'])} | {_fmt(lg['overshoot_pct'], 1)} | "
        f"{_fmt(lg.get('rate_iae_deg'))} | - |",
    ]
    for name, c in record["controllers"].items():
        lines.append(
            f"| {name} (sim) | {c['reference']} | {_fmt(c['iae_deg_s'])} | "
            f"{_fmt(c['iae_vs_logged_pid'])} | {_fmt(c['rms_error_deg'])} | "
            f"{_fmt(c['max_error_deg'])} | {_fmt(c['time_to_90pct_s'])} | "
            f"{_fmt(c['overshoot_pct'], 1)} | {_fmt(c.get('rate_iae_deg'))} | "
            f"{_fmt(100.0 * c['saturated_fraction'], 1)} |"
        )
    lines += ["", "Files: " + ", ".join(f"`{f.name}`" for f in files), ""]
    path = out_dir / "report.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


def jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, np.floating):
        return jsonable(float(value))
    if isinstance(value, np.integer):
        return int(value)
    return value
