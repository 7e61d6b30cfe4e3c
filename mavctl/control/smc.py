"""First-order sliding-mode attitude controller on the same surface as AQCSM.

    e = Θd − Θ,  σ = ė + λ e  (ė = −Θ̇: derivative on measurement)
    U = K sign(σ)                  (variant ``sign``, registry name ``smc``)
    U = K sat(σ / φ)               (variant ``boundary``, registry name ``smc-bl``)

The sign is the one that drives σ to zero for e = Θd − Θ (torque enters σ̇ negatively).
The sign variant is the chattering reference the paper's comparison is made against.
"""

from __future__ import annotations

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

NAN = float("nan")


@dataclass(frozen=True, slots=True)
class SmcParams:
    lambda_: Vec3 = (4.68, 4.68, 3.84)  # same surface as AQCSM (paper Table 2)
    gain_nm: Vec3 = (1.24, 1.24, 1.24)  # K; the paper's α0 so both start with equal authority
    # φ (rad/s), boundary variant only. K dt / (φ I) must stay below 2 (stability.py): at
    # 1 kHz φ = 0.05 gives 2.80 on roll (a limit cycle), φ = 0.15 gives 0.93 / 0.53 / 0.36.
    boundary_layer: Vec3 = (0.15, 0.15, 0.15)
    variant: str = "sign"

    def __post_init__(self) -> None:
        if self.variant not in ("sign", "boundary"):
            raise ValueError(f"smc variant must be 'sign' or 'boundary', not {self.variant!r}")
        if any(k <= 0.0 for k in self.gain_nm) or any(p <= 0.0 for p in self.boundary_layer):
            raise ValueError("smc gains and boundary layer must be positive")


class SmcController:
    def __init__(self, context: ControllerContext, params: SmcParams | None = None) -> None:
        self.params = params if params is not None else SmcParams()
        self.name = "smc" if self.params.variant == "sign" else "smc-bl"
        # a switching law: its torque jumps from sample to sample, so the bridge's latency
        # compensation (which assumes each command lands after the mean delay) hurts it
        self.smooth_torque = False
        self._limit = context.torque_limit_nm
        self.reset()

    def reset(self) -> None:
        self._e = [0.0, 0.0, 0.0]
        self._sigma = [0.0, 0.0, 0.0]
        self._u = [0.0, 0.0, 0.0]
        self._sat = [False, False, False]

    def resume(self) -> None:
        """Telemetry back after a gap: a switching law keeps nothing worth keeping, so a
        fresh start (no torque kick)."""
        self.reset()

    def update(self, now_s: float, measurement: Measurement, reference: Reference) -> Command:
        m = measurement
        prm = self.params
        dtheta = euler_rates_from_body_rates(m.roll_rad, m.pitch_rad, m.rate_frd_rad_s)
        e = (
            reference.roll_rad - m.roll_rad,
            reference.pitch_rad - m.pitch_rad,
            wrap_pi(reference.yaw_rad - m.yaw_rad),
        )
        boundary = prm.variant == "boundary"
        for i in range(3):
            sigma = reference.rate_rad_s[i] - dtheta[i] + prm.lambda_[i] * e[i]
            if boundary:
                s = sigma / prm.boundary_layer[i]
                s = 1.0 if s > 1.0 else (-1.0 if s < -1.0 else s)
            else:
                s = 1.0 if sigma > 0.0 else (-1.0 if sigma < 0.0 else 0.0)
            u = prm.gain_nm[i] * s
            limit = self._limit[i]
            sat = abs(u) > limit
            if sat:
                u = limit if u > 0 else -limit
            self._e[i], self._sigma[i], self._u[i], self._sat[i] = e[i], sigma, u, sat
        return Command((self._u[0], self._u[1], self._u[2]))

    @property
    def torque_limit_nm(self) -> Vec3:
        """The torque limit per axis the law clamps to, read-only."""
        return self._limit

    def trace_row(self) -> tuple[Vec3, Vec3, Vec3, tuple[bool, bool, bool]]:
        """(σ, σ̇, α, saturated) per axis after the latest update: ``diagnostics`` in columns."""
        s, sat = self._sigma, self._sat
        return (s[0], s[1], s[2]), (NAN, NAN, NAN), (NAN, NAN, NAN), (sat[0], sat[1], sat[2])

    @property
    def diagnostics(self) -> Diagnostics:
        axes = [
            AxisDiagnostics(self._e[i], self._sigma[i], NAN, NAN, self._u[i], self._sat[i])
            for i in range(3)
        ]
        return Diagnostics(axes[0], axes[1], axes[2])
