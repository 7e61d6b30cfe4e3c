"""Attitude and gyro measurements of the plant state.

Noise-free and exact when every noise term is zero (the paper's scenarios). Otherwise
Gaussian, drawn from a ``random.Random`` that is passed in or made from ``seed``: the same
seed gives the same measurement sequence.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

from mavctl.frames import Quat, Vec3, euler_zyx_from_quat, quat_multiply, quat_normalize
from sitl_plant.dynamics import PlantState


@dataclass(frozen=True, slots=True)
class SensorParams:
    """Measurement noise. All zero by default (the paper assumes perfect measurement, A.2)."""

    # rad, standard deviation of the attitude error, per body axis (applied as a small
    # rotation of the true attitude, so quaternion and Euler angles stay consistent).
    attitude_noise_rad: float = 0.0
    # rad/s, standard deviation of white gyro noise, per axis.
    gyro_noise_rad_s: float = 0.0
    # rad/s, constant gyro bias (FRD).
    gyro_bias_rad_s: Vec3 = (0.0, 0.0, 0.0)
    # Seed of the generator made when none is passed to SensorModel.
    seed: int = 0

    def __post_init__(self) -> None:
        for name, v in (
            ("attitude_noise_rad", self.attitude_noise_rad),
            ("gyro_noise_rad_s", self.gyro_noise_rad_s),
        ):
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"SensorParams.{name} must be finite and >= 0, got {v!r}")
        b = self.gyro_bias_rad_s
        if len(b) != 3 or not all(math.isfinite(v) for v in b):
            raise ValueError(f"SensorParams.gyro_bias_rad_s must be three finite values, got {b!r}")

    @property
    def is_ideal(self) -> bool:
        """True when measurements equal the true state exactly."""
        return (
            self.attitude_noise_rad == 0.0
            and self.gyro_noise_rad_s == 0.0
            and self.gyro_bias_rad_s == (0.0, 0.0, 0.0)
        )


@dataclass(slots=True, init=False)
class SensorReading:
    """One measurement: ZYX Euler angles, body rates and the attitude quaternion."""

    roll_rad: float
    pitch_rad: float
    yaw_rad: float  # in [-pi, pi]
    rate_frd_rad_s: Vec3
    q_frd2ned: Quat

    def __init__(
        self,
        roll_rad: float,
        pitch_rad: float,
        yaw_rad: float,
        rate_frd_rad_s: Vec3,
        q_frd2ned: Quat,
    ) -> None:
        self.roll_rad = roll_rad
        self.pitch_rad = pitch_rad
        self.yaw_rad = yaw_rad
        self.rate_frd_rad_s = rate_frd_rad_s
        self.q_frd2ned = q_frd2ned


class SensorModel:
    """Turns plant states into readings. Holds only its random generator."""

    def __init__(self, params: SensorParams, rng: random.Random | None = None) -> None:
        self._params = params
        self._rng = rng if rng is not None else random.Random(params.seed)
        # The tests measure() makes, decided once (SensorParams is frozen).
        self._attitude_noise = params.attitude_noise_rad > 0.0
        self._gyro_bias = params.gyro_bias_rad_s != (0.0, 0.0, 0.0)
        self._gyro_noise = params.gyro_noise_rad_s > 0.0
        self._exact = not (self._attitude_noise or self._gyro_bias or self._gyro_noise)

    @property
    def params(self) -> SensorParams:
        return self._params

    def measure(self, state: PlantState) -> SensorReading:
        """Measure ``state``; draws random numbers only for non-zero noise terms."""
        if self._exact:  # the true state, as the branches below give it with no noise
            q = (state[0], state[1], state[2], state[3])  # = state.quat
            roll, pitch, yaw = euler_zyx_from_quat(q)
            return SensorReading(roll, pitch, yaw, (state[4], state[5], state[6]), q)
        sp = self._params
        q = (state[0], state[1], state[2], state[3])  # = state.quat
        if self._attitude_noise:
            s = sp.attitude_noise_rad
            g = self._rng.gauss
            ex, ey, ez = g(0.0, s), g(0.0, s), g(0.0, s)
            angle = math.sqrt(ex * ex + ey * ey + ez * ez)
            if angle > 0.0:
                k = math.sin(0.5 * angle) / angle
                q = quat_normalize(
                    quat_multiply(q, (math.cos(0.5 * angle), ex * k, ey * k, ez * k))
                )
        p, qq, r = state.rate_frd_rad_s
        bx, by, bz = sp.gyro_bias_rad_s
        rate: Vec3 = (p + bx, qq + by, r + bz) if self._gyro_bias else (p, qq, r)
        if self._gyro_noise:
            s = sp.gyro_noise_rad_s
            g = self._rng.gauss
            rate = (rate[0] + g(0.0, s), rate[1] + g(0.0, s), rate[2] + g(0.0, s))
        roll, pitch, yaw = euler_zyx_from_quat(q)
        return SensorReading(roll, pitch, yaw, rate, q)
