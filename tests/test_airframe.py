"""Airframe geometry, mixers, limits and authority."""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mavctl.airframe import (
    SOLO,
    Airframe,
    FrameLayout,
    inverse_mixer_matrix,
    mix_with_limits,
    mixer_matrix,
    motor_outputs_from_thrusts,
    motor_positions_frd_m,
    motor_spin_directions,
    motor_thrusts_from_wrench,
    normalised_full_scale_nm,
    rotor_speed_rad_s,
    thrust_coefficient_n_s2,
    thrusts_from_motor_outputs,
    torque_authority_nm,
    wrench_from_motor_thrusts,
)

PLUS = dataclasses.replace(SOLO, layout=FrameLayout.PLUS)
X = SOLO
LAYOUTS = [PLUS, X]
HOVER_N = SOLO.mass_kg * SOLO.gravity_m_s2
FMAX = SOLO.motor_max_thrust_n

torque_s = st.floats(-3.0, 3.0, allow_nan=False)
torques = st.tuples(torque_s, torque_s, torque_s)
thrust_s = st.floats(-5.0, 40.0, allow_nan=False)
airframes = st.sampled_from(LAYOUTS)


def cross(
    a: tuple[float, float, float], b: tuple[float, float, float]
) -> tuple[float, float, float]:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def test_solo_defaults() -> None:
    assert SOLO.layout is FrameLayout.X
    assert FrameLayout("x") is FrameLayout.X and FrameLayout("plus") is FrameLayout.PLUS
    assert SOLO.inertia_diag() == (8.85e-3, 15.5e-3, 23.09e-3)
    assert SOLO.mass_kg == 1.50 and SOLO.arm_length_m == 0.205
    # the Solo log's MOT_THST_HOVER = 0.24: four motors carry m g at 24 % of their maximum
    assert pytest.approx(1.5 * 9.81 / (4 * 0.24)) == FMAX
    assert pytest.approx(15.33, abs=0.005) == FMAX


def _arducopter_quad_x_factors() -> list[tuple[float, float, float]]:
    """Roll, pitch, yaw factors of ArduCopter's QUAD X after normalisation.

    Re-derived from ArduPilot's libraries/AP_Motors/AP_MotorsMatrix.cpp (ArduPilot/ardupilot):
    ``setup_quad_matrix`` / ``add_motor(motor, angle_deg, yaw_factor)`` gives motor 1 at
    45° CCW, 2 at -135° CCW, 3 at -45° CW, 4 at 135° CW, with roll factor
    cos(angle + 90°), pitch factor cos(angle), yaw factor +1 (CCW) / -1 (CW);
    ``normalise_rpy_factors`` then scales each axis so that its largest |factor| is 0.5.
    """
    motors = ((45.0, 1.0), (-135.0, 1.0), (-45.0, -1.0), (135.0, -1.0))
    raw = [(math.cos(math.radians(a + 90.0)), math.cos(math.radians(a)), y) for a, y in motors]
    scale = [max(abs(f[axis]) for f in raw) for axis in range(3)]
    return [tuple(0.5 * f[axis] / scale[axis] for axis in range(3)) for f in raw]  # type: ignore[misc]


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_normalised_full_scale_is_arducopters_mixer(axis: int) -> None:
    """A normalised command of 1 on one axis, mixed as ArduCopter mixes it.

    ``AP_MotorsMatrix::output_armed_stabilizing`` sets each motor's thrust (a fraction of
    its maximum, MOT_THST_EXPO having linearised the curve) to throttle +
    roll_in·roll_factor + pitch_in·pitch_factor + yaw_in·yaw_factor. Turning those
    fractions into newtons (× F_max) and the newtons into torque with our X mixer must give
    ``normalised_full_scale_nm``: 2·a·F_max on roll and pitch, 2·c·F_max on yaw, at any
    throttle (the payload does not enter).
    """
    factors = _arducopter_quad_x_factors()
    expected = normalised_full_scale_nm(SOLO)
    for throttle in (0.24, 0.37, 0.5):
        thrusts = tuple((throttle + f[axis]) * FMAX for f in factors)
        torque, _ = wrench_from_motor_thrusts(SOLO, thrusts)  # type: ignore[arg-type]
        assert torque[axis] == pytest.approx(expected[axis], rel=1e-12)
        for other in {0, 1, 2} - {axis}:
            assert torque[other] == pytest.approx(0.0, abs=1e-12)
    a = SOLO.arm_length_m * math.sqrt(0.5)
    two = (2 * a * FMAX, 2 * a * FMAX, 2 * SOLO.yaw_torque_per_thrust_m * FMAX)
    assert expected[axis] == pytest.approx(two[axis], rel=1e-12)


