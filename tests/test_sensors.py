"""Sensor model: exact when noise-free, reproducible when seeded."""

from __future__ import annotations

import math
import random
import statistics

import pytest

from mavctl.frames import (
    euler_zyx_from_quat,
    quat_conjugate,
    quat_multiply,
    quat_to_rotation_vector,
)
from sitl_plant.dynamics import initial_state
from sitl_plant.sensors import SensorModel, SensorParams

STATE = initial_state(0.2, -0.3, 3.0, (0.1, -0.2, 0.3))


def test_noise_free_is_exact() -> None:
    params = SensorParams()
    assert params.is_ideal
    reading = SensorModel(params).measure(STATE)
    assert reading.q_frd2ned == STATE.quat
    assert reading.rate_frd_rad_s == STATE.rate_frd_rad_s
    assert (reading.roll_rad, reading.pitch_rad, reading.yaw_rad) == STATE.euler_zyx_rad
    assert reading.yaw_rad == pytest.approx(3.0, abs=1e-12)


def test_noise_free_draws_no_random_numbers() -> None:
    rng = random.Random(5)
    before = rng.getstate()
    SensorModel(SensorParams(), rng).measure(STATE)
    assert rng.getstate() == before


def test_bias_only_is_deterministic_and_exact() -> None:
    reading = SensorModel(SensorParams(gyro_bias_rad_s=(0.01, -0.02, 0.03))).measure(STATE)
    assert reading.rate_frd_rad_s == pytest.approx((0.11, -0.22, 0.33), abs=1e-15)
    assert reading.q_frd2ned == STATE.quat


def test_seeded_noise_is_reproducible() -> None:
    params = SensorParams(attitude_noise_rad=0.01, gyro_noise_rad_s=0.02, seed=42)
    a = SensorModel(params)
    b = SensorModel(params)
    c = SensorModel(SensorParams(attitude_noise_rad=0.01, gyro_noise_rad_s=0.02, seed=43))
    ra = [a.measure(STATE) for _ in range(5)]
    rb = [b.measure(STATE) for _ in range(5)]
    rc = [c.measure(STATE) for _ in range(5)]
    assert ra == rb
    assert ra != rc
    # A passed-in generator takes precedence over the seed.
    d = SensorModel(params, random.Random(42))
    assert [d.measure(STATE) for _ in range(5)] == ra


def test_noise_statistics_and_consistency() -> None:
    sigma_att, sigma_gyro = 0.01, 0.05
    model = SensorModel(SensorParams(attitude_noise_rad=sigma_att, gyro_noise_rad_s=sigma_gyro))
    angle_errors: list[float] = []
    gyro_errors: list[float] = []
    for _ in range(2000):
        r = model.measure(STATE)
        assert math.isclose(sum(v * v for v in r.q_frd2ned), 1.0, abs_tol=1e-12)
        err = quat_to_rotation_vector(quat_multiply(quat_conjugate(STATE.quat), r.q_frd2ned))
        angle_errors.extend(err)
        gyro_errors.extend(
            m - t for m, t in zip(r.rate_frd_rad_s, STATE.rate_frd_rad_s, strict=True)
        )
        # Euler angles are those of the reported quaternion.
        assert (r.roll_rad, r.pitch_rad, r.yaw_rad) == euler_zyx_from_quat(r.q_frd2ned)
        assert -math.pi <= r.yaw_rad <= math.pi
    assert statistics.pstdev(angle_errors) == pytest.approx(sigma_att, rel=0.05)
    assert statistics.fmean(angle_errors) == pytest.approx(0.0, abs=5 * sigma_att / math.sqrt(6000))
    assert statistics.pstdev(gyro_errors) == pytest.approx(sigma_gyro, rel=0.05)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"attitude_noise_rad": -0.1},
        {"gyro_noise_rad_s": math.nan},
        {"gyro_bias_rad_s": (0.0, math.inf, 0.0)},
    ],
)
def test_sensor_params_validation(kwargs: dict[str, object]) -> None:
    with pytest.raises(ValueError):
        SensorParams(**kwargs)  # type: ignore[arg-type]
