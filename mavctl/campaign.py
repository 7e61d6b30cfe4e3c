"""Robustness campaigns: many in-process runs over sampled scenarios, on a pool or on Dask.

A campaign spec (TOML, bundled under ``mavctl/campaigns/`` or any file) names a base
scenario, the controllers to compare and the parameters to vary, each with a distribution.
Every sample is one scenario drawn from those distributions and flown by every controller
in the in-process lockstep loop (``mavctl.loop.run_inprocess``: the same code and bytes as
the UDP loop, so the same trajectories).

Reproducibility: sample ``i``'s value of parameter ``p`` comes from its own generator,
seeded by ``SeedSequence(seed, spawn_key=(i, crc32(p)))``. So a sample does not depend on the
number of samples, on the batching, on the backend or on the number of workers, and adding a
parameter to a spec does not change the values drawn for the others.

Durability: finished batches are appended to ``results.jsonl`` in the output folder (one
row per sample and controller, keyed by the sample index), so an interrupted campaign
resumes from what is on disk; a sample counts as done only when the rows of all its
controllers are there, and rows are deduplicated by (sample, controller). A batch whose
worker dies is sent again; a sample that kills its worker every time is recorded as
"worker lost" instead of stopping the campaign. At the end the rows go to
``results.parquet`` (pyarrow) or ``results.csv``, with ``summary.json`` and figures
(``mavctl.campaign_report``).
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import importlib
import json
import math
import multiprocessing
import os
import sys
import time
import zlib
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import IO, Any, Protocol

import numpy as np

from mavctl.control.base import AXES
from mavctl.control.registry import REGISTRY
from mavctl.metrics import AXIS_METRIC_KEYS
from mavctl.tomlfiles import bundled_names, read_named_toml
from sitl_plant.scenario import (
    PAPER_DELTA_I,
    Disturbance,
    Matrix3,
    Scenario,
    ScenarioError,
    load_scenario,
)

DISTRIBUTIONS = ("uniform", "normal", "choice", "grid")
BACKENDS = ("local", "dask")
JOURNAL = "results.jsonl"
MANIFEST = "campaign.json"
# A run whose final error on any axis is at least this large has lost the attitude.
DIVERGED_ERROR_DEG = 30.0
# Tries of a batch before its samples are run one at a time, alone on the pool.
BATCH_ATTEMPTS = 2
# Largest number of samples in a batch (bounds the work lost to a dying worker).
MAX_BATCH = 8

Row = dict[str, Any]


class CampaignError(ValueError):
    """A campaign spec or output folder is unusable; the message says what and where."""


# ---------------------------------------------------------------------------------------
# The parameters a spec may vary


@dataclass(frozen=True, slots=True)
class ParameterKind:
    """What a varied parameter means: its unit is in its name; ``minimum`` bounds it."""

    help: str
    minimum: float | None = None
    exclusive_minimum: bool = False
    supported: bool = True


def _kinds() -> dict[str, ParameterKind]:
    kinds: dict[str, ParameterKind] = {}
    for axis in AXES:
        kinds[f"disturbance_{axis}_nm"] = ParameterKind(
            f"external {axis} torque, N·m (a step from the onset, or the amplitude of a sine)"
        )
        kinds[f"disturbance_{axis}_onset_s"] = ParameterKind(
            f"when the {axis} disturbance starts, s of scenario time", 0.0
        )
        kinds[f"disturbance_{axis}_frequency_hz"] = ParameterKind(
            f"{axis} disturbance frequency, Hz (0: a step)", 0.0
        )
    kinds.update(
        {
            "disturbance_onset_s": ParameterKind(
                "onset of every axis' disturbance, s (a per-axis onset takes precedence)", 0.0
            ),
            "disturbance_frequency_hz": ParameterKind(
                "frequency of every axis' disturbance, Hz (0: a step; per axis takes precedence)",
                0.0,
            ),
            "payload_kg": ParameterKind("payload at the centre of mass, kg", 0.0),
            "inertia_delta_scale": ParameterKind(
                "multiple of the paper's ΔI applied to the plant inertia (I0 + sign·scale·ΔI)"
            ),
            "inertia_delta_sign": ParameterKind(
                "sign of ΔI: -1 is I0 − ΔI (the default, docs/decisions.md point 7), +1 the "
                "literal I0 + ΔI"
            ),
            "motor_time_constant_s": ParameterKind(
                "motor thrust lag, s (motors output only)", 0.0, True
            ),
            "yaw_torque_per_thrust_m": ParameterKind(
                "yaw torque per newton of thrust c, m (motors output only)", 0.0, True
            ),
            "motor_max_thrust_n": ParameterKind(
                "maximum thrust per motor, N (motors output only)", 0.0, True
            ),
            "attitude_noise_deg": ParameterKind("attitude noise, deg (1 sigma)", 0.0),
            "gyro_noise_deg_s": ParameterKind("gyro noise, deg/s (1 sigma)", 0.0),
            "gyro_bias_deg_s": ParameterKind("gyro bias on every axis, deg/s"),
            "control_rate_hz": ParameterKind("control rate, Hz", 0.0, True),
            "link_loss_fraction": ParameterKind("link datagram loss", supported=False),
            "link_delay_ms": ParameterKind("link delay, ms", supported=False),
            "link_jitter_ms": ParameterKind("link jitter, ms", supported=False),
        }
    )
    return kinds


PARAMETERS: dict[str, ParameterKind] = _kinds()


@dataclass(frozen=True, slots=True)
class Parameter:
    """One varied parameter and its distribution.

    uniform: ``low`` ≤ x < ``high``; normal: ``mean``, ``std``, clipped to [``low``,
    ``high``] where given; choice: one of ``values`` (``weights`` optional); grid: the
    ``values`` (or ``count`` points from ``low`` to ``high``), combined as a full factorial
    with every other grid parameter.
    """

    name: str
    distribution: str
    low: float | None = None
    high: float | None = None
    mean: float = 0.0
    std: float = 0.0
    values: tuple[float, ...] = ()
    weights: tuple[float, ...] | None = None

    def draw(self, rng: np.random.Generator) -> float:
        if self.distribution == "uniform":
            assert self.low is not None and self.high is not None
            return float(rng.uniform(self.low, self.high))
        if self.distribution == "normal":
            x = float(rng.normal(self.mean, self.std))
            if self.low is not None:
                x = max(x, self.low)
            if self.high is not None:
                x = min(x, self.high)
            return x
        if self.distribution == "choice":
            p = None if self.weights is None else np.asarray(self.weights) / sum(self.weights)
            return float(self.values[int(rng.choice(len(self.values), p=p))])
        raise AssertionError(f"{self.distribution} parameters are not drawn")

    def describe(self) -> dict[str, Any]:
        out: dict[str, Any] = {"distribution": self.distribution}
        for key in ("low", "high"):
            if getattr(self, key) is not None:
                out[key] = getattr(self, key)
        if self.distribution == "normal":
            out.update(mean=self.mean, std=self.std)
        if self.values:
            out["values"] = list(self.values)
        if self.weights is not None:
            out["weights"] = list(self.weights)
        return out


@dataclass(frozen=True, slots=True)
class CampaignSpec:
    """A validated campaign: what to fly, what to vary, how many samples, which seed."""

    name: str
    description: str
    scenario: Scenario
    controllers: tuple[str, ...]
    parameters: tuple[Parameter, ...]
    samples: int
    seed: int
    output: str = "torque"
    control_rate_hz: float = 1000.0
    controller_options: dict[str, dict[str, Any]] = field(default_factory=dict)
    envelope: tuple[str, str] | None = None
    source: str = ""

    @property
    def grid(self) -> tuple[Parameter, ...]:
        return tuple(p for p in self.parameters if p.distribution == "grid")

    @property
    def grid_cells(self) -> int:
        return math.prod(len(p.values) for p in self.grid)

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parameters)

    def fingerprint(self) -> str:
        """What makes two runs of this spec comparable (everything but the sample count)."""
        scenario = asdict(self.scenario)
        scenario.pop("source", None)
        data = {
            "scenario": scenario,
            "controllers": self.controllers,
            "parameters": [asdict(p) for p in self.parameters],
            "seed": self.seed,
            "output": self.output,
            "control_rate_hz": self.control_rate_hz,
            "controller_options": self.controller_options,
        }
        text = json.dumps(data, sort_keys=True, default=repr)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


# ---------------------------------------------------------------------------------------
# Loading a spec


def bundled_campaigns() -> list[str]:
    return bundled_names("mavctl", "campaigns")


def _number(table: dict[str, Any], key: str, where: str) -> float:
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise CampaignError(f"{where}: {key!r} must be a finite number, not {value!r}")
    return float(value)


def _numbers(table: dict[str, Any], key: str, where: str) -> tuple[float, ...]:
    value = table[key]
    if not isinstance(value, list) or not value:
        raise CampaignError(f"{where}: {key!r} must be a non-empty list of numbers")
    return tuple(_number({key: v}, key, where) for v in value)


def _check_keys(table: dict[str, Any], allowed: set[str], where: str) -> None:
    unknown = set(table) - allowed
    if unknown:
        raise CampaignError(f"{where}: unknown key(s) {sorted(unknown)}; allowed {sorted(allowed)}")


def _parameter(name: str, table: Any, where: str) -> Parameter:
    w = f"{where} [vary.{name}]"
    if name not in PARAMETERS:
        raise CampaignError(f"{w}: unknown parameter; known: {', '.join(PARAMETERS)}")
    kind = PARAMETERS[name]
    if not kind.supported:
        raise CampaignError(
            f"{w}: {kind.help} is not supported yet: the in-process loop has no link faults; "
            "remove it from the spec"
        )
    if not isinstance(table, dict):
        raise CampaignError(f"{w}: must be a table")
    dist = table.get("distribution")
    if dist not in DISTRIBUTIONS:
        raise CampaignError(f"{w}: distribution must be one of {DISTRIBUTIONS}, not {dist!r}")
    keys = {
        "uniform": {"low", "high"},
        "normal": {"mean", "std", "low", "high"},
        "choice": {"values", "weights"},
        "grid": {"values", "low", "high", "count"},
    }[dist]
    _check_keys(table, keys | {"distribution"}, w)
    low = _number(table, "low", w) if "low" in table else None
    high = _number(table, "high", w) if "high" in table else None
    p = Parameter(name, dist, low, high)
    if dist == "uniform":
        if low is None or high is None or not low < high:
            raise CampaignError(f"{w}: uniform needs low < high")
    elif dist == "normal":
        if "mean" not in table or "std" not in table:
            raise CampaignError(f"{w}: normal needs mean and std")
        std = _number(table, "std", w)
        if std < 0.0:
            raise CampaignError(f"{w}: std must not be negative")
        if low is not None and high is not None and not low <= high:
            raise CampaignError(f"{w}: low must not exceed high")
        p = replace(p, mean=_number(table, "mean", w), std=std)
    elif dist == "choice":
        if "values" not in table:
            raise CampaignError(f"{w}: choice needs values")
        weights = _numbers(table, "weights", w) if "weights" in table else None
        values = _numbers(table, "values", w)
        if weights is not None and (
            len(weights) != len(values) or min(weights) < 0 or sum(weights) <= 0
        ):
            raise CampaignError(f"{w}: weights must be one non-negative number per value")
        p = replace(p, values=values, weights=weights)
    else:
        if "values" in table:
            if {"low", "high", "count"} & set(table):
                raise CampaignError(f"{w}: a grid takes values, or low, high and count")
            values = _numbers(table, "values", w)
        else:
            count = table.get("count")
            if low is None or high is None or not isinstance(count, int) or count < 1:
                raise CampaignError(f"{w}: a grid needs values, or low, high and count ≥ 1")
            values = tuple(float(v) for v in np.linspace(low, high, count))
        p = Parameter(name, dist, values=values)
    _check_support(p, kind, w)
    return p


def _check_support(p: Parameter, kind: ParameterKind, where: str) -> None:
    """Refuse distributions whose support leaves the parameter's domain."""
    if p.name == "inertia_delta_sign":
        if p.distribution not in ("choice", "grid") or not set(p.values) <= {-1.0, 1.0}:
            raise CampaignError(f"{where}: the sign is a choice or grid over -1 and 1")
        return
    if kind.minimum is None:
        return
    if p.distribution in ("choice", "grid"):
        lowest: float | None = min(p.values)
    elif p.distribution == "uniform":
        lowest = p.low
    else:
        lowest = p.low  # unclipped normal draws are checked per sample
    if lowest is None:
        return
    if lowest < kind.minimum or (kind.exclusive_minimum and lowest <= kind.minimum):
        op = ">" if kind.exclusive_minimum else "≥"
        raise CampaignError(
            f"{where}: {p.name} must be {op} {kind.minimum:g}, the spec allows {lowest:g}"
        )