def test_normalised_full_scale_of_a_plus_frame() -> None:
    # PLUS: two motors per roll/pitch axis with factors ±0.5: l·F_max; yaw still 2·c·F_max
    roll, pitch, yaw = normalised_full_scale_nm(PLUS)
    assert roll == pytest.approx(SOLO.arm_length_m * FMAX) and pitch == pytest.approx(roll)
    assert yaw == pytest.approx(2 * SOLO.yaw_torque_per_thrust_m * FMAX)


def test_plus_mixer_is_paper_eq6() -> None:
    l, c = SOLO.arm_length_m, SOLO.yaw_torque_per_thrust_m  # noqa: E741
    assert mixer_matrix(PLUS) == (
        (0.0, l, 0.0, -l),
        (-l, 0.0, l, 0.0),
        (-c, c, -c, c),
        (1.0, 1.0, 1.0, 1.0),
    )


def test_x_mixer_numbers() -> None:
    a = SOLO.arm_length_m * math.sin(math.radians(45.0))
    c = SOLO.yaw_torque_per_thrust_m
    m = mixer_matrix(X)
    # ArduCopter QUAD X: 1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW.
    expected = ((-a, a, a, -a), (a, -a, a, -a), (c, c, -c, -c), (1.0, 1.0, 1.0, 1.0))
    for row, want in zip(m, expected, strict=True):
        assert row == pytest.approx(want, abs=1e-15)


@pytest.mark.parametrize("airframe", LAYOUTS, ids=["plus", "x"])
def test_mixer_signs_from_r_cross_f(airframe: Airframe) -> None:
    """Roll/pitch rows equal r x F with F = (0, 0, -F) in FRD; yaw from spin direction."""
    m = mixer_matrix(airframe)
    spins = motor_spin_directions(airframe)
    for i, r in enumerate(motor_positions_frd_m(airframe)):
        tau = cross(r, (0.0, 0.0, -1.0))  # 1 N of thrust
        assert m[0][i] == pytest.approx(tau[0], abs=1e-15)
        assert m[1][i] == pytest.approx(tau[1], abs=1e-15)
        assert tau[2] == 0.0
        # A CCW (seen from above) prop drags the body CW seen from above: +yaw in FRD (z down).
        assert m[2][i] == pytest.approx(spins[i] * airframe.yaw_torque_per_thrust_m)
        assert math.hypot(r[0], r[1]) == pytest.approx(airframe.arm_length_m)


def test_motor_positions_described_in_docs() -> None:
    # PLUS: 3 front, 1 rear, 2 left, 4 right. X: 1 FR, 2 RL, 3 FL, 4 RR.
    p = motor_positions_frd_m(PLUS)
    assert p[2][0] > 0 and p[0][0] < 0 and p[1][1] < 0 and p[3][1] > 0
    x = motor_positions_frd_m(X)
    assert x[0][0] > 0 and x[0][1] > 0  # front right
    assert x[1][0] < 0 and x[1][1] < 0  # rear left
    assert x[2][0] > 0 and x[2][1] < 0  # front left
    assert x[3][0] < 0 and x[3][1] > 0  # rear right
    # Front motor -> nose up (+pitch); left motor -> right wing down (+roll).
    front_only = wrench_from_motor_thrusts(PLUS, (0.0, 0.0, 1.0, 0.0))[0]
    left_only = wrench_from_motor_thrusts(PLUS, (0.0, 1.0, 0.0, 0.0))[0]
    assert front_only[1] > 0 and left_only[0] > 0


