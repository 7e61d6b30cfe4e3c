"""Scenarios: references, disturbances, plant changes and durations, from TOML.

A scenario file is read only at the edge (``load_scenario``); everything else sees the
frozen dataclasses. Bundled scenarios live in ``sitl_plant/scenarios/*.toml`` and are
found by name (``paper-nominal``); any other argument is taken as a path.

Scenario time starts at 0 when the vehicle is armed.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mavctl.errors import ConfigError
from mavctl.frames import Vec3
from mavctl.judge import JudgeConfigError, Thresholds
from mavctl.link.faults import FaultConfigError, LinkFaults, link_faults_from_table
from mavctl.tomlfiles import bundled_names, bundled_text, read_named_toml

Matrix3 = tuple[Vec3, Vec3, Vec3]
DISTURBANCE_KINDS = ("constant", "step", "sine")


class ScenarioError(ConfigError, ValueError):
    """A scenario file is missing, malformed or inconsistent."""


@dataclass(frozen=True, slots=True)
class ReferenceStep:
    """From ``time_s`` on, the given angles (None keeps the previous value)."""

    time_s: float
    roll_rad: float | None = None
    pitch_rad: float | None = None
    yaw_rad: float | None = None
    # The reference's own rate from this step on (trajectories); None means 0.
    roll_rate_rad_s: float | None = None
    pitch_rate_rad_s: float | None = None
    yaw_rate_rad_s: float | None = None


@dataclass(frozen=True, slots=True)
class Disturbance:
    """External body torque (FRD, N·m).

    constant: ``torque_nm`` for the whole run; step: ``torque_nm`` from ``start_s`` (until
    ``end_s`` if set); sine: ``torque_nm * sin(2π f (t − start_s) + phase)`` from ``start_s``.
    """

    kind: str
    torque_nm: Vec3
    start_s: float = 0.0
    end_s: float | None = None
    frequency_hz: float = 0.0
    phase_rad: float = 0.0

    def torque_at(self, t_s: float) -> Vec3:
        if self.kind == "constant":
            return self.torque_nm
        if t_s < self.start_s or (self.end_s is not None and t_s >= self.end_s):
            return (0.0, 0.0, 0.0)
        if self.kind == "step":
            return self.torque_nm
        s = math.sin(2.0 * math.pi * self.frequency_hz * (t_s - self.start_s) + self.phase_rad)
        return (self.torque_nm[0] * s, self.torque_nm[1] * s, self.torque_nm[2] * s)


@dataclass(frozen=True, slots=True)
class PlantChanges:
    """What the scenario changes in the plant (the controller keeps the nominal model)."""

    payload_kg: float = 0.0
    inertia_delta_kgm2: Matrix3 = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    inertia_delta_source: str = "none"
    layout: str | None = None  # "plus" or "x"; None keeps the airframe's
    propeller_gyroscopic: bool | None = None
    aero_friction: bool | None = None
    motor_lag: bool | None = None
    # Airframe constants replaced in the plant, as (Airframe field, value) pairs, e.g.
    # constants identified from a flight log ([plant.airframe] in TOML).
    airframe_overrides: tuple[tuple[str, float], ...] = ()


AIRFRAME_OVERRIDE_KEYS = ("yaw_torque_per_thrust_m", "motor_time_constant_s", "motor_max_thrust_n")
"""Airframe fields a scenario may replace (all positive numbers)."""


@dataclass(frozen=True, slots=True)
class SensorNoise:
    attitude_noise_rad: float = 0.0
    gyro_noise_rad_s: float = 0.0
    gyro_bias_rad_s: Vec3 = (0.0, 0.0, 0.0)
    seed: int = 0


@dataclass(frozen=True, slots=True)
class Scenario:
    name: str
    description: str
    duration_s: float
    initial_rad: Vec3 = (0.0, 0.0, 0.0)
    references: tuple[ReferenceStep, ...] = ()
    disturbances: tuple[Disturbance, ...] = ()
    plant: PlantChanges = field(default_factory=PlantChanges)
    sensors: SensorNoise = field(default_factory=SensorNoise)
    output: str | None = None  # preferred output path ("torque", "motors", ...), if any
    source: str = ""  # where it was loaded from
    link: LinkFaults = field(default_factory=LinkFaults)  # [link]: faults (none by default)
    # [judge]: thresholds of the flight judge replaced for this scenario, as (name, value)
    # pairs (mavctl.judge.Thresholds; docs/judge.md).
    judge: tuple[tuple[str, float], ...] = ()

    # Derived: the reference as a timeline of (time, angles, rates) after each step, so
    # that a lookup is a bisection (logged trajectories have thousands of steps).
    _times: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _states: tuple[tuple[Vec3, Vec3], ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        angles = list(self.initial_rad)
        rates = [0.0, 0.0, 0.0]
        times: list[float] = []
        states: list[tuple[Vec3, Vec3]] = []
        for step in self.references:
            for i, (angle, rate) in enumerate(
                (
                    (step.roll_rad, step.roll_rate_rad_s),
                    (step.pitch_rad, step.pitch_rate_rad_s),
                    (step.yaw_rad, step.yaw_rate_rad_s),
                )
            ):
                if angle is not None:
                    angles[i] = angle
                if angle is not None or rate is not None:
                    rates[i] = rate if rate is not None else 0.0
            times.append(step.time_s)
            states.append(((angles[0], angles[1], angles[2]), (rates[0], rates[1], rates[2])))
        object.__setattr__(self, "_times", tuple(times))
        object.__setattr__(self, "_states", tuple(states))

    def reference_timeline(self) -> tuple[tuple[float, ...], tuple[Vec3, ...]]:
        """The reference's step times and the angles from each step on (``reference_at``
        is ``initial_rad`` before the first, else the angles of the last step at or
        before ``t``), for a lookup that does not go through this class."""
        return self._times, tuple(s[0] for s in self._states)

    def _state_at(self, t_s: float) -> tuple[Vec3, Vec3] | None:
        k = bisect_right(self._times, t_s)
        return self._states[k - 1] if k else None

    def reference_at(self, t_s: float) -> Vec3:
        """Θd at ``t_s``: each axis holds the value of the step that last set it."""
        state = self._state_at(t_s)
        return self.initial_rad if state is None else state[0]

    @property
    def has_reference_rates(self) -> bool:
        return any(
            s.roll_rate_rad_s is not None
            or s.pitch_rate_rad_s is not None
            or s.yaw_rate_rad_s is not None
            for s in self.references
        )

    def reference_rate_at(self, t_s: float) -> Vec3:
        """dΘd/dt at ``t_s``: the rate given by the step that last set each axis (0 if none)."""
        state = self._state_at(t_s)
        return (0.0, 0.0, 0.0) if state is None else state[1]

    def judge_thresholds(self) -> Thresholds:
        """The flight judge's thresholds for this scenario (defaults with [judge] applied)."""
        return Thresholds().with_overrides(dict(self.judge))

    def disturbance_at(self, t_s: float) -> Vec3:
        x = y = z = 0.0
        for d in self.disturbances:
            a, b, c = d.torque_at(t_s)
            x += a
            y += b
            z += c
        return (x, y, z)