def _read_spec(name_or_path: str) -> tuple[dict[str, Any], str]:
    return read_named_toml("mavctl", "campaigns", name_or_path, "campaign", CampaignError)


def load_campaign(name_or_path: str) -> CampaignSpec:
    """Load and validate a campaign spec by bundled name or path (raises CampaignError)."""
    data, source = _read_spec(name_or_path)
    return parse_campaign(data, source, where=f"campaign {name_or_path}")


def parse_campaign(data: dict[str, Any], source: str = "", where: str = "campaign") -> CampaignSpec:
    """Validate the table of a campaign spec (the parsed TOML)."""
    _check_keys(
        data,
        {
            "name",
            "description",
            "scenario",
            "controllers",
            "controller_options",
            "samples",
            "seed",
            "output",
            "control_rate_hz",
            "vary",
            "envelope",
        },
        where,
    )
    if "scenario" not in data:
        raise CampaignError(f"{where}: missing 'scenario' (a bundled scenario or a TOML path)")
    scenario_arg = str(data["scenario"])
    if source and not source.startswith("bundled:") and not Path(scenario_arg).is_absolute():
        near = Path(source).parent / scenario_arg
        if near.is_file():
            scenario_arg = str(near)
    try:
        scenario = load_scenario(scenario_arg)
    except ScenarioError as exc:
        raise CampaignError(f"{where}: {exc}") from None
    controllers = data.get("controllers")
    if (
        not isinstance(controllers, list)
        or not controllers
        or not all(isinstance(c, str) for c in controllers)
    ):
        raise CampaignError(f"{where}: 'controllers' must be a non-empty list of names")
    for c in controllers:
        if c not in REGISTRY:
            raise CampaignError(f"{where}: unknown controller {c!r}; known: {', '.join(REGISTRY)}")
    if len(set(controllers)) != len(controllers):
        raise CampaignError(f"{where}: a controller is listed twice")
    options = data.get("controller_options", {})
    if not isinstance(options, dict) or not all(
        k in controllers and isinstance(v, dict) for k, v in options.items()
    ):
        raise CampaignError(
            f"{where}: [controller_options.NAME] tables must name listed controllers"
        )
    vary = data.get("vary", {})
    if not isinstance(vary, dict):
        raise CampaignError(f"{where}: [vary] must be a table of parameters")
    params = tuple(_parameter(name, table, where) for name, table in vary.items())
    seed = data.get("seed")
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise CampaignError(f"{where}: 'seed' must be a non-negative integer")
    grid_cells = math.prod(len(p.values) for p in params if p.distribution == "grid")
    samples = data.get(
        "samples", grid_cells if any(p.distribution == "grid" for p in params) else None
    )
    if not isinstance(samples, int) or isinstance(samples, bool) or samples < 1:
        raise CampaignError(f"{where}: 'samples' must be a positive integer")
    output = data.get("output", scenario.output or "torque")
    if output not in ("torque", "motors"):
        raise CampaignError(f"{where}: output must be 'torque' or 'motors'")
    rate = _number(data, "control_rate_hz", where) if "control_rate_hz" in data else 1000.0
    if not 0.0 < rate <= 10_000.0:
        raise CampaignError(f"{where}: control_rate_hz must be in (0, 10000]")
    envelope = _envelope(data.get("envelope"), params, where)
    return CampaignSpec(
        name=str(data.get("name", Path(source).stem if source else "campaign")),
        description=str(data.get("description", "")),
        scenario=scenario,
        controllers=tuple(controllers),
        parameters=params,
        samples=samples,
        seed=seed,
        output=output,
        control_rate_hz=rate,
        controller_options={k: dict(v) for k, v in options.items()},
        envelope=envelope,
        source=source,
    )


