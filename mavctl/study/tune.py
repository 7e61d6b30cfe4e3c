"""A fair tuning protocol: every controller gets the same simulation budget (``mavctl tune``).

``tune(controller, budget, seed)`` searches the controller's free parameters
(:data:`SPACES`) with ``scipy.optimize.differential_evolution`` (seeded, one worker, no
polishing, so the same seed gives the same parameters) on a training set of scenarios that
the paper's are not part of (:func:`training_scenarios`: other step sizes and times, other
disturbances, a payload, sensor noise, one through the Solo's motors). Every flight counts
against ``budget``; when it is spent the best point seen is returned.

The search runs inside the discrete-time stability bounds (:mod:`mavctl.control.stability`)
by construction: ``smc-bl`` searches the one-sample loop gain r = K·dt/(φ·I_xx) in
(0.1, 1.9) rather than φ, ``aqcsm-tde`` searches b̄·I in a range whose nominal eigenvalue
1/s lies in (0, 2).

Cost of one flight (lower is better), summed over roll, pitch, yaw and averaged over the
training set (:func:`flight_cost`):

    J = IAE/(1 deg·s) + CHATTER_WEIGHT · chattering/(1 N·m/s)
        + ENVELOPE_WEIGHT · max(0, largest excursion − 1°)/(1 deg)
        + DEGRADED_PENALTY · [judge: degraded] + FAILED_PENALTY · [judge: failed]

IAE is the integral of |reference − angle| (tracking), the chattering index the total
variation of the torque per second, the excursion the flight judge's largest deviation
from the reference that is not the step being flown (``mavctl.judge``).

The tuned parameters ship in ``mavctl/study/tuned.json`` (:func:`load_tuned`), with the command
that regenerates them (``mavctl tune --all --budget N --seed S --write``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from mavctl.airframe import SOLO
from mavctl.control.stability import smc_bl_ratios, tde_eigenvalues, tde_stable
from sitl_plant.scenario import Disturbance, PlantChanges, ReferenceStep, Scenario, SensorNoise

DEG = math.pi / 180.0
AXES = ("roll", "pitch", "yaw")
CONTROL_RATE_HZ = 1000.0
CHATTER_WEIGHT = 0.02
ENVELOPE_WEIGHT = 0.5
DEGRADED_PENALTY = 5.0
FAILED_PENALTY = 100.0
TUNABLE = ("aqcsm", "aqcsm-tde", "aqcsm-direct", "smc", "smc-bl", "pid")
DEFAULT_BUDGET = 60
DEFAULT_SEED = 1


class TuneError(ValueError):
    """Bad tuning request (unknown controller, budget too small)."""


# --- training set ---------------------------------------------------------------------------


def training_scenarios() -> tuple[Scenario, ...]:
    """Three flights, none of them the paper's: other steps, times, disturbances, noise."""
    noise = SensorNoise(
        attitude_noise_rad=0.05 * DEG, gyro_noise_rad_s=0.3 * DEG, gyro_bias_rad_s=(0, 0, 0), seed=3
    )
    return (
        Scenario(
            name="train-steps-noise",
            description="roll +6°/pitch −8° at 0.3 s, yaw −30° at 1.2 s, sensor noise",
            duration_s=3.0,
            references=(
                ReferenceStep(0.3, roll_rad=6 * DEG, pitch_rad=-8 * DEG),
                ReferenceStep(1.2, yaw_rad=-30 * DEG),
            ),
            sensors=noise,
            output="torque",
        ),
        Scenario(
            name="train-disturbed-payload",
            description="roll −15°/pitch +5° at 0.4 s, yaw +60° at 1.4 s, 0.4 kg payload, "
            "step disturbance (0.3, −0.2, 0.1) N·m from 0.9 s",
            duration_s=3.0,
            references=(
                ReferenceStep(0.4, roll_rad=-15 * DEG, pitch_rad=5 * DEG),
                ReferenceStep(1.4, yaw_rad=60 * DEG),
            ),
            disturbances=(Disturbance("step", (0.3, -0.2, 0.1), start_s=0.9),),
            plant=PlantChanges(payload_kg=0.4),
            output="torque",
        ),
        Scenario(
            name="train-solo-sine",
            description="Solo motors: pitch +12° at 0.2 s, roll +8° at 1.0 s, yaw +20° at "
            "1.6 s, sine disturbance 0.15 N·m at 1.5 Hz on roll and pitch",
            duration_s=3.0,
            references=(
                ReferenceStep(0.2, pitch_rad=12 * DEG),
                ReferenceStep(1.0, roll_rad=8 * DEG),
                ReferenceStep(1.6, yaw_rad=20 * DEG),
            ),
            disturbances=(Disturbance("sine", (0.15, 0.15, 0.0), frequency_hz=1.5),),
            output="motors",
        ),
    )


