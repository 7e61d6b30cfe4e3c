"""Discrete-time stability conditions of the sliding-mode laws (pure, load-time helpers).

The paper argues stability in continuous time. A controller sampled every ``dt`` has its
own conditions; these are the ones its laws need, derived on one decoupled axis
``I σ̇ = −U + (terms that do not depend on U)`` (torque enters σ̇ negatively, decision 1).

Boundary-layer SMC (``smc-bl``), inside the layer: ``U = K σ / φ``, so over one sample
``σ_{k+1} = σ_k − dt K σ_k / (φ I) = (1 − r) σ_k`` with ``r = K dt / (φ I)``. The loop
converges iff ``|1 − r| < 1``, i.e. ``0 < r < 2``; ``r > 1`` overshoots the layer every
sample (it rings), ``r >= 2`` limit-cycles at the layer's edge. The smallest stable layer
is ``φ > K dt / (2 I)``.

Time-delay estimation (``aqcsm-tde``): the law solves ``U = α Φ(F̂ − b̄ U, σ)`` with
``F̂ = σ̇_{k−1} + b̄ U_{k−1}``, so the unknown drift is estimated with the *nominal* input
gain ``b̄`` while the plant's true gain is ``I_true⁻¹``. The estimation error then obeys
``δ_{k+1} = (1 − I_true⁻¹ b̄⁻¹) δ_k`` per mode: with the matrix ``E = I_true⁻¹ B̄⁻¹``
(``B̄ = diag(b̄)``), the error shrinks iff every eigenvalue of ``E`` lies in (0, 2).
With ``b̄ = s / I_nominal`` the eigenvalues are those of ``I_true⁻¹ I_nominal / s``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from mavctl.frames import Vec3

SMC_BL_LIMIT = 2.0
"""K dt / (φ I) must stay below this (one-sample contraction of σ inside the layer)."""
TDE_EIGEN_RANGE = (0.0, 2.0)
"""Open interval the eigenvalues of I_true⁻¹ B̄⁻¹ must lie in."""


def smc_bl_ratio(gain_nm: float, boundary_rad_s: float, inertia_kgm2: float, dt_s: float) -> float:
    """r = K dt / (φ I): the one-sample loop gain of ``smc-bl`` inside its layer."""
    return gain_nm * dt_s / (boundary_rad_s * inertia_kgm2)


def smc_bl_min_boundary(gain_nm: float, inertia_kgm2: float, dt_s: float) -> float:
    """The layer φ at which r = 2 (every stable layer is wider)."""
    return gain_nm * dt_s / (SMC_BL_LIMIT * inertia_kgm2)


def smc_bl_ratios(gain_nm: Vec3, boundary_rad_s: Vec3, inertia_kgm2: Vec3, dt_s: float) -> Vec3:
    """r per axis (roll, pitch, yaw)."""
    r = [smc_bl_ratio(gain_nm[i], boundary_rad_s[i], inertia_kgm2[i], dt_s) for i in range(3)]
    return (r[0], r[1], r[2])


def tde_eigenvalues(
    inertia_true_kgm2: Sequence[Sequence[float]] | npt.NDArray[np.float64],
    inertia_nominal_kgm2: Vec3,
    b_bar_scale: Vec3 = (1.0, 1.0, 1.0),
) -> Vec3:
    """Eigenvalues (real parts, ascending) of ``I_true⁻¹ B̄⁻¹`` with ``b̄_i = s_i / I_nom,i``."""
    true = np.asarray(inertia_true_kgm2, dtype=float)
    b_bar_inv = np.diag([inertia_nominal_kgm2[i] / b_bar_scale[i] for i in range(3)])
    eig = np.sort(np.real(np.linalg.eigvals(np.linalg.inv(true) @ b_bar_inv)))
    return (float(eig[0]), float(eig[1]), float(eig[2]))


def tde_stable(eigenvalues: Sequence[float]) -> bool:
    lo, hi = TDE_EIGEN_RANGE
    return all(lo < v < hi for v in eigenvalues)


def within(value: float, limit: float) -> bool:
    return 0.0 < value < limit
