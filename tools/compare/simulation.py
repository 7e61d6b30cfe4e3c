"""Flying a window: each controller on the plant (UDP or in process), its options and
reference."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mavctl.run.loop import run_inprocess
from mavctl.run.runner import RunSpec, judge_run, trace_arrays
from mavctl.run.sitl import run_sitl
from sitl_plant.scenario import (
    Scenario,
    load_scenario,
)
from tools.compare import (
    DEFAULT_OUTPUT,
    DEFAULT_RATE_HZ,
    REFERENCE_CHOICES,
    TRANSPORTS,
    CompareError,
    FloatArray,
    ReferenceKind,
)
from tools.compare.constants import PlantConstants
from tools.compare.scenario import scenario_for, write_scenario_toml
from tools.compare.window import Window
from tools.legacy_params import modern_params


def resolve_reference(choice: str, controller: str) -> ReferenceKind:
    if choice == "auto":
        return "command" if controller == "pid" else "shaped"
    if choice not in ("shaped", "command"):
        raise CompareError(f"reference must be one of {REFERENCE_CHOICES}, not {choice!r}")
    return "command" if choice == "command" else "shaped"


def controller_options(controller: str, params: Mapping[str, float]) -> dict[str, Any]:
    """The log's own gains for ``pid`` as the registry's ArduCopter names (3.4+; older
    names are mapped first by :func:`tools.legacy_params.modern_params`). Only the names
    the PID uses are passed (the log holds other ATC_* names too, ATC_ANGLE_BOOST say)."""
    if controller != "pid":
        return {}
    from mavctl.control.pid import PidGains

    mapped, _ = modern_params(params)
    used = PidGains.param_names()
    return {k: float(v) for k, v in mapped.items() if k in used}


@dataclass(slots=True)
class SimRun:
    """One flight of a window on the plant, as the bridge saw it (scenario time)."""

    controller: str
    reference: ReferenceKind
    transport: str
    time_s: FloatArray
    angle_rad: FloatArray  # (n, 3), yaw unwrapped onto the reference's branch
    rate_rad_s: FloatArray  # (n, 3) body rates
    torque_nm: FloatArray  # (n, 3)
    saturated_fraction: float
    wall_s: float
    judgement: dict[str, Any] | None = None  # mavctl.judge, as in a metrics record


def _spec(
    window: Window,
    scenario: Scenario,
    controller: str,
    constants: PlantConstants,
    rate_hz: float,
    output: str,
) -> RunSpec:
    return RunSpec(
        scenario=scenario,
        controller=controller,
        output=output,
        timing="lockstep",
        control_rate_hz=rate_hz,
        physics_rate_hz=max(1000.0, rate_hz),
        controller_options=controller_options(controller, window.params),
        airframe=constants.airframe(),
    )


def _sim_run(
    controller: str, kind: ReferenceKind, transport: str, trace: Any, wall: float, spec: RunSpec
) -> SimRun:
    judgement = judge_run(spec, trace_arrays(trace)).as_dict()
    t = np.asarray(trace.time_s, dtype=np.float64)
    ang = np.asarray(trace.angle_rad, dtype=np.float64).reshape(-1, 3)
    ref = np.asarray(trace.ref_rad, dtype=np.float64).reshape(-1, 3)
    if t.size == 0:
        raise CompareError(f"{controller}: the run produced no control step")
    yaw = np.unwrap(ang[:, 2])
    yaw += 2.0 * math.pi * round(float(ref[0, 2] - yaw[0]) / (2.0 * math.pi))
    ang = np.column_stack([ang[:, 0], ang[:, 1], yaw])
    sat = np.asarray(trace.saturated, dtype=bool).reshape(-1, 3)
    return SimRun(
        controller=controller,
        reference=kind,
        transport=transport,
        time_s=t,
        angle_rad=ang,
        rate_rad_s=np.asarray(trace.rate_rad_s, dtype=np.float64).reshape(-1, 3),
        torque_nm=np.asarray(trace.torque_nm, dtype=np.float64).reshape(-1, 3),
        saturated_fraction=float(sat.any(axis=1).mean()) if sat.size else 0.0,
        wall_s=wall,
        judgement=judgement,
    )


def simulate(
    window: Window,
    controller: str,
    constants: PlantConstants,
    *,
    reference: ReferenceKind,
    rate_hz: float = DEFAULT_RATE_HZ,
    output: str = DEFAULT_OUTPUT,
    transport: str = "inprocess",
    scenario_path: Path | None = None,
    timeout_s: float | None = None,
) -> SimRun:
    """Fly ``window`` with ``controller``; over UDP the plant loads ``scenario_path``."""
    scenario = scenario_for(window, reference, rate_hz, constants, output)
    if transport == "udp":
        if scenario_path is None:
            raise CompareError("a UDP run needs a scenario file for the plant")
        write_scenario_toml(scenario, scenario_path, window.log_path)
        loaded = load_scenario(str(scenario_path))  # what the plant flies, read back
        spec = _spec(window, loaded, controller, constants, rate_hz, output)
        result = asyncio.run(run_sitl(spec, scenario_arg=scenario_path, timeout_s=timeout_s))
        return _sim_run(controller, reference, transport, result.session.trace, result.wall_s, spec)
    if transport != "inprocess":
        raise CompareError(f"transport must be one of {TRANSPORTS}, not {transport!r}")
    if scenario_path is not None:
        write_scenario_toml(scenario, scenario_path, window.log_path)
        scenario = load_scenario(str(scenario_path))
    spec = _spec(window, scenario, controller, constants, rate_hz, output)
    res = run_inprocess(spec)
    return _sim_run(controller, reference, transport, res.session.trace, res.wall_s, spec)
