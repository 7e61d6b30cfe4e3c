"""Plant parameters, derivative and integrator against analytic truths."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavctl.airframe import (
    SOLO,
    FrameLayout,
    mixer_matrix,
    motor_spin_directions,
    rotor_speed_rad_s,
)
from mavctl.frames import (
    euler_rates_from_body_rates,
    euler_zyx_from_quat,
    quat_norm,
    quat_rotate,
)
from sitl_plant.dynamics import (
    PlantInput,
    PlantState,
    derivative,
    hover_motor_thrusts_n,
    ideal_torque_input,
    initial_state,
    motor_input,
    plant_outputs,
)
from sitl_plant.integrator import clamp_motor_commands, integrate, rk4_step, step_count
from sitl_plant.params import (
    PAPER_INERTIA_DELTA_KGM2,
    PlantParams,
    inertia_delta_from_paper,
)

Vec3 = tuple[float, float, float]
ZERO: Vec3 = (0.0, 0.0, 0.0)
FMAX = SOLO.motor_max_thrust_n


def mat_vec(m: tuple[Vec3, Vec3, Vec3], v: Vec3) -> Vec3:
    return (
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    )


def cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def world_momentum(x: PlantState, params: PlantParams) -> Vec3:
    return quat_rotate(x.quat, mat_vec(params.inertia_kgm2(), x.rate_frd_rad_s))


def energy(x: PlantState, params: PlantParams) -> float:
    w = x.rate_frd_rad_s
    h = mat_vec(params.inertia_kgm2(), w)
    return 0.5 * (w[0] * h[0] + w[1] * h[1] + w[2] * h[2])


# --- parameters and the Delta I decision ---------------------------------------------------


def test_paper_delta_i_literal_is_rejected_with_its_eigenvalue() -> None:
    i0 = np.array(SOLO.inertia_kgm2)
    eig_plus = np.linalg.eigvalsh(i0 + np.array(PAPER_INERTIA_DELTA_KGM2))
    eig_minus = np.linalg.eigvalsh(i0 - np.array(PAPER_INERTIA_DELTA_KGM2))
    # The numbers quoted in docs/plant.md.
    assert eig_plus == pytest.approx([-2.9506e-4, 1.56787e-2, 3.20564e-2], rel=1e-4)
    assert eig_minus == pytest.approx([5.37024e-3, 7.62316e-3, 3.444661e-2], rel=1e-4)
    with pytest.raises(ValueError, match="not positive definite"):
        PlantParams(inertia_delta_kgm2=inertia_delta_from_paper(+1))
    accepted = PlantParams(inertia_delta_kgm2=inertia_delta_from_paper(-1))
    assert accepted.principal_moments_kgm2() == pytest.approx(list(eig_minus), rel=1e-12)
    # Positive definite but not a physical mass distribution (documented, not enforced).
    assert not accepted.satisfies_triangle_inequality()
    assert PlantParams().satisfies_triangle_inequality()


def test_inertia_inverse_is_cached_and_correct() -> None:
    p = PlantParams(inertia_delta_kgm2=inertia_delta_from_paper(-1))
    prod = np.array(p.inertia_kgm2()) @ np.array(p.inertia_inverse())
    assert prod == pytest.approx(np.eye(3), abs=1e-12)
    assert p.inertia_inverse() is p.inertia_inverse()
    with pytest.raises(ValueError):
        inertia_delta_from_paper(2)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"physics_rate_hz": 0.0}, "positive"),
        ({"physics_rate_hz": -1000.0}, "positive"),
        ({"physics_rate_hz": 400.0}, "at least 1000"),
        ({"payload_kg": -0.1}, "payload_kg"),
        ({"payload_kg": 5.0}, "cannot hover"),
        ({"aero_friction_nm_s2": (1e-4, -1e-4, 0.0)}, "aero_friction"),
        ({"inertia_delta_kgm2": ((0.0, 1e-3, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))}, "symmetric"),
    ],
)
def test_plant_params_validation(change: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        PlantParams(**change)  # type: ignore[arg-type]


def test_payload_changes_hover_thrust_not_inertia() -> None:
    p = PlantParams(payload_kg=0.8)
    assert p.total_mass_kg == pytest.approx(2.3)
    assert p.inertia_kgm2() == PlantParams().inertia_kgm2()
    x = initial_state(params=p)
    assert sum(x.motor_thrust_n) == pytest.approx(2.3 * 9.81)
    assert hover_motor_thrusts_n(p) == x.motor_thrust_n


# --- rigid body invariants ------------------------------------------------------------------


def test_torque_free_body_conserves_momentum_and_energy() -> None:
    """Products of inertia, tumbling fast: world-frame L and energy conserved over 5 s."""
    params = PlantParams(inertia_delta_kgm2=inertia_delta_from_paper(-1))
    x = initial_state(0.3, -0.4, 1.0, (3.0, -2.0, 1.5), params=params)
    u = ideal_torque_input(ZERO)
    l0, e0 = world_momentum(x, params), energy(x, params)
    x_end = integrate(x, u, params, 0.0, 5.0)
    l1, e1 = world_momentum(x_end, params), energy(x_end, params)
    assert quat_norm(x_end.quat) == pytest.approx(1.0, abs=1e-14)
    assert e1 == pytest.approx(e0, rel=1e-9)
    assert math.dist(l0, l1) < 1e-9 * math.hypot(*l0)
    # And the motion is not trivial: the body rates changed a lot.
    assert math.dist(x.rate_frd_rad_s, x_end.rate_frd_rad_s) > 0.5


@settings(max_examples=25, deadline=None)
@given(
    st.tuples(*(st.floats(-4.0, 4.0),) * 3),
    st.tuples(*(st.floats(-math.pi, math.pi),) * 3),
)
def test_torque_free_invariants_property(rate: Vec3, euler: Vec3) -> None:
    params = PlantParams(inertia_delta_kgm2=inertia_delta_from_paper(-1))
    x = initial_state(*euler, rate_frd_rad_s=rate, params=params)
    x1 = integrate(x, ideal_torque_input(ZERO), params, 0.0, 0.5)
    assert quat_norm(x1.quat) == pytest.approx(1.0, abs=1e-14)
    assert energy(x1, params) == pytest.approx(energy(x, params), rel=1e-9, abs=1e-15)
    assert math.dist(world_momentum(x, params), world_momentum(x1, params)) < 1e-11


def test_rk4_is_fourth_order() -> None:
    params = PlantParams(inertia_delta_kgm2=inertia_delta_from_paper(-1))
    x0 = initial_state(0.2, 0.1, 0.0, (3.0, -2.0, 1.5), params=params)
    u = ideal_torque_input((0.05, -0.02, 0.01))

    def run(n: int, duration: float = 0.2) -> PlantState:
        x, dt = x0, duration / n
        for i in range(n):
            x = rk4_step(derivative, i * dt, x, u, params, dt)
        return x

    ref = run(3200)
    errors = [math.dist(run(n).rate_frd_rad_s, ref.rate_frd_rad_s) for n in (25, 50, 100)]
    assert errors[0] / errors[1] == pytest.approx(16.0, rel=0.15)
    assert errors[1] / errors[2] == pytest.approx(16.0, rel=0.15)


def test_constant_torque_single_axis_with_gyroscopic_term() -> None:
    """About a principal axis the gyroscopic term vanishes: omega = tau / I t exactly."""
    params = PlantParams()
    x = initial_state(params=params)
    tau: Vec3 = (0.0, 0.3, 0.0)
    x1 = integrate(x, ideal_torque_input(tau), params, 0.0, 0.2)
    assert x1.q == pytest.approx(0.3 / SOLO.inertia_diag()[1] * 0.2, rel=1e-12)
    assert x1.p == pytest.approx(0.0, abs=1e-12) and x1.r == pytest.approx(0.0, abs=1e-12)
    # Angle is the integral: 0.5 * alpha * t².
    assert x1.euler_zyx_rad[1] == pytest.approx(0.5 * 0.3 / SOLO.inertia_diag()[1] * 0.04, rel=1e-9)


def test_constant_torque_three_axes_without_gyroscopic_term() -> None:
    params = PlantParams(body_gyroscopic=False)
    tau: Vec3 = (0.1, -0.2, 0.05)
    x1 = integrate(initial_state(params=params), ideal_torque_input(tau), params, 0.0, 0.3)
    for w, t, i in zip(x1.rate_frd_rad_s, tau, SOLO.inertia_diag(), strict=True):
        assert w == pytest.approx(t / i * 0.3, rel=1e-12)


def test_disturbance_adds_like_torque() -> None:
    params = PlantParams()
    x = initial_state(0.1, 0.2, 0.3, (0.4, -0.5, 0.6), params=params)
    a = derivative(0.0, x, ideal_torque_input((0.2, 0.1, -0.3)), params)
    b = derivative(0.0, x, ideal_torque_input((0.1, 0.0, 0.0), (0.1, 0.1, -0.3)), params)
    assert a == pytest.approx(b, abs=1e-12)


# --- motors ---------------------------------------------------------------------------------


def test_motor_lag_reaches_63_percent_at_time_constant() -> None:
    params = PlantParams()
    tc = SOLO.motor_time_constant_s
    x = initial_state(params=params, motor_thrust_n=(0.0, 0.0, 0.0, 0.0))
    cmd = (2.0, 4.0, 6.0, 1.0)
    x1 = integrate(x, motor_input(cmd), params, 0.0, tc)
    for f, c in zip(x1.motor_thrust_n, cmd, strict=True):
        # 30 RK4 steps of h/T = 1/30: global error ~ 30 * (h/T)^5 / 120 = 1e-8 relative.
        assert f == pytest.approx(c * (1.0 - math.exp(-1.0)), rel=5e-8)


def test_no_motor_lag_is_instant() -> None:
    params = PlantParams(motor_lag=False)
    x = initial_state(params=params, motor_thrust_n=(0.0, 0.0, 0.0, 0.0))
    x1 = integrate(x, motor_input((1.0, 2.0, 3.0, 4.0)), params, 0.0, 0.001)
    assert x1.motor_thrust_n == (1.0, 2.0, 3.0, 4.0)


@pytest.mark.parametrize("layout", list(FrameLayout))
def test_motor_torque_goes_through_mixer(layout: FrameLayout) -> None:
    airframe = dataclasses.replace(SOLO, layout=layout)
    params = PlantParams(airframe=airframe, body_gyroscopic=False)
    thrusts = (3.0, 4.5, 2.5, 4.0)
    x = initial_state(params=params, motor_thrust_n=thrusts)
    dx = derivative(0.0, x, motor_input(thrusts), params)
    m = mixer_matrix(airframe)
    tau = tuple(sum(m[r][i] * thrusts[i] for i in range(4)) for r in range(3))
    expected = mat_vec(params.inertia_inverse(), (tau[0], tau[1], tau[2]))
    assert (dx.p, dx.q, dx.r) == pytest.approx(expected, rel=1e-12)
    assert dx.motor_thrust_n == (0.0, 0.0, 0.0, 0.0)  # already at the command
    # Ideal-torque commands are ignored in motor mode.
    u = PlantInput((5.0, 5.0, 5.0), thrusts, ZERO, True)
    assert derivative(0.0, x, u, params) == dx


def test_motor_commands_are_clamped_and_reported() -> None:
    cmds, sat = clamp_motor_commands(SOLO, (-1.0, 3.0, FMAX + 1.0, FMAX))
    assert cmds == (0.0, 3.0, FMAX, FMAX)
    assert sat == (True, False, True, False)
    with pytest.raises(ValueError, match="motor 2"):
        clamp_motor_commands(SOLO, (0.0, math.nan, 0.0, 0.0))
    params = PlantParams()
    x = initial_state(params=params, motor_thrust_n=(0.0, 0.0, 0.0, 0.0))
    x1 = integrate(x, motor_input((100.0, -5.0, 100.0, -5.0)), params, 0.0, 1.0)
    assert all(0.0 <= f <= FMAX for f in x1.motor_thrust_n)
    assert x1.f1 == pytest.approx(FMAX, rel=1e-9) and x1.f2 == pytest.approx(0.0, abs=1e-9)
    out = plant_outputs(0.0, x1, motor_input((100.0, -5.0, 3.0, -5.0)), params)
    assert out.motor_cmd_saturated == (True, True, False, True)


@pytest.mark.parametrize("layout", list(FrameLayout))
def test_propeller_gyroscopic_sign_from_rotor_momentum(layout: FrameLayout) -> None:
    """tau_p = -omega x h_rotors, h_rotors = sum Ir Omega_i (0, 0, -s_i): a CCW-from-above
    rotor's spin vector points up (-z in FRD). That is the paper's (Ir Omega_r q, -Ir Omega_r p, 0)
    with Omega_r = sum s_i Omega_i."""
    airframe = dataclasses.replace(SOLO, layout=layout)
    on = PlantParams(airframe=airframe, propeller_gyroscopic=True)
    off = PlantParams(airframe=airframe, propeller_gyroscopic=False)
    thrusts = (5.0, 2.0, 3.0, 4.0)  # unequal: non-zero residual rotor speed
    x = initial_state(rate_frd_rad_s=(0.7, -1.1, 0.4), params=on, motor_thrust_n=thrusts)
    u = motor_input(thrusts)
    spins = motor_spin_directions(airframe)
    hz = -sum(
        s * airframe.rotor_inertia_kgm2 * rotor_speed_rad_s(airframe, f)
        for s, f in zip(spins, thrusts, strict=True)
    )
    expected = cross(x.rate_frd_rad_s, (0.0, 0.0, hz))
    expected = (-expected[0], -expected[1], -expected[2])
    out = plant_outputs(0.0, x, u, on)
    assert out.propeller_gyroscopic_frd_nm == pytest.approx(expected, rel=1e-12)
    assert abs(expected[0]) > 1e-4  # the test is not vacuous
    d_on, d_off = derivative(0.0, x, u, on), derivative(0.0, x, u, off)
    delta = (d_on.p - d_off.p, d_on.q - d_off.q, d_on.r - d_off.r)
    assert delta == pytest.approx(mat_vec(on.inertia_inverse(), expected), rel=1e-9)
    # Zero in ideal-torque mode.
    ideal = plant_outputs(0.0, x, ideal_torque_input(ZERO, motor_thrust_cmd_n=thrusts), on)
    assert ideal.propeller_gyroscopic_frd_nm == ZERO


@given(st.tuples(*(st.floats(-20.0, 20.0),) * 3))
def test_aero_friction_opposes_motion(rate: Vec3) -> None:
    params = PlantParams(aero_friction=True)
    x = initial_state(rate_frd_rad_s=rate, params=params)
    tau = plant_outputs(0.0, x, ideal_torque_input(ZERO), params).aero_friction_frd_nm
    for t, w, k in zip(tau, rate, params.aero_friction_nm_s2, strict=True):
        assert t * w <= 0.0
        assert t == pytest.approx(-k * w * abs(w), rel=1e-12)


def test_aero_friction_spins_down() -> None:
    params = PlantParams(aero_friction=True)
    x = initial_state(rate_frd_rad_s=(-5.0, 4.0, 6.0), params=params)
    x1 = integrate(x, ideal_torque_input(ZERO), params, 0.0, 1.0)
    assert energy(x1, params) < 0.999 * energy(x, params)
    friction_free = integrate(x, ideal_torque_input(ZERO), PlantParams(), 0.0, 1.0)
    assert energy(friction_free, params) == pytest.approx(energy(x, params), rel=1e-9)


def test_outputs_net_torque_matches_derivative() -> None:
    params = PlantParams(propeller_gyroscopic=True, aero_friction=True)
    x = initial_state(0.2, -0.1, 0.5, (1.0, -2.0, 0.5), params=params, motor_thrust_n=(3, 4, 5, 2))
    u = motor_input((1.0, 7.0, 3.0, 4.0), (0.1, 0.0, -0.2))
    out = plant_outputs(0.0, x, u, params)
    dx = derivative(0.0, x, u, params)
    assert mat_vec(params.inertia_kgm2(), (dx.p, dx.q, dx.r)) == pytest.approx(
        out.net_torque_frd_nm, rel=1e-9
    )
    assert out.total_thrust_n == pytest.approx(14.0)


# --- kinematics -----------------------------------------------------------------------------


def test_full_kinematics_differs_from_small_angle_at_large_tilt() -> None:
    """At 60 deg roll a pure body yaw rate moves pitch and yaw, not just yaw: omega != dTheta."""
    params = PlantParams(body_gyroscopic=False)
    roll0 = math.radians(60.0)
    rate: Vec3 = (0.0, 0.0, 0.5)
    x = initial_state(roll0, 0.0, 0.0, rate, params=params)
    x1 = integrate(x, ideal_torque_input(ZERO), params, 0.0, 0.01)
    roll1, pitch1, yaw1 = euler_zyx_from_quat(x1.quat)
    small_angle = (roll0, 0.0, 0.5 * 0.01)  # Theta(t) = Theta0 + omega t
    exact_rates = euler_rates_from_body_rates(roll0, 0.0, rate)
    assert exact_rates == pytest.approx((0.0, -0.5 * math.sin(roll0), 0.5 * math.cos(roll0)))
    # Over 10 ms the integrated Euler change follows H^-1 omega to first order ...
    assert (pitch1 / 0.01, yaw1 / 0.01) == pytest.approx(exact_rates[1:], rel=2e-3, abs=1e-4)
    # ... and the small-angle prediction is off by about half the rate (tens of percent).
    assert abs(yaw1 - small_angle[2]) > 0.4 * small_angle[2]
    assert abs(pitch1) > 0.8 * 0.5 * math.sin(roll0) * 0.01
    assert roll1 == pytest.approx(roll0, abs=1e-3)


def test_small_angle_is_good_near_level() -> None:
    params = PlantParams(body_gyroscopic=False)
    x = initial_state(math.radians(1.0), 0.0, 0.0, (0.0, 0.0, 0.5), params=params)
    x1 = integrate(x, ideal_torque_input(ZERO), params, 0.0, 0.01)
    assert euler_zyx_from_quat(x1.quat)[2] == pytest.approx(0.005, rel=1e-3)


# --- integrator mechanics -------------------------------------------------------------------


def test_step_count() -> None:
    assert step_count(0.0, 1000.0) == 0
    assert step_count(0.003, 1000.0) == 3  # 0.003 * 1000 = 3.0000000000000004
    assert step_count(0.0025, 1000.0) == 3
    assert step_count(1e-5, 1000.0) == 1
    assert step_count(1.0, 1000.0) == 1000


def test_integrate_equals_explicit_steps() -> None:
    params = PlantParams()
    x = initial_state(0.1, 0.2, 0.3, (0.4, 0.5, 0.6), params=params)
    u = ideal_torque_input((0.1, -0.1, 0.05))
    dt = 0.0025 / 3
    manual = x
    for i in range(3):
        manual = rk4_step(derivative, 1.0 + i * dt, manual, u, params, dt)
    assert integrate(x, u, params, 1.0, 0.0025) == manual
    assert integrate(x, u, params, 1.0, 0.0) == x
    with pytest.raises(ValueError, match="duration"):
        integrate(x, u, params, 0.0, -0.1)
    with pytest.raises(ValueError, match="not finite"):
        integrate(x, ideal_torque_input((math.inf, 0.0, 0.0)), params, 0.0, 0.01)


def test_state_helpers() -> None:
    x = initial_state(0.1, -0.2, 0.3, (1.0, 2.0, 3.0), motor_thrust_n=(1.0, 2.0, 3.0, 4.0))
    assert x.rate_frd_rad_s == (1.0, 2.0, 3.0)
    assert x.motor_thrust_n == (1.0, 2.0, 3.0, 4.0)
    assert x.quat == (x.qw, x.qx, x.qy, x.qz)
    assert x.euler_zyx_rad == pytest.approx((0.1, -0.2, 0.3), abs=1e-12)


@settings(max_examples=60, deadline=None)
@given(
    flags=st.tuples(st.booleans(), st.booleans(), st.booleans(), st.booleans(), st.booleans()),
    state=st.lists(st.floats(-3.0, 3.0), min_size=11, max_size=11),
    cmd=st.lists(st.floats(-2.0, 12.0), min_size=4, max_size=4),
    torque=st.lists(st.floats(-2.0, 2.0), min_size=6, max_size=6),
    dt=st.sampled_from([1e-3, 2.5e-4, 4e-3]),
)
def test_rk4_stepper_is_the_rk4_of_the_derivative_bit_for_bit(
    flags: tuple[bool, bool, bool, bool, bool],
    state: list[float],
    cmd: list[float],
    torque: list[float],
    dt: float,
) -> None:
    """The fused RK4 step (the plant's per-period path) gives exactly the bits of the
    classical RK4 over ``state_rates``, with every effect on or off, in both input modes."""
    from sitl_plant.dynamics import rk4_stepper, state_rates
    from sitl_plant.integrator import _rk4

    use_motors, body, prop, aero, lag = flags
    params = PlantParams(
        body_gyroscopic=body, propeller_gyroscopic=prop, aero_friction=aero, motor_lag=lag
    )
    n = math.sqrt(sum(v * v for v in state[:4]))
    quat = [v / n for v in state[:4]] if n > 0.1 else [1.0, 0.0, 0.0, 0.0]
    x = PlantState(*quat, *state[4:7], *(abs(v) for v in state[7:]))
    u = PlantInput(
        (torque[0], torque[1], torque[2]),
        (cmd[0], cmd[1], cmd[2], cmd[3]),
        (torque[3], torque[4], torque[5]),
        use_motors,
    )
    a = rk4_stepper(params, u)(0.25, x, dt)
    b = _rk4(state_rates(params, u), 0.25, x, dt)
    assert [v.hex() for v in a] == [v.hex() for v in b]
    assert type(a) is PlantState