@pytest.mark.parametrize("airframe", LAYOUTS, ids=["plus", "x"])
def test_inverse_mixer_is_exact_inverse(airframe: Airframe) -> None:
    m = mixer_matrix(airframe)
    inv = inverse_mixer_matrix(airframe)
    for i in range(4):
        for j in range(4):
            prod = sum(m[i][k] * inv[k][j] for k in range(4))
            assert prod == pytest.approx(1.0 if i == j else 0.0, abs=1e-12)


@given(airframes, torques, thrust_s)
def test_mixer_round_trip_wrench(
    airframe: Airframe, torque: tuple[float, float, float], thrust: float
) -> None:
    f = motor_thrusts_from_wrench(airframe, torque, thrust)
    t2, thrust2 = wrench_from_motor_thrusts(airframe, f)
    assert thrust2 == pytest.approx(thrust, abs=1e-9)
    for a, b in zip(t2, torque, strict=True):
        assert a == pytest.approx(b, abs=1e-9)


@given(airframes, st.tuples(thrust_s, thrust_s, thrust_s, thrust_s))
def test_mixer_round_trip_thrusts(
    airframe: Airframe, thrusts: tuple[float, float, float, float]
) -> None:
    torque, total = wrench_from_motor_thrusts(airframe, thrusts)
    back = motor_thrusts_from_wrench(airframe, torque, total)
    assert back == pytest.approx(thrusts, abs=1e-9)


# --- mix_with_limits ------------------------------------------------------------------------


@given(airframes, torques, thrust_s)
def test_mix_never_exceeds_limits_and_reports_honestly(
    airframe: Airframe, torque: tuple[float, float, float], thrust: float
) -> None:
    res = mix_with_limits(airframe, torque, thrust)
    for f in res.motor_thrust_n:
        assert 0.0 <= f <= airframe.motor_max_thrust_n
    achieved, total = wrench_from_motor_thrusts(airframe, res.motor_thrust_n)
    assert achieved == pytest.approx(res.torque_frd_nm, abs=1e-12)
    assert total == pytest.approx(res.thrust_n, abs=1e-12)
    for axis in range(3):
        if not res.saturated_axes[axis]:
            assert res.torque_frd_nm[axis] == pytest.approx(torque[axis], abs=1e-8)
        else:
            # A cut torque is only ever reduced in magnitude, never flipped.
            assert res.torque_frd_nm[axis] * torque[axis] >= -1e-12
            assert abs(res.torque_frd_nm[axis]) <= abs(torque[axis]) + 1e-9
    if not res.thrust_limited:
        assert res.thrust_n == pytest.approx(thrust, abs=1e-8)
    assert res.saturated == (any(res.saturated_axes) or res.thrust_limited)


@given(airframes, torques, st.floats(0.5 * HOVER_N, 1.5 * HOVER_N))
def test_mix_is_exact_when_feasible(
    airframe: Airframe, torque: tuple[float, float, float], thrust: float
) -> None:
    f = motor_thrusts_from_wrench(airframe, torque, thrust)
    if all(0.0 <= v <= airframe.motor_max_thrust_n for v in f):
        res = mix_with_limits(airframe, torque, thrust)
        assert not res.saturated
        assert res.motor_thrust_n == pytest.approx(f, abs=1e-9)


@pytest.mark.parametrize("airframe", LAYOUTS, ids=["plus", "x"])
def test_mix_cuts_yaw_before_roll_pitch(airframe: Airframe) -> None:
    auth = torque_authority_nm(airframe, HOVER_N)
    demand = (0.4 * auth[0], -0.3 * auth[1], 5.0 * auth[2])
    res = mix_with_limits(airframe, demand, HOVER_N)
    assert res.saturated and res.saturated_axes == (False, False, True)
    assert res.torque_frd_nm[0] == pytest.approx(demand[0], abs=1e-9)
    assert res.torque_frd_nm[1] == pytest.approx(demand[1], abs=1e-9)
    assert 0.0 < res.torque_frd_nm[2] < demand[2]
    # Yaw got all the spread that was left: the motors span their whole range.
    f = res.motor_thrust_n
    assert max(f) - min(f) == pytest.approx(airframe.motor_max_thrust_n, abs=1e-9)


