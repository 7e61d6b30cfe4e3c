"""Every bundled scenario loads and means what its name says; bad files fail clearly."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from sitl_plant.scenario import (
    PAPER_DELTA_I,
    ScenarioError,
    bundled_scenarios,
    load_scenario,
)
from sitl_plant.vehicle import plant_params_for

PAPER = ("paper-nominal", "paper-disturbance", "paper-parametric")
I0 = np.diag([8.85e-3, 15.5e-3, 23.09e-3])


@pytest.mark.parametrize("name", bundled_scenarios())
def test_bundled_scenario_loads_and_validates(name: str) -> None:
    s = load_scenario(name)
    assert s.name == name
    assert s.duration_s > 0.0
    assert s.source == f"bundled:{name}"
    times = [r.time_s for r in s.references]
    assert times == sorted(times)
    assert all(0.0 <= t < s.duration_s for t in times)
    params = plant_params_for(s)  # the plant accepts it (inertia positive definite, ...)
    assert params.physics_rate_hz > 0.0


@pytest.mark.parametrize("name", PAPER)
def test_paper_references_are_sec_4_1(name: str) -> None:
    s = load_scenario(name)
    assert s.output == "torque"
    assert s.reference_at(0.49) == (0.0, 0.0, 0.0)
    roll, pitch, yaw = s.reference_at(0.5)
    assert (math.degrees(roll), math.degrees(pitch), yaw) == pytest.approx((-10.0, 10.0, 0.0))
    assert math.degrees(s.reference_at(2.0)[2]) == pytest.approx(45.0)


def test_disturbance_is_half_a_newton_metre_on_every_axis_from_t0() -> None:
    s = load_scenario("paper-disturbance")
    assert s.disturbance_at(0.0) == pytest.approx((0.5, 0.5, 0.5))
    assert s.disturbance_at(4.9) == pytest.approx((0.5, 0.5, 0.5))
    assert load_scenario("paper-nominal").disturbance_at(1.0) == (0.0, 0.0, 0.0)


def test_parametric_uses_the_payload_and_a_positive_definite_i0_minus_delta_i() -> None:
    s = load_scenario("paper-parametric")
    assert s.plant.payload_kg == pytest.approx(0.8)
    delta = np.asarray(s.plant.inertia_delta_kgm2)
    np.testing.assert_allclose(delta, -np.asarray(PAPER_DELTA_I))
    assert np.all(np.linalg.eigvalsh(I0 + delta) > 0.0)
    # the literal I0 + dI is not a rigid body: that is why the sign was chosen
    assert np.min(np.linalg.eigvalsh(I0 + np.asarray(PAPER_DELTA_I))) < 0.0


@pytest.mark.parametrize("name", PAPER)
def test_solo_variant_matches_its_ideal_twin_but_flies_the_motors(name: str) -> None:
    ideal, solo = load_scenario(name), load_scenario(f"{name}-solo")
    assert solo.output == "motors"
    assert solo.references == ideal.references
    assert solo.disturbances == ideal.disturbances
    assert solo.plant.payload_kg == ideal.plant.payload_kg
    assert solo.plant.inertia_delta_kgm2 == ideal.plant.inertia_delta_kgm2
    assert solo.duration_s == ideal.duration_s


GOOD = 'name = "t"\nduration_s = 2.0\n'


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("duration_s = [", "invalid TOML"),
        ('name = "t"\n', "missing 'duration_s'"),
        ('duration_s = "two"\n', "must be a number"),
        ("duration_s = -1.0\n", "duration_s must be positive"),
        (GOOD + "colour = 3\n", "unknown key"),
        (GOOD + "[[reference]]\nroll_deg = 5.0\n", "missing 'time_s'"),
        (GOOD + '[[disturbance]]\nkind = "gust"\ntorque_nm = 1.0\n', "kind must be one of"),
        (GOOD + '[[disturbance]]\nkind = "sine"\ntorque_nm = 1.0\n', "frequency_hz > 0"),
        (GOOD + "[[disturbance]]\ntorque_nm = [1.0, 2.0]\n", "list of three numbers"),
        (GOOD + "[plant]\npayload_kg = -0.1\n", "must not be negative"),
        (GOOD + '[plant]\ninertia_delta = "huge"\n', "inertia_delta must be"),
        (GOOD + '[plant]\nlayout = "hex"\n', "layout must be"),
        (GOOD + '[sensors]\nseed = "x"\n', "seed must be an integer"),
        (GOOD + 'output = "servo"\n', "output must be"),
    ],
)
def test_bad_files_give_a_clear_scenario_error(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ScenarioError, match=message) as info:
        load_scenario(str(path))
    assert str(path) in str(info.value)


def test_unknown_name_lists_the_bundled_scenarios() -> None:
    with pytest.raises(ScenarioError, match="paper-nominal"):
        load_scenario("no-such-scenario")


def test_reference_rates_load_and_hold_until_the_axis_is_set_again(tmp_path: Path) -> None:
    path = tmp_path / "ramp.toml"
    path.write_text(
        "duration_s = 2.0\n"
        "[[reference]]\ntime_s = 0.5\nyaw_deg = 0.0\nyaw_rate_deg_s = 60.0\n"
        "[[reference]]\ntime_s = 1.0\nyaw_deg = 30.0\n"
        "[[reference]]\ntime_s = 1.5\nroll_deg = 5.0\n"
    )
    s = load_scenario(str(path))
    assert s.has_reference_rates
    assert s.reference_rate_at(0.2) == (0.0, 0.0, 0.0)
    assert s.reference_rate_at(0.7)[2] == pytest.approx(math.radians(60.0))
    assert s.reference_rate_at(1.2) == (0.0, 0.0, 0.0)  # yaw set again, without a rate
    assert s.reference_at(1.6) == pytest.approx((math.radians(5.0), 0.0, math.radians(30.0)))
    assert not load_scenario("paper-nominal").has_reference_rates
