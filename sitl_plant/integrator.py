"""Fixed-step RK4 for the plant, with the quaternion renormalised after every step."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Final

from mavctl.airframe import Airframe, Thrust4
from sitl_plant.dynamics import (
    PlantInput,
    PlantState,
    StateRates,
    derivative,
    rk4_stepper,
)
from sitl_plant.params import PlantParams

Derivative = Callable[[float, PlantState, PlantInput, PlantParams], PlantState]
# PlantState(*fields) without the NamedTuple's Python-level __new__ (same tuple, ~3x cheaper).
_new: Final = tuple.__new__

# Relative slack when counting sub-steps, so that 0.003 s at 1 kHz is 3 steps (not 4 from
# 0.003 * 1000 = 3.0000000000000004 rounding up): N = ceil(duration * rate * (1 - slack)).
# A step may therefore exceed 1 / rate by at most this relative amount.
_STEP_COUNT_SLACK: Final = 1e-9


def clamp_motor_commands(
    airframe: Airframe, motor_thrust_cmd_n: Thrust4
) -> tuple[Thrust4, tuple[bool, bool, bool, bool]]:
    """Clamp motor thrust commands to ``[0, motor_max_thrust_n]``.

    Returns the clamped commands and, per motor, whether it was clamped. Raises
    ``ValueError`` for a non-finite command.
    """
    fmax = airframe.motor_max_thrust_n
    if len(motor_thrust_cmd_n) == 4:  # the loop below, written out for four finite commands
        c1, c2, c3, c4 = motor_thrust_cmd_n
        isfinite = math.isfinite
        if isfinite(c1) and isfinite(c2) and isfinite(c3) and isfinite(c4):
            o1 = 0.0 if c1 < 0.0 else (fmax if c1 > fmax else c1)
            o2 = 0.0 if c2 < 0.0 else (fmax if c2 > fmax else c2)
            o3 = 0.0 if c3 < 0.0 else (fmax if c3 > fmax else c3)
            o4 = 0.0 if c4 < 0.0 else (fmax if c4 > fmax else c4)
            return (o1, o2, o3, o4), (o1 != c1, o2 != c2, o3 != c3, o4 != c4)
    out = []
    flags = []
    for i, c in enumerate(motor_thrust_cmd_n):
        if not math.isfinite(c):
            raise ValueError(f"motor {i + 1} thrust command is not finite: {c!r}")
        clamped = 0.0 if c < 0.0 else (fmax if c > fmax else c)
        out.append(clamped)
        flags.append(clamped != c)
    return (out[0], out[1], out[2], out[3]), (flags[0], flags[1], flags[2], flags[3])


def rk4_step(
    f: Derivative,
    t_s: float,
    x: PlantState,
    u: PlantInput,
    params: PlantParams,
    dt_s: float,
) -> PlantState:
    """One classical Runge-Kutta step of ``dx/dt = f(t, x, u, params)``; unit quaternion after."""
    if f is derivative:
        return rk4_stepper(params, u)(t_s, x, dt_s)

    def rates(t: float, *state: float) -> PlantState:
        return f(t, _new(PlantState, state), u, params)

    return _rk4(rates, t_s, x, dt_s)


def _rk4(g: StateRates, t_s: float, x: PlantState, dt_s: float) -> PlantState:
    """:func:`rk4_step` for ``g(t, *state)`` (see :func:`sitl_plant.dynamics.state_rates`).

    The stage states are passed as arguments, not built as tuples.
    """
    h2 = 0.5 * dt_s
    h6 = dt_s / 6.0
    x0, x1, x2, x3, x4, x5, x6, x7, x8, x9, x10 = x
    a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10 = g(
        t_s, x0, x1, x2, x3, x4, x5, x6, x7, x8, x9, x10
    )
    b0, b1, b2, b3, b4, b5, b6, b7, b8, b9, b10 = g(
        t_s + h2,
        x0 + h2 * a0,
        x1 + h2 * a1,
        x2 + h2 * a2,
        x3 + h2 * a3,
        x4 + h2 * a4,
        x5 + h2 * a5,
        x6 + h2 * a6,
        x7 + h2 * a7,
        x8 + h2 * a8,
        x9 + h2 * a9,
        x10 + h2 * a10,
    )
    c0, c1, c2, c3, c4, c5, c6, c7, c8, c9, c10 = g(
        t_s + h2,
        x0 + h2 * b0,
        x1 + h2 * b1,
        x2 + h2 * b2,
        x3 + h2 * b3,
        x4 + h2 * b4,
        x5 + h2 * b5,
        x6 + h2 * b6,
        x7 + h2 * b7,
        x8 + h2 * b8,
        x9 + h2 * b9,
        x10 + h2 * b10,
    )
    d0, d1, d2, d3, d4, d5, d6, d7, d8, d9, d10 = g(
        t_s + dt_s,
        x0 + dt_s * c0,
        x1 + dt_s * c1,
        x2 + dt_s * c2,
        x3 + dt_s * c3,
        x4 + dt_s * c4,
        x5 + dt_s * c5,
        x6 + dt_s * c6,
        x7 + dt_s * c7,
        x8 + dt_s * c8,
        x9 + dt_s * c9,
        x10 + dt_s * c10,
    )
    qw = x0 + h6 * (a0 + 2.0 * (b0 + c0) + d0)
    qx = x1 + h6 * (a1 + 2.0 * (b1 + c1) + d1)
    qy = x2 + h6 * (a2 + 2.0 * (b2 + c2) + d2)
    qz = x3 + h6 * (a3 + 2.0 * (b3 + c3) + d3)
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
            x4 + h6 * (a4 + 2.0 * (b4 + c4) + d4),
            x5 + h6 * (a5 + 2.0 * (b5 + c5) + d5),
            x6 + h6 * (a6 + 2.0 * (b6 + c6) + d6),
            x7 + h6 * (a7 + 2.0 * (b7 + c7) + d7),
            x8 + h6 * (a8 + 2.0 * (b8 + c8) + d8),
            x9 + h6 * (a9 + 2.0 * (b9 + c9) + d9),
            x10 + h6 * (a10 + 2.0 * (b10 + c10) + d10),
        ),
    )


def step_count(duration_s: float, physics_rate_hz: float) -> int:
    """Number of equal sub-steps so that each is at most ``1 / physics_rate_hz``."""
    if duration_s <= 0.0:
        return 0
    return max(1, math.ceil(duration_s * physics_rate_hz * (1.0 - _STEP_COUNT_SLACK)))


def integrate(
    x: PlantState,
    u: PlantInput,
    params: PlantParams,
    t_s: float,
    duration_s: float,
    f: Derivative = derivative,
) -> PlantState:
    """Advance ``x`` from ``t_s`` by ``duration_s`` with ``u`` held constant (zero-order hold).

    Uses ``N = ceil(duration_s * physics_rate_hz)`` equal RK4 steps. Motor commands are clamped
    to their limits first (see :func:`clamp_motor_commands` to learn whether they were); with
    ``motor_lag`` off the motor thrust state is set to the clamped command. Raises
    ``ValueError`` for a negative duration or non-finite inputs.
    """
    if not (math.isfinite(duration_s) and duration_s >= 0.0):
        raise ValueError(f"duration_s must be finite and >= 0, got {duration_s!r}")
    # the fields by position (u[0] torque_cmd_frd_nm, u[1] motor_thrust_cmd_n, u[2]
    # disturbance_frd_nm, u[3] use_motors): compiled, a NamedTuple field by name is a
    # generic attribute lookup
    tq = u[0]
    dist = u[2]
    # The sum is finite only if every term is (an inf or a NaN carries through it); when it
    # is not (a NaN, an inf, or finite terms that overflow) the full check says which.
    if not (
        len(tq) == 3
        and len(dist) == 3
        and math.isfinite(tq[0] + tq[1] + tq[2] + dist[0] + dist[1] + dist[2])
    ):
        isfinite = math.isfinite
        for name, vec in (
            ("torque_cmd_frd_nm", u.torque_cmd_frd_nm),
            ("disturbance", u.disturbance_frd_nm),
        ):
            if not all(map(isfinite, vec)):
                raise ValueError(f"{name} is not finite: {vec!r}")
    n = step_count(duration_s, params.physics_rate_hz)
    if u[3]:
        cmds, _ = clamp_motor_commands(params.airframe, u[1])
        u = _new(PlantInput, (u[0], cmds, u[2], u[3]))  # u._replace(motor_thrust_cmd_n=cmds)
        if not params.motor_lag:
            x = _new(PlantState, (*x[:7], *cmds))  # x._replace(f1=..., f4=cmds[3])
    if n == 0:
        return x
    dt = duration_s / n
    if f is derivative:  # the derivative's constants looked up once for all n steps
        step = rk4_stepper(params, u)
        for i in range(n):
            x = step(t_s + i * dt, x, dt)
        return x
    for i in range(n):
        x = rk4_step(f, t_s + i * dt, x, u, params, dt)
    return x
