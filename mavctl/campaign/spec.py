"""Campaign specs: the parameters a campaign may vary, loading and validating a spec, and
drawing its samples (``mavctl.campaign`` re-exports every public name).

Reproducibility: sample ``i``'s value of parameter ``p`` comes from its own generator,
seeded by ``SeedSequence(seed, spawn_key=(i, crc32(p)))``. So a sample does not depend on the
number of samples, on the batching, on the backend or on the number of workers, and adding a
parameter to a spec does not change the values drawn for the others. A sample's
sensor-noise seed and link-fault seed derive from the same seed and index.
"""

from __future__ import annotations

import hashlib
import json
import math
import zlib
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from mavctl.control.base import AXES
from mavctl.control.registry import REGISTRY
from mavctl.errors import ConfigError
from mavctl.link.faults import FaultConfigError, with_overrides
from mavctl.metrics import AXIS_METRIC_KEYS
from mavctl.run.runner import check_timing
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

Row = dict[str, Any]


# Caps checked before anything is allocated (a spec is a plan, not data):
MAX_SAMPLES = 1_000_000  # samples of one campaign (also a --samples override)
MAX_GRID_COUNT = 10_000  # points of one grid parameter (``count`` or ``values``)
MAX_VALUES = 10_000  # values of one choice parameter


class CampaignError(ConfigError, ValueError):
    """A campaign spec or output folder is unusable; the message says what and where."""


# ---------------------------------------------------------------------------------------
# The parameters a spec may vary


@dataclass(frozen=True, slots=True)
class ParameterKind:
    """What a varied parameter means: its unit is in its name; ``minimum`` and ``maximum``
    bound it (``exclusive_*``: the bound itself is outside)."""

    help: str
    minimum: float | None = None
    exclusive_minimum: bool = False
    maximum: float | None = None
    exclusive_maximum: bool = False

    def domain(self) -> str:
        """The domain as an interval ("[0, 1)", "> 0", ...)."""
        if self.maximum is None:
            if self.minimum is None:
                return "any number"
            return f"{'>' if self.exclusive_minimum else '≥'} {self.minimum:g}"
        lo = "(" if self.exclusive_minimum else "["
        hi = ")" if self.exclusive_maximum else "]"
        low = "-inf" if self.minimum is None else f"{self.minimum:g}"
        return f"in {lo}{low}, {self.maximum:g}{hi}"

    def contains(self, x: float) -> bool:
        if not math.isfinite(x):
            return False
        if self.minimum is not None and (
            x < self.minimum or (self.exclusive_minimum and x <= self.minimum)
        ):
            return False
        return self.maximum is None or not (
            x > self.maximum or (self.exclusive_maximum and x >= self.maximum)
        )


# Link parameters: the DirectionFaults field each one sets, in both directions.
LINK_FIELDS = {
    "link_loss_fraction": "loss",
    "link_delay_ms": "delay_ms",
    "link_jitter_ms": "jitter_ms",
}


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
            "link_loss_fraction": ParameterKind(
                "independent datagram loss of the link, both directions", 0.0, False, 1.0, True
            ),
            "link_delay_ms": ParameterKind("fixed one-way link delay, ms, both directions", 0.0),
            "link_jitter_ms": ParameterKind(
                "link jitter, ms: extra one-way delay uniform in [0, jitter], both directions",
                0.0,
            ),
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
    timing: str = "lockstep"
    settle_within_s: float | None = None  # a run settles only if every step settles by then
    latency_compensation: str = "auto"  # the bridge's (mavctl.link.predict), as RunSpec's

    @property
    def link_parameters(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parameters if p.name in LINK_FIELDS)

    @property
    def grid(self) -> tuple[Parameter, ...]:
        return tuple(p for p in self.parameters if p.distribution == "grid")

    @property
    def grid_cells(self) -> int:
        return math.prod(len(p.values) for p in self.grid)

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parameters)

    def run_options(self) -> dict[str, Any]:
        """How each run is flown and judged, where it differs from the defaults (the
        fingerprint, the folder's manifest and summary.json all record these)."""
        out: dict[str, Any] = {}
        if self.timing != "lockstep":
            out["timing"] = self.timing
        if self.settle_within_s is not None:
            out["settle_within_s"] = self.settle_within_s
        if self.latency_compensation != "auto":
            out["latency_compensation"] = self.latency_compensation
        return out

    def fingerprint(self) -> str:
        """What makes two runs of this spec comparable (everything but the sample count)."""
        scenario = asdict(self.scenario)
        scenario.pop("source", None)
        if not scenario.get("judge"):
            scenario.pop("judge", None)  # (added later: earlier campaigns keep their print)
        data = {
            "scenario": scenario,
            "controllers": self.controllers,
            "parameters": [asdict(p) for p in self.parameters],
            "seed": self.seed,
            "output": self.output,
            "control_rate_hz": self.control_rate_hz,
            "controller_options": self.controller_options,
        }
        # (keys added later enter only when set, so earlier campaigns keep their fingerprint)
        data.update(self.run_options())
        text = json.dumps(data, sort_keys=True, default=repr)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