@pytest.mark.parametrize("airframe", LAYOUTS, ids=["plus", "x"])
def test_mix_scales_roll_pitch_together(airframe: Airframe) -> None:
    res = mix_with_limits(airframe, (10.0, 5.0, 0.0), HOVER_N)
    assert res.saturated_axes[0] and res.saturated_axes[1]
    # The direction of the roll/pitch demand is kept.
    assert res.torque_frd_nm[0] / res.torque_frd_nm[1] == pytest.approx(2.0, rel=1e-9)
    f = res.motor_thrust_n
    assert max(f) - min(f) == pytest.approx(airframe.motor_max_thrust_n, abs=1e-9)


def test_mix_x_roll_saturated_leaves_no_yaw() -> None:
    """X, pure roll at the limit: motors 2, 3 high, 1, 4 low; +yaw raises 2 and lowers 4."""
    res = mix_with_limits(X, (10.0, 0.0, 0.1), HOVER_N)
    assert res.saturated_axes == (True, False, True)
    assert res.torque_frd_nm[2] == pytest.approx(0.0, abs=1e-9)
    assert res.torque_frd_nm[1] == pytest.approx(0.0, abs=1e-9)


@given(airframes, torques, thrust_s)
def test_mix_cut_axes_use_the_whole_motor_range(
    airframe: Airframe, torque: tuple[float, float, float], thrust: float
) -> None:
    """A torque is only cut when the motor spread is already at its limit (nothing wasted)."""
    res = mix_with_limits(airframe, torque, thrust)
    if any(res.saturated_axes):
        f = res.motor_thrust_n
        assert max(f) - min(f) == pytest.approx(airframe.motor_max_thrust_n, abs=1e-9)
    if res.saturated_axes[0] or res.saturated_axes[1]:
        # Roll and pitch are scaled by the same factor.
        assert res.torque_frd_nm[0] * torque[1] == pytest.approx(
            res.torque_frd_nm[1] * torque[0], abs=1e-9
        )


@pytest.mark.parametrize("airframe", LAYOUTS, ids=["plus", "x"])
def test_mix_thrust_gives_way_before_torque(airframe: Airframe) -> None:
    """At full throttle a roll demand within authority at lower thrust is kept, thrust is cut."""
    full = 4.0 * airframe.motor_max_thrust_n
    demand = (0.5, 0.0, 0.0)
    res = mix_with_limits(airframe, demand, full)
    assert res.saturated and res.thrust_limited
    assert res.saturated_axes == (False, False, False)
    assert res.torque_frd_nm[0] == pytest.approx(0.5, abs=1e-9)
    assert res.thrust_n < full
    # And at zero thrust, thrust rises to make the torque.
    res0 = mix_with_limits(airframe, demand, 0.0)
    assert res0.torque_frd_nm[0] == pytest.approx(0.5, abs=1e-9) and res0.thrust_n > 0.0


def test_mix_rejects_nan() -> None:
    with pytest.raises(ValueError, match="non-finite"):
        mix_with_limits(SOLO, (math.nan, 0.0, 0.0), HOVER_N)


# --- authority -----------------------------------------------------------------------------


def test_plus_roll_authority_at_hover_is_l_m_g_over_2() -> None:
    roll, pitch, yaw = torque_authority_nm(PLUS, HOVER_N)
    expected = SOLO.arm_length_m * SOLO.mass_kg * SOLO.gravity_m_s2 / 2.0
    assert expected == pytest.approx(1.508, abs=1e-3)
    assert roll == pytest.approx(expected, rel=1e-12)
    assert pitch == pytest.approx(expected, rel=1e-12)
    # Yaw: all four motors from hover share to 0 / Fmax: c * 4 * (m g / 4).
    assert yaw == pytest.approx(SOLO.yaw_torque_per_thrust_m * HOVER_N, rel=1e-12)


