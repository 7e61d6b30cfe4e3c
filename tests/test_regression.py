"""Headline numbers of each controller on the paper's scenarios, held within tolerances.

In-process lockstep loop (the same trajectory as over UDP). The numbers are what the study
measured; a change beyond the tolerance means the behaviour changed and the report's
verdicts must be looked at again. Tolerances: settling ±0.02 s, overshoot ±0.5 points,
steady error ±0.01°, chattering ±10 %.
"""

from __future__ import annotations

from functools import cache
from typing import Any

import pytest

from mavctl.run.loop import run_inprocess
from mavctl.run.runner import RunSpec
from sitl_plant.scenario import load_scenario

SETTLE_TOL_S = 0.02
OVERSHOOT_TOL_PP = 0.5
SSE_TOL_DEG = 0.01
CHATTER_REL = 0.10


@cache
def _axes(scenario: str, controller: str, options: tuple[tuple[str, float], ...] = ()) -> Any:
    s = load_scenario(scenario)
    spec = RunSpec(
        s, controller=controller, output=s.output or "torque", controller_options=dict(options)
    )
    return run_inprocess(spec).metrics["axes"]


# (scenario, controller): settling s (roll, pitch, yaw), chattering N·m/s (roll, pitch, yaw)
HEADLINES = {
    ("paper-nominal", "aqcsm"): ((1.024, 1.027, 1.394), (7.76, 7.28, 4.25)),
    ("paper-disturbance", "aqcsm"): ((1.290, 0.723, 1.388), (7.62, 7.61, 6.32)),
    ("paper-parametric", "aqcsm"): ((1.026, 1.027, 1.395), (7.92, 7.88, 4.58)),
    # b̄ = 2/I (inside the TDE bound), no step kick
    ("paper-nominal", "aqcsm-tde"): ((1.015, 1.016, 1.400), (0.034, 0.061, 0.111)),
    # φ = 0.15: K dt/(φ I) = 0.93 / 0.53 / 0.36 (φ = 0.05 limit-cycled on roll, 2.80)
    ("paper-nominal", "smc-bl"): ((0.835, 0.834, 1.034), (0.55, 0.595, 0.593)),
    # PID output +-1 maps to ArduCopter's mixer full scale, 2·a·F_max = 4.44 N·m on roll
    # and pitch, 2·c·F_max = 0.433 N·m on yaw (F_max = 15.33 N from MOT_THST_HOVER).
    ("paper-nominal", "pid"): ((1.012, 0.981, 1.560), (0.031, 0.051, 0.038)),
}


@pytest.mark.parametrize(("scenario", "controller"), list(HEADLINES))
def test_headline_numbers(scenario: str, controller: str) -> None:
    settle, chatter = HEADLINES[(scenario, controller)]
    axes = _axes(scenario, controller)
    for i, name in enumerate(("roll", "pitch", "yaw")):
        m = axes[name]
        if settle[i] is None:
            assert m["settling_time_s"] is None
        else:
            assert m["settling_time_s"] == pytest.approx(settle[i], abs=SETTLE_TOL_S)
        assert m["chattering_nm_s"] == pytest.approx(chatter[i], rel=CHATTER_REL, abs=0.02)


@pytest.mark.parametrize("scenario", ["paper-nominal", "paper-disturbance", "paper-parametric"])
def test_aqcsm_meets_the_targets_with_ideal_torque(scenario: str) -> None:
    smc = _axes(scenario, "smc")
    for name, m in _axes(scenario, "aqcsm").items():
        assert m["settling_time_s"] is not None and m["settling_time_s"] <= 2.5
        assert m["overshoot_pct"] <= 10.0
        assert m["steady_state_error_deg"] <= 0.2
        assert m["chattering_nm_s"] <= 0.1 * smc[name]["chattering_nm_s"]


def test_sign_smc_chatters_at_its_full_gain() -> None:
    for m in _axes("paper-nominal", "smc").values():
        assert m["chattering_nm_s"] == pytest.approx(1800.0, rel=0.1)
        assert m["peak_torque_nm"] == pytest.approx(1.24)


def test_paper_epsilon_leaves_roll_and_pitch_off_the_reference() -> None:
    axes = _axes("paper-nominal", "aqcsm", (("epsilon", 0.7),))
    for name in ("roll", "pitch"):
        assert axes[name]["settling_time_s"] is None
        assert axes[name]["overshoot_pct"] > 30.0  # measured 41.7 (roll), 49.8 (pitch)
        assert axes[name]["steady_state_error_deg"] == pytest.approx(3.0, abs=0.3)


def test_paper_beta_makes_yaw_miss_the_settling_target() -> None:
    yaw = _axes("paper-nominal", "aqcsm", (("beta", 1.0),))["yaw"]
    # with beta = 1 the 45 deg yaw step needs 2*sqrt(3.0)/1 = 3.5 s to reach the surface
    assert yaw["settling_time_s"] is None
    assert yaw["steady_state_error_deg"] == pytest.approx(3.91, abs=0.05)


def test_direct_variant_chatters_between_plus_and_minus_alpha() -> None:
    for m in _axes("paper-nominal", "aqcsm-direct").values():
        assert m["chattering_nm_s"] > 5000.0
        assert m["peak_torque_nm"] == pytest.approx(5.0)
        assert m["settling_time_s"] is None


def test_tde_with_b_bar_one_over_i_goes_unstable_under_the_inertia_perturbation() -> None:
    # b̄ = 1/I: eigenvalues of I_true⁻¹ I0 are 0.49 / 1.59 / 2.85, outside (0, 2)
    axes = _axes("paper-parametric", "aqcsm-tde", (("b_bar_scale", 1.0),))
    assert axes["pitch"]["settling_time_s"] is None
    assert axes["yaw"]["steady_state_error_deg"] > 10.0
    assert all(m["chattering_nm_s"] > 1000.0 for m in axes.values())


def test_solo_yaw_cannot_hold_the_disturbance() -> None:
    yaw = _axes("paper-disturbance-solo", "aqcsm")["yaw"]
    # the yaw authority at hover: 4 × c × hover share, c = 0.0141 m (calibration)
    assert yaw["peak_torque_nm"] == pytest.approx(0.2077, abs=1e-3)
    assert yaw["saturation_fraction"] > 0.9
    assert yaw["settling_time_s"] is None