# ---------------------------------------------------------------------------------------
# Loading a spec


def bundled_campaigns() -> list[str]:
    return bundled_names("mavctl.campaign", "bundled")


def _number(table: dict[str, Any], key: str, where: str) -> float:
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise CampaignError(f"{where}: {key!r} must be a finite number, not {value!r}")
    return float(value)


def _numbers(table: dict[str, Any], key: str, where: str) -> tuple[float, ...]:
    raw = table.get(key)
    if isinstance(raw, list) and len(raw) > MAX_VALUES:
        raise CampaignError(
            f"{where}: {key!r} lists {len(raw)} values, more than the cap of {MAX_VALUES}"
        )
    return _numbers_unchecked(table, key, where)


def _numbers_unchecked(table: dict[str, Any], key: str, where: str) -> tuple[float, ...]:
    value = table[key]
    if not isinstance(value, list) or not value:
        raise CampaignError(f"{where}: {key!r} must be a non-empty list of numbers")
    return tuple(_number({key: v}, key, where) for v in value)


def check_samples(samples: int, where: str = "campaign") -> None:
    """A sample count above ``MAX_SAMPLES`` is refused before anything is allocated."""
    if samples > MAX_SAMPLES:
        raise CampaignError(
            f"{where}: {samples} samples is more than the cap of {MAX_SAMPLES:,}; "
            "split the campaign"
        )


def _check_keys(table: dict[str, Any], allowed: set[str], where: str) -> None:
    unknown = set(table) - allowed
    if unknown:
        raise CampaignError(f"{where}: unknown key(s) {sorted(unknown)}; allowed {sorted(allowed)}")


def _parameter(name: str, table: Any, where: str) -> Parameter:
    w = f"{where} [vary.{name}]"
    if name not in PARAMETERS:
        raise CampaignError(f"{w}: unknown parameter; known: {', '.join(PARAMETERS)}")
    kind = PARAMETERS[name]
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
            if count > MAX_GRID_COUNT:
                raise CampaignError(
                    f"{w}: a grid of {count} points is more than the cap of {MAX_GRID_COUNT}"
                )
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
    # The extremes the spec allows (unclipped normal draws are checked per sample).
    if p.distribution in ("choice", "grid"):
        lowest: float | None = min(p.values)
        highest: float | None = max(p.values)
    else:
        lowest, highest = p.low, p.high
    bad = None
    if lowest is not None and not kind.contains(lowest):
        bad = lowest
    elif highest is not None and kind.maximum is not None:
        # uniform draws stay below ``high``, so high = an exclusive maximum is allowed
        at_bound = p.distribution == "uniform" and kind.exclusive_maximum
        if highest > kind.maximum or (not at_bound and not kind.contains(highest)):
            bad = highest
    if bad is not None:
        raise CampaignError(f"{where}: {p.name} must be {kind.domain()}, the spec allows {bad:g}")


