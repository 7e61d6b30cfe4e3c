"""The AQCSM law and each decision taken on the paper's open points (docs/decisions.md).

Where a decision is shown by the closed loop, the test runs the real in-process loop
(vehicle + bridge session exchanging MAVLink bytes) on a bundled scenario.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import replace
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavctl.control.aqcsm import AqcsmController, AqcsmParams, qc_ratio, solve_tde
from mavctl.control.base import ControllerContext, Measurement, Reference
from mavctl.run.loop import run_inprocess
from mavctl.run.runner import RunSpec
from sitl_plant.scenario import load_scenario

CTX = ControllerContext()


def closed(scenario: str, controller: str = "aqcsm", **options: Any) -> dict[str, Any]:
    spec = RunSpec(load_scenario(scenario), controller=controller, controller_options=options)
    return run_inprocess(spec).metrics


def axis(m: dict[str, Any], name: str, key: str) -> Any:
    return m["axes"][name][key]


def toy_axis(sign: float, variant: str, steps: int = 3000, dt: float = 1e-3) -> list[float]:
    """One roll axis, I θ̈ = sign·U, started 10° off; returns |e| over time."""
    c = AqcsmController(CTX, AqcsmParams(variant=variant))
    theta, omega, out = math.radians(10.0), 0.0, []
    for k in range(steps):
        t = k * dt
        u = c.update(
            t, Measurement(t, theta, 0.0, 0.0, (omega, 0.0, 0.0)), Reference()
        ).torque_frd_nm[0]
        omega += sign * u / 8.85e-3 * dt
        theta += omega * dt
        out.append(abs(theta))
    return out


# --- 1. sign -----------------------------------------------------------------------------


def test_printed_sign_drives_sigma_away_and_ours_converges() -> None:
    ours = toy_axis(+1.0, "integral")
    printed = toy_axis(-1.0, "integral")  # the printed -α: torque of the opposite sign
    assert ours[-1] < math.radians(0.05)
    assert printed[-1] > math.radians(45.0)


# --- 2. relative degree ------------------------------------------------------------------


def test_direct_law_switches_every_sample_and_fails() -> None:
    c = AqcsmController(CTX, AqcsmParams(variant="direct", adapt=False))
    theta, omega, signs = math.radians(5.0), 0.0, []
    for k in range(400):
        t = k * 1e-3
        u = c.update(
            t, Measurement(t, theta, 0.0, 0.0, (omega, 0.0, 0.0)), Reference()
        ).torque_frd_nm[0]
        signs.append(math.copysign(1.0, u))
        omega += u / 8.85e-3 * 1e-3
        theta += omega * 1e-3
    flips = sum(1 for a, b in itertools.pairwise(signs[200:]) if a != b)
    assert flips > 150  # bang-bang at the sample rate: no chattering reduction at all
    m = closed("paper-nominal", "aqcsm-direct")
    assert axis(m, "roll", "settling_time_s") is None
    assert axis(m, "roll", "chattering_nm_s") > 1000.0


@pytest.mark.parametrize("controller", ["aqcsm", "aqcsm-tde"])
def test_both_ways_out_of_the_algebraic_loop_fly_the_nominal_scenario(controller: str) -> None:
    m = closed("paper-nominal", controller)
    for name in ("roll", "pitch", "yaw"):
        assert axis(m, name, "settling_time_s") < 2.0
        assert axis(m, name, "overshoot_pct") <= 5.0
        assert axis(m, name, "steady_state_error_deg") <= 0.1


def test_tde_stability_under_the_papers_inertia_perturbation_is_a_gain_choice() -> None:
    # TDE needs the eigenvalues of I_true^-1 I_nominal / s in (0, 2) (b̄ = s/I): with
    # I0 - dI and s = 1 one is 2.85 and the loop diverges; s = 2 (the default) halves them.
    import numpy as np

    from sitl_plant.vehicle import plant_params_for

    params = plant_params_for(load_scenario("paper-parametric"))
    ratio = np.linalg.inv(np.array(params.inertia_kgm2())) @ np.diag(params.airframe.inertia_diag())
    assert max(abs(np.linalg.eigvals(ratio))) > 2.0
    assert max(abs(np.linalg.eigvals(ratio / 2.0))) < 2.0
    tde_one = closed("paper-parametric", "aqcsm-tde", b_bar_scale=1.0)
    tde_two = closed("paper-parametric", "aqcsm-tde")
    integral = closed("paper-parametric", "aqcsm")
    assert axis(tde_one, "pitch", "settling_time_s") is None
    for name in ("roll", "pitch", "yaw"):
        assert axis(integral, name, "settling_time_s") < 2.0
        assert axis(tde_two, name, "settling_time_s") < 2.0


@given(
    st.floats(-50, 50), st.floats(1, 200), st.floats(0.01, 20), st.floats(-5, 5), st.floats(0.1, 8)
)
@settings(max_examples=300, deadline=None)
def test_tde_solution_satisfies_the_implicit_law(
    f_hat: float, b: float, alpha: float, sigma: float, beta: float
) -> None:
    # h(U) = U - alpha*Phi(F - bU) is increasing in U, so U is its root exactly when h
    # changes sign across it (robust where Phi is steep near sigma = sigma-dot = 0).
    u = solve_tde(f_hat, b, alpha, sigma, beta)

    def h(v: float) -> float:
        return v - alpha * qc_ratio(f_hat - b * v, sigma, beta)

    delta = 1e-6 * max(1.0, alpha)
    assert h(u - delta) <= 0.0 <= h(u + delta)
    assert abs(u) <= alpha * (1 + 1e-9)


# --- 3. 0/0 --------------------------------------------------------------------------------


def test_origin_is_defined_and_first_update_at_rest_is_zero() -> None:
    assert qc_ratio(0.0, 0.0, 1.0) == 0.0
    for variant in ("integral", "tde", "direct"):
        c = AqcsmController(CTX, AqcsmParams(variant=variant))
        cmd = c.update(0.0, Measurement(0.0, 0.0, 0.0, 0.0, (0.0, 0.0, 0.0)), Reference())
        assert cmd.torque_frd_nm == (0.0, 0.0, 0.0)


# --- 4. the unit coefficient beta ----------------------------------------------------------


def test_beta_sets_the_convergence_speed() -> None:
    # the paper's beta = 1: sigma of a 45 deg yaw step (3.0 rad/s) needs 2*sqrt(3)/1 = 3.5 s
    slow = closed("paper-nominal", beta=1.0)
    fast = closed("paper-nominal")  # beta = 4
    assert (
        axis(slow, "yaw", "settling_time_s") is None or axis(slow, "yaw", "settling_time_s") > 2.5
    )
    assert axis(fast, "yaw", "settling_time_s") < 1.6


# --- 5. adaptation -------------------------------------------------------------------------


@given(st.lists(st.tuples(st.floats(-3, 3), st.floats(-20, 20)), min_size=2, max_size=60))
@settings(max_examples=200, deadline=None)
def test_alpha_stays_within_its_bounds(samples: list[tuple[float, float]]) -> None:
    p = AqcsmParams(omega_bar=(5000.0,) * 3, alpha_max=(3.0,) * 3)
    c = AqcsmController(CTX, p)
    for k, (angle, rate) in enumerate(samples):
        t = k * 0.01
        c.update(t, Measurement(t, angle, angle, angle, (rate, rate, rate)), Reference())
        for lo, a, hi in zip(p.alpha_min, c.alpha, p.alpha_max, strict=True):
            assert lo <= a <= hi


def test_papers_epsilon_loses_authority_and_ours_keeps_it() -> None:
    # With epsilon = 0.7 alpha decays to alpha_min whenever |sigma| < 0.7 (nearly always):
    # the TDE variant, whose |U| <= alpha, then cannot hold 0.5 N·m.
    paper = closed("paper-disturbance", "aqcsm-tde", epsilon=0.7)
    ours = closed("paper-disturbance", "aqcsm-tde")
    names = ("roll", "pitch", "yaw")
    assert max(axis(paper, n, "steady_state_error_deg") for n in names) > 5.0
    assert max(axis(ours, n, "steady_state_error_deg") for n in names) < 0.2
    # and with epsilon = 0.7 the default (integral) variant no longer settles the steps
    assert axis(closed("paper-nominal", epsilon=0.7), "roll", "settling_time_s") is None


# --- 6. actuator authority ----------------------------------------------------------------


def test_solo_motors_cannot_hold_the_papers_yaw_disturbance_and_say_so() -> None:
    spec = RunSpec(load_scenario("paper-disturbance-solo"), output="motors")
    r = run_inprocess(spec)
    assert r.vehicle.torque_authority_nm()[2] < 0.5
    assert axis(r.metrics, "yaw", "settling_time_s") is None
    assert r.vehicle.stats.motor_saturated_steps > 0
    assert any(t.startswith("saturation") for t in r.session.stats.statustexts)


# --- 7. inertia perturbation --------------------------------------------------------------


def test_paper_inertia_delta_is_applied_as_i0_minus_delta() -> None:
    import numpy as np

    from sitl_plant.params import PlantParams

    sc = load_scenario("paper-parametric")
    inertia = np.array(sc.plant.inertia_delta_kgm2)
    assert inertia[0][1] == pytest.approx(-0.0044)
    r0, r1, r2 = ((-a, -b, -c) for a, b, c in sc.plant.inertia_delta_kgm2)
    with pytest.raises(ValueError, match="positive definite"):
        PlantParams(inertia_delta_kgm2=(r0, r1, r2))


# --- 8. reference steps -------------------------------------------------------------------


def test_a_step_reference_gives_no_torque_impulse() -> None:
    c = AqcsmController(CTX)
    meas = Measurement(0.0, 0.0, 0.0, 0.0, (0.0, 0.0, 0.0))
    c.update(0.0, meas, Reference())
    cmd = c.update(
        0.001,
        replace(meas, time_s=0.001),
        Reference(math.radians(-10), math.radians(10), math.radians(45)),
    )
    # integral variant: U can move by at most alpha * dt in one sample
    assert max(abs(u) for u in cmd.torque_frd_nm) <= max(c.alpha) * 0.001 + 1e-12
    d = c.diagnostics
    assert d.roll.sigma == pytest.approx(
        4.68 * math.radians(-10)
    )  # sigma = lambda * e, no de/dt spike


# --- 9. small-angle approximation ---------------------------------------------------------


def test_small_angle_kinematics_is_an_approximation_we_measure() -> None:
    # While yaw turns at 10 deg of roll and pitch, omega = H dTheta couples the axes: the
    # paper's omega ~ dTheta feeds yaw rate into the roll and pitch surfaces.
    full = closed("paper-nominal")
    small = closed("paper-nominal", kinematics="small-angle")
    assert axis(full, "roll", "settling_time_s") < 2.0
    assert axis(small, "roll", "settling_time_s") > 1.5 * axis(full, "roll", "settling_time_s")
    assert axis(small, "yaw", "settling_time_s") < 2.0


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ValueError):
        AqcsmParams(variant="nope")
    with pytest.raises(ValueError):
        AqcsmParams(alpha0=(100.0, 1.0, 1.0))
    with pytest.raises(ValueError):
        AqcsmParams(beta=(0.0, 1.0, 1.0))


def test_reference_rate_is_fed_forward() -> None:
    # a 60 deg/s yaw ramp: without its rate the surface settles at e = rate / lambda
    def ramp_error(with_rate: bool) -> float:
        c = AqcsmController(CTX)
        yaw, r, dt, err = 0.0, 0.0, 1e-3, 0.0
        rate = math.radians(60.0)
        for k in range(3000):
            t = k * dt
            ref = Reference(0.0, 0.0, rate * t, (0.0, 0.0, rate if with_rate else 0.0))
            u = c.update(t, Measurement(t, 0.0, 0.0, yaw, (0.0, 0.0, r)), ref).torque_frd_nm[2]
            r += u / 23.09e-3 * dt
            yaw += r * dt
            err = rate * t - yaw
        return err

    assert abs(ramp_error(True)) < math.radians(0.5)
    assert ramp_error(False) == pytest.approx(math.radians(60.0) / 3.84, rel=0.1)


def test_a_gap_between_samples_is_integrated_over_two_periods_at_most() -> None:
    """Decision 10: after a 12 ms gap the integral variant moves U by at most α × 2 ms
    (the rate it finds at the end of the gap is not applied to the whole gap)."""

    def du_after_gap(max_step_periods: float) -> float:
        c = AqcsmController(CTX, AqcsmParams(max_step_periods=max_step_periods, adapt=False))
        ref = Reference(roll_rad=0.2)
        c.update(0.000, Measurement(0.000, 0.0, 0.0, 0.0, (0.0, 0.0, 0.0)), ref)
        c.update(0.001, Measurement(0.001, 0.0, 0.0, 0.0, (0.0, 0.0, 0.0)), ref)
        u0 = c.diagnostics.roll.torque_nm
        c.update(0.013, Measurement(0.013, 0.0, 0.0, 0.0, (-0.5, 0.0, 0.0)), ref)
        return c.diagnostics.roll.torque_nm - u0

    alpha = AqcsmParams().alpha0[0]
    assert 0.0 < du_after_gap(2.0) <= alpha * 0.002 * (1 + 1e-12)
    assert du_after_gap(math.inf) == pytest.approx(alpha * 0.012, rel=1e-6)
    with pytest.raises(ValueError, match="max_step_periods"):
        AqcsmParams(max_step_periods=0.5)


def test_the_step_bound_changes_nothing_in_lockstep() -> None:
    spec = RunSpec(load_scenario("paper-nominal"))
    a = run_inprocess(spec).session.trace.torque_nm
    b = run_inprocess(
        RunSpec(load_scenario("paper-nominal"), controller_options={"max_step_periods": math.inf})
    ).session.trace.torque_nm
    assert a == b
