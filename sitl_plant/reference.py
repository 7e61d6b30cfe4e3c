"""The readable plant model: the documented reference the fast paths are tested against.

The plant's hot path (``sitl_plant.dynamics.derivative``, ``sitl_plant.integrator``,
``mavctl.airframe.mix_with_limits``) is written for speed: values looked up once, tuples
unpacked, matrices cached per airframe, and compiled with mypyc by ``mavctl accel``. The
functions here are the same equations written to be read, one term per line, nothing
cached. ``tests/test_fastpath.py`` holds the fast versions bit for bit equal to these over
random states, inputs and airframes (Hypothesis), so a reader may learn the model here and
trust it is the one that flies. They are not used at run time.
"""

from __future__ import annotations

import math
from typing import Any

from mavctl.airframe import Airframe, _compute_inverse, _compute_mixer
from sitl_plant.dynamics import PlantInput, PlantState, _residual_rotor_speed
from sitl_plant.params import PlantParams


def mix_with_limits_reference(
    airframe: Airframe, torque: tuple[float, float, float], thrust_n: float
) -> tuple[Any, ...]:
    """``mavctl.airframe.mix_with_limits`` as first written: lists, generators, the matrices
    rebuilt on every call. Returns (thrusts, torque delivered, thrust delivered, limited,
    limited per axis, thrust cut), the fields of ``MixResult`` in order."""
    fmax = airframe.motor_max_thrust_n
    m = _compute_mixer(airframe)
    inv = _compute_inverse(m)
    tx, ty, tz = torque
    if not all(math.isfinite(v) for v in (tx, ty, tz, thrust_n)):
        raise ValueError("non-finite")
    rp = [r[0] * tx + r[1] * ty for r in inv]
    yw = [r[2] * tz for r in inv]
    col = [r[3] for r in inv]
    spread = max(rp) - min(rp)
    if spread > fmax:
        k_rp = fmax / spread
        rp = [v * k_rp for v in rp]
    k_yaw = 1.0
    for i in range(4):
        for j in range(4):
            dy = yw[i] - yw[j]
            if dy > 0.0:
                room = fmax - (rp[i] - rp[j])
                k_yaw = min(k_yaw, max(room, 0.0) / dy)
    w = [rp[i] + k_yaw * yw[i] for i in range(4)]
    lo = max(-w[i] / col[i] for i in range(4))
    hi = min((fmax - w[i]) / col[i] for i in range(4))
    total = 0.5 * (lo + hi) if lo > hi else min(max(thrust_n, lo), hi)
    f = tuple(min(max(w[i] + total * col[i], 0.0), fmax) for i in range(4))
    v = tuple(r[0] * f[0] + r[1] * f[1] + r[2] * f[2] + r[3] * f[3] for r in m)
    tscale = fmax * airframe.arm_length_m

    def differs(a: float, d: float, s: float) -> bool:
        return abs(a - d) > 1e-9 * (s + abs(d))

    axes = (differs(v[0], tx, tscale), differs(v[1], ty, tscale), differs(v[2], tz, tscale))
    cut = differs(v[3], thrust_n, fmax)
    return (f, (v[0], v[1], v[2]), v[3], any(axes) or cut, axes, cut)


def derivative_reference(x: PlantState, u: PlantInput, params: PlantParams) -> PlantState:
    """``sitl_plant.dynamics.derivative`` as first written: everything looked up on every
    call, one line per term of I ω̇ = −ω × Iω + U + d (docs/plant.md)."""
    af = params.airframe
    qw, qx, qy, qz, p, q, r, f1, f2, f3, f4 = x
    (i00, i01, i02), (i10, i11, i12), (i20, i21, i22) = params.inertia_kgm2()
    mx = my = mz = 0.0
    if params.body_gyroscopic:
        hx = i00 * p + i01 * q + i02 * r
        hy = i10 * p + i11 * q + i12 * r
        hz = i20 * p + i21 * q + i22 * r
        mx, my, mz = -(q * hz - r * hy), -(r * hx - p * hz), -(p * hy - q * hx)
    d = u.disturbance_frd_nm
    mx, my, mz = mx + d[0], my + d[1], mz + d[2]
    if u.use_motors:
        fmax = af.motor_max_thrust_n
        c = [0.0 if v < 0.0 else (fmax if v > fmax else v) for v in u.motor_thrust_cmd_n]
        if params.motor_lag:
            k = 1.0 / af.motor_time_constant_s
            df = [(c[0] - f1) * k, (c[1] - f2) * k, (c[2] - f3) * k, (c[3] - f4) * k]
        else:
            f1, f2, f3, f4 = c
            df = [0.0, 0.0, 0.0, 0.0]
        roll, pitch, yaw, _ = params.mixer()
        mx += roll[0] * f1 + roll[1] * f2 + roll[2] * f3 + roll[3] * f4
        my += pitch[0] * f1 + pitch[1] * f2 + pitch[2] * f3 + pitch[3] * f4
        mz += yaw[0] * f1 + yaw[1] * f2 + yaw[2] * f3 + yaw[3] * f4
        if params.propeller_gyroscopic:
            ir = af.rotor_inertia_kgm2 * _residual_rotor_speed(params, (f1, f2, f3, f4))
            mx += ir * q
            my -= ir * p
    else:
        tc = u.torque_cmd_frd_nm
        mx, my, mz = mx + tc[0], my + tc[1], mz + tc[2]
        df = [0.0, 0.0, 0.0, 0.0]
    if params.aero_friction:
        kx, ky, kz = params.aero_friction_nm_s2
        mx -= kx * p * abs(p)
        my -= ky * q * abs(q)
        mz -= kz * r * abs(r)
    j = params.inertia_inverse()
    return PlantState(
        0.5 * (-qx * p - qy * q - qz * r),
        0.5 * (qw * p + qy * r - qz * q),
        0.5 * (qw * q + qz * p - qx * r),
        0.5 * (qw * r + qx * q - qy * p),
        j[0][0] * mx + j[0][1] * my + j[0][2] * mz,
        j[1][0] * mx + j[1][1] * my + j[1][2] * mz,
        j[2][0] * mx + j[2][1] * my + j[2][2] * mz,
        *df,
    )


def rk4_reference(x: PlantState, u: PlantInput, params: PlantParams, dt: float) -> PlantState:
    """One classic RK4 step of ``derivative_reference`` with the quaternion renormalised:
    ``sitl_plant.integrator.integrate`` for a fixed input."""

    def f(s: tuple[float, ...]) -> PlantState:
        return derivative_reference(PlantState(*s), u, params)

    def add(a: tuple[float, ...], h: float, k: tuple[float, ...]) -> tuple[float, ...]:
        return tuple(ai + h * ki for ai, ki in zip(a, k, strict=True))

    k1 = f(x)
    k2 = f(add(x, 0.5 * dt, k1))
    k3 = f(add(x, 0.5 * dt, k2))
    k4 = f(add(x, dt, k3))
    h6 = dt / 6.0
    y = [
        xi + h6 * (a + 2.0 * (b + c) + d) for xi, a, b, c, d in zip(x, k1, k2, k3, k4, strict=True)
    ]
    n = math.sqrt(y[0] * y[0] + y[1] * y[1] + y[2] * y[2] + y[3] * y[3])
    inv_n = 1.0 / n
    return PlantState(y[0] * inv_n, y[1] * inv_n, y[2] * inv_n, y[3] * inv_n, *y[4:])
