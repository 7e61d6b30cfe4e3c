"""Plant parameters: the airframe plus the perturbations and model switches of a scenario.

Checked once at construction; the inertia inverse is computed there and cached so the
derivative never inverts a matrix.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mavctl.airframe import (
    SOLO,
    Airframe,
    Inertia3x3,
    MixerMatrix,
    Thrust4,
    check_inertia_tensor,
    mixer_matrix,
    motor_spin_directions,
    principal_moments_kgm2,
)
from mavctl.frames import Vec3

ZERO_3X3: Inertia3x3 = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
MIN_PHYSICS_RATE_HZ = 1000.0

# The paper's Sec. 4.3 inertia perturbation, kg·m², exactly as printed (zero diagonal).
PAPER_INERTIA_DELTA_KGM2: Inertia3x3 = (
    (0.0, 0.0044, -0.0077),
    (0.0044, 0.0, 0.0115),
    (-0.0077, 0.0115, 0.0),
)


def inertia_delta_from_paper(sign: int) -> Inertia3x3:
    """``sign * Delta I`` of the paper (Sec. 4.3).

    ``sign = +1`` is ``I0 + Delta I`` taken literally, which is not positive definite for the
    Solo (PlantParams rejects it). ``sign = -1`` reads the printed entries as products of
    inertia (``I_xy = 0.0044`` etc.), which enter the tensor negated: ``I0 - Delta I`` is
    positive definite and is what the parametric-variation scenario uses. See docs/plant.md.
    """
    if sign not in (1, -1):
        raise ValueError(f"sign must be +1 or -1, got {sign!r}")
    s = float(sign)
    d = PAPER_INERTIA_DELTA_KGM2
    return (
        (s * d[0][0], s * d[0][1], s * d[0][2]),
        (s * d[1][0], s * d[1][1], s * d[1][2]),
        (s * d[2][0], s * d[2][1], s * d[2][2]),
    )


def _add3x3(a: Inertia3x3, b: Inertia3x3) -> Inertia3x3:
    return (
        (a[0][0] + b[0][0], a[0][1] + b[0][1], a[0][2] + b[0][2]),
        (a[1][0] + b[1][0], a[1][1] + b[1][1], a[1][2] + b[1][2]),
        (a[2][0] + b[2][0], a[2][1] + b[2][1], a[2][2] + b[2][2]),
    )


def _as_3x3(m: np.ndarray) -> Inertia3x3:
    return (
        (float(m[0, 0]), float(m[0, 1]), float(m[0, 2])),
        (float(m[1, 0]), float(m[1, 1]), float(m[1, 2])),
        (float(m[2, 0]), float(m[2, 1]), float(m[2, 2])),
    )


@dataclass(frozen=True, slots=True)
class PlantParams:
    """Everything the derivative needs. Frozen; validated at construction."""

    # The vehicle: geometry, inertia, motor limits. Default: the 3DR Solo (paper Table 1).
    airframe: Airframe = SOLO
    # kg, point mass at the centre of mass. Paper Sec. 4.3 uses 0.8 kg (the Solo's maximum
    # payload). Changes the hover thrust (motor mode), not the inertia (assumption: a point
    # mass at the centre of mass has no moment of inertia about it).
    payload_kg: float = 0.0
    # kg·m², added to the airframe inertia; the sum must be symmetric positive definite.
    # Paper Sec. 4.3: use inertia_delta_from_paper(-1) (see its docstring).
    inertia_delta_kgm2: Inertia3x3 = ZERO_3X3
    # Body gyroscopic torque -omega x (I omega) (paper Eq. 5, tau_b). On: it is rigid-body physics.
    body_gyroscopic: bool = True
    # Propeller gyroscopic torque (Ir Omega_r q, -Ir Omega_r p, 0) (paper tau_p), motor mode
    # only. Off by default: the paper treats it as part of the disturbance d.
    propeller_gyroscopic: bool = False
    # Aerodynamic friction torque -k omega|omega| (paper tau_a = k_a omega², made odd so that
    # it always opposes the rotation). Off by default: the paper folds it into d.
    aero_friction: bool = False
    # N·m·s² per axis, k in tau_a. Assumption: not given anywhere; chosen so that drag is
    # small (at 3 rad/s: 2.7e-3 N·m roll/pitch, < 0.2 % of the 1.5 N·m roll authority).
    aero_friction_nm_s2: Vec3 = (3e-4, 3e-4, 5e-4)
    # First-order lag on motor thrust (time constant airframe.motor_time_constant_s).
    # When off, motor thrust equals the (clamped) command instantly.
    motor_lag: bool = True
    # Hz, RK4 step rate. Assumption: 1 kHz (>= 2.5x ArduCopter's 400 Hz loop and 30x the
    # 30 ms motor time constant's bandwidth); values below 1 kHz are rejected.
    physics_rate_hz: float = 1000.0
    # Derived at construction (not arguments).
    _inertia: Inertia3x3 = field(init=False, repr=False, compare=False)
    _inertia_inv: Inertia3x3 = field(init=False, repr=False, compare=False)
    _mixer: MixerMatrix = field(init=False, repr=False, compare=False)
    _spin: Thrust4 = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.airframe, Airframe):
            raise ValueError(f"airframe must be an Airframe, got {type(self.airframe).__name__}")
        if not (math.isfinite(self.payload_kg) and self.payload_kg >= 0.0):
            raise ValueError(f"payload_kg must be >= 0, got {self.payload_kg!r}")
        if not (math.isfinite(self.physics_rate_hz) and self.physics_rate_hz > 0.0):
            raise ValueError(f"physics_rate_hz must be positive, got {self.physics_rate_hz!r}")
        if self.physics_rate_hz < MIN_PHYSICS_RATE_HZ:
            raise ValueError(
                f"physics_rate_hz must be at least {MIN_PHYSICS_RATE_HZ:g} Hz, "
                f"got {self.physics_rate_hz!r}"
            )
        k = self.aero_friction_nm_s2
        if len(k) != 3 or not all(math.isfinite(v) and v >= 0.0 for v in k):
            raise ValueError(f"aero_friction_nm_s2 must be three values >= 0, got {k!r}")
        weight_n = self.total_mass_kg * self.airframe.gravity_m_s2
        max_total_n = 4.0 * self.airframe.motor_max_thrust_n
        if weight_n >= max_total_n:
            raise ValueError(
                f"weight {weight_n:.3f} N (with payload) is not below the motors' maximum "
                f"total thrust {max_total_n:.3f} N: the vehicle cannot hover"
            )
        inertia = _add3x3(self.airframe.inertia_kgm2, self.inertia_delta_kgm2)
        check_inertia_tensor(inertia, "airframe inertia + inertia_delta_kgm2")
        inverse = _as_3x3(np.linalg.inv(np.array(inertia, dtype=float)))
        object.__setattr__(self, "_inertia", inertia)
        object.__setattr__(self, "_inertia_inv", inverse)
        object.__setattr__(self, "_mixer", mixer_matrix(self.airframe))
        object.__setattr__(self, "_spin", motor_spin_directions(self.airframe))

    def inertia_kgm2(self) -> Inertia3x3:
        """Total inertia tensor (airframe + delta), kg·m², FRD, about the centre of mass."""
        return self._inertia

    def inertia_inverse(self) -> Inertia3x3:
        """Inverse of :meth:`inertia_kgm2`, 1/(kg·m²); computed once at construction."""
        return self._inertia_inv

    def mixer(self) -> MixerMatrix:
        """``mixer_matrix(self.airframe)``, computed once at construction."""
        return self._mixer

    def spin_directions(self) -> Thrust4:
        """``motor_spin_directions(self.airframe)``, computed once at construction."""
        return self._spin

    def principal_moments_kgm2(self) -> Vec3:
        """Eigenvalues of the total inertia, ascending (numpy; not for the hot path)."""
        return principal_moments_kgm2(self._inertia)

    def satisfies_triangle_inequality(self) -> bool:
        """Whether the principal moments could belong to a real mass distribution.

        For any rigid body each principal moment is at most the sum of the other two. Positive
        definiteness (which is enforced) is necessary but weaker; this is reported, not enforced.
        """
        a, b, c = self.principal_moments_kgm2()
        return c <= a + b + 1e-12 * c

    @property
    def total_mass_kg(self) -> float:
        """Airframe plus payload, kg."""
        return self.airframe.mass_kg + self.payload_kg

    @property
    def step_s(self) -> float:
        """Largest RK4 step, s (1 / physics_rate_hz)."""
        return 1.0 / self.physics_rate_hz