# --- parameter spaces -----------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Space:
    """Free parameters: names, bounds (searched linearly, or in log10 where ``log``)."""

    names: tuple[str, ...]
    bounds: tuple[tuple[float, float], ...]
    log: tuple[bool, ...]
    to_options: Callable[[Mapping[str, float]], dict[str, Any]]


def _identity(x: Mapping[str, float]) -> dict[str, Any]:
    return dict(x)


def _aqcsm(x: Mapping[str, float]) -> dict[str, Any]:
    # α starts at the paper's α0 = 1.24 unless the searched upper bound is lower
    out = dict(x)
    if x["alpha_max"] < 1.24:
        out["alpha0"] = x["alpha_max"]
    return out


_I_MIN = min(SOLO.inertia_diag())
_DT = 1.0 / CONTROL_RATE_HZ


def _smc_bl(x: Mapping[str, float]) -> dict[str, Any]:
    # φ from the one-sample loop gain r on the axis of smallest inertia, so every axis has
    # r ≤ that value < 2 (stability.smc_bl_ratio)
    k = x["gain_nm"]
    return {"gain_nm": k, "boundary_layer": k * _DT / (x["loop_gain_r"] * _I_MIN)}


_PID_RP = (
    "ATC_RAT_RLL_P",
    "ATC_RAT_RLL_I",
    "ATC_RAT_RLL_D",
    "ATC_RAT_PIT_P",
    "ATC_RAT_PIT_I",
    "ATC_RAT_PIT_D",
)


def _pid(x: Mapping[str, float]) -> dict[str, Any]:
    from mavctl.control.pid import PidGains

    g = PidGains()
    base = {
        "ATC_RAT_RLL_P": g.rate_roll.p,
        "ATC_RAT_RLL_I": g.rate_roll.i,
        "ATC_RAT_RLL_D": g.rate_roll.d,
        "ATC_RAT_PIT_P": g.rate_pitch.p,
        "ATC_RAT_PIT_I": g.rate_pitch.i,
        "ATC_RAT_PIT_D": g.rate_pitch.d,
        "ATC_RAT_YAW_P": g.rate_yaw.p,
        "ATC_RAT_YAW_I": g.rate_yaw.i,
        "ATC_ANG_RLL_P": g.angle_roll_p,
        "ATC_ANG_PIT_P": g.angle_pitch_p,
        "ATC_ANG_YAW_P": g.angle_yaw_p,
    }
    out: dict[str, Any] = {}
    for k, v in base.items():
        if k in _PID_RP:
            s = x["rate_rp_scale"]
        elif k.startswith("ATC_RAT_YAW"):
            s = x["rate_yaw_scale"]
        else:
            s = x["angle_p_scale"]
        out[k] = v * s
    return out


SPACES: dict[str, Space] = {
    "aqcsm": Space(
        ("beta", "alpha_max", "epsilon"),
        ((1.0, 12.0), (2.0, 60.0), (0.005, 0.3)),
        (True, True, True),
        _identity,
    ),
    # b̄ = s/I: nominal eigenvalue 1/s in (0, 2) needs s > 0.5; searched in [0.6, 4]
    "aqcsm-tde": Space(
        ("beta", "alpha_max", "epsilon", "b_bar_scale"),
        ((1.0, 12.0), (0.5, 5.0), (0.005, 0.3), (0.6, 4.0)),
        (True, True, True, True),
        _aqcsm,
    ),
    "aqcsm-direct": Space(
        ("beta", "alpha_max", "epsilon"),
        ((1.0, 12.0), (0.2, 5.0), (0.005, 0.3)),
        (True, True, True),
        _aqcsm,
    ),
    "smc": Space(("gain_nm",), ((0.1, 5.0),), (True,), _identity),
    "smc-bl": Space(("gain_nm", "loop_gain_r"), ((0.1, 5.0), (0.1, 1.9)), (True, False), _smc_bl),
    "pid": Space(
        ("rate_rp_scale", "rate_yaw_scale", "angle_p_scale"),
        ((0.3, 3.0), (0.3, 3.0), (0.5, 2.0)),
        (True, True, True),
        _pid,
    ),
}