def _envelope(value: Any, params: tuple[Parameter, ...], where: str) -> tuple[str, str] | None:
    names = [p.name for p in params]
    allowed = names + DERIVED_COLUMNS
    if value is None:
        return (names[0], names[1]) if len(names) >= 2 else None
    if not isinstance(value, dict) or set(value) != {"x", "y"}:
        raise CampaignError(f"{where}: [envelope] needs x and y (parameter names)")
    x, y = value["x"], value["y"]
    for v in (x, y):
        if v not in allowed:
            raise CampaignError(f"{where}: [envelope] {v!r} is not one of {allowed}")
    return (str(x), str(y))


# ---------------------------------------------------------------------------------------
# Sampling


def _stream(seed: int, index: int, name: str) -> np.random.Generator:
    key = zlib.crc32(name.encode())
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(index, key)))


def sample_parameters(spec: CampaignSpec, index: int) -> dict[str, float]:
    """The parameter values of sample ``index`` (depends only on the spec and the index)."""
    if index < 0:
        raise ValueError("sample indices start at 0")
    grid = spec.grid
    cell: dict[str, float] = {}
    if grid:
        shape = tuple(len(p.values) for p in grid)
        where = np.unravel_index(index % spec.grid_cells, shape)
        cell = {p.name: p.values[int(i)] for p, i in zip(grid, where, strict=True)}
    return {
        p.name: cell[p.name] if p.name in cell else p.draw(_stream(spec.seed, index, p.name))
        for p in spec.parameters
    }


