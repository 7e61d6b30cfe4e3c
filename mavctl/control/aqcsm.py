"""Adaptive second-order quasi-continuous sliding-mode attitude controller (AQCSM).

The law of the paper (Hoang et al. 2017, Eq. 16 and 18), per axis i:

    e = Θd − Θ,   σ = ė + λ e
    U = −α (σ̇ + β|σ|^½ sign σ) / (|σ̇| + β|σ|^½)                       (Eq. 16)
    α̇ = ω̄ |σ| sign(|σ| − ε)   if α > αm,   else  α̇ = η                 (Eq. 18)

does not run as printed (see docs/decisions.md). The decisions taken here:

1. Sign: with e = Θd − Θ the torque enters σ̇ with a negative sign, so the law is applied
   as U = +α Φ(σ̇, σ) with Φ = (σ̇ + β|σ|^½ sgn σ)/(|σ̇| + β|σ|^½).
2. Relative degree: σ has relative degree one in U, so σ̇ depends on the U being computed.
   Two ways out are implemented and selectable by name:
   - ``integral`` (the default, registry name ``aqcsm``): the 2-sliding law drives the
     control *derivative*, U̇ = α Φ(σ̇, σ), U = ∫U̇ dt. U is continuous; σ̇ is the finite
     difference of σ between samples, which is smooth because U is.
   - ``tde`` (``aqcsm-tde``): the algebraic loop U = α Φ(σ̇(U), σ) is solved exactly each
     sample with σ̇(U) = F̂ − b U, where F̂ is a one-sample time-delay estimate of the drift,
     F̂ = (σ_k − σ_{k−1})/dt + b U_{k−1}, and b = 1/I_ii of the nominal inertia. The map
     U ↦ α Φ(F̂ − bU, σ) is non-increasing, so the solution is unique.
   - ``direct`` (``aqcsm-direct``) evaluates Eq. 16 with a finite-difference σ̇, as printed
     (only the sign fixed). It is kept to show why it fails: U switches between ±α.
3. 0/0 at σ = σ̇ = 0: Φ is defined as 0 there.
4. β, the hidden unit coefficient of |σ|^½ (units (rad/s)^½ / s), is the option ``beta``.
5. Adaptation: α is integrated with a forward-Euler step at the measured sample interval
   and then clamped to [αm, αmax], so it can never change sign; ``epsilon`` is an option.
8. Reference steps: derivative on measurement, ė = −Θ̇ (the reference is treated as
   piecewise constant, so a step produces no impulse).
9. Kinematics: Θ̇ = H⁻¹ ω by default (``kinematics = "full"``); ``"small-angle"`` uses
   the paper's ω ≈ Θ̇.
10. Gaps between samples: one Euler step of U and α spans the sample interval, at most
   ``max_step_periods`` control periods (default 2). The new command acts for the coming
   period; integrating a rate found at the end of a 12 ms gap over all of it kicked the
   torque by α × 12 ms. Lockstep (every interval one period) is unaffected.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mavctl.control.base import (
    AxisDiagnostics,
    Command,
    ControllerContext,
    Diagnostics,
    Measurement,
    Reference,
)
from mavctl.frames import Vec3, euler_rates_from_body_rates, wrap_pi

VARIANTS = ("integral", "tde", "direct")
KINEMATICS = ("full", "small-angle")


@dataclass(frozen=True, slots=True)
class AqcsmParams:
    """Design parameters; defaults are the paper's Table 2 unless stated."""

    lambda_: Vec3 = (4.68, 4.68, 3.84)  # Λ (1/s), Table 2
    epsilon: Vec3 = (0.02, 0.02, 0.02)  # ε (rad/s); Table 2 says 0.7 (decision 5)
    alpha0: Vec3 = (1.24, 1.24, 1.24)  # α(0), Table 2 (N·m, or N·m/s for ``integral``)
    omega_bar: Vec3 = (200.0, 200.0, 200.0)  # ω̄, Table 2
    alpha_min: Vec3 = (0.01, 0.02, 0.03)  # αm, Table 2
    eta: Vec3 = (0.01, 0.01, 0.01)  # η, Table 2
    alpha_max: Vec3 = (10.0, 10.0, 10.0)  # upper bound on α (not in the paper; decision 5)
    beta: Vec3 = (4.0, 4.0, 4.0)  # unit coefficient of |σ|^½ (decision 4); the paper's is 1
    variant: str = "integral"
    kinematics: str = "full"
    adapt: bool = True  # False freezes α at α0 (a plain QCSM)
    # Euler steps of U (``integral``) and α span at most this many control periods
    # (decision 10): a longer gap between samples is not integrated in one step
    max_step_periods: float = 2.0
    # ``tde`` only: the nominal input gain b̄_i = b_bar_scale / I_ii. The time-delay
    # estimate converges iff the eigenvalues of I_true⁻¹ I_nominal / b_bar_scale lie in
    # (0, 2) (mavctl.control.stability); 2 keeps the paper's ΔI inside (0.25, 0.80, 1.43),
    # 1 does not (0.49, 1.59, 2.85). Decision 2.
    b_bar_scale: Vec3 = (2.0, 2.0, 2.0)

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"aqcsm variant must be one of {VARIANTS}, not {self.variant!r}")
        if self.kinematics not in KINEMATICS:
            raise ValueError(f"kinematics must be one of {KINEMATICS}, not {self.kinematics!r}")
        for name in ("lambda_", "omega_bar", "alpha_min", "beta", "alpha_max", "b_bar_scale"):
            if any(not (v > 0.0 and math.isfinite(v)) for v in getattr(self, name)):
                raise ValueError(f"aqcsm {name} must be positive and finite")
        if not (self.max_step_periods >= 1.0):  # NaN fails too; inf turns the bound off
            raise ValueError("aqcsm max_step_periods must be at least 1")
        for lo, a0, hi in zip(self.alpha_min, self.alpha0, self.alpha_max, strict=True):
            if not lo <= a0 <= hi:
                raise ValueError("aqcsm needs alpha_min <= alpha0 <= alpha_max on every axis")


