"""Property tests for mavctl.frames (conversions used by every other module)."""

from __future__ import annotations

import itertools
import math

from hypothesis import assume, given
from hypothesis import strategies as st

from mavctl.frames import (
    body_rates_from_euler_rates,
    euler_rates_from_body_rates,
    euler_zyx_from_quat,
    quat_conjugate,
    quat_derivative,
    quat_from_axis_angle,
    quat_from_euler_zyx,
    quat_multiply,
    quat_norm,
    quat_normalize,
    quat_rotate,
    quat_to_rotation_vector,
    rotation_matrix_zyx,
    unwrap,
    wrap_pi,
)

PI = math.pi
angles = st.floats(-PI, PI, allow_nan=False)
# Roll and yaw on the open interval so the round trip is unique; pitch away from gimbal lock.
roll_s = st.floats(-PI + 1e-6, PI - 1e-6)
pitch_s = st.floats(-PI / 2 + 1e-3, PI / 2 - 1e-3)
yaw_s = st.floats(-PI + 1e-6, PI - 1e-6)
big_angles = st.floats(-1e4, 1e4, allow_nan=False)
component = st.floats(-10.0, 10.0, allow_nan=False)
vec3 = st.tuples(component, component, component)
quat_raw = st.tuples(component, component, component, component)


def unit_quats() -> st.SearchStrategy[tuple[float, float, float, float]]:
    return quat_raw.filter(lambda q: quat_norm(q) > 1e-3).map(quat_normalize)


def angle_diff(a: float, b: float) -> float:
    return abs(math.remainder(a - b, 2.0 * PI))


# --- wrap_pi -------------------------------------------------------------------------------


@given(big_angles)
def test_wrap_pi_range_and_equivalence(a: float) -> None:
    w = wrap_pi(a)
    assert -PI <= w < PI
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)


@given(st.floats(-PI, PI, exclude_max=True))
def test_wrap_pi_identity_in_range(a: float) -> None:
    assert wrap_pi(a) == a


@given(st.integers(-1000, 1000))
def test_wrap_pi_at_plus_minus_pi(k: int) -> None:
    # Every odd multiple of pi maps to the closed end -pi (or within rounding of it).
    w = wrap_pi((2 * k + 1) * PI)
    assert -PI <= w < PI
    assert min(abs(w + PI), abs(w - PI)) < 1e-9 * (1 + abs(k))


def test_wrap_pi_edges_exact() -> None:
    assert wrap_pi(PI) == -PI
    assert wrap_pi(-PI) == -PI
    assert wrap_pi(3 * PI) == -PI
    just_below = math.nextafter(-PI, -10.0)
    assert -PI <= wrap_pi(just_below) < PI
    assert wrap_pi(0.0) == 0.0


@given(st.lists(st.floats(-PI, PI, exclude_max=True), min_size=1, max_size=50))
def test_unwrap_has_no_jumps(raw: list[float]) -> None:
    out = unwrap(raw)
    assert len(out) == len(raw)
    for a, b in zip(out, raw, strict=True):
        assert angle_diff(a, b) < 1e-9
    for a, b in itertools.pairwise(out):
        assert abs(b - a) <= PI + 1e-9


# --- quaternions ---------------------------------------------------------------------------


@given(roll_s, pitch_s, yaw_s)
def test_euler_quat_round_trip(roll: float, pitch: float, yaw: float) -> None:
    q = quat_from_euler_zyx(roll, pitch, yaw)
    assert math.isclose(quat_norm(q), 1.0, abs_tol=1e-12)
    r2, p2, y2 = euler_zyx_from_quat(q)
    assert angle_diff(r2, roll) < 1e-7
    assert abs(p2 - pitch) < 1e-7
    assert angle_diff(y2, yaw) < 1e-7


@given(unit_quats())
def test_quat_euler_round_trip(q: tuple[float, float, float, float]) -> None:
    roll, pitch, yaw = euler_zyx_from_quat(q)
    assert -PI <= roll <= PI and -PI / 2 <= pitch <= PI / 2 and -PI <= yaw <= PI
    q2 = quat_from_euler_zyx(roll, pitch, yaw)
    # q and -q are the same rotation.
    dot = sum(a * b for a, b in zip(q, q2, strict=True))
    assert abs(abs(dot) - 1.0) < 1e-6


@given(quat_raw.filter(lambda q: quat_norm(q) > 1e-3))
def test_normalize_gives_unit_norm(q: tuple[float, float, float, float]) -> None:
    assert math.isclose(quat_norm(quat_normalize(q)), 1.0, abs_tol=1e-12)


@given(unit_quats(), unit_quats())
def test_product_of_unit_quats_is_unit(
    a: tuple[float, float, float, float], b: tuple[float, float, float, float]
) -> None:
    assert math.isclose(quat_norm(quat_multiply(a, b)), 1.0, abs_tol=1e-12)


