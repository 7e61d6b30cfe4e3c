"""Fingerprints of lockstep runs: the guard that a change leaves the flights as they were.

A fingerprint is a SHA-256 of what a run flew: the bridge's trace, the vehicle's final
state and counters, and the metrics record without its wall-clock fields. Two users share
the recipe and the scenarios:

- ``mavctl accel build`` (``mavctl.accel_build``) flies :func:`build_check` once from the
  sources and once compiled, and activates the build only when every run is identical;
- ``python -m bench.identity`` records and checks a larger grid (every bundled scenario,
  the noisy one below, several rates) from the sources, adding the bytes each side sent.

Besides the bundled scenarios both fly :data:`NOISY_TOML`: paper-nominal references with
sensor noise, a disturbance and a payload.
"""

from __future__ import annotations

import hashlib
import json
import tempfile
from pathlib import Path
from typing import Any

from mavctl.run.loop import LoopResult, run_inprocess
from mavctl.run.runner import RunSpec
from sitl_plant.scenario import Scenario, load_scenario

# Fields that depend on the wall clock, not on the trajectory.
WALL_KEYS = frozenset({"wall_s", "realtime_factor", "achieved_rate_hz"})
WALL_PREFIX = "latency_ms"

NOISY_NAME = "identity-noisy"
NOISY_TOML = """
name = "identity-noisy"
description = "paper-nominal references with sensor noise, a disturbance and a payload"
duration_s = 2.0

[[reference]]
time_s = 0.3
roll_deg = -10.0
pitch_deg = 10.0

[[reference]]
time_s = 1.0
yaw_deg = 170.0

[[disturbance]]
kind = "step"
start_s = 0.5
torque_nm = [0.2, -0.1, 0.05]

[plant]
payload_kg = 0.4

[sensors]
attitude_noise_deg = 0.2
gyro_noise_deg_s = 0.5
gyro_bias_deg_s = [0.1, -0.2, 0.05]
seed = 7
"""

TRACE_FIELDS = (
    "time_s",
    "angle_rad",
    "rate_rad_s",
    "ref_rad",
    "torque_nm",
    "sigma",
    "sigma_dot",
    "alpha",
    "saturated",
)

# (scenario, controller, output): every output mode and the three controller families
BUILD_CHECK_GRID = (
    ("paper-nominal", "aqcsm", "torque"),
    ("paper-nominal", "aqcsm", "motors"),
    ("paper-nominal", "aqcsm", "attitude-target"),
    ("paper-nominal", "smc", "torque"),
    ("paper-nominal", "pid", "motors"),
    ("paper-nominal", "aqcsm-tde", "torque"),
    (NOISY_NAME, "aqcsm", "motors"),
    (NOISY_NAME, "pid", "torque"),
)


def strip_wall(obj: Any) -> Any:
    """``obj`` without the figures that depend on the wall clock (rates, latencies)."""
    if isinstance(obj, dict):
        return {
            k: strip_wall(v)
            for k, v in obj.items()
            if k not in WALL_KEYS and not str(k).startswith(WALL_PREFIX)
        }
    if isinstance(obj, list):
        return [strip_wall(v) for v in obj]
    return obj


def noisy_scenario(folder: Path) -> Scenario:
    """:data:`NOISY_TOML`, written into ``folder`` and loaded."""
    path = folder / f"{NOISY_NAME}.toml"
    path.write_text(NOISY_TOML, encoding="utf-8")
    return load_scenario(str(path))


def trajectory(result: LoopResult) -> dict[str, str]:
    """The digests of what ``result`` flew: trace, vehicle, metrics (and the step count)."""
    tr = result.session.trace
    trace_h = hashlib.sha256()
    for name in TRACE_FIELDS:
        trace_h.update(name.encode())
        trace_h.update(repr(getattr(tr, name)).encode())
    v = result.vehicle
    vehicle_h = hashlib.sha256(
        repr((tuple(v.state), v.time_us, v.stats, v.armed, v.failsafe)).encode()
    )
    # the judge's verdict is derived from the trace; the fingerprint is of the trajectory
    # and of the metrics the trajectory gives, so a record made before the judge holds
    judged = {k: v for k, v in result.metrics.items() if k != "judgement"}
    metrics = json.dumps(strip_wall(judged), sort_keys=True)
    return {
        "trace": trace_h.hexdigest(),
        "vehicle": vehicle_h.hexdigest(),
        "metrics": hashlib.sha256(metrics.encode()).hexdigest(),
        "steps": str(len(tr.time_s)),
    }


def build_check() -> dict[str, str]:
    """One digest per run of :data:`BUILD_CHECK_GRID`, keyed scenario/controller/output."""
    with tempfile.TemporaryDirectory() as tmp:
        noisy = noisy_scenario(Path(tmp))
    scenarios = {NOISY_NAME: noisy, "paper-nominal": load_scenario("paper-nominal")}
    out: dict[str, str] = {}
    for scenario, controller, output in BUILD_CHECK_GRID:
        spec = RunSpec(scenarios[scenario], controller=controller, output=output)
        digests = trajectory(run_inprocess(spec))
        out[f"{scenario}/{controller}/{output}"] = json.dumps(digests, sort_keys=True)
    return out
