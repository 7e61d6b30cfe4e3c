"""The scenario a window becomes: the logged reference as steps, written as TOML."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from sitl_plant.scenario import (
    PlantChanges,
    ReferenceStep,
    Scenario,
)
from tools.compare import ReferenceKind
from tools.compare.constants import PlantConstants
from tools.compare.window import Window


def scenario_for(
    window: Window, kind: ReferenceKind, rate_hz: float, constants: PlantConstants, output: str
) -> Scenario:
    """The scenario of a window (reference steps at the control rate, plant constants)."""
    tau, ref = window.reference(kind, rate_hz)
    half = 0.5 / rate_hz
    # The shaped (logged) reference is a trajectory: each step also carries the
    # reference's own rate (forward difference over one control period), which AQCSM and
    # SMC feed forward (ė = Θ̇d − Θ̇). The command reference is a true step: no rate.
    rates = np.zeros_like(ref)
    if kind == "shaped" and tau.size > 1:
        rates[:-1] = np.diff(ref, axis=0) * rate_hz
    steps: list[ReferenceStep] = []
    last: tuple[float, ...] | None = None
    for k in range(tau.size):
        value = (float(ref[k, 0]), float(ref[k, 1]), float(ref[k, 2]))
        rate = (float(rates[k, 0]), float(rates[k, 1]), float(rates[k, 2]))
        if value + rate == last:
            continue
        t_k = 0.0 if k == 0 else float(tau[k]) - half
        if kind == "shaped":
            steps.append(ReferenceStep(t_k, *value, *rate))
        else:
            steps.append(ReferenceStep(t_k, *value))
        last = value + rate
    m = window.manoeuvre
    return Scenario(
        name=f"log-{window.axis}-{window.index}-{kind}",
        description=(
            f"{window.axis} manoeuvre {window.index} ({m.magnitude_deg:+.1f} deg at "
            f"{m.start_rel_s:.2f} s) of {Path(window.log_path).name}, {kind} reference"
        ),
        duration_s=window.duration_s,
        initial_rad=window.initial_rad(),
        references=tuple(steps),
        plant=PlantChanges(layout=constants.layout, airframe_overrides=constants.overrides()),
        output=output,
        source="compare",
    )


def _toml_float(x: float) -> str:
    return repr(float(x))


def write_scenario_toml(scenario: Scenario, path: Path, log_path: str) -> None:
    """Write ``scenario`` as a TOML file that :func:`load_scenario` reads back."""
    lines = [
        f"# Generated from {log_path}: the logged desired attitude, linearly interpolated",
        "# to the control rate (one step per control period, half a period early).",
        f"name = {json.dumps(scenario.name)}",
        f"description = {json.dumps(scenario.description)}",
        f"duration_s = {_toml_float(scenario.duration_s)}",
    ]
    if scenario.output is not None:
        lines.append(f"output = {json.dumps(scenario.output)}")
    r, p, y = scenario.initial_rad
    lines += [
        "",
        "[initial]",
        f"roll_deg = {_toml_float(math.degrees(r))}",
        f"pitch_deg = {_toml_float(math.degrees(p))}",
        f"yaw_deg = {_toml_float(math.degrees(y))}",
        "",
        "[plant]",
        f'layout = "{scenario.plant.layout or "x"}"',
        "",
        "[plant.airframe]",
    ]
    lines += [f"{k} = {_toml_float(v)}" for k, v in scenario.plant.airframe_overrides]
    for s in scenario.references:
        lines += ["", "[[reference]]", f"time_s = {_toml_float(s.time_s)}"]
        for key, value in (("roll_deg", s.roll_rad), ("pitch_deg", s.pitch_rad)):
            if value is not None:
                lines.append(f"{key} = {_toml_float(math.degrees(value))}")
        if s.yaw_rad is not None:
            lines.append(f"yaw_deg = {_toml_float(math.degrees(s.yaw_rad))}")
        for key, value in (
            ("roll_rate_deg_s", s.roll_rate_rad_s),
            ("pitch_rate_deg_s", s.pitch_rate_rad_s),
            ("yaw_rate_deg_s", s.yaw_rate_rad_s),
        ):
            if value is not None:
                lines.append(f"{key} = {_toml_float(math.degrees(value))}")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