DERIVED_COLUMNS = ["disturbance_max_nm", "inertia_min_eig_kgm2"]
"""Columns computed from the drawn parameters: the largest disturbance magnitude over the
axes, and the smallest principal moment of the plant inertia (≤ 0: not a rigid body)."""


@dataclass(frozen=True, slots=True)
class Sample:
    """One drawn scenario: what the controllers fly, or why it cannot be flown."""

    index: int
    values: dict[str, float]
    scenario: Scenario
    control_rate_hz: float
    derived: dict[str, float | None]
    invalid: str = ""


def _axis_value(values: dict[str, float], axis: str, what: str, default: float) -> float:
    specific = f"disturbance_{axis}_{what}"
    if specific in values:
        return values[specific]
    return values.get(f"disturbance_{what}", default)


def build_sample(spec: CampaignSpec, index: int) -> Sample:
    """Sample ``index`` as a scenario (the base with the drawn changes applied)."""
    v = sample_parameters(spec, index)
    base = spec.scenario
    problems = []
    for name, x in v.items():
        kind = PARAMETERS[name]
        if kind.minimum is not None and (
            x < kind.minimum or (kind.exclusive_minimum and x <= kind.minimum)
        ):
            problems.append(f"{name} = {x:.6g} is outside its domain")
    disturbances = list(base.disturbances)
    for i, axis in enumerate(AXES):
        key = f"disturbance_{axis}_nm"
        if key not in v or v[key] == 0.0:
            continue
        torque = [0.0, 0.0, 0.0]
        torque[i] = v[key]
        freq = _axis_value(v, axis, "frequency_hz", 0.0)
        disturbances.append(
            Disturbance(
                "sine" if freq > 0.0 else "step",
                (torque[0], torque[1], torque[2]),
                start_s=_axis_value(v, axis, "onset_s", 0.0),
                frequency_hz=freq,
            )
        )
    plant = base.plant
    if "payload_kg" in v:
        plant = replace(plant, payload_kg=v["payload_kg"])
    if "inertia_delta_scale" in v or "inertia_delta_sign" in v:
        k = v.get("inertia_delta_sign", -1.0) * v.get("inertia_delta_scale", 1.0)
        delta: Matrix3 = (
            (k * PAPER_DELTA_I[0][0], k * PAPER_DELTA_I[0][1], k * PAPER_DELTA_I[0][2]),
            (k * PAPER_DELTA_I[1][0], k * PAPER_DELTA_I[1][1], k * PAPER_DELTA_I[1][2]),
            (k * PAPER_DELTA_I[2][0], k * PAPER_DELTA_I[2][1], k * PAPER_DELTA_I[2][2]),
        )
        plant = replace(plant, inertia_delta_kgm2=delta, inertia_delta_source=f"{k:+.6g} x paper")
    overrides = dict(plant.airframe_overrides)
    for name in ("motor_time_constant_s", "yaw_torque_per_thrust_m", "motor_max_thrust_n"):
        if name in v:
            overrides[name] = v[name]
    plant = replace(plant, airframe_overrides=tuple(sorted(overrides.items())))
    sensors = base.sensors
    if "attitude_noise_deg" in v:
        sensors = replace(sensors, attitude_noise_rad=math.radians(v["attitude_noise_deg"]))
    if "gyro_noise_deg_s" in v:
        sensors = replace(sensors, gyro_noise_rad_s=math.radians(v["gyro_noise_deg_s"]))
    if "gyro_bias_deg_s" in v:
        b = math.radians(v["gyro_bias_deg_s"])
        sensors = replace(sensors, gyro_bias_rad_s=(b, b, b))
    noise_seed = int(
        np.random.SeedSequence(
            spec.seed, spawn_key=(index, zlib.crc32(b"sensor-noise"))
        ).generate_state(1)[0]
    )
    sensors = replace(sensors, seed=noise_seed)
    scenario = replace(
        base,
        name=f"{spec.name}#{index}",
        disturbances=tuple(disturbances),
        plant=plant,
        sensors=sensors,
    )
    rate = v.get("control_rate_hz", spec.control_rate_hz)
    if not 0.0 < rate <= 10_000.0:
        problems.append(f"control_rate_hz = {rate:.6g} is outside (0, 10000]")
    from mavctl.airframe import SOLO
    from sitl_plant.vehicle import plant_params_for

    inertia = np.array(SOLO.inertia_kgm2) + np.array(plant.inertia_delta_kgm2)
    min_eig = float(np.linalg.eigvalsh(inertia)[0])
    if not problems:
        try:  # the plant's own checks: positive definite inertia, able to hover, ...
            plant_params_for(scenario, max(1000.0, rate))
        except ValueError as exc:
            problems.append(str(exc))
    dist_max = max(
        (abs(v[f"disturbance_{a}_nm"]) for a in AXES if f"disturbance_{a}_nm" in v), default=0.0
    )
    derived: dict[str, float | None] = {
        "disturbance_max_nm": dist_max,
        "inertia_min_eig_kgm2": min_eig,
    }
    return Sample(index, v, scenario, rate, derived, "; ".join(problems))


# ---------------------------------------------------------------------------------------
# Running one sample (in a worker)


def metric_columns() -> list[str]:
    return [f"{axis}_{key}" for axis in AXES for key in AXIS_METRIC_KEYS]


def columns(spec: CampaignSpec) -> list[str]:
    """The result table's columns, in order."""
    return [
        "sample",
        "controller",
        *spec.parameter_names,
        *DERIVED_COLUMNS,
        "settled",
        "failure",
        *metric_columns(),
    ]


def _finite(x: Any) -> float | None:
    if x is None:
        return None
    f = float(x)
    return f if math.isfinite(f) else None


