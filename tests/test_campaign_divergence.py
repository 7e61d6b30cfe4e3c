"""A run whose state blows up is recorded as diverged; a genuine bug stays an exception."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest

from mavctl import campaign as cmp
from mavctl.airframe import SOLO, mix_with_limits
from mavctl.campaign.report import summarise
from mavctl.frames import euler_rates_from_body_rates, quat_normalize
from mavctl.link.codec import Encoder
from sitl_plant.dynamics import PlantInput, PlantState
from sitl_plant.integrator import clamp_motor_commands, integrate
from sitl_plant.params import PlantParams

# The paper's nominal references, shortened to 3 s.
SCENARIO = """
name = "paper-short"
description = "paper-nominal's references, 3 s"
duration_s = 3.0
output = "torque"

[[reference]]
time_s = 0.5
roll_deg = -10.0
pitch_deg = 10.0

[[reference]]
time_s = 2.0
yaw_deg = 45.0
"""


def _spec(tmp_path: Path, values: dict[str, float], **extra: Any) -> cmp.CampaignSpec:
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO, encoding="utf-8")
    table: dict[str, Any] = {
        "name": "blow-up",
        "scenario": str(path),
        "controllers": ["aqcsm", "pid"],
        "samples": 1,
        "seed": 0,
        "vary": {k: {"distribution": "choice", "values": [v]} for k, v in values.items()},
    }
    table.update(extra)
    return cmp.parse_campaign(table, str(path))


def _row(spec: cmp.CampaignSpec, controller: str = "pid") -> cmp.Row:
    return cmp.run_controller(spec, cmp.build_sample(spec, 0), controller)


# --- whole runs ----------------------------------------------------------------------------


def test_an_attitude_that_blows_up_is_diverged(tmp_path: Path) -> None:
    # 1e100 N·m: the rates reach ~1e200 within the first step and the quaternion's norm
    # becomes inf/nan in the plant's RK4
    row = _row(_spec(tmp_path, {"disturbance_roll_nm": 1e100}))
    assert row["failure"].startswith("diverged: attitude blew up (attitude quaternion degenerated")
    assert row["settled"] is False


def test_a_state_beyond_float32_is_diverged(tmp_path: Path) -> None:
    # 1e40 N·m: finite in the plant, past float32 on the wire: the encoder sends it as
    # +-inf (it used to raise OverflowError and kill the plant), the bridge refuses it and
    # the plant's attitude blows up: still a divergence, never an exception
    row = _row(_spec(tmp_path, {"disturbance_roll_nm": 1e40}))
    assert row["failure"].startswith("diverged: "), row["failure"]


def test_telemetry_the_bridge_refuses_is_diverged(tmp_path: Path) -> None:
    # 1e36 N·m: rates far beyond the bridge's 1000 rad/s plausibility limit from the first
    # sample on, so the controller never gets a sample
    row = _row(_spec(tmp_path, {"disturbance_roll_nm": 1e36}))
    assert row["failure"].startswith("diverged: telemetry out of range (")
    assert row["failure"].endswith(" samples refused)")
    assert int(row["failure"].split("(")[1].split()[0]) > 100


def test_a_controller_that_blows_up_is_diverged_not_an_exception(tmp_path: Path) -> None:
    # AQCSM on a plant far from its model (ΔI scale 1.45: the smallest principal moment is
    # 5 % of nominal) under 0.5-0.8 N·m: a real blow-up, the quaternion degenerates at
    # about 2.5 s; the PID loses the attitude (final error ≥ 30°) without blowing up
    values = {
        "disturbance_roll_nm": 0.53,
        "disturbance_pitch_nm": 0.77,
        "disturbance_yaw_nm": 0.6,
        "inertia_delta_scale": 1.45,
    }
    spec = _spec(tmp_path, values)
    rows = [_row(spec, c) for c in spec.controllers]
    for r in rows:
        assert r["failure"].startswith("diverged: "), r["failure"]
    summary = summarise(spec, rows, 1, {}, True)
    for c in spec.controllers:
        assert summary["controllers"][c]["failures"] == {"diverged": 1}


def test_a_genuine_error_stays_an_exception(tmp_path: Path) -> None:
    spec = _spec(
        tmp_path,
        {"disturbance_roll_nm": 0.1},
        controller_options={"aqcsm": {"no_such_gain": 1.0}},
    )
    row = _row(spec, "aqcsm")
    assert row["failure"].startswith("exception: OptionError: aqcsm option no_such_gain: unknown")


# --- the classification, on the exceptions the code really raises ---------------------------


def _raised(call: Any) -> BaseException:
    with pytest.raises((ValueError, OverflowError)) as info:
        call()
    return info.value


def test_each_blow_up_raised_by_the_plant_and_link_is_recognised() -> None:
    params = PlantParams()
    calm = PlantState(1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    spinning = calm._replace(p=1e200, q=1e200)
    torque = PlantInput((0.0, 0.0, 0.0), (0.0,) * 4, (0.0, 0.0, 0.0), False)
    nan_torque = torque._replace(torque_cmd_frd_nm=(math.nan, 0.0, 0.0))
    nan = math.nan
    cases = {
        "attitude blew up": lambda: integrate(spinning, torque, params, 0.0, 0.001),
        "non-finite plant input": lambda: integrate(calm, nan_torque, params, 0.0, 0.001),
        "non-finite torque demand": lambda: mix_with_limits(SOLO, (nan, 0.0, 0.0), 10.0),
        "non-finite attitude": lambda: quat_normalize((nan, 0.0, 0.0, 0.0)),
        "pitch reached ±90°": lambda: euler_rates_from_body_rates(0.0, math.pi / 2, (0, 0, 0)),
    }
    for label, call in cases.items():
        assert cmp.blow_up(_raised(call)) == label
    # an OverflowError is still a state overflow (the encoder no longer raises one: it
    # sends a float beyond float32 as +-inf)
    assert cmp.blow_up(OverflowError("float too large to pack with f format")) == "state overflow"
    assert Encoder(1, 1).encode_attitude(0, 0.0, 0.0, 0.0, 1e39, 0, 0)
    motor = _raised(lambda: clamp_motor_commands(SOLO, (nan, 1.0, 1.0, 1.0)))
    assert cmp.blow_up(motor) == "non-finite plant input"


@pytest.mark.parametrize(
    "exc",
    [
        ValueError("parameter ATC_RAT_RLL_P is not finite: nan"),  # a configuration error
        ValueError("unknown aqcsm option 'x'"),
        TypeError("attitude quaternion degenerated"),  # right words, wrong type
        KeyError("roll"),
        ZeroDivisionError("float division by zero"),
    ],
)
def test_other_exceptions_are_not_blow_ups(exc: BaseException) -> None:
    assert cmp.blow_up(exc) is None