def _read_spec(name_or_path: str) -> tuple[dict[str, Any], str]:
    return read_named_toml("mavctl.campaign", "bundled", name_or_path, "campaign", CampaignError)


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
            "timing",
            "settle_within_s",
            "latency_compensation",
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
    check_samples(samples, where)
    output = data.get("output", scenario.output or "torque")
    if output not in ("torque", "motors"):
        raise CampaignError(f"{where}: output must be 'torque' or 'motors'")
    rate = _number(data, "control_rate_hz", where) if "control_rate_hz" in data else 1000.0
    if not 0.0 < rate <= 10_000.0:
        raise CampaignError(f"{where}: control_rate_hz must be in (0, 10000]")
    envelope = _envelope(data.get("envelope"), params, where)
    timing = _timing(data, params, where)
    deadline = None
    if "settle_within_s" in data:
        deadline = _number(data, "settle_within_s", where)
        if deadline <= 0.0:
            raise CampaignError(f"{where}: settle_within_s must be positive")
    compensation = data.get("latency_compensation", "auto")
    try:
        check_timing(timing, compensation)  # what RunSpec checks, said about the spec
    except ValueError as exc:
        raise CampaignError(f"{where}: {exc}") from None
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
        timing=timing,
        settle_within_s=deadline,
        latency_compensation=str(compensation),
    )


def _timing(data: dict[str, Any], params: tuple[Parameter, ...], where: str) -> str:
    """``timing``: realtime (on the simulated clock) by default when a link parameter is
    varied, else lockstep; lockstep with a varied link parameter is refused."""
    link = [p.name for p in params if p.name in LINK_FIELDS]
    timing = data.get("timing", "realtime" if link else "lockstep")
    if timing == "lockstep" and link:
        raise CampaignError(
            f"{where}: timing = 'lockstep' with {', '.join(link)}: lockstep waits out every "
            "lost or late datagram, so each sample would fly the clean link's trajectory; "
            "use timing = 'realtime'"
        )
    return str(timing)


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


VERDICT_COLUMNS = ["verdict", "verdict_reasons"]
"""The flight judge's verdict on each run (``ok``, ``degraded``, ``failed``; empty for a
run that was not flown) and its reasons (mavctl.judge)."""

LINK_COLUMNS = ["control_steps", "link_datagrams_lost"]
"""Columns of realtime campaigns: the samples the controller ran on (a clean link gives
one per control period) and the datagrams the link lost, both directions."""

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


def _derived_seed(seed: int, index: int, what: bytes) -> int:
    key = zlib.crc32(what)
    return int(np.random.SeedSequence(seed, spawn_key=(index, key)).generate_state(1)[0])


def link_seed(seed: int, index: int) -> int:
    """The seed of sample ``index``'s link faults (both directions' draws derive from it)."""
    return _derived_seed(seed, index, b"link-faults")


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
        if not kind.contains(x):
            problems.append(f"{name} = {x:.6g} is outside its domain: must be {kind.domain()}")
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
    noise_seed = _derived_seed(spec.seed, index, b"sensor-noise")
    sensors = replace(sensors, seed=noise_seed)
    link = base.link
    changes: dict[str, object] = {LINK_FIELDS[k]: v[k] for k in LINK_FIELDS if k in v}
    if (changes or link.active) and not problems:
        try:  # the drawn values in both directions, as the [link] table's top-level keys
            link = with_overrides(link, changes, link_seed(spec.seed, index))
        except FaultConfigError as exc:
            problems.append(f"link: {exc}")
    scenario = replace(
        base,
        name=f"{spec.name}#{index}",
        disturbances=tuple(disturbances),
        plant=plant,
        sensors=sensors,
        link=link,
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
# The result table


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
        *VERDICT_COLUMNS,
        *(LINK_COLUMNS if spec.timing == "realtime" else ()),
        *metric_columns(),
    ]