def judge(axes: dict[str, dict[str, Any]]) -> tuple[bool, str]:
    """Settled (every stepped axis has a settling time) and the failure reason if not."""
    if not axes:
        return False, "no samples"
    diverged = []
    unsettled = []
    for axis in AXES:
        m = axes.get(axis, {})
        sse = _finite(m.get("steady_state_error_deg"))
        if sse is None or abs(sse) >= DIVERGED_ERROR_DEG:
            diverged.append(axis)
        elif (_finite(m.get("step_deg")) or 0.0) != 0.0 and m.get("settling_time_s") is None:
            unsettled.append(axis)
    if diverged:
        return False, "diverged: " + ", ".join(diverged)
    if unsettled:
        return False, "not settled: " + ", ".join(unsettled)
    return True, ""


def _blank_row(spec: CampaignSpec, sample: Sample, controller: str) -> Row:
    row: Row = {"sample": sample.index, "controller": controller}
    row.update({name: sample.values[name] for name in spec.parameter_names})
    row.update(sample.derived)
    row["settled"] = False
    row["failure"] = ""
    row.update(dict.fromkeys(metric_columns()))
    return row


def run_controller(spec: CampaignSpec, sample: Sample, controller: str) -> Row:
    """Fly ``sample`` with ``controller`` in process; one result row."""
    from mavctl.loop import run_inprocess
    from mavctl.runner import RunSpec

    row = _blank_row(spec, sample, controller)
    if sample.invalid:
        row["failure"] = f"invalid plant: {sample.invalid}"
        return row
    try:
        run = RunSpec(
            sample.scenario,
            controller=controller,
            output=spec.output,
            control_rate_hz=sample.control_rate_hz,
            physics_rate_hz=max(1000.0, sample.control_rate_hz),
            controller_options=dict(spec.controller_options.get(controller, {})),
        )
        axes = run_inprocess(run).metrics["axes"]
    except OverflowError as exc:  # the state grew past what the link's float32 can carry
        row["failure"] = f"diverged: state overflow ({exc})"
        return row
    except Exception as exc:  # a failure of this sample, not of the campaign
        row["failure"] = f"exception: {type(exc).__name__}: {exc}"
        return row
    for axis, m in axes.items():
        for key in AXIS_METRIC_KEYS:
            row[f"{axis}_{key}"] = _finite(m.get(key))
    row["settled"], row["failure"] = judge(axes)
    return row


@dataclass(frozen=True, slots=True)
class CrashOnce:
    """Testing aid: the worker running ``sample`` exits abruptly (``os._exit``) the first time,
    or every time if ``always``; ``marker`` is created before the first exit."""

    sample: int
    marker: str
    always: bool = False


@dataclass(frozen=True, slots=True)
class BatchJob:
    spec: CampaignSpec
    indices: tuple[int, ...]
    crash: CrashOnce | None = None


@dataclass(frozen=True, slots=True)
class BatchResult:
    indices: tuple[int, ...]
    rows: list[Row]
    run_s: float  # worker wall time spent on the batch
    cpu_s: float = 0.0  # worker CPU time spent on the batch (contention does not inflate it)


def run_batch(job: BatchJob) -> BatchResult:
    """The rows of a batch of samples (every controller per sample). Runs in a worker."""
    t0 = time.perf_counter()
    c0 = time.process_time()
    rows: list[Row] = []
    for index in job.indices:
        crash = job.crash
        if (
            crash is not None
            and crash.sample == index
            and (crash.always or not os.path.exists(crash.marker))
        ):
            Path(crash.marker).touch()
            os._exit(17)
        sample = build_sample(job.spec, index)
        rows.extend(run_controller(job.spec, sample, c) for c in job.spec.controllers)
    return BatchResult(job.indices, rows, time.perf_counter() - t0, time.process_time() - c0)


def lost_rows(spec: CampaignSpec, index: int, attempts: int) -> list[Row]:
    """Rows for a sample whose worker died every time it ran it."""
    sample = build_sample(spec, index)
    rows = []
    for c in spec.controllers:
        row = _blank_row(spec, sample, c)
        row["failure"] = f"worker lost: the process died {attempts} times running this sample"
        rows.append(row)
    return rows


# ---------------------------------------------------------------------------------------
# Backends: submit batches, report finished ones, say when a worker was lost


class WorkerLost(RuntimeError):
    """The worker running a batch died before returning it."""


class Backend(Protocol):
    workers: int
    loss_breaks_all: bool  # a lost worker fails every batch in flight (process pools)

    def submit(self, job: BatchJob) -> Any: ...

    def wait_any(self, handles: Sequence[Any]) -> list[Any]:
        """At least one finished handle of ``handles``."""
        ...

    def result(self, handle: Any) -> BatchResult:
        """The handle's result, or WorkerLost."""
        ...

    def recover(self) -> None:
        """Make the backend usable again after a WorkerLost."""
        ...

    def close(self) -> None: ...


def default_workers() -> int:
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