def test_x_authority_at_hover() -> None:
    roll, pitch, yaw = torque_authority_nm(X, HOVER_N)
    a = SOLO.arm_length_m * math.sqrt(0.5)
    assert roll == pytest.approx(a * HOVER_N, rel=1e-12)  # 4 motors x hover share x lever
    assert pitch == pytest.approx(roll)
    assert yaw == pytest.approx(SOLO.yaw_torque_per_thrust_m * HOVER_N, rel=1e-12)
    # The paper's 0.5 N·m yaw disturbance exceeds the Solo's yaw authority at hover.
    assert yaw < 0.5


@pytest.mark.parametrize("airframe", LAYOUTS, ids=["plus", "x"])
@pytest.mark.parametrize("fraction", [0.1, 0.5, 1.0, 1.7])
def test_authority_is_tight(airframe: Airframe, fraction: float) -> None:
    """Exactly the authority mixes without saturation; 1 % more saturates."""
    thrust = fraction * HOVER_N
    auth = torque_authority_nm(airframe, thrust)
    for axis in range(3):
        t = [0.0, 0.0, 0.0]
        t[axis] = auth[axis] * (1.0 - 1e-9)
        f = motor_thrusts_from_wrench(airframe, (t[0], t[1], t[2]), thrust)
        assert all(-1e-9 <= v <= airframe.motor_max_thrust_n + 1e-9 for v in f)
        t[axis] = auth[axis] * 1.01
        f = motor_thrusts_from_wrench(airframe, (t[0], t[1], t[2]), thrust)
        assert not all(0.0 <= v <= airframe.motor_max_thrust_n for v in f)


def test_authority_zero_outside_thrust_range() -> None:
    assert torque_authority_nm(SOLO, -1.0) == (0.0, 0.0, 0.0)
    assert torque_authority_nm(SOLO, 4.0 * FMAX + 1.0) == (0.0, 0.0, 0.0)


# --- outputs and rotor speed ---------------------------------------------------------------


@given(st.tuples(*(st.floats(0.0, FMAX),) * 4))
def test_outputs_round_trip(thrusts: tuple[float, float, float, float]) -> None:
    out = motor_outputs_from_thrusts(SOLO, thrusts)
    assert all(0.0 <= o <= 1.0 for o in out)
    assert thrusts_from_motor_outputs(SOLO, out) == pytest.approx(thrusts, abs=1e-12)


def test_outputs_clamp() -> None:
    assert motor_outputs_from_thrusts(SOLO, (-1.0, 0.0, FMAX, 2 * FMAX)) == (0.0, 0.0, 1.0, 1.0)
    assert thrusts_from_motor_outputs(SOLO, (-0.5, 0.5, 1.0, 3.0)) == pytest.approx(
        (0.0, FMAX / 2, FMAX, FMAX)
    )


def test_outputs_need_four_values() -> None:
    with pytest.raises(ValueError, match="expected 4"):
        thrusts_from_motor_outputs(SOLO, [0.5, 0.5, 0.5])


def test_rotor_speed() -> None:
    assert rotor_speed_rad_s(SOLO, FMAX) == pytest.approx(SOLO.motor_max_speed_rad_s)
    assert rotor_speed_rad_s(SOLO, 0.0) == 0.0 and rotor_speed_rad_s(SOLO, -1.0) == 0.0
    hover = rotor_speed_rad_s(SOLO, HOVER_N / 4)
    assert thrust_coefficient_n_s2(SOLO) * hover**2 == pytest.approx(HOVER_N / 4)
    # hover at MOT_THST_HOVER = 0.24 of the maximum thrust: sqrt(0.24) of the maximum speed
    assert hover == pytest.approx(SOLO.motor_max_speed_rad_s * math.sqrt(0.24))


# --- validation ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "change",
    [
        {"mass_kg": 0.0},
        {"arm_length_m": -0.1},
        {"motor_max_thrust_n": math.nan},
        {"motor_time_constant_s": 0.0},
        {"rotor_inertia_kgm2": -1e-6},
        {"inertia_kgm2": ((1.0, 0.1, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))},
        {"inertia_kgm2": ((1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, 1.0))},
    ],
)
def test_airframe_rejects_bad_values(change: dict[str, object]) -> None:
    with pytest.raises(ValueError):
        dataclasses.replace(SOLO, **change)  # type: ignore[arg-type]
