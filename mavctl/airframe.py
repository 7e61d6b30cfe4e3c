"""Quadcopter geometry, the mixer and its inverse, and motor limits.

Shared by the bridge (torque demand -> motor outputs) and the plant (motor thrusts -> torque).
Body frame FRD (x forward, y right, z down). A motor at ``r = (rx, ry, 0)`` producing thrust
``F`` (force ``(0, 0, -F)`` in FRD) gives ``r x F = (-ry F, rx F, 0)``: a motor on the left
(``ry < 0``) pushes the right wing down (+roll), a motor at the front pushes the nose up (+pitch).
A propeller spinning counter-clockwise seen from above drags the airframe clockwise seen
from above, which is +yaw in FRD (z down).

Layouts (seen from above, nose up the page)::

    PLUS (paper Eq. 6)              X (ArduCopter QUAD X, FRAME_TYPE 1)

            3 (CW)                     3 (CW)     1 (CCW)
              |                            \\     /
    2 (CCW) --+-- 4 (CCW)                   +---+
              |                            /     \\
            1 (CW)                     2 (CCW)    4 (CW)

PLUS rows are the paper's Eq. 6 exactly; X rows follow from ``r x F`` with the lever
``l sin(45 deg)``. All functions are pure and use plain floats.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from mavctl import calibration
from mavctl.frames import Vec3

Thrust4 = tuple[float, float, float, float]
Inertia3x3 = tuple[Vec3, Vec3, Vec3]
MixerMatrix = tuple[Thrust4, Thrust4, Thrust4, Thrust4]
"""Rows: roll torque, pitch torque, yaw torque (N·m), total thrust (N); columns: motors 1..4."""

_SOLO_MASS_KG = calibration.SOLO_MASS_KG
_STANDARD_GRAVITY_M_S2 = calibration.STANDARD_GRAVITY_M_S2
_SIN_45 = math.sqrt(0.5)
_MIX_TOLERANCE = 1e-9  # relative tolerance used to decide "achieved differs from demand"


class FrameLayout(StrEnum):
    """Motor arrangement; a str enum, so ``FrameLayout("x") is FrameLayout.X``."""

    PLUS = "plus"
    X = "x"


def check_inertia_tensor(inertia_kgm2: Inertia3x3, what: str = "inertia") -> None:
    """Raise ``ValueError`` unless ``inertia_kgm2`` is finite, symmetric and positive definite.

    Uses numpy; meant for load time, not the hot path.
    """
    m = np.array(inertia_kgm2, dtype=float)
    if m.shape != (3, 3):
        raise ValueError(f"{what} must be a 3x3 tensor, got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ValueError(f"{what} has non-finite entries: {inertia_kgm2!r}")
    scale = float(np.max(np.abs(m))) or 1.0
    if not np.allclose(m, m.T, rtol=0.0, atol=1e-12 * scale):
        raise ValueError(f"{what} is not symmetric: {inertia_kgm2!r}")
    eig = np.linalg.eigvalsh(m)
    if float(eig[0]) <= 0.0:
        eig_txt = ", ".join(f"{e:.6g}" for e in eig)
        raise ValueError(f"{what} is not positive definite (eigenvalues {eig_txt} kg·m²)")


def principal_moments_kgm2(inertia_kgm2: Inertia3x3) -> Vec3:
    """Eigenvalues of a symmetric inertia tensor, ascending (load time, numpy)."""
    eig = np.linalg.eigvalsh(np.array(inertia_kgm2, dtype=float))
    return (float(eig[0]), float(eig[1]), float(eig[2]))


@dataclass(frozen=True, slots=True)
class Airframe:
    """Rigid-body and propulsion parameters of a quadcopter (defaults: the 3DR Solo)."""

    # Display name only.
    name: str = "3DR Solo"
    # kg; paper Table 1 (m).
    mass_kg: float = _SOLO_MASS_KG
    # m, motor axis to centre of mass; paper Table 1 (l).
    arm_length_m: float = 0.205
    # kg·m², full tensor in FRD about the centre of mass; paper Table 1 (Ixx, Iyy, Izz),
    # products of inertia zero (paper assumption A.1, symmetric airframe).
    inertia_kgm2: Inertia3x3 = (
        (8.85e-3, 0.0, 0.0),
        (0.0, 15.5e-3, 0.0),
        (0.0, 0.0, 23.09e-3),
    )
    # Motor arrangement; the real Solo is an X frame (its logs: FRAME_TYPE 1).
    layout: FrameLayout = FrameLayout.X
    # m (N·m of yaw reaction per N of thrust), the paper's c (Eq. 6); not given in the paper.
    # Fitted on the Solo log's three yaw turns (mavctl.calibration, docs/plant.md).
    yaw_torque_per_thrust_m: float = calibration.SOLO_YAW_TORQUE_PER_THRUST_M.value
    # N per motor, from the Solo log's MOT_THST_HOVER = 0.24: m g / (4 * 0.24) = 15.33 N
    # (thrust/weight 4.2; mavctl.calibration).
    motor_max_thrust_n: float = calibration.SOLO_MOTOR_MAX_THRUST_N
    # s, first-order thrust lag of motor + ESC + propeller, fitted on the Solo log's yaw
    # turns together with c (mavctl.calibration).
    motor_time_constant_s: float = calibration.SOLO_MOTOR_TIME_CONSTANT_S.value
    # kg·m², rotor + propeller about its spin axis (the paper's Ir). Assumption: 3e-5, a
    # 10-inch propeller (~12 g) plus motor bell.
    rotor_inertia_kgm2: float = 3e-5
    # rad/s at motor_max_thrust_n. Assumption: 1100 rad/s (~10 500 rpm); sets kF in
    # F = kF Omega², used only for rotor speeds (propeller gyroscopic torque).
    motor_max_speed_rad_s: float = 1100.0
    # m/s²; paper Table 1 (g).
    gravity_m_s2: float = _STANDARD_GRAVITY_M_S2

    def __post_init__(self) -> None:
        positives = {
            "mass_kg": self.mass_kg,
            "arm_length_m": self.arm_length_m,
            "yaw_torque_per_thrust_m": self.yaw_torque_per_thrust_m,
            "motor_max_thrust_n": self.motor_max_thrust_n,
            "motor_time_constant_s": self.motor_time_constant_s,
            "motor_max_speed_rad_s": self.motor_max_speed_rad_s,
            "gravity_m_s2": self.gravity_m_s2,
        }
        for key, value in positives.items():
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"Airframe.{key} must be a positive finite number, got {value!r}")
        if not (math.isfinite(self.rotor_inertia_kgm2) and self.rotor_inertia_kgm2 >= 0.0):
            raise ValueError(
                f"Airframe.rotor_inertia_kgm2 must be >= 0, got {self.rotor_inertia_kgm2!r}"
            )
        if not isinstance(self.layout, FrameLayout):
            raise ValueError(f"Airframe.layout must be a FrameLayout, got {self.layout!r}")
        check_inertia_tensor(self.inertia_kgm2, "Airframe.inertia_kgm2")

    def inertia_diag(self) -> Vec3:
        """(Ixx, Iyy, Izz) in kg·m²."""
        i = self.inertia_kgm2
        return (i[0][0], i[1][1], i[2][2])

    def weight_n(self) -> float:
        """m g in N (airframe alone, no payload)."""
        return self.mass_kg * self.gravity_m_s2


def motor_positions_frd_m(airframe: Airframe) -> tuple[Vec3, Vec3, Vec3, Vec3]:
    """Motor 1..4 positions relative to the centre of mass, FRD, in metres."""
    l = airframe.arm_length_m  # noqa: E741 - the paper's symbol
    if airframe.layout is FrameLayout.PLUS:
        return ((-l, 0.0, 0.0), (0.0, -l, 0.0), (l, 0.0, 0.0), (0.0, l, 0.0))
    a = l * _SIN_45
    return ((a, a, 0.0), (-a, -a, 0.0), (a, -a, 0.0), (-a, a, 0.0))


def motor_spin_directions(airframe: Airframe) -> Thrust4:
    """+1 for a propeller spinning counter-clockwise seen from above (reaction +yaw), else -1.

    Also the signs of the paper's residual rotor speed ``Omega_r = sum(s_i Omega_i)``.
    PLUS (paper): motors 2, 4 CCW, 1, 3 CW. X (ArduCopter): motors 1, 2 CCW, 3, 4 CW.
    """
    if airframe.layout is FrameLayout.PLUS:
        return (-1.0, 1.0, -1.0, 1.0)
    return (1.0, 1.0, -1.0, -1.0)


def mixer_matrix(airframe: Airframe) -> MixerMatrix:
    """The 4x4 map from motor thrusts (N) to (roll, pitch, yaw torque in N·m, total thrust in N).

    PLUS is the paper's Eq. 6: ``u_roll = l (F2 - F4)``, ``u_pitch = l (-F1 + F3)``,
    ``u_yaw = c (-F1 + F2 - F3 + F4)``, ``u_z = F1 + F2 + F3 + F4``. Computed once per
    airframe (see :func:`_mixing`).
    """
    return _mixing(airframe).mixer


def inverse_mixer_matrix(airframe: Airframe) -> MixerMatrix:
    """Exact inverse of :func:`mixer_matrix`; rows: motors 1..4, columns: roll, pitch, yaw, thrust.

    The rows of both layouts' mixers are mutually orthogonal, so ``M^-1 = M^T diag(1/|row|²)``.
    Computed once per airframe (see :func:`_mixing`).
    """
    return _mixing(airframe).inverse


def _compute_mixer(airframe: Airframe) -> MixerMatrix:
    c = airframe.yaw_torque_per_thrust_m
    s = motor_spin_directions(airframe)
    pos = motor_positions_frd_m(airframe)
    roll = (-pos[0][1], -pos[1][1], -pos[2][1], -pos[3][1])
    pitch = (pos[0][0], pos[1][0], pos[2][0], pos[3][0])
    yaw = (c * s[0], c * s[1], c * s[2], c * s[3])
    return (roll, pitch, yaw, (1.0, 1.0, 1.0, 1.0))


def _compute_inverse(m: MixerMatrix) -> MixerMatrix:
    inv_norm2 = tuple(1.0 / (row[0] ** 2 + row[1] ** 2 + row[2] ** 2 + row[3] ** 2) for row in m)
    rows = tuple(
        (
            m[0][i] * inv_norm2[0],
            m[1][i] * inv_norm2[1],
            m[2][i] * inv_norm2[2],
            m[3][i] * inv_norm2[3],
        )
        for i in range(4)
    )
    return (rows[0], rows[1], rows[2], rows[3])


@dataclass(frozen=True, slots=True)
class _Mixing:
    """What the mixer functions need of an airframe, derived once per airframe."""

    mixer: MixerMatrix
    inverse: MixerMatrix
    fmax: float  # motor_max_thrust_n
    torque_scale: float  # motor_max_thrust_n * arm_length_m, the scale of "torque differs"
    # Motor pairs (i, j), in row-major order, whose yaw coefficients in the inverse mixer
    # satisfy inv[i][2] > inv[j][2] (``yaw_up``) or inv[i][2] < inv[j][2] (``yaw_down``).
    # For a yaw demand tz > 0 only the ``yaw_up`` pairs can have inv[i][2] tz > inv[j][2] tz
    # (rounding is monotonic), for tz < 0 only the ``yaw_down`` pairs, for tz = 0 none.
    yaw_up: tuple[tuple[int, int], ...]
    yaw_down: tuple[tuple[int, int], ...]


@functools.lru_cache(maxsize=64)
def _mixing(airframe: Airframe) -> _Mixing:
    """The mixer, its inverse and the constants of :func:`mix_with_limits` for ``airframe``.

    Cached by value (``Airframe`` is frozen and hashable); pure, so caching changes no result.
    """
    m = _compute_mixer(airframe)
    inv = _compute_inverse(m)
    pairs = [(i, j) for i in range(4) for j in range(4)]
    return _Mixing(
        mixer=m,
        inverse=inv,
        fmax=airframe.motor_max_thrust_n,
        torque_scale=airframe.motor_max_thrust_n * airframe.arm_length_m,
        yaw_up=tuple((i, j) for i, j in pairs if inv[i][2] > inv[j][2]),
        yaw_down=tuple((i, j) for i, j in pairs if inv[i][2] < inv[j][2]),
    )


def motor_thrusts_from_wrench(airframe: Airframe, torque_frd_nm: Vec3, thrust_n: float) -> Thrust4:
    """Motor thrusts (N) giving exactly this torque and total thrust; no limits applied."""
    inv = _mixing(airframe).inverse
    tx, ty, tz = torque_frd_nm
    out = tuple(r[0] * tx + r[1] * ty + r[2] * tz + r[3] * thrust_n for r in inv)
    return (out[0], out[1], out[2], out[3])


def wrench_from_motor_thrusts(airframe: Airframe, thrusts: Thrust4) -> tuple[Vec3, float]:
    """(torque FRD in N·m, total thrust in N) produced by these motor thrusts."""
    return _wrench(_mixing(airframe).mixer, thrusts)


def _wrench(m: MixerMatrix, thrusts: Thrust4) -> tuple[Vec3, float]:
    f1, f2, f3, f4 = thrusts
    r, p, y, z = m
    return (
        (
            r[0] * f1 + r[1] * f2 + r[2] * f3 + r[3] * f4,
            p[0] * f1 + p[1] * f2 + p[2] * f3 + p[3] * f4,
            y[0] * f1 + y[1] * f2 + y[2] * f3 + y[3] * f4,
        ),
        z[0] * f1 + z[1] * f2 + z[2] * f3 + z[3] * f4,
    )


@dataclass(slots=True, init=False)
class MixResult:
    """Outcome of :func:`mix_with_limits`."""

    motor_thrust_n: Thrust4  # per motor, within [0, motor_max_thrust_n]
    torque_frd_nm: Vec3  # achieved torque
    thrust_n: float  # achieved total thrust
    saturated: bool  # anything (a torque axis or the thrust) differs from the demand
    saturated_axes: tuple[bool, bool, bool]  # roll, pitch, yaw: achieved differs from demand
    thrust_limited: bool = False  # achieved total thrust differs from the demand

    def __init__(
        self,
        motor_thrust_n: Thrust4,
        torque_frd_nm: Vec3,
        thrust_n: float,
        saturated: bool,
        saturated_axes: tuple[bool, bool, bool],
        thrust_limited: bool = False,
    ) -> None:
        self.motor_thrust_n = motor_thrust_n
        self.torque_frd_nm = torque_frd_nm
        self.thrust_n = thrust_n
        self.saturated = saturated
        self.saturated_axes = saturated_axes
        self.thrust_limited = thrust_limited


def _differs(achieved: float, demand: float, scale: float) -> bool:
    return abs(achieved - demand) > _MIX_TOLERANCE * (scale + abs(demand))


def mix_with_limits(airframe: Airframe, torque_frd_nm: Vec3, thrust_n: float) -> MixResult:
    """Motor thrusts within ``[0, motor_max_thrust_n]`` that realise the demand as far as possible.

    Priority (like ArduCopter's ``AP_MotorsMatrix::output_armed_stabilizing``):

    1. Roll and pitch: if their per-motor spread exceeds a motor's range, both are scaled down
       by the same factor (the direction of the roll/pitch demand is kept).
    2. Yaw gets the largest fraction (0..1) of its demand that fits in the remaining spread.
    3. Collective thrust is moved as little as possible to bring every motor within limits;
       it gives way before any torque does.

    Every cut is reported in ``saturated_axes``/``thrust_limited``/``saturated``.
    """
    mixing = _mixing(airframe)
    fmax = mixing.fmax
    tx, ty, tz = torque_frd_nm
    isfinite = math.isfinite
    if not (isfinite(tx) and isfinite(ty) and isfinite(tz) and isfinite(thrust_n)):
        raise ValueError(f"non-finite wrench demand: torque {torque_frd_nm!r}, thrust {thrust_n!r}")
    # Rows of the inverse mixer: motor i's share of roll, pitch, yaw torque and of 1 N of
    # collective (c_i, all > 0).
    (r0, p0, y0, c0), (r1, p1, y1, c1), (r2, p2, y2, c2), (r3, p3, y3, c3) = mixing.inverse
    rp = [r0 * tx + p0 * ty, r1 * tx + p1 * ty, r2 * tx + p2 * ty, r3 * tx + p3 * ty]
    yw = (y0 * tz, y1 * tz, y2 * tz, y3 * tz)

    # 1. roll/pitch spread must fit in one motor's range.
    spread = max(rp) - min(rp)
    if spread > fmax:
        k_rp = fmax / spread
        rp = [rp[0] * k_rp, rp[1] * k_rp, rp[2] * k_rp, rp[3] * k_rp]

    # 2. yaw: largest k in [0, 1] with spread(rp + k yw) <= fmax (pairwise linear bounds,
    #    over the pairs (i, j) that can have yw[i] > yw[j]; see _Mixing).
    k_yaw = 1.0
    for i, j in mixing.yaw_up if tz > 0.0 else (mixing.yaw_down if tz < 0.0 else ()):
        dy = yw[i] - yw[j]
        if dy > 0.0:
            room = fmax - (rp[i] - rp[j])
            k_yaw = min(k_yaw, max(room, 0.0) / dy)
    w0 = rp[0] + k_yaw * yw[0]
    w1 = rp[1] + k_yaw * yw[1]
    w2 = rp[2] + k_yaw * yw[2]
    w3 = rp[3] + k_yaw * yw[3]

    # 3. collective: closest total thrust keeping every motor in [0, fmax].
    lo = max(-w0 / c0, -w1 / c1, -w2 / c2, -w3 / c3)
    hi = min((fmax - w0) / c0, (fmax - w1) / c1, (fmax - w2) / c2, (fmax - w3) / c3)
    total = 0.5 * (lo + hi) if lo > hi else min(max(thrust_n, lo), hi)
    thrusts: Thrust4 = (
        min(max(w0 + total * c0, 0.0), fmax),
        min(max(w1 + total * c1, 0.0), fmax),
        min(max(w2 + total * c2, 0.0), fmax),
        min(max(w3 + total * c3, 0.0), fmax),
    )

    torque, achieved_thrust = _wrench(mixing.mixer, thrusts)
    tscale = mixing.torque_scale
    axes = (
        _differs(torque[0], tx, tscale),
        _differs(torque[1], ty, tscale),
        _differs(torque[2], tz, tscale),
    )
    thrust_cut = _differs(achieved_thrust, thrust_n, fmax)
    return MixResult(thrusts, torque, achieved_thrust, any(axes) or thrust_cut, axes, thrust_cut)


def torque_authority_nm(airframe: Airframe, thrust_n: float) -> Vec3:
    """Largest |torque| per axis reachable with the other two torques zero at this total thrust.

    With the other torques and the thrust fixed, a single-axis torque moves the motors along
    one column of the inverse mixer, so the bound is where the first motor hits 0 or its
    maximum. The smaller of the positive and negative bounds is returned (equal for these
    symmetric layouts). Zero if the thrust itself is outside ``[0, 4 motor_max_thrust_n]``.
    """
    fmax = airframe.motor_max_thrust_n
    base = motor_thrusts_from_wrench(airframe, (0.0, 0.0, 0.0), thrust_n)
    if any(b < 0.0 or b > fmax for b in base):
        return (0.0, 0.0, 0.0)
    inv = inverse_mixer_matrix(airframe)
    out = []
    for axis in range(3):
        up = math.inf
        down = math.inf
        for i in range(4):
            k = inv[i][axis]
            if k > 0.0:
                up = min(up, (fmax - base[i]) / k)
                down = min(down, base[i] / k)
            elif k < 0.0:
                up = min(up, base[i] / -k)
                down = min(down, (fmax - base[i]) / -k)
        out.append(min(up, down))
    return (out[0], out[1], out[2])


def normalised_full_scale_nm(airframe: Airframe) -> Vec3:
    """The torque a normalised roll/pitch/yaw command of 1 asks for, as ArduCopter mixes it.

    ArduCopter's ``AP_MotorsMatrix::normalise_rpy_factors`` scales each axis' motor factors
    so that the largest magnitude is 0.5, and ``output_armed_stabilizing`` adds
    ``factor_i * command`` to each motor's thrust, a fraction of its maximum. A command of
    1 therefore changes motor i's thrust by ``0.5 F_max f_i / max|f|``, with ``f_i``
    proportional to the motor's lever (roll, pitch) or spin direction (yaw), i.e. to the
    mixer row. The torque is ``sum_i row_i * 0.5 F_max row_i / max|row|``: ``2 a F_max``
    on roll and pitch of an X frame (a = l sin 45°), ``l F_max`` on a PLUS frame, and
    ``2 c F_max`` on yaw. It depends on neither the payload nor the hover thrust; whether
    the motors can deliver it at the current throttle is the mixer's business.
    """
    m = _mixing(airframe).mixer
    fmax = airframe.motor_max_thrust_n
    out = []
    for axis in range(3):
        row = m[axis]
        biggest = max(abs(v) for v in row)
        out.append(0.5 * fmax * sum(v * v for v in row) / biggest)
    return (out[0], out[1], out[2])


def _four(values: Sequence[float], what: str) -> Thrust4:
    if len(values) != 4:
        raise ValueError(f"expected 4 {what}, got {len(values)}")
    return (values[0], values[1], values[2], values[3])


def motor_outputs_from_thrusts(airframe: Airframe, thrusts: Sequence[float]) -> Thrust4:
    """Normalised motor outputs in [0, 1]: ``F / motor_max_thrust_n``, clamped.

    Assumption: output is linear in thrust (ArduCopter linearises its thrust curve with
    MOT_THST_EXPO, so the actuator command it sends is close to proportional to thrust).
    """
    k = 1.0 / airframe.motor_max_thrust_n
    f1, f2, f3, f4 = _four(thrusts, "motor thrusts")
    return (
        min(max(f1 * k, 0.0), 1.0),
        min(max(f2 * k, 0.0), 1.0),
        min(max(f3 * k, 0.0), 1.0),
        min(max(f4 * k, 0.0), 1.0),
    )


def thrusts_from_motor_outputs(airframe: Airframe, outputs: Sequence[float]) -> Thrust4:
    """Inverse of :func:`motor_outputs_from_thrusts`; outputs are clamped to [0, 1] first."""
    fmax = airframe.motor_max_thrust_n
    o1, o2, o3, o4 = _four(outputs, "motor outputs")
    return (
        min(max(o1, 0.0), 1.0) * fmax,
        min(max(o2, 0.0), 1.0) * fmax,
        min(max(o3, 0.0), 1.0) * fmax,
        min(max(o4, 0.0), 1.0) * fmax,
    )


def thrust_coefficient_n_s2(airframe: Airframe) -> float:
    """kF in ``F = kF Omega²`` (N·s²/rad²), from the maximum thrust at the maximum speed."""
    return airframe.motor_max_thrust_n / (airframe.motor_max_speed_rad_s**2)


def rotor_speed_rad_s(airframe: Airframe, thrust_n: float) -> float:
    """Rotor speed magnitude (rad/s) giving this thrust: ``sqrt(F / kF)``; 0 for F <= 0."""
    if thrust_n <= 0.0:
        return 0.0
    return math.sqrt(thrust_n / thrust_coefficient_n_s2(airframe))


SOLO = Airframe()
"""The 3DR Solo as flown in the paper (X frame)."""
