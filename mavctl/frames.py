"""Angle wrapping, quaternions, Euler angles and body/Euler rate conversions.

Conventions (the only place they are defined):
- Body frame FRD (x forward, y right, z down), world frame NED.
- Quaternions are Hamilton, scalar first ``(w, x, y, z)``, and rotate body vectors into the
  world frame: ``v_ned = q_frd2ned * v_frd * conj(q_frd2ned)``.
- Euler angles are MAVLink's ZYX (yaw, then pitch, then roll) Tait-Bryan angles, as in the
  paper's rotation matrix (Eq. 3): ``R = Rz(yaw) Ry(pitch) Rx(roll)``.
- ``H`` of the paper (Eq. 2) maps Euler rates to body rates: ``omega = H(roll, pitch) dTheta``.

All functions are pure and work on plain floats and tuples (faster than numpy on 3-vectors).
"""

from __future__ import annotations

import math
from typing import Final

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

TWO_PI: Final = 2.0 * math.pi
_GIMBAL_LOCK_COS2: Final = 1e-16  # cos(pitch)² below which roll and yaw are not separable


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to [-pi, pi). Angles already in range are returned unchanged."""
    if -math.pi <= angle_rad < math.pi:
        return angle_rad
    wrapped = math.fmod(angle_rad + math.pi, TWO_PI)
    if wrapped < 0.0:
        wrapped += TWO_PI
        if wrapped >= TWO_PI:  # a tiny negative remainder rounds up to 2*pi
            wrapped = 0.0
    return wrapped - math.pi


def quat_normalize(q: Quat) -> Quat:
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if n == 0.0 or not math.isfinite(n):
        raise ValueError(f"cannot normalise quaternion {q!r}")
    return (w / n, x / n, y / n, z / n)


def quat_norm(q: Quat) -> float:
    w, x, y, z = q
    return math.sqrt(w * w + x * x + y * y + z * z)


def quat_multiply(a: Quat, b: Quat) -> Quat:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quat_conjugate(q: Quat) -> Quat:
    return (q[0], -q[1], -q[2], -q[3])


def quat_rotate(q: Quat, v: Vec3) -> Vec3:
    """Rotate vector ``v`` by unit quaternion ``q`` (body to world for ``q_frd2ned``)."""
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 * (q_vec x v)
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


def quat_from_euler_zyx(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Quat:
    cr, sr = math.cos(0.5 * roll_rad), math.sin(0.5 * roll_rad)
    cp, sp = math.cos(0.5 * pitch_rad), math.sin(0.5 * pitch_rad)
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


# math's functions without a compiled counterpart, bound once (compiled, ``math.asin``
# would be looked up by name on every call)
_asin: Final = math.asin
_atan2: Final = math.atan2


def euler_zyx_from_quat(q: Quat) -> Vec3:
    """(roll, pitch, yaw) in radians; yaw and roll in [-pi, pi], pitch in [-pi/2, pi/2].

    At gimbal lock (|cos pitch| < 1e-8) only a combination of roll and yaw is defined: roll is
    reported as 0 and yaw carries the whole rotation about the vertical.
    """
    w, x, y, z = q
    roll_sin = 2.0 * (w * x + y * z)  # cos(pitch) sin(roll)
    roll_cos = 1.0 - 2.0 * (x * x + y * y)  # cos(pitch) cos(roll)
    s = 2.0 * (w * y - z * x)
    s = 1.0 if s > 1.0 else (-1.0 if s < -1.0 else s)
    pitch = _asin(s)
    if roll_sin * roll_sin + roll_cos * roll_cos < _GIMBAL_LOCK_COS2:
        # Both atan2 calls below would see rounding noise only. With roll = 0, R[0][1] = -sin(yaw)
        # and R[1][1] = cos(yaw) for any pitch.
        yaw = _atan2(2.0 * (w * z - x * y), 1.0 - 2.0 * (x * x + z * z))
        return (0.0, pitch, yaw)
    roll = _atan2(roll_sin, roll_cos)
    yaw = _atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return (roll, pitch, yaw)


def rotation_matrix_zyx(
    roll_rad: float, pitch_rad: float, yaw_rad: float
) -> tuple[Vec3, Vec3, Vec3]:
    """The paper's Eq. 3: rows of R (body FRD to world NED)."""
    cf, sf = math.cos(roll_rad), math.sin(roll_rad)
    ct, st = math.cos(pitch_rad), math.sin(pitch_rad)
    cp, sp = math.cos(yaw_rad), math.sin(yaw_rad)
    return (
        (cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf),
        (sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf),
        (-st, ct * sf, ct * cf),
    )


def body_rates_from_euler_rates(roll_rad: float, pitch_rad: float, euler_rates: Vec3) -> Vec3:
    """omega = H dTheta (paper Eq. 1-2)."""
    dr, dp, dy = euler_rates
    cf, sf = math.cos(roll_rad), math.sin(roll_rad)
    ct, st = math.cos(pitch_rad), math.sin(pitch_rad)
    return (dr - st * dy, cf * dp + ct * sf * dy, -sf * dp + ct * cf * dy)


def euler_rates_from_body_rates(roll_rad: float, pitch_rad: float, rate_frd_rad_s: Vec3) -> Vec3:
    """dTheta = H^-1 omega. Singular at pitch = +-90 deg (assumption A.5 of the paper)."""
    p, q, r = rate_frd_rad_s
    cf, sf = math.cos(roll_rad), math.sin(roll_rad)
    ct, st = math.cos(pitch_rad), math.sin(pitch_rad)
    if abs(ct) < 1e-9:
        raise ValueError("Euler rates are undefined at pitch = +-90 deg")
    tt = st / ct
    return (p + sf * tt * q + cf * tt * r, cf * q - sf * r, (sf * q + cf * r) / ct)


def quat_derivative(q: Quat, rate_frd_rad_s: Vec3) -> Quat:
    """dq/dt = 0.5 q * (0, omega_body)."""
    w, x, y, z = q
    p, qq, r = rate_frd_rad_s
    return (
        0.5 * (-x * p - y * qq - z * r),
        0.5 * (w * p + y * r - z * qq),
        0.5 * (w * qq + z * p - x * r),
        0.5 * (w * r + x * qq - y * p),
    )


def quat_from_axis_angle(axis: Vec3, angle_rad: float) -> Quat:
    ax, ay, az = axis
    n = math.sqrt(ax * ax + ay * ay + az * az)
    if n == 0.0:
        return (1.0, 0.0, 0.0, 0.0)
    s = math.sin(0.5 * angle_rad) / n
    return (math.cos(0.5 * angle_rad), ax * s, ay * s, az * s)


def quat_to_rotation_vector(q: Quat) -> Vec3:
    """Axis * angle (shortest way) of a unit quaternion."""
    w, x, y, z = q
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        return (2.0 * x, 2.0 * y, 2.0 * z)
    angle = 2.0 * math.atan2(s, w)
    k = angle / s
    return (x * k, y * k, z * k)


def unwrap(angles_rad: list[float]) -> list[float]:
    """Remove 2*pi jumps from a sequence of wrapped angles."""
    out: list[float] = []
    offset = 0.0
    prev: float | None = None
    for a in angles_rad:
        if prev is not None:
            d = a - prev
            if d > math.pi:
                offset -= TWO_PI
            elif d < -math.pi:
                offset += TWO_PI
        out.append(a + offset)
        prev = a
    return out