def check_bounds(controller: str, options: Mapping[str, Any]) -> list[str]:
    """The discrete-time stability conditions the options break (empty: none)."""
    problems = []
    if controller == "smc-bl":
        k = float(options.get("gain_nm", 1.24))
        phi = float(options.get("boundary_layer", 0.15))
        r = smc_bl_ratios((k, k, k), (phi, phi, phi), SOLO.inertia_diag(), _DT)
        if not all(0.0 < v < 2.0 for v in r):
            problems.append(f"smc-bl: K·dt/(φ·I) = {max(r):.2f} ≥ 2")
    if controller == "aqcsm-tde":
        s = float(options.get("b_bar_scale", 2.0))
        i0 = SOLO.inertia_diag()
        nominal = ((i0[0], 0.0, 0.0), (0.0, i0[1], 0.0), (0.0, 0.0, i0[2]))
        eig = tde_eigenvalues(nominal, i0, (s, s, s))
        if not tde_stable(eig):
            problems.append(f"aqcsm-tde: nominal eigenvalue {eig[0]:.2f} outside (0, 2)")
    return problems


# --- cost -----------------------------------------------------------------------------------


def flight_cost(record: Mapping[str, Any]) -> float:
    """J of one flight's metrics record (see the module docstring)."""
    axes = record.get("axes") or {}
    judgement = record.get("judgement") or {}
    env = (judgement.get("envelope") or {}).get("axes") or {}
    if not axes:
        return FAILED_PENALTY * 10.0
    total = 0.0
    for name in ("roll", "pitch", "yaw"):
        m = axes[name]
        iae = m.get("iae_rad_s")
        chat = m.get("chattering_nm_s")
        exc = (env.get(name) or {}).get("max_excursion_deg")
        if iae is None or not math.isfinite(iae) or chat is None or not math.isfinite(chat):
            return FAILED_PENALTY * 10.0
        total += iae / DEG + CHATTER_WEIGHT * chat
        if exc is not None and math.isfinite(exc):
            total += ENVELOPE_WEIGHT * max(0.0, exc - 1.0)
    verdict = judgement.get("verdict", "failed")
    if verdict == "failed":
        total += FAILED_PENALTY
    elif verdict == "degraded":
        total += DEGRADED_PENALTY
    return total


def fly(controller: str, options: Mapping[str, Any], scenario: Scenario) -> dict[str, Any]:
    """One in-process lockstep flight; its metrics record."""
    from mavctl.run.loop import run_inprocess
    from mavctl.run.runner import RunSpec

    spec = RunSpec(
        scenario,
        controller=controller,
        output=scenario.output or "torque",
        control_rate_hz=CONTROL_RATE_HZ,
        controller_options=dict(options),
    )
    return run_inprocess(spec).metrics


# --- search ---------------------------------------------------------------------------------


class _Spent(Exception):
    pass


@dataclass(frozen=True, slots=True)
class TuneResult:
    controller: str
    seed: int
    budget: int
    flights: int
    parameters: dict[str, float]
    options: dict[str, Any]
    cost: float
    default_cost: float
    history: tuple[float, ...]

    def to_dict(self) -> dict[str, Any]:
        return {
            "controller": self.controller,
            "seed": self.seed,
            "budget_flights": self.budget,
            "flights": self.flights,
            "parameters": self.parameters,
            "options": self.options,
            "training_cost": self.cost,
            "default_training_cost": self.default_cost,
        }


def _decode(space: Space, x: Sequence[float]) -> dict[str, float]:
    return {
        n: float(10.0**v if lg else v) for n, v, lg in zip(space.names, x, space.log, strict=True)
    }