class LocalBackend:
    """A process pool on this machine (spawned processes, one sample at a time each)."""

    loss_breaks_all = True

    def __init__(self, workers: int | None = None) -> None:
        self.workers = workers or default_workers()
        self._context = multiprocessing.get_context("spawn")
        self._pool = self._new_pool()

    def _new_pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(max_workers=self.workers, mp_context=self._context)

    def submit(self, job: BatchJob) -> Future[BatchResult]:
        return self._pool.submit(run_batch, job)

    def wait_any(self, handles: Sequence[Any]) -> list[Any]:
        done, _ = wait(handles, return_when=FIRST_COMPLETED)
        return list(done)

    def result(self, handle: Any) -> BatchResult:
        try:
            result: BatchResult = handle.result()
        except BrokenProcessPool as exc:
            raise WorkerLost(str(exc)) from None
        return result

    def recover(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._pool = self._new_pool()

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


class DaskBackend:
    """dask.distributed: join ``scheduler``, or start a LocalCluster of ``workers`` processes.

    A LocalCluster's workers run one task at a time (one thread each). Dask reschedules the
    tasks of a worker that dies; a task that keeps killing workers ends as KilledWorker,
    which is reported as WorkerLost.
    """

    loss_breaks_all = False

    def __init__(self, workers: int | None = None, scheduler: str | None = None) -> None:
        try:
            distributed: Any = importlib.import_module("distributed")
        except ImportError:
            raise CampaignError(
                "the dask backend needs dask.distributed: pip install 'mavctl[campaign]'"
            ) from None
        self._distributed = distributed
        self._cluster: Any = None
        if scheduler:
            self._client = distributed.Client(scheduler, timeout="30s")
            info = self._client.scheduler_info()
            n = sum(int(w.get("nthreads", 1)) for w in info.get("workers", {}).values())
            self.workers = workers or max(1, n)
        else:
            import logging

            self.workers = workers or default_workers()
            self._cluster = distributed.LocalCluster(
                n_workers=self.workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                silence_logs=logging.ERROR,
            )
            self._client = distributed.Client(self._cluster)

    def submit(self, job: BatchJob) -> Any:
        return self._client.submit(run_batch, job, pure=False)

    def wait_any(self, handles: Sequence[Any]) -> list[Any]:
        done, _ = self._distributed.wait(list(handles), return_when="FIRST_COMPLETED")
        return list(done)

    def result(self, handle: Any) -> BatchResult:
        killed: type[BaseException] = self._distributed.KilledWorker
        try:
            result: BatchResult = handle.result()
        except killed as exc:
            raise WorkerLost(str(exc)) from None
        return result

    def recover(self) -> None:
        pass

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._client.close()
        if self._cluster is not None:
            with contextlib.suppress(Exception):
                self._cluster.close()


def make_backend(name: str, workers: int | None, scheduler: str | None) -> Backend:
    if name == "local":
        if scheduler:
            raise CampaignError("--scheduler is for the dask backend")
        return LocalBackend(workers)
    if name == "dask":
        return DaskBackend(workers, scheduler)
    raise CampaignError(f"backend must be one of {BACKENDS}, not {name!r}")


@dataclass(slots=True)
class _Batch:
    indices: tuple[int, ...]
    attempts: int = 0
    alone: bool = False  # run with nothing else in flight (to find a sample that kills)


def batch_size_for(remaining: int, workers: int) -> int:
    """About eight batches per worker, at most MAX_BATCH samples each."""
    return max(1, min(MAX_BATCH, math.ceil(remaining / (workers * 8))))


def execute(
    backend: Backend,
    spec: CampaignSpec,
    indices: Sequence[int],
    batch_size: int,
    on_done: Callable[[BatchResult], None],
    crash: CrashOnce | None = None,
) -> int:
    """Run ``indices`` in batches on ``backend``; call ``on_done`` per finished batch.

    Returns how many times a worker was lost. Keeps two batches per worker in flight.
    """
    queue = deque(
        _Batch(tuple(indices[i : i + batch_size])) for i in range(0, len(indices), batch_size)
    )
    inflight: dict[Any, _Batch] = {}
    losses = 0
    while queue or inflight:
        while queue and len(inflight) < 2 * backend.workers:
            if queue[0].alone and inflight:
                break
            b = queue.popleft()
            inflight[backend.submit(BatchJob(spec, b.indices, crash))] = b
            if b.alone:
                break
        lost: list[_Batch] = []
        for handle in backend.wait_any(list(inflight)):
            b = inflight.pop(handle)
            try:
                result = backend.result(handle)
            except WorkerLost:
                lost.append(b)
                continue
            on_done(result)
        if not lost:
            continue
        losses += 1
        if backend.loss_breaks_all:
            # A dead process pool fails every batch in flight: keep what finished, restart.
            if inflight:
                wait(list(inflight))
            for handle, b in list(inflight.items()):
                try:
                    on_done(backend.result(handle))
                except WorkerLost:
                    lost.append(b)
            inflight.clear()
            backend.recover()
        for b in reversed(lost):
            b.attempts += 1
            if b.alone:
                on_done(BatchResult(b.indices, lost_rows(spec, b.indices[0], b.attempts), 0.0))
            elif b.attempts >= BATCH_ATTEMPTS:
                queue.extendleft(_Batch((i,), b.attempts, alone=True) for i in reversed(b.indices))
            else:
                queue.appendleft(b)
    return losses


# ---------------------------------------------------------------------------------------
# The journal on disk


def read_journal(path: Path, spec: CampaignSpec) -> tuple[dict[tuple[int, str], Row], int]:
    """Rows on disk by (sample, controller), first one wins; and the byte length of the
    complete lines (a torn last line from an interrupted write is left out)."""
    rows: dict[tuple[int, str], Row] = {}
    if not path.exists():
        return rows, 0
    data = path.read_bytes()
    good = data.rfind(b"\n") + 1
    for n, line in enumerate(data[:good].splitlines(), 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            raise CampaignError(f"{path}:{n}: not a JSON row; the journal is damaged") from None
        if not isinstance(row, dict) or row.get("controller") not in spec.controllers:
            raise CampaignError(f"{path}:{n}: not a row of this campaign")
        rows.setdefault((int(row["sample"]), str(row["controller"])), row)
    return rows, good


def done_samples(rows: dict[tuple[int, str], Row], spec: CampaignSpec) -> set[int]:
    """Samples whose rows are there for every controller."""
    count: dict[int, int] = {}
    for sample, _ in rows:
        count[sample] = count.get(sample, 0) + 1
    return {s for s, n in count.items() if n == len(spec.controllers)}


class Journal:
    """Append-only rows file; each batch is written and flushed to disk at once."""

    def __init__(self, path: Path, valid_bytes: int) -> None:
        with open(path, "ab") as fh:
            fh.truncate(valid_bytes)
        self._fh: IO[bytes] = open(path, "ab")  # noqa: SIM115 (closed in close())

    def append(self, rows: Iterable[Row]) -> None:
        text = "".join(json.dumps(r, allow_nan=False) + "\n" for r in rows)
        self._fh.write(text.encode())
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        self._fh.close()


# ---------------------------------------------------------------------------------------
# Result tables


def sorted_rows(rows: Iterable[Row], spec: CampaignSpec, samples: int) -> list[Row]:
    order = {c: i for i, c in enumerate(spec.controllers)}
    cols = columns(spec)
    kept = [r for r in rows if int(r["sample"]) < samples]
    kept.sort(key=lambda r: (int(r["sample"]), order[r["controller"]]))
    return [{c: r.get(c) for c in cols} for r in kept]


def _column_type(name: str) -> str:
    if name == "sample":
        return "int"
    if name in ("controller", "failure"):
        return "str"
    if name == "settled":
        return "bool"
    return "float"


def have_pyarrow() -> bool:
    try:
        importlib.import_module("pyarrow.parquet")
    except ImportError:
        return False
    return True


def write_table(
    rows: list[Row], cols: list[str], folder: Path, parquet: bool | None = None
) -> Path:
    """``results.parquet`` (if pyarrow is there and ``parquet`` is not False) or
    ``results.csv``; written to a temporary name and renamed into place."""
    use_parquet = have_pyarrow() if parquet is None else parquet
    if use_parquet:
        pa: Any = importlib.import_module("pyarrow")
        pq: Any = importlib.import_module("pyarrow.parquet")

        types = {"int": pa.int64(), "str": pa.string(), "bool": pa.bool_(), "float": pa.float64()}
        schema = pa.schema([(c, types[_column_type(c)]) for c in cols])
        table = pa.Table.from_pylist(rows, schema=schema)
        path = folder / "results.parquet"
        tmp = path.with_suffix(".parquet.tmp")
        pq.write_table(table, tmp)
    else:
        import csv

        path = folder / "results.csv"
        tmp = path.with_suffix(".csv.tmp")
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(cols)
            for r in rows:
                w.writerow(["" if r[c] is None else _csv_cell(r[c]) for c in cols])
    os.replace(tmp, path)
    return path


def _csv_cell(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def read_table(folder: Path) -> list[Row]:
    """The result table written by ``write_table`` (Parquet preferred), as rows."""
    parquet = folder / "results.parquet"
    if parquet.exists():
        pq: Any = importlib.import_module("pyarrow.parquet")
        out: list[Row] = pq.read_table(parquet).to_pylist()
        return out
    import csv

    rows = []
    with open(folder / "results.csv", newline="", encoding="utf-8") as fh:
        for raw in csv.DictReader(fh):
            row: Row = {}
            for c, text in raw.items():
                kind = _column_type(c)
                if kind == "str":
                    row[c] = text
                elif text == "":
                    row[c] = None
                elif kind == "int":
                    row[c] = int(text)
                elif kind == "bool":
                    row[c] = text == "true"
                else:
                    row[c] = float(text)
            rows.append(row)
    return rows


# ---------------------------------------------------------------------------------------
# Progress


class Progress:
    """A one-line progress bar on a stream: samples done, samples/s, time left."""

    WIDTH = 28

    def __init__(self, stream: IO[str] | None, total: int, done: int, label: str) -> None:
        self._stream = stream
        self._total = total
        self._start_done = done
        self._done = done
        self._label = label
        self._t0 = time.perf_counter()
        self._last = -math.inf
        self._tty = bool(stream is not None and stream.isatty())

    def rate(self) -> float:
        dt = time.perf_counter() - self._t0
        return (self._done - self._start_done) / dt if dt > 0 else 0.0

    def advance(self, n: int) -> None:
        self._done += n
        now = time.perf_counter()
        interval = 0.2 if self._tty else 10.0
        if self._done >= self._total or now - self._last >= interval:
            self._last = now
            self._draw()

    def _draw(self) -> None:
        if self._stream is None:
            return
        frac = self._done / self._total if self._total else 1.0
        filled = round(self.WIDTH * frac)
        rate = self.rate()
        left = (self._total - self._done) / rate if rate > 0 else math.inf
        eta = "--:--" if not math.isfinite(left) else f"{int(left // 60)}:{int(left % 60):02d}"
        line = (
            f"{self._label} [{'#' * filled}{'.' * (self.WIDTH - filled)}] "
            f"{self._done}/{self._total} samples, {rate:.2f} samples/s, {eta} left"
        )
        self._stream.write(("\r" + line) if self._tty else (line + "\n"))
        self._stream.flush()

    def close(self) -> None:
        if self._stream is not None and self._tty:
            self._stream.write("\n")
            self._stream.flush()


# ---------------------------------------------------------------------------------------
# A campaign


@dataclass(frozen=True, slots=True)
class CampaignResult:
    folder: Path
    table: Path | None
    rows: list[Row]
    summary: dict[str, Any]
    complete: bool
    samples_run: int
    samples_skipped: int
    wall_s: float
    worker_losses: int


def _prepare(folder: Path, spec: CampaignSpec) -> None:
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CampaignError(f"cannot create {folder}: {exc.strerror or exc}") from None
    manifest = folder / MANIFEST
    record = {
        "campaign": spec.name,
        "source": spec.source,
        "fingerprint": spec.fingerprint(),
        "seed": spec.seed,
        "controllers": list(spec.controllers),
        "parameters": {p.name: p.describe() for p in spec.parameters},
    }
    if manifest.exists():
        try:
            old = json.loads(manifest.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise CampaignError(f"{manifest}: unreadable ({exc}); use a new --out") from None
        if old.get("fingerprint") != record["fingerprint"]:
            raise CampaignError(
                f"{folder} holds results of a different campaign (spec fingerprint "
                f"{old.get('fingerprint')}, this spec {record['fingerprint']}); use a new --out"
            )
        return
    if (folder / JOURNAL).exists():
        raise CampaignError(f"{folder} has {JOURNAL} but no {MANIFEST}; use a new --out")
    tmp = manifest.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, manifest)


def run_campaign(
    spec: CampaignSpec,
    folder: Path,
    *,
    backend: str = "local",
    workers: int | None = None,
    scheduler: str | None = None,
    samples: int | None = None,
    batch_size: int | None = None,
    limit: int | None = None,
    progress: IO[str] | None = None,
    figures: bool = True,
    parquet: bool | None = None,
    crash: CrashOnce | None = None,
    on_batch: Callable[[BatchResult], None] | None = None,
) -> CampaignResult:
    """Run (or resume) ``spec`` into ``folder`` and write the table, summary and figures.

    ``samples`` overrides the spec's count; ``limit`` runs at most that many new samples and
    stops (the campaign is then incomplete and resumable). ``on_batch`` is called after each
    batch is on disk.
    """
    n = samples if samples is not None else spec.samples
    if n < 1:
        raise CampaignError("the number of samples must be positive")
    _prepare(folder, spec)
    journal_path = folder / JOURNAL
    rows, valid = read_journal(journal_path, spec)
    done = done_samples(rows, spec)
    todo = [i for i in range(n) if i not in done]
    skipped = n - len(todo)
    if limit is not None:
        todo = todo[: max(0, limit)]
    run_count = 0
    losses = 0
    t0 = time.perf_counter()
    run_s = 0.0
    cpu_s = 0.0
    used_workers = 0
    if todo:
        journal = Journal(journal_path, valid)
        bar = Progress(progress, n, skipped, spec.name)
        engine = make_backend(backend, workers, scheduler)
        used_workers = engine.workers
        size = batch_size or batch_size_for(len(todo), engine.workers)

        def on_done(result: BatchResult) -> None:
            nonlocal run_count, run_s, cpu_s
            fresh = [r for r in result.rows if (r["sample"], r["controller"]) not in rows]
            journal.append(fresh)
            for r in fresh:
                rows[(r["sample"], r["controller"])] = r
            run_count += len(result.indices)
            run_s += result.run_s
            cpu_s += result.cpu_s
            bar.advance(len(result.indices))
            if on_batch is not None:
                on_batch(result)

        try:
            losses = execute(engine, spec, todo, size, on_done, crash)
        finally:
            bar.close()
            engine.close()
            journal.close()
    wall = time.perf_counter() - t0
    complete = done_samples(rows, spec) >= set(range(n))
    table_rows = sorted_rows(rows.values(), spec, n)
    run_info = {
        "backend": backend,
        "workers": used_workers,
        "samples_run": run_count,
        "samples_on_disk_before": skipped,
        "wall_s": wall,
        "samples_per_s": run_count / wall if run_count and wall > 0 else None,
        "worker_seconds_per_sample": run_s / run_count if run_count else None,
        "worker_cpu_seconds_per_sample": cpu_s / run_count if run_count else None,
        "worker_losses": losses,
    }
    from mavctl.campaign_report import summarise, write_figures

    summary = summarise(spec, table_rows, n, run_info, complete)
    table_path: Path | None = None
    if table_rows:
        table_path = write_table(table_rows, columns(spec), folder, parquet)
        summary["table"] = table_path.name
    if figures and table_rows:
        summary["figures"] = [p.name for p in write_figures(spec, table_rows, folder)]
    tmp = folder / "summary.json.tmp"
    tmp.write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    os.replace(tmp, folder / "summary.json")
    return CampaignResult(
        folder, table_path, table_rows, summary, complete, run_count, skipped, wall, losses
    )


def iter_samples(spec: CampaignSpec, count: int | None = None) -> Iterator[dict[str, float]]:
    """The parameter values of samples 0, 1, ... (for looking at a spec before running it)."""
    for i in range(spec.samples if count is None else count):
        yield sample_parameters(spec, i)


def summary_line(result: CampaignResult) -> str:
    parts = []
    for name, c in result.summary["controllers"].items():
        parts.append(f"{name} {100.0 * (c['success_rate'] or 0.0):.1f} % settled")
    state = "complete" if result.complete else "incomplete (run again to resume)"
    rate = result.summary["run"]["samples_per_s"]
    speed = f", {rate:.2f} samples/s" if rate else ""
    return (
        f"{result.summary['campaign']}: {result.summary['samples_done']}/"
        f"{result.summary['samples']} samples {state}{speed}; " + "; ".join(parts)
    )


# ---------------------------------------------------------------------------------------
# Command line (``mavctl campaign``)

EXIT_OK = 0
EXIT_INTERRUPTED = 130


def _positive_int(text: str) -> int:
    import argparse

    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "spec",
        help="bundled campaign name or a TOML file; bundled: " + ", ".join(bundled_campaigns()),
    )
    p.add_argument("--out", type=Path, required=True, help="output folder (resumed if it exists)")
    p.add_argument("--backend", choices=BACKENDS, default="local", help="default local")
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="dask: join this scheduler (tcp://host:8786); default: start a LocalCluster",
    )
    p.add_argument(
        "--workers", type=_positive_int, default=None, help="worker processes (default: CPUs)"
    )
    p.add_argument(
        "--samples", type=_positive_int, default=None, help="override the spec's sample count"
    )
    p.add_argument(
        "--batch-size",
        type=_positive_int,
        default=None,
        help=f"samples per task (default: about 8 tasks per worker, at most {MAX_BATCH})",
    )
    p.add_argument(
        "--limit",
        type=_positive_int,
        default=None,
        help="run at most this many new samples, then stop (resume later)",
    )
    p.add_argument("--no-figures", action="store_true", help="skip the figures")


def command(args: argparse.Namespace) -> int:
    spec = load_campaign(args.spec)
    try:
        result = run_campaign(
            spec,
            args.out,
            backend=args.backend,
            workers=args.workers,
            scheduler=args.scheduler,
            samples=args.samples,
            batch_size=args.batch_size,
            limit=args.limit,
            progress=sys.stderr,
            figures=not args.no_figures,
        )
    except KeyboardInterrupt:
        print(
            f"mavctl: interrupted; finished batches are in {args.out / JOURNAL}: run the same "
            "command again to resume",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    print(summary_line(result))
    print(f"results: {result.folder}")
    return EXIT_OK