# ---------------------------------------------------------------------------------------
# Loading


def bundled_scenarios() -> list[str]:
    return bundled_names("sitl_plant", "scenarios")


def bundled_scenario_text(name: str) -> str:
    """The TOML text of a bundled scenario (``mavctl scenarios --show NAME``)."""
    return bundled_text("sitl_plant", "scenarios", name, "scenario", ScenarioError)


def _read(name_or_path: str) -> tuple[dict[str, Any], str]:
    return read_named_toml("sitl_plant", "scenarios", name_or_path, "scenario", ScenarioError)


def _float(table: dict[str, Any], key: str, where: str, default: float | None = None) -> float:
    if key not in table:
        if default is None:
            raise ScenarioError(f"{where}: missing {key!r}")
        return default
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(f"{where}: {key!r} must be a number, not {value!r}")
    if not math.isfinite(value):
        raise ScenarioError(f"{where}: {key!r} must be finite")
    return float(value)


def _vec3(value: Any, where: str) -> Vec3:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        v = float(value)
        return (v, v, v)
    if (
        isinstance(value, list)
        and len(value) == 3
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
    ):
        return (float(value[0]), float(value[1]), float(value[2]))
    raise ScenarioError(f"{where}: expected a number or a list of three numbers, not {value!r}")


def _check_keys(table: dict[str, Any], allowed: set[str], where: str) -> None:
    unknown = set(table) - allowed
    if unknown:
        raise ScenarioError(f"{where}: unknown key(s) {sorted(unknown)}; allowed {sorted(allowed)}")