def tune(
    controller: str,
    budget: int = DEFAULT_BUDGET,
    seed: int = DEFAULT_SEED,
    *,
    scenarios: Sequence[Scenario] | None = None,
    flier: Callable[[str, Mapping[str, Any], Scenario], Mapping[str, Any]] = fly,
) -> TuneResult:
    """Tune ``controller`` with at most ``budget`` flights (the defaults' flights included)."""
    from scipy.optimize import differential_evolution

    if controller not in SPACES:
        raise TuneError(f"cannot tune {controller!r}; choose from {', '.join(SPACES)}")
    train = tuple(scenarios) if scenarios is not None else training_scenarios()
    space = SPACES[controller]
    per_eval = len(train)
    if budget < 2 * per_eval:
        raise TuneError(f"a budget of {budget} flights is below two evaluations ({2 * per_eval})")
    flights = 0
    history: list[float] = []
    best: dict[str, Any] = {"cost": math.inf, "x": None}

    def evaluate(options: Mapping[str, Any]) -> float:
        nonlocal flights
        if flights + per_eval > budget:
            raise _Spent
        costs = []
        for sc in train:
            flights += 1
            costs.append(flight_cost(flier(controller, options, sc)))
        return float(np.mean(costs))

    default_cost = evaluate({})
    lo = [math.log10(b[0]) if lg else b[0] for b, lg in zip(space.bounds, space.log, strict=True)]
    hi = [math.log10(b[1]) if lg else b[1] for b, lg in zip(space.bounds, space.log, strict=True)]

    def objective(x: np.ndarray) -> float:
        params = _decode(space, [float(v) for v in x])
        cost = evaluate(space.to_options(params))
        history.append(cost)
        if cost < best["cost"]:
            best.update(cost=cost, x=params)
        return cost

    popsize = 5  # population = popsize × dimensions
    try:
        differential_evolution(
            objective,
            list(zip(lo, hi, strict=True)),
            seed=seed,
            popsize=popsize,
            maxiter=10_000,
            tol=0.0,
            polish=False,
            init="latinhypercube",
            updating="immediate",
            workers=1,
        )
    except _Spent:
        pass
    except RuntimeError as exc:  # scipy wraps what the objective raised while it initialises
        if not isinstance(exc.__cause__, _Spent):
            raise
    if best["x"] is None or best["cost"] >= default_cost:
        # nothing beat the defaults within the budget: keep them, say so
        params = {}
        cost = default_cost
    else:
        params, cost = best["x"], best["cost"]
    return TuneResult(
        controller=controller,
        seed=seed,
        budget=budget,
        flights=flights,
        parameters=params,
        options=_jsonable(space.to_options(params)) if params else {},
        cost=cost,
        default_cost=default_cost,
        history=tuple(history),
    )


def _jsonable(options: Mapping[str, Any]) -> dict[str, Any]:
    return {k: float(v) for k, v in options.items()}


# --- shipped parameters ---------------------------------------------------------------------

TUNED_FILE = "tuned.json"


def load_tuned() -> dict[str, Any]:
    """The shipped tuned parameters: ``{"command": ..., "controllers": {name: result}}``."""
    text = resources.files("mavctl.study").joinpath(TUNED_FILE).read_text(encoding="utf-8")
    data: dict[str, Any] = json.loads(text)
    return data


def tuned_options(controller: str) -> dict[str, Any] | None:
    """Options of the shipped tuning for ``controller``; None if it was not tuned."""
    entry = load_tuned().get("controllers", {}).get(controller)
    return None if entry is None else dict(entry["options"])


# --- command line ---------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="mavctl tune",
        description="Tune a controller's free parameters with the same flight budget as every "
        "other, on training scenarios that are not the paper's (mavctl.study.tune).",
    )
    p.add_argument("controllers", nargs="*", metavar="CONTROLLER", help=", ".join(SPACES))
    p.add_argument("--all", action="store_true", help="every tunable controller")
    p.add_argument("--budget", type=int, default=DEFAULT_BUDGET, help="flights per controller")
    p.add_argument("--seed", type=int, default=DEFAULT_SEED)
    p.add_argument("--out", type=Path, help="write the results as JSON here")
    p.add_argument("--write", action="store_true", help=f"replace the shipped mavctl/{TUNED_FILE}")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    from mavctl.errors import UsageError

    args = build_parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    names = list(SPACES) if args.all else list(args.controllers)
    try:
        if not names:
            raise UsageError("name a controller or pass --all")
        for n in names:
            if n not in SPACES:
                raise UsageError(f"cannot tune {n!r}; choose from {', '.join(SPACES)}")
        results = {}
        for n in names:
            t0 = time.perf_counter()
            r = tune(n, args.budget, args.seed)
            results[n] = r.to_dict()
            gain = "kept the defaults" if not r.parameters else json.dumps(r.options)
            print(
                f"{n}: training cost {r.default_cost:.2f} -> {r.cost:.2f} in {r.flights} "
                f"flights ({time.perf_counter() - t0:.0f} s); {gain}",
                flush=True,
            )
    except (TuneError, UsageError) as exc:
        print(f"mavctl tune: {exc}", file=sys.stderr)
        return 2
    for n in names:
        results[n]["command"] = f"mavctl tune {n} --budget {args.budget} --seed {args.seed}"
    data: dict[str, Any] = {
        "protocol": "mavctl.study.tune: differential evolution, same flight budget per controller",
        "training": [s.name for s in training_scenarios()],
        "controllers": results,
    }
    if args.out is not None:
        args.out.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    if args.write:
        target = Path(__file__).with_name(TUNED_FILE)
        if target.exists():  # keep the controllers not tuned now
            old = json.loads(target.read_text(encoding="utf-8")).get("controllers", {})
            data["controllers"] = {**old, **results}
        target.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n", encoding="utf-8")
        print(f"wrote {target}")
    return 0