def qc_ratio(sigma_dot: float, sigma: float, beta: float) -> float:
    """Φ = (σ̇ + β|σ|^½ sgn σ)/(|σ̇| + β|σ|^½) in [-1, 1]; 0 at the origin (decision 3)."""
    root = beta * math.sqrt(abs(sigma))
    den = abs(sigma_dot) + root
    if den == 0.0:
        return 0.0
    return (sigma_dot + math.copysign(root, sigma)) / den


def solve_tde(f_hat: float, b: float, alpha: float, sigma: float, beta: float) -> float:
    """The unique U with U = α Φ(F̂ − bU, σ) (decision 2, ``tde``).

    With y = F̂ − bU the equation is (F̂ − y)(|y| + a) = bα (y + g), g = β|σ|^½ sgn σ,
    a = |g|: one quadratic for y ≥ 0 and one for y < 0. Roots are checked against the law
    itself (multiplying by the denominator adds a spurious y = 0 when σ = 0). When no root
    exists the solution sits on the discontinuity σ = σ̇ = 0 (Filippov): y = 0, i.e.
    U = F̂/b, which is within [−α, α] there.
    """
    g = math.copysign(beta * math.sqrt(abs(sigma)), sigma)
    a = abs(g)
    k = b * alpha
    tol = 1e-9 * max(1.0, alpha)
    c = f_hat * a - k * g
    candidates: list[float] = []
    p = f_hat - a - k  # y >= 0:  y² − (F − a − k) y − (F a − k g) = 0
    disc = p * p + 4.0 * c
    if disc >= 0.0:
        r = math.sqrt(disc)
        candidates += [y for y in (0.5 * (p + r), 0.5 * (p - r)) if y >= 0.0]
    p = f_hat + a + k  # y < 0:  y² − (F + a + k) y + (F a − k g) = 0
    disc = p * p - 4.0 * c
    if disc >= 0.0:
        r = math.sqrt(disc)
        candidates += [y for y in (0.5 * (p - r), 0.5 * (p + r)) if y < 0.0]
    for y in candidates:
        u = (f_hat - y) / b
        if abs(u - alpha * qc_ratio(y, sigma, beta)) <= tol:
            return u
    u = f_hat / b
    return alpha if u > alpha else (-alpha if u < -alpha else u)