PAPER_DELTA_I: Matrix3 = (
    (0.0, 0.0044, -0.0077),
    (0.0044, 0.0, 0.0115),
    (-0.0077, 0.0115, 0.0),
)


def _inertia_delta(value: Any, where: str) -> tuple[Matrix3, str]:
    if value in (None, "none"):
        return ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), "none"
    if value == "paper":
        # Decision (docs/decisions.md, point 7): I0 + ΔI with the printed ΔI is not positive
        # definite, so the paper's ΔI is applied with the opposite sign of its products of
        # inertia, I = I0 − ΔI.
        neg = tuple(tuple(-x for x in row) for row in PAPER_DELTA_I)
        return neg, "paper (I0 - dI)"  # type: ignore[return-value]
    if value == "paper-literal":
        return PAPER_DELTA_I, "paper literal (I0 + dI)"
    if isinstance(value, list) and len(value) == 3:
        rows = tuple(_vec3(r, where) for r in value)
        return (rows[0], rows[1], rows[2]), "file"
    raise ScenarioError(
        f"{where}: inertia_delta must be 'none', 'paper', 'paper-literal' or a 3x3 list"
    )


def load_scenario(name_or_path: str) -> Scenario:
    """Load and validate a scenario by bundled name or file path (raises ScenarioError)."""
    data, source = _read(name_or_path)
    where = f"scenario {name_or_path}"
    _check_keys(
        data,
        {
            "name",
            "description",
            "duration_s",
            "initial",
            "reference",
            "disturbance",
            "plant",
            "sensors",
            "output",
            "link",
            "judge",
        },
        where,
    )
    name = str(data.get("name", Path(name_or_path).stem))
    duration = _float(data, "duration_s", where)
    if duration <= 0.0:
        raise ScenarioError(f"{where}: duration_s must be positive")
    init = data.get("initial", {})
    if not isinstance(init, dict):
        raise ScenarioError(f"{where}: [initial] must be a table")
    _check_keys(init, {"roll_deg", "pitch_deg", "yaw_deg"}, f"{where} [initial]")
    initial = tuple(
        math.radians(_float(init, k, f"{where} [initial]", 0.0))
        for k in ("roll_deg", "pitch_deg", "yaw_deg")
    )
    refs: list[ReferenceStep] = []
    for i, r in enumerate(data.get("reference", [])):
        w = f"{where} [[reference]] #{i + 1}"
        if not isinstance(r, dict):
            raise ScenarioError(f"{w}: must be a table")
        rate_keys = ("roll_rate_deg_s", "pitch_rate_deg_s", "yaw_rate_deg_s")
        _check_keys(r, {"time_s", "roll_deg", "pitch_deg", "yaw_deg", *rate_keys}, w)
        vals = [
            math.radians(_float(r, k, w)) if k in r else None
            for k in ("roll_deg", "pitch_deg", "yaw_deg", *rate_keys)
        ]
        refs.append(ReferenceStep(_float(r, "time_s", w), *vals))
    refs.sort(key=lambda s: s.time_s)
    dists: list[Disturbance] = []
    for i, d in enumerate(data.get("disturbance", [])):
        w = f"{where} [[disturbance]] #{i + 1}"
        if not isinstance(d, dict):
            raise ScenarioError(f"{w}: must be a table")
        _check_keys(d, {"kind", "torque_nm", "start_s", "end_s", "frequency_hz", "phase_deg"}, w)
        kind = d.get("kind", "constant")
        if kind not in DISTURBANCE_KINDS:
            raise ScenarioError(f"{w}: kind must be one of {DISTURBANCE_KINDS}, not {kind!r}")
        if "torque_nm" not in d:
            raise ScenarioError(f"{w}: missing 'torque_nm'")
        end = _float(d, "end_s", w) if "end_s" in d else None
        freq = _float(d, "frequency_hz", w, 0.0)
        if kind == "sine" and freq <= 0.0:
            raise ScenarioError(f"{w}: a sine disturbance needs frequency_hz > 0")
        dists.append(
            Disturbance(
                kind,
                _vec3(d["torque_nm"], w),
                _float(d, "start_s", w, 0.0),
                end,
                freq,
                math.radians(_float(d, "phase_deg", w, 0.0)),
            )
        )
    plant_t = data.get("plant", {})
    if not isinstance(plant_t, dict):
        raise ScenarioError(f"{where}: [plant] must be a table")
    wp = f"{where} [plant]"
    _check_keys(
        plant_t,
        {
            "payload_kg",
            "inertia_delta",
            "layout",
            "propeller_gyroscopic",
            "aero_friction",
            "motor_lag",
            "airframe",
        },
        wp,
    )
    delta, delta_src = _inertia_delta(plant_t.get("inertia_delta"), wp)
    layout = plant_t.get("layout")
    if layout is not None and layout not in ("plus", "x"):
        raise ScenarioError(f"{wp}: layout must be 'plus' or 'x'")
    payload = _float(plant_t, "payload_kg", wp, 0.0)
    if payload < 0.0:
        raise ScenarioError(f"{wp}: payload_kg must not be negative")

    def flag(key: str) -> bool | None:
        v = plant_t.get(key)
        if v is not None and not isinstance(v, bool):
            raise ScenarioError(f"{wp}: {key} must be true or false")
        return v

    af_t = plant_t.get("airframe", {})
    if not isinstance(af_t, dict):
        raise ScenarioError(f"{wp}: [plant.airframe] must be a table")
    _check_keys(af_t, set(AIRFRAME_OVERRIDE_KEYS), f"{wp}.airframe")
    overrides = []
    for key in AIRFRAME_OVERRIDE_KEYS:
        if key in af_t:
            value = _float(af_t, key, f"{wp}.airframe")
            if value <= 0.0:
                raise ScenarioError(f"{wp}.airframe: {key} must be positive")
            overrides.append((key, value))
    plant = PlantChanges(
        payload,
        delta,
        delta_src,
        layout,
        flag("propeller_gyroscopic"),
        flag("aero_friction"),
        flag("motor_lag"),
        tuple(overrides),
    )
    sens_t = data.get("sensors", {})
    if not isinstance(sens_t, dict):
        raise ScenarioError(f"{where}: [sensors] must be a table")
    ws = f"{where} [sensors]"
    _check_keys(sens_t, {"attitude_noise_deg", "gyro_noise_deg_s", "gyro_bias_deg_s", "seed"}, ws)
    bias = _vec3(sens_t.get("gyro_bias_deg_s", 0.0), ws)
    seed = sens_t.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool):
        raise ScenarioError(f"{ws}: seed must be an integer")
    sensors = SensorNoise(
        math.radians(_float(sens_t, "attitude_noise_deg", ws, 0.0)),
        math.radians(_float(sens_t, "gyro_noise_deg_s", ws, 0.0)),
        (math.radians(bias[0]), math.radians(bias[1]), math.radians(bias[2])),
        seed,
    )
    link_t = data.get("link", {})
    if not isinstance(link_t, dict):
        raise ScenarioError(f"{where}: [link] must be a table")
    try:
        link = link_faults_from_table(link_t, f"{where} [link]")
    except FaultConfigError as exc:
        raise ScenarioError(str(exc)) from None
    judge_t = data.get("judge", {})
    if not isinstance(judge_t, dict):
        raise ScenarioError(f"{where}: [judge] must be a table")
    try:
        Thresholds().with_overrides(judge_t, f"{where} [judge]")
    except JudgeConfigError as exc:
        raise ScenarioError(str(exc)) from None
    output = data.get("output")
    if output is not None and output not in ("torque", "motors", "attitude-target"):
        raise ScenarioError(f"{where}: output must be torque, motors or attitude-target")
    return Scenario(
        name=name,
        description=str(data.get("description", "")),
        duration_s=duration,
        initial_rad=(initial[0], initial[1], initial[2]),
        references=tuple(refs),
        disturbances=tuple(dists),
        plant=plant,
        sensors=sensors,
        output=output,
        source=source,
        link=link,
        judge=tuple((str(k), float(v)) for k, v in judge_t.items()),
    )
