"""Rigid-body attitude dynamics: a pure derivative ``derivative(t, x, u, params)``.

Model (body FRD, world NED):

- ``I omega_dot = -omega x (I omega) + tau + tau_p - tau_a + d`` (paper Eq. 5/7, with the full
  3x3 inertia tensor), ``tau`` either the commanded ideal torque or the motors' torque from the
  mixer (paper Eq. 4-6, see :mod:`mavctl.airframe`);
- ``q_dot = 0.5 q * (0, omega)`` for the attitude quaternion ``q_frd2ned`` (full kinematics,
  no small-angle approximation);
- motor thrust lag ``f_dot = (f_cmd - f) / T`` (motor mode).

Plain float arithmetic only: this runs four times per RK4 step.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Final, NamedTuple

from mavctl.airframe import (
    Thrust4,
    motor_thrusts_from_wrench,
    rotor_speed_rad_s,
    thrust_coefficient_n_s2,
)
from mavctl.frames import Quat, Vec3, euler_zyx_from_quat, quat_from_euler_zyx
from sitl_plant.params import PlantParams

ZERO3: Vec3 = (0.0, 0.0, 0.0)
# PlantState(*fields) without the NamedTuple's Python-level __new__ (same tuple, ~3x cheaper).
_new: Final = tuple.__new__


class PlantState(NamedTuple):
    """Plant state; also used for its time derivative (same fields, per second)."""

    qw: float  # q_frd2ned, scalar part
    qx: float
    qy: float
    qz: float
    p: float  # body roll rate, rad/s (FRD x)
    q: float  # body pitch rate, rad/s (FRD y)
    r: float  # body yaw rate, rad/s (FRD z)
    f1: float  # motor 1 thrust, N (state of the motor lag)
    f2: float
    f3: float
    f4: float

    @property
    def quat(self) -> Quat:
        """Attitude quaternion q_frd2ned (w, x, y, z)."""
        return (self.qw, self.qx, self.qy, self.qz)

    @property
    def rate_frd_rad_s(self) -> Vec3:
        """Body rates (p, q, r), rad/s."""
        return (self.p, self.q, self.r)

    @property
    def motor_thrust_n(self) -> Thrust4:
        """Motor thrusts (N), motors 1..4."""
        return (self.f1, self.f2, self.f3, self.f4)

    @property
    def euler_zyx_rad(self) -> Vec3:
        """(roll, pitch, yaw) in radians."""
        return euler_zyx_from_quat(self.quat)


class PlantInput(NamedTuple):
    """Inputs held constant over one integration interval."""

    torque_cmd_frd_nm: Vec3  # ideal torque applied directly (ideal-torque mode); ignored otherwise
    motor_thrust_cmd_n: Thrust4  # motor thrust targets, N (motor mode); ignored otherwise
    disturbance_frd_nm: Vec3  # external torque, N·m, added in both modes
    use_motors: bool  # True: motor mode (mixer, limits, lag); False: ideal-torque mode


def ideal_torque_input(
    torque_frd_nm: Vec3, disturbance_frd_nm: Vec3 = ZERO3, motor_thrust_cmd_n: Thrust4 | None = None
) -> PlantInput:
    """Ideal-torque-mode input (the paper's setting). Motor commands are carried but unused."""
    motors = motor_thrust_cmd_n if motor_thrust_cmd_n is not None else (0.0, 0.0, 0.0, 0.0)
    return PlantInput(torque_frd_nm, motors, disturbance_frd_nm, False)


def motor_input(motor_thrust_cmd_n: Thrust4, disturbance_frd_nm: Vec3 = ZERO3) -> PlantInput:
    """Motor-mode input: torques come from the motors through the mixer."""
    return PlantInput(ZERO3, motor_thrust_cmd_n, disturbance_frd_nm, True)


def hover_motor_thrusts_n(params: PlantParams) -> Thrust4:
    """Per-motor thrust holding (airframe mass + payload) * g with zero torque, N."""
    weight = params.total_mass_kg * params.airframe.gravity_m_s2
    return motor_thrusts_from_wrench(params.airframe, ZERO3, weight)


def initial_state(
    roll_rad: float = 0.0,
    pitch_rad: float = 0.0,
    yaw_rad: float = 0.0,
    rate_frd_rad_s: Vec3 = ZERO3,
    params: PlantParams | None = None,
    motor_thrust_n: Thrust4 | None = None,
) -> PlantState:
    """State at the given ZYX Euler attitude and body rates; motors at hover unless given."""
    if params is None:
        params = PlantParams()
    w, x, y, z = quat_from_euler_zyx(roll_rad, pitch_rad, yaw_rad)
    p, q, r = rate_frd_rad_s
    f1, f2, f3, f4 = motor_thrust_n if motor_thrust_n is not None else hover_motor_thrusts_n(params)
    return PlantState(w, x, y, z, p, q, r, f1, f2, f3, f4)


def _clamp(v: float, hi: float) -> float:
    return 0.0 if v < 0.0 else (hi if v > hi else v)


StateRates = Callable[..., tuple[float, ...]]
"""``g(t_s, qw, qx, qy, qz, p, q, r, f1, f2, f3, f4)``: the 11 state derivatives as a tuple."""


def derivative(t_s: float, x: PlantState, u: PlantInput, params: PlantParams) -> PlantState:
    """Time derivative of the state. Pure; ``t_s`` is unused (time-invariant plant).

    Motor commands are clamped to ``[0, motor_max_thrust_n]`` here as well as in the
    integrator, so no caller can command beyond the limits. The same arithmetic as
    :func:`state_rates`, which it calls.
    """
    return _new(PlantState, state_rates(params, u)(t_s, *x))


def state_rates(params: PlantParams, u: PlantInput) -> StateRates:
    """The derivative at fixed ``params`` and input ``u``, as a function of time and state.

    Everything that depends only on ``params`` and ``u`` (inertia and its inverse, the
    mixer, the clamped motor commands, the enabled effects) is looked up once, not per
    evaluation: the ``params`` part once per ``PlantParams`` object, the ``u`` part here.
    The integrator makes one per control period and calls it four times per RK4 step;
    :func:`derivative` is this, called once.
    """
    entry = _RATES_FOR.get(id(params))
    if entry is None or entry[0] is not params:
        if len(_RATES_FOR) >= 32:
            _RATES_FOR.clear()
        entry = _RATES_FOR[id(params)] = (params, _rates_for_params(params))
    return entry[1](u)


def _rates_for_params(params: PlantParams) -> Callable[[PlantInput], StateRates]:
    af = params.airframe
    (i00, i01, i02), (i10, i11, i12), (i20, i21, i22) = params.inertia_kgm2()
    (j00, j01, j02), (j10, j11, j12), (j20, j21, j22) = params.inertia_inverse()
    body_gyroscopic = params.body_gyroscopic
    fmax = af.motor_max_thrust_n
    motor_lag = params.motor_lag
    k_lag = 1.0 / af.motor_time_constant_s
    roll, pitch, yaw, _ = params.mixer()
    propeller_gyroscopic = params.propeller_gyroscopic
    rotor_inertia = af.rotor_inertia_kgm2
    spin = params.spin_directions()
    inv_kf = 1.0 / thrust_coefficient_n_s2(af)
    aero_friction = params.aero_friction
    kx, ky, kz = params.aero_friction_nm_s2

    def for_input(u: PlantInput) -> StateRates:
        # the fields by position (u[0] torque_cmd_frd_nm, u[1] motor_thrust_cmd_n, u[2]
        # disturbance_frd_nm, u[3] use_motors): compiled, a NamedTuple field by name is
        # a generic attribute lookup
        d = u[2]
        d0, d1, d2 = d[0], d[1], d[2]
        use_motors = u[3]
        tc0 = tc1 = tc2 = c1 = c2 = c3 = c4 = 0.0
        if use_motors:
            c1, c2, c3, c4 = u[1]
            # _clamp(c, fmax), written out
            c1 = 0.0 if c1 < 0.0 else (fmax if c1 > fmax else c1)
            c2 = 0.0 if c2 < 0.0 else (fmax if c2 > fmax else c2)
            c3 = 0.0 if c3 < 0.0 else (fmax if c3 > fmax else c3)
            c4 = 0.0 if c4 < 0.0 else (fmax if c4 > fmax else c4)
        else:
            tc = u[0]
            tc0, tc1, tc2 = tc[0], tc[1], tc[2]

        def rates(
            t_s: float,
            qw: float,
            qx: float,
            qy: float,
            qz: float,
            p: float,
            q: float,
            r: float,
            f1: float,
            f2: float,
            f3: float,
            f4: float,
        ) -> tuple[float, ...]:
            mx = my = mz = 0.0
            if body_gyroscopic:
                hx = i00 * p + i01 * q + i02 * r
                hy = i10 * p + i11 * q + i12 * r
                hz = i20 * p + i21 * q + i22 * r
                mx = q * hz - r * hy
                my = r * hx - p * hz
                mz = p * hy - q * hx
                mx, my, mz = -mx, -my, -mz

            mx += d0
            my += d1
            mz += d2

            if use_motors:
                if motor_lag:
                    df1 = (c1 - f1) * k_lag
                    df2 = (c2 - f2) * k_lag
                    df3 = (c3 - f3) * k_lag
                    df4 = (c4 - f4) * k_lag
                else:
                    f1, f2, f3, f4 = c1, c2, c3, c4
                    df1 = df2 = df3 = df4 = 0.0
                mx += roll[0] * f1 + roll[1] * f2 + roll[2] * f3 + roll[3] * f4
                my += pitch[0] * f1 + pitch[1] * f2 + pitch[2] * f3 + pitch[3] * f4
                mz += yaw[0] * f1 + yaw[1] * f2 + yaw[2] * f3 + yaw[3] * f4
                if propeller_gyroscopic:
                    ir_omega_r = rotor_inertia * _residual(spin, inv_kf, (f1, f2, f3, f4))
                    mx += ir_omega_r * q
                    my -= ir_omega_r * p
            else:
                mx += tc0
                my += tc1
                mz += tc2
                df1 = df2 = df3 = df4 = 0.0

            if aero_friction:
                mx -= kx * p * abs(p)
                my -= ky * q * abs(q)
                mz -= kz * r * abs(r)

            return (
                0.5 * (-qx * p - qy * q - qz * r),
                0.5 * (qw * p + qy * r - qz * q),
                0.5 * (qw * q + qz * p - qx * r),
                0.5 * (qw * r + qx * q - qy * p),
                j00 * mx + j01 * my + j02 * mz,
                j10 * mx + j11 * my + j12 * mz,
                j20 * mx + j21 * my + j22 * mz,
                df1,
                df2,
                df3,
                df4,
            )

        return rates

    return for_input


# id(params) -> (params, its rates factory); holding params keeps the id from being reused.
_RATES_FOR: dict[int, tuple[PlantParams, Callable[[PlantInput], StateRates]]] = {}


def _residual(spin: Thrust4, inv_kf: float, thrusts: Thrust4) -> float:
    total = 0.0
    for si, fi in zip(spin, thrusts, strict=True):
        if fi > 0.0:
            total += si * math.sqrt(fi * inv_kf)
    return total


def _residual_rotor_speed(params: PlantParams, thrusts: Thrust4) -> float:
    """Omega_r = sum(s_i Omega_i), s_i = +1 for counter-clockwise (seen from above) rotors."""
    return _residual(
        params.spin_directions(), 1.0 / thrust_coefficient_n_s2(params.airframe), thrusts
    )


@dataclass(frozen=True, slots=True)
class PlantOutputs:
    """The torque budget at one state and input (diagnostics; not used by the derivative)."""

    thrust_torque_frd_nm: Vec3  # from the motors (motor mode) or the ideal command, N·m
    total_thrust_n: float  # sum of motor thrusts acting now, N (motor mode; else 0)
    body_gyroscopic_frd_nm: Vec3  # -omega x (I omega) if enabled, N·m
    propeller_gyroscopic_frd_nm: Vec3  # (Ir Omega_r q, -Ir Omega_r p, 0) if enabled, N·m
    aero_friction_frd_nm: Vec3  # -k omega|omega| if enabled, N·m (already signed)
    disturbance_frd_nm: Vec3  # external, N·m
    net_torque_frd_nm: Vec3  # sum of all the above, N·m
    motor_thrust_n: Thrust4  # thrusts acting now, N
    motor_cmd_saturated: tuple[bool, bool, bool, bool]  # command outside [0, Fmax] (clamped)
    rotor_speed_rad_s: Thrust4  # |Omega_i| from F = kF Omega², rad/s


def plant_outputs(t_s: float, x: PlantState, u: PlantInput, params: PlantParams) -> PlantOutputs:
    """Itemised torques acting at ``(x, u)``: what :func:`derivative` sums."""
    del t_s
    af = params.airframe
    w = x.rate_frd_rad_s
    inertia = params.inertia_kgm2()
    if params.body_gyroscopic:
        h = tuple(
            inertia[i][0] * w[0] + inertia[i][1] * w[1] + inertia[i][2] * w[2] for i in (0, 1, 2)
        )
        body: Vec3 = (
            -(w[1] * h[2] - w[2] * h[1]),
            -(w[2] * h[0] - w[0] * h[2]),
            -(w[0] * h[1] - w[1] * h[0]),
        )
    else:
        body = ZERO3
    fmax = af.motor_max_thrust_n
    cmds = u.motor_thrust_cmd_n
    sat = tuple(c < 0.0 or c > fmax for c in cmds)
    saturated = (sat[0], sat[1], sat[2], sat[3])
    prop: Vec3 = ZERO3
    if u.use_motors:
        if params.motor_lag:
            acting = x.motor_thrust_n
        else:
            cl = tuple(_clamp(c, fmax) for c in cmds)
            acting = (cl[0], cl[1], cl[2], cl[3])
        m = params.mixer()
        tau = tuple(sum(m[row][i] * acting[i] for i in range(4)) for row in (0, 1, 2))
        thrust_torque: Vec3 = (tau[0], tau[1], tau[2])
        total = sum(acting)
        if params.propeller_gyroscopic:
            k = af.rotor_inertia_kgm2 * _residual_rotor_speed(params, acting)
            prop = (k * w[1], -k * w[0], 0.0)
    else:
        acting = x.motor_thrust_n
        thrust_torque = u.torque_cmd_frd_nm
        total = 0.0
    if params.aero_friction:
        k3 = params.aero_friction_nm_s2
        aero: Vec3 = (
            -k3[0] * w[0] * abs(w[0]),
            -k3[1] * w[1] * abs(w[1]),
            -k3[2] * w[2] * abs(w[2]),
        )
    else:
        aero = ZERO3
    d = u.disturbance_frd_nm
    parts = (thrust_torque, body, prop, aero, d)
    net = tuple(sum(v[i] for v in parts) for i in (0, 1, 2))
    speeds = tuple(rotor_speed_rad_s(af, f) for f in acting)
    return PlantOutputs(
        thrust_torque_frd_nm=thrust_torque,
        total_thrust_n=total,
        body_gyroscopic_frd_nm=body,
        propeller_gyroscopic_frd_nm=prop,
        aero_friction_frd_nm=aero,
        disturbance_frd_nm=d,
        net_torque_frd_nm=(net[0], net[1], net[2]),
        motor_thrust_n=acting,
        motor_cmd_saturated=saturated,
        rotor_speed_rad_s=(speeds[0], speeds[1], speeds[2], speeds[3]),
    )


Rk4Step = Callable[[float, PlantState, float], PlantState]
"""``step(t_s, x, dt_s)``: one RK4 step of the derivative at a fixed input (see below)."""


def rk4_stepper(params: PlantParams, u: PlantInput) -> Rk4Step:
    """One classical RK4 step of :func:`derivative` at fixed ``params`` and ``u``, the unit
    quaternion restored after it: ``sitl_plant.integrator._rk4(state_rates(params, u), ...)``
    with the four derivative evaluations written into one function (no call, no tuple per
    stage; compiled, no float boxed between the stages). The same operations in the same
    order, so the same bits (tests/test_dynamics.py holds the two equal).
    """
    last = _LAST_STEPPER
    if last and last[0][0] is params:  # the same plant as the step before (no id, no dict)
        return last[0][1](u)
    entry = _STEPPER_FOR.get(id(params))
    if entry is None or entry[0] is not params:
        if len(_STEPPER_FOR) >= 32:
            _STEPPER_FOR.clear()
        entry = _STEPPER_FOR[id(params)] = (params, _stepper_for_params(params))
    last[:] = [entry]
    return entry[1](u)


def _stepper_for_params(params: PlantParams) -> Callable[[PlantInput], Rk4Step]:
    af = params.airframe
    (i00, i01, i02), (i10, i11, i12), (i20, i21, i22) = params.inertia_kgm2()
    (j00, j01, j02), (j10, j11, j12), (j20, j21, j22) = params.inertia_inverse()
    body_gyroscopic = params.body_gyroscopic
    fmax = af.motor_max_thrust_n
    motor_lag = params.motor_lag
    k_lag = 1.0 / af.motor_time_constant_s
    roll, pitch, yaw, _ = params.mixer()
    r0, r1, r2, r3 = roll
    p0, p1, p2, p3 = pitch
    y0, y1, y2, y3 = yaw
    propeller_gyroscopic = params.propeller_gyroscopic
    rotor_inertia = af.rotor_inertia_kgm2
    spin = params.spin_directions()
    inv_kf = 1.0 / thrust_coefficient_n_s2(af)
    aero_friction = params.aero_friction
    kx, ky, kz = params.aero_friction_nm_s2

    def for_input(u: PlantInput) -> Rk4Step:
        # the fields by position (u[0] torque_cmd_frd_nm, u[1] motor_thrust_cmd_n, u[2]
        # disturbance_frd_nm, u[3] use_motors): compiled, a NamedTuple field by name is
        # a generic attribute lookup
        d = u[2]
        d0, d1, d2 = d[0], d[1], d[2]
        use_motors = u[3]
        tc0 = tc1 = tc2 = c1 = c2 = c3 = c4 = 0.0
        if use_motors:
            c1, c2, c3, c4 = u[1]
            c1 = 0.0 if c1 < 0.0 else (fmax if c1 > fmax else c1)
            c2 = 0.0 if c2 < 0.0 else (fmax if c2 > fmax else c2)
            c3 = 0.0 if c3 < 0.0 else (fmax if c3 > fmax else c3)
            c4 = 0.0 if c4 < 0.0 else (fmax if c4 > fmax else c4)
        else:
            tc = u[0]
            tc0, tc1, tc2 = tc[0], tc[1], tc[2]

        def step(t_s: float, x: PlantState, dt_s: float) -> PlantState:
            h2 = 0.5 * dt_s
            h6 = dt_s / 6.0
            x0, x1, x2, x3, x4, x5, x6, x7, x8, x9, x10 = x
            # the stage's state (the derivative is time-invariant: no stage time)
            qw, qx, qy, qz, p, q, r, f1, f2, f3, f4 = x0, x1, x2, x3, x4, x5, x6, x7, x8, x9, x10
            # a + 2 (b + c) + d per component, summed in that order as the stages come
            s0 = s1 = s2 = s3 = s4 = s5 = s6 = s7 = s8 = s9 = s10 = 0.0
            b0 = b1 = b2 = b3 = b4 = b5 = b6 = b7 = b8 = b9 = b10 = 0.0
            for stage in range(4):
                # --- the derivative (state_rates' ``rates``) at (qw .. f4) ---
                mx = my = mz = 0.0
                if body_gyroscopic:
                    hx = i00 * p + i01 * q + i02 * r
                    hy = i10 * p + i11 * q + i12 * r
                    hz = i20 * p + i21 * q + i22 * r
                    mx = q * hz - r * hy
                    my = r * hx - p * hz
                    mz = p * hy - q * hx
                    mx, my, mz = -mx, -my, -mz
                mx += d0
                my += d1
                mz += d2
                if use_motors:
                    if motor_lag:
                        g1, g2, g3, g4 = f1, f2, f3, f4
                        e7 = (c1 - f1) * k_lag
                        e8 = (c2 - f2) * k_lag
                        e9 = (c3 - f3) * k_lag
                        e10 = (c4 - f4) * k_lag
                    else:
                        g1, g2, g3, g4 = c1, c2, c3, c4
                        e7 = e8 = e9 = e10 = 0.0
                    mx += r0 * g1 + r1 * g2 + r2 * g3 + r3 * g4
                    my += p0 * g1 + p1 * g2 + p2 * g3 + p3 * g4
                    mz += y0 * g1 + y1 * g2 + y2 * g3 + y3 * g4
                    if propeller_gyroscopic:
                        ir_omega_r = rotor_inertia * _residual(spin, inv_kf, (g1, g2, g3, g4))
                        mx += ir_omega_r * q
                        my -= ir_omega_r * p
                else:
                    mx += tc0
                    my += tc1
                    mz += tc2
                    e7 = e8 = e9 = e10 = 0.0
                if aero_friction:
                    mx -= kx * p * abs(p)
                    my -= ky * q * abs(q)
                    mz -= kz * r * abs(r)
                e0 = 0.5 * (-qx * p - qy * q - qz * r)
                e1 = 0.5 * (qw * p + qy * r - qz * q)
                e2 = 0.5 * (qw * q + qz * p - qx * r)
                e3 = 0.5 * (qw * r + qx * q - qy * p)
                e4 = j00 * mx + j01 * my + j02 * mz
                e5 = j10 * mx + j11 * my + j12 * mz
                e6 = j20 * mx + j21 * my + j22 * mz
                # --- the stage ---
                if stage == 0:  # a: the next state at half a step along a
                    s0, s1, s2, s3, s4, s5 = e0, e1, e2, e3, e4, e5
                    s6, s7, s8, s9, s10 = e6, e7, e8, e9, e10
                    h = h2
                elif stage == 1:  # b: kept until c is known (2 (b + c))
                    b0, b1, b2, b3, b4, b5 = e0, e1, e2, e3, e4, e5
                    b6, b7, b8, b9, b10 = e6, e7, e8, e9, e10
                    h = h2
                elif stage == 2:  # c
                    s0 = s0 + 2.0 * (b0 + e0)
                    s1 = s1 + 2.0 * (b1 + e1)
                    s2 = s2 + 2.0 * (b2 + e2)
                    s3 = s3 + 2.0 * (b3 + e3)
                    s4 = s4 + 2.0 * (b4 + e4)
                    s5 = s5 + 2.0 * (b5 + e5)
                    s6 = s6 + 2.0 * (b6 + e6)
                    s7 = s7 + 2.0 * (b7 + e7)
                    s8 = s8 + 2.0 * (b8 + e8)
                    s9 = s9 + 2.0 * (b9 + e9)
                    s10 = s10 + 2.0 * (b10 + e10)
                    h = dt_s
                else:  # d
                    s0 += e0
                    s1 += e1
                    s2 += e2
                    s3 += e3
                    s4 += e4
                    s5 += e5
                    s6 += e6
                    s7 += e7
                    s8 += e8
                    s9 += e9
                    s10 += e10
                    break
                qw = x0 + h * e0
                qx = x1 + h * e1
                qy = x2 + h * e2
                qz = x3 + h * e3
                p = x4 + h * e4
                q = x5 + h * e5
                r = x6 + h * e6
                f1 = x7 + h * e7
                f2 = x8 + h * e8
                f3 = x9 + h * e9
                f4 = x10 + h * e10
            qw = x0 + h6 * s0
            qx = x1 + h6 * s1
            qy = x2 + h6 * s2
            qz = x3 + h6 * s3
            n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
            if not (n > 0.0 and math.isfinite(n)):
                raise ValueError(f"attitude quaternion degenerated during integration (norm {n!r})")
            inv_n = 1.0 / n
            return _new(
                PlantState,
                (
                    qw * inv_n,
                    qx * inv_n,
                    qy * inv_n,
                    qz * inv_n,
                    x4 + h6 * s4,
                    x5 + h6 * s5,
                    x6 + h6 * s6,
                    x7 + h6 * s7,
                    x8 + h6 * s8,
                    x9 + h6 * s9,
                    x10 + h6 * s10,
                ),
            )

        return step

    return for_input


# id(params) -> (params, its stepper factory), as _RATES_FOR.
_STEPPER_FOR: dict[int, tuple[PlantParams, Callable[[PlantInput], Rk4Step]]] = {}
# the latest (params, stepper factory), 0 or 1 entry: the lookup of nearly every step
_LAST_STEPPER: Final[list[tuple[PlantParams, Callable[[PlantInput], Rk4Step]]]] = []