_AxisConstants = tuple[float, float, float, float, float, float, float, float]


def _axis_constants(prm: AqcsmParams, limit: Vec3) -> tuple[_AxisConstants, ...]:
    """Per axis: λ, β, torque limit, αm, αmax, ω̄, ε, η (looked up once, not per update)."""
    return tuple(
        (
            prm.lambda_[i],
            prm.beta[i],
            limit[i],
            prm.alpha_min[i],
            prm.alpha_max[i],
            prm.omega_bar[i],
            prm.epsilon[i],
            prm.eta[i],
        )
        for i in range(3)
    )


class AqcsmController:
    """Three decoupled AQCSM axes (roll, pitch, yaw) behind the Controller protocol."""

    def __init__(self, context: ControllerContext, params: AqcsmParams | None = None) -> None:
        self.params = params if params is not None else AqcsmParams()
        self.context = context
        self.name = {"integral": "aqcsm", "tde": "aqcsm-tde", "direct": "aqcsm-direct"}[
            self.params.variant
        ]
        # only the integral variant's torque is continuous in time (latency compensation)
        self.smooth_torque = self.params.variant == "integral"
        self._b = tuple(
            s / i for s, i in zip(self.params.b_bar_scale, context.inertia_kgm2, strict=True)
        )
        self._limit = context.torque_limit_nm
        self._axes = _axis_constants(self.params, self._limit)
        self._axes_of = self.params  # the params _axes was made from
        self._max_step_s = self.params.max_step_periods / context.control_rate_hz
        self.reset()

    def reset(self) -> None:
        self._alpha = list(self.params.alpha0)
        self._u = [0.0, 0.0, 0.0]
        self._sigma_prev: list[float] | None = None
        self._t_prev: float | None = None
        self._ref_prev: tuple[float, float, float] | None = None
        self._e = [0.0, 0.0, 0.0]
        self._sigma = [0.0, 0.0, 0.0]
        self._sigma_dot = [0.0, 0.0, 0.0]
        self._sat = [False, False, False]

    def resume(self) -> None:
        """Telemetry back after a gap: keep the control U and the adaptive gains α;
        restart the σ̇ finite-difference history, so the first sample after the gap
        neither integrates U̇ over the whole gap (``integral``: U would jump by gap × α)
        nor adapts α over it. The first torque after the gap is the held U
        (``integral``)."""
        self._sigma_prev = None
        self._t_prev = None

    def update(self, now_s: float, measurement: Measurement, reference: Reference) -> Command:
        prm = self.params
        m = measurement
        if prm.kinematics == "full":
            dtheta = euler_rates_from_body_rates(m.roll_rad, m.pitch_rad, m.rate_frd_rad_s)
        else:
            dtheta = m.rate_frd_rad_s
        e = (
            reference.roll_rad - m.roll_rad,
            reference.pitch_rad - m.pitch_rad,
            wrap_pi(reference.yaw_rad - m.yaw_rad),
        )
        dt = 0.0 if self._t_prev is None else now_s - self._t_prev
        first = self._sigma_prev is None or dt <= 0.0
        variant = prm.variant
        sigma_prev = self._sigma_prev
        sigmas = [0.0, 0.0, 0.0]
        ref_rate = reference.rate_rad_s
        if self._axes_of is not prm:
            self._axes, self._axes_of = _axis_constants(prm, self._limit), prm
            self._max_step_s = prm.max_step_periods / self.context.control_rate_hz
        # the integration step: the sample interval, at most max_step_periods periods
        h = dt if dt <= self._max_step_s else self._max_step_s
        # tde and direct use σ̇ itself, not only its sign: a reference step would put
        # λ·Δ/dt into the finite difference (a one-sample kick of U = ±α). Their σ̇ leaves
        # out the reference's jump beyond its own rate, so across a step it is the
        # measurement's σ̇ (the integral variant sees the step only through the bounded Φ).
        ref_now = (reference.roll_rad, reference.pitch_rad, reference.yaw_rad)
        ref_prev = self._ref_prev
        self._ref_prev = ref_now
        unkick = variant != "integral" and ref_prev is not None and not first
        for i, (lam, beta, limit, alpha_lo, alpha_hi, omega_bar, epsilon, eta) in enumerate(
            self._axes
        ):
            # ė = Θ̇d − Θ̇ with Θ̇d the reference's own rate (0 for steps: derivative on
            # measurement, no impulse at a step)
            sigma = ref_rate[i] - dtheta[i] + lam * e[i]
            sigmas[i] = sigma
            sigma_dot = 0.0 if first or sigma_prev is None else (sigma - sigma_prev[i]) / dt
            if unkick and ref_prev is not None:
                jump = ref_now[i] - ref_prev[i]
                if i == 2:
                    jump = wrap_pi(jump)
                jump -= ref_rate[i] * dt  # a trajectory's own motion stays in σ̇
                sigma_dot -= lam * jump / dt
            alpha = self._alpha[i]
            if variant == "integral":
                u = self._u[i]
                if not first:
                    u += h * alpha * qc_ratio(sigma_dot, sigma, beta)
            elif variant == "tde":
                b = self._b[i]
                if first:
                    u = alpha * qc_ratio(0.0, sigma, beta)
                else:
                    f_hat = sigma_dot + b * self._u[i]
                    u = solve_tde(f_hat, b, alpha, sigma, beta)
            else:  # direct
                u = alpha * qc_ratio(sigma_dot, sigma, beta)
            if u > limit:
                u, sat = limit, True
            elif u < -limit:
                u, sat = -limit, True
            else:
                sat = False
            self._u[i] = u
            self._sat[i] = sat
            self._e[i] = e[i]
            self._sigma[i] = sigma
            self._sigma_dot[i] = sigma_dot
            # Adaptation (Eq. 18), Euler step at the measured interval, then clamped.
            if prm.adapt and not first:
                abs_s = abs(sigma)
                if alpha > alpha_lo:
                    rate = omega_bar * abs_s * (1.0 if abs_s > epsilon else -1.0)
                else:
                    rate = eta
                alpha += h * rate
                self._alpha[i] = (
                    alpha_lo if alpha < alpha_lo else (alpha_hi if alpha > alpha_hi else alpha)
                )
        self._sigma_prev = sigmas
        self._t_prev = now_s
        return Command((self._u[0], self._u[1], self._u[2]))

    @property
    def b_bar(self) -> Vec3:
        """The control gain b̄ per axis (b_bar_scale / inertia), read-only."""
        b = self._b
        return (b[0], b[1], b[2])

    @property
    def alpha(self) -> Vec3:
        return (self._alpha[0], self._alpha[1], self._alpha[2])

    def trace_row(self) -> tuple[Vec3, Vec3, Vec3, tuple[bool, bool, bool]]:
        """(σ, σ̇, α, saturated) per axis after the latest update: ``diagnostics`` in columns."""
        s, sd, a, sat = self._sigma, self._sigma_dot, self._alpha, self._sat
        return (
            (s[0], s[1], s[2]),
            (sd[0], sd[1], sd[2]),
            (a[0], a[1], a[2]),
            (sat[0], sat[1], sat[2]),
        )

    @property
    def diagnostics(self) -> Diagnostics:
        axes = [
            AxisDiagnostics(
                self._e[i],
                self._sigma[i],
                self._sigma_dot[i],
                self._alpha[i],
                self._u[i],
                self._sat[i],
            )
            for i in range(3)
        ]
        return Diagnostics(axes[0], axes[1], axes[2])