@given(unit_quats(), vec3)
def test_rotate_preserves_norm_and_inverts(
    q: tuple[float, float, float, float], v: tuple[float, float, float]
) -> None:
    w = quat_rotate(q, v)
    assert math.isclose(math.hypot(*w), math.hypot(*v), rel_tol=1e-12, abs_tol=1e-12)
    back = quat_rotate(quat_conjugate(q), w)
    for a, b in zip(back, v, strict=True):
        assert abs(a - b) < 1e-11


@given(unit_quats(), unit_quats(), vec3)
def test_rotate_composes_like_multiplication(
    a: tuple[float, float, float, float],
    b: tuple[float, float, float, float],
    v: tuple[float, float, float],
) -> None:
    left = quat_rotate(quat_multiply(a, b), v)
    right = quat_rotate(a, quat_rotate(b, v))
    for x, y in zip(left, right, strict=True):
        assert abs(x - y) < 1e-11


@given(roll_s, pitch_s, yaw_s, vec3)
def test_rotation_matrix_agrees_with_quat_rotate(
    roll: float, pitch: float, yaw: float, v: tuple[float, float, float]
) -> None:
    r = rotation_matrix_zyx(roll, pitch, yaw)
    mv = tuple(row[0] * v[0] + row[1] * v[1] + row[2] * v[2] for row in r)
    qv = quat_rotate(quat_from_euler_zyx(roll, pitch, yaw), v)
    for a, b in zip(mv, qv, strict=True):
        assert abs(a - b) < 1e-11


def test_rotation_matrix_sign_conventions() -> None:
    # Yaw 90 deg: body forward points east. Pitch +90 deg (nose up): body forward points up (-D).
    # Roll +90 deg (right wing down): body right points down.
    east = quat_rotate(quat_from_euler_zyx(0.0, 0.0, PI / 2), (1.0, 0.0, 0.0))
    up = quat_rotate(quat_from_euler_zyx(0.0, PI / 2, 0.0), (1.0, 0.0, 0.0))
    down = quat_rotate(quat_from_euler_zyx(PI / 2, 0.0, 0.0), (0.0, 1.0, 0.0))
    for got, want in ((east, (0.0, 1.0, 0.0)), (up, (0.0, 0.0, -1.0)), (down, (0.0, 0.0, 1.0))):
        for a, b in zip(got, want, strict=True):
            assert abs(a - b) < 1e-12


@given(vec3, angles)
def test_axis_angle_rotation_vector_round_trip(
    axis: tuple[float, float, float], angle: float
) -> None:
    n = math.hypot(*axis)
    assume(n > 1e-3)
    assume(abs(angle) < PI - 1e-6)
    rv = quat_to_rotation_vector(quat_from_axis_angle(axis, angle))
    for got, a in zip(rv, axis, strict=True):
        assert abs(got - a / n * angle) < 1e-9


# --- H and its inverse ---------------------------------------------------------------------


@given(roll_s, pitch_s, vec3)
def test_h_and_h_inverse_are_inverse(
    roll: float, pitch: float, rates: tuple[float, float, float]
) -> None:
    body = body_rates_from_euler_rates(roll, pitch, rates)
    back = euler_rates_from_body_rates(roll, pitch, body)
    for a, b in zip(back, rates, strict=True):
        assert abs(a - b) < 1e-8 * (1.0 + abs(b))
    euler = euler_rates_from_body_rates(roll, pitch, rates)
    again = body_rates_from_euler_rates(roll, pitch, euler)
    for a, b in zip(again, rates, strict=True):
        assert abs(a - b) < 1e-8 * (1.0 + abs(b))


def test_euler_rates_singular_at_gimbal_lock() -> None:
    try:
        euler_rates_from_body_rates(0.0, PI / 2, (0.0, 0.0, 1.0))
    except ValueError:
        return
    raise AssertionError("expected ValueError at pitch = 90 deg")


@given(roll_s, pitch_s, yaw_s, vec3)
def test_quat_derivative_matches_euler_rates(
    roll: float, pitch: float, yaw: float, rates_euler: tuple[float, float, float]
) -> None:
    """dq/dt from body rates equals d/dt quat_from_euler(Theta(t)) with dTheta = H^-1 omega."""
    omega = body_rates_from_euler_rates(roll, pitch, rates_euler)
    q = quat_from_euler_zyx(roll, pitch, yaw)
    dq = quat_derivative(q, omega)
    h = 1e-6
    qp = quat_from_euler_zyx(
        *(a + h * d for a, d in zip((roll, pitch, yaw), rates_euler, strict=True))
    )
    qm = quat_from_euler_zyx(
        *(a - h * d for a, d in zip((roll, pitch, yaw), rates_euler, strict=True))
    )
    for a, p, m in zip(dq, qp, qm, strict=True):
        assert abs(a - (p - m) / (2 * h)) < 1e-6 * (1.0 + max(abs(r) for r in rates_euler))
