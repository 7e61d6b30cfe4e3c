"""Metrics against signals whose answers are known in closed form."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavctl import metrics as m

TAU_S = 0.2


def first_order(
    t_end_s: float = 6.0, n: int = 60001, tau_s: float = TAU_S
) -> tuple[m.FloatArray, m.FloatArray]:
    t = np.linspace(0.0, t_end_s, n)
    return t, 1.0 - np.exp(-t / tau_s)


def second_order(
    zeta: float, wn: float = 5.0, t_end_s: float = 20.0, n: int = 200001
) -> tuple[m.FloatArray, m.FloatArray]:
    t = np.linspace(0.0, t_end_s, n)
    wd = wn * math.sqrt(1.0 - zeta * zeta)
    phi = math.acos(zeta)
    y = 1.0 - np.exp(-zeta * wn * t) / math.sqrt(1.0 - zeta * zeta) * np.sin(wd * t + phi)
    return t, y


# --- step metrics -------------------------------------------------------------------------


def test_first_order_rise_time_is_tau_ln9() -> None:
    t, y = first_order()
    assert m.rise_time_s(t, y, 0.0, 0.0, 1.0) == pytest.approx(TAU_S * math.log(9.0), rel=1e-6)


def test_first_order_settling_time_is_tau_ln50() -> None:
    t, y = first_order()
    assert m.settling_time_s(t, y, 0.0, 0.0, 1.0) == pytest.approx(TAU_S * math.log(50.0), 1e-6)


def test_first_order_5pct_settling_is_tau_ln20() -> None:
    t, y = first_order()
    got = m.settling_time_s(t, y, 0.0, 0.0, 1.0, band=0.05)
    assert got == pytest.approx(TAU_S * math.log(20.0), rel=1e-6)


def test_first_order_has_no_overshoot() -> None:
    t, y = first_order()
    assert m.overshoot_pct(t, y, 0.0, 0.0, 1.0) == 0.0


@pytest.mark.parametrize("zeta", [0.1, 0.3, 0.5, 0.7])
def test_second_order_overshoot(zeta: float) -> None:
    t, y = second_order(zeta)
    expected = 100.0 * math.exp(-zeta * math.pi / math.sqrt(1.0 - zeta * zeta))
    assert m.overshoot_pct(t, y, 0.0, 0.0, 1.0) == pytest.approx(expected, rel=1e-5)


def test_second_order_settles_inside_the_envelope_bound() -> None:
    zeta, wn = 0.3, 5.0
    t, y = second_order(zeta, wn)
    got = m.settling_time_s(t, y, 0.0, 0.0, 1.0)
    # The envelope exp(-zeta wn t)/sqrt(1-zeta^2) reaches 2 % at this time; the response is
    # inside it, so it settles no later, and not earlier than one damped half period.
    envelope = math.log(50.0 / math.sqrt(1.0 - zeta * zeta)) / (zeta * wn)
    assert got is not None
    assert math.pi / (wn * math.sqrt(1 - zeta * zeta)) < got <= envelope


def test_negative_delayed_step() -> None:
    step_time, y0, y_ref = 1.3, 0.5, -1.5  # a step of -2 at 1.3 s
    t = np.linspace(0.0, 8.0, 80001)
    z = np.where(t >= step_time, 1.0 - np.exp(-(t - step_time) / TAU_S), 0.0)
    y = y0 + (y_ref - y0) * z
    assert m.rise_time_s(t, y, step_time, y0, y_ref) == pytest.approx(TAU_S * math.log(9), 1e-6)
    assert m.settling_time_s(t, y, step_time, y0, y_ref) == pytest.approx(
        TAU_S * math.log(50.0), rel=1e-6
    )
    assert m.overshoot_pct(t, y, step_time, y0, y_ref) == 0.0
    # Undershoot below -1.5 is overshoot of a negative step.
    y_over = y - 0.1 * np.exp(-((t - 6.0) ** 2) / 0.01)
    assert m.overshoot_pct(t, y_over, step_time, y0, y_ref) == pytest.approx(5.0, rel=1e-3)


def test_motion_before_the_step_is_ignored() -> None:
    t, y = first_order()
    y = y.copy()
    y[t < 0.5] = 5.0  # wild values before the step
    z = np.where(t >= 0.5, 1.0 - np.exp(-(t - 0.5) / TAU_S), 0.0)
    y[t >= 0.5] = z[t >= 0.5]
    assert m.overshoot_pct(t, y, 0.5, 0.0, 1.0) == 0.0
    assert m.settling_time_s(t, y, 0.5, 0.0, 1.0) == pytest.approx(TAU_S * math.log(50), 1e-6)


def test_never_settling_and_never_rising_return_none() -> None:
    t = np.linspace(0.0, 10.0, 1001)
    sine = 1.0 + 0.5 * np.sin(2.0 * math.pi * t + 1.0)
    assert m.settling_time_s(t, sine, 0.0, 0.0, 1.0) is None
    slow = 0.5 * (1.0 - np.exp(-t))  # stalls at half the step
    assert m.rise_time_s(t, slow, 0.0, 0.0, 1.0) is None
    assert m.settling_time_s(t, slow, 0.0, 0.0, 1.0) is None
    assert m.rise_time_s(t, np.zeros_like(t), 0.0, 0.0, 1.0) is None


def test_empty_step_is_not_applicable() -> None:
    t, y = first_order()
    assert m.rise_time_s(t, y, 0.0, 1.0, 1.0) is None
    assert m.settling_time_s(t, y, 0.0, 1.0, 1.0) is None
    assert m.overshoot_pct(t, y, 0.0, 1.0, 1.0) is None
    assert m.overshoot_pct(t, y, 99.0, 0.0, 1.0) is None  # step after the data


def test_rise_time_interpolates_between_samples() -> None:
    # A ramp sampled coarsely: 10 % at 0.1 s and 90 % at 0.9 s exactly.
    t = np.array([0.0, 0.25, 0.5, 0.75, 1.0, 2.0])
    y = np.array([0.0, 0.25, 0.5, 0.75, 1.0, 1.0])
    assert m.rise_time_s(t, y, 0.0, 0.0, 1.0) == pytest.approx(0.8)


def test_find_step_picks_the_largest_change() -> None:
    t = np.arange(0.0, 3.0, 0.01)
    ref = np.where(t >= 0.5, -0.2, 0.0) + np.where(t >= 2.0, 0.8, 0.0)
    step_time, y0, y_ref = m.find_step(t, ref)
    assert step_time == pytest.approx(2.0)
    assert (y0, y_ref) == pytest.approx((-0.2, 0.6))
    with pytest.raises(ValueError, match="no step"):
        m.find_step(t, np.zeros_like(t))


# --- integrals and effort -----------------------------------------------------------------


def test_iae_ise_itae_of_an_exponential() -> None:
    t = np.linspace(0.0, 40.0 * TAU_S, 400001)
    e = np.exp(-t / TAU_S)
    assert m.iae(t, e) == pytest.approx(TAU_S, rel=1e-6)
    assert m.iae(t, -e) == pytest.approx(TAU_S, rel=1e-6)
    assert m.ise(t, e) == pytest.approx(TAU_S / 2.0, rel=1e-6)
    assert m.itae(t, e) == pytest.approx(TAU_S**2, rel=1e-6)


def test_itae_measures_time_from_the_step() -> None:
    t = np.linspace(0.0, 12.0, 600001)
    e = np.where(t >= 2.0, np.exp(-(t - 2.0) / TAU_S), 0.0)
    assert m.itae(t, e, step_time_s=2.0) == pytest.approx(TAU_S**2, rel=1e-4)


def test_steady_state_error_is_the_mean_over_the_window() -> None:
    t = np.linspace(0.0, 2.0, 2001)
    e = np.where(t > 1.4, 0.3 - (t - 1.75), 5.0)  # linear over the last 0.5 s: mean 0.3
    assert m.steady_state_error(t, e) == pytest.approx(0.3, rel=1e-9)
    assert m.steady_state_error(t, -e) == pytest.approx(0.3, rel=1e-9)
    assert m.steady_state_error(t, np.full_like(t, -0.1), window_s=0.1) == pytest.approx(0.1)


def test_chattering_of_a_square_wave() -> None:
    amp, freq_hz, duration_s = 0.7, 5.0, 2.0
    t = np.linspace(0.0, duration_s, 100001)
    u = amp * np.sign(np.sin(2.0 * math.pi * freq_hz * t + 0.1))
    # Each period has two jumps of 2*amp.
    assert m.chattering_index(t, u) == pytest.approx(4.0 * amp * freq_hz, rel=1e-3)


def test_chattering_of_a_sine_and_a_constant() -> None:
    amp, freq_hz = 0.2, 3.0
    t = np.linspace(0.0, 2.0, 200001)
    u = amp * np.sin(2.0 * math.pi * freq_hz * t)
    assert m.chattering_index(t, u) == pytest.approx(4.0 * amp * freq_hz, rel=1e-6)
    assert m.chattering_index(t, np.full_like(t, 3.0)) == 0.0


def test_control_energy_and_peak() -> None:
    t = np.linspace(0.0, 1.0, 100001)
    u = np.sin(2.0 * math.pi * t)
    assert m.control_energy(t, 2.0 * u) == pytest.approx(2.0, rel=1e-8)  # 4 * 1/2
    assert m.peak_abs(-3.0 * u) == pytest.approx(3.0)


def test_saturation_alpha_and_reaching() -> None:
    assert m.saturation_fraction([True, False, False, True]) == 0.5
    assert m.alpha_range([np.nan, 1.24, 3.0, 0.5]) == (0.5, 3.0)
    assert m.alpha_range([np.nan, np.nan]) is None
    t = np.linspace(0.0, 5.0, 50001)
    sigma = np.where(t >= 1.0, 0.8 * np.exp(-(t - 1.0) / TAU_S), 0.0)
    # |sigma| falls below 0.008 (1 % of 0.8) for good at tau ln 100 after the step.
    got = m.reaching_time_s(t, sigma, 1.0, 0.008)
    assert got == pytest.approx(TAU_S * math.log(100.0), rel=1e-6)
    assert m.reaching_time_s(t, np.ones_like(t), 1.0, 0.5) is None
    assert m.reaching_time_s(t, np.zeros_like(t), 1.0, 0.5) == 0.0


# --- axis_metrics -------------------------------------------------------------------------


def test_axis_metrics_shape_and_values() -> None:
    step_time, step = 0.5, math.radians(10.0)
    t = np.linspace(0.0, 5.0, 50001)
    ref = np.where(t >= step_time, step, 0.0)
    z = np.where(t >= step_time, 1.0 - np.exp(-(t - step_time) / TAU_S), 0.0)
    angle = step * z
    torque = 0.1 * (1.0 - z)
    sat = t < 0.6
    out = m.axis_metrics(
        t,
        angle,
        ref,
        torque,
        step_time_s=step_time,
        step_rad=step,
        sigma=ref - angle,
        alpha=np.full_like(t, 1.24),
        saturated=sat,
    )
    assert tuple(out) == m.AXIS_METRIC_KEYS
    assert all(v is None or type(v) is float for v in out.values())
    json.dumps(out)  # JSON-ready
    assert out["step_deg"] == pytest.approx(10.0)
    assert out["rise_time_s"] == pytest.approx(TAU_S * math.log(9.0), rel=1e-5)
    assert out["settling_time_s"] == pytest.approx(TAU_S * math.log(50.0), rel=1e-5)
    assert out["overshoot_pct"] == 0.0
    # The sampled step adds half a sample of error (dt / 2 / tau = 2.5e-4 relative).
    assert out["iae_rad_s"] == pytest.approx(step * TAU_S, rel=5e-4)
    assert out["itae_rad_s2"] == pytest.approx(step * TAU_S**2, rel=5e-4)
    assert out["peak_torque_nm"] == pytest.approx(0.1)
    assert out["saturation_fraction"] == pytest.approx(0.12, abs=1e-4)
    assert (out["alpha_min"], out["alpha_max"]) == (1.24, 1.24)
    # 2 % of the peak |sigma|: tau ln 50 after the step.
    assert out["reaching_time_s"] == pytest.approx(TAU_S * math.log(50.0), rel=1e-5)


def test_axis_metrics_without_optional_signals_or_step() -> None:
    t = np.linspace(0.0, 2.0, 201)
    out = m.axis_metrics(
        t, np.zeros_like(t), np.zeros_like(t), np.zeros_like(t), step_time_s=0.5, step_rad=0.0
    )
    for key in (
        "rise_time_s",
        "settling_time_s",
        "overshoot_pct",
        "saturation_fraction",
        "alpha_min",
        "alpha_max",
        "reaching_time_s",
    ):
        assert out[key] is None
    assert out["iae_rad_s"] == 0.0


def test_axis_metrics_handles_yaw_wrapping() -> None:
    # Yaw stepping from 170 deg to -170 deg (+20 deg through 180) and a wrapped measurement.
    t = np.linspace(0.0, 5.0, 50001)
    y0, step = math.radians(170.0), math.radians(20.0)
    z = np.where(t >= 0.5, 1.0 - np.exp(-(t - 0.5) / TAU_S), 0.0)
    ref = m.wrap_pi_array(np.where(t >= 0.5, y0 + step, y0))
    angle = m.wrap_pi_array(y0 + step * z)
    out = m.axis_metrics(t, angle, ref, np.zeros_like(t), step_time_s=0.5, step_rad=step)
    assert out["rise_time_s"] == pytest.approx(TAU_S * math.log(9.0), rel=1e-5)
    assert out["iae_rad_s"] == pytest.approx(step * TAU_S, rel=5e-4)
    assert out["overshoot_pct"] == 0.0


def test_bad_inputs_raise() -> None:
    with pytest.raises(ValueError, match="increasing"):
        m.iae([0.0, 1.0, 1.0], [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="shape"):
        m.iae([0.0, 1.0], [1.0])
    with pytest.raises(ValueError, match="at least 2"):
        m.iae([0.0], [1.0])


# --- properties ---------------------------------------------------------------------------

T_GRID = np.linspace(0.0, 4.0, 4001)
Z_FIRST = 1.0 - np.exp(-T_GRID / TAU_S)
Z_SECOND = second_order(0.4, 6.0, 4.0, 4001)[1]


@settings(max_examples=60, deadline=None)
@given(
    scale=st.floats(0.01, 100.0) | st.floats(-100.0, -0.01),
    offset=st.floats(-10.0, 10.0),
    second=st.booleans(),
)
def test_step_metrics_are_invariant_to_amplitude_and_offset(
    scale: float, offset: float, second: bool
) -> None:
    z = Z_SECOND if second else Z_FIRST
    y = offset + scale * z
    args = (T_GRID, y, 0.0, offset, offset + scale)
    base = (T_GRID, z, 0.0, 0.0, 1.0)
    assert m.overshoot_pct(*args) == pytest.approx(m.overshoot_pct(*base), rel=1e-6, abs=1e-9)
    assert m.rise_time_s(*args) == pytest.approx(m.rise_time_s(*base), rel=1e-6)
    assert m.settling_time_s(*args) == pytest.approx(m.settling_time_s(*base), rel=1e-6)


@settings(max_examples=60, deadline=None)
@given(shift=st.floats(-50.0, 50.0), second=st.booleans())
def test_step_metrics_are_invariant_to_a_time_shift(shift: float, second: bool) -> None:
    z = Z_SECOND if second else Z_FIRST
    ts = T_GRID + shift
    for f in (m.rise_time_s, m.settling_time_s, m.overshoot_pct):
        assert f(ts, z, shift, 0.0, 1.0) == pytest.approx(
            f(T_GRID, z, 0.0, 0.0, 1.0), rel=1e-6, abs=1e-9
        )
    assert m.itae(ts, 1.0 - z, shift) == pytest.approx(m.itae(T_GRID, 1.0 - z, 0.0), rel=1e-6)
    assert m.iae(ts, 1.0 - z) == pytest.approx(m.iae(T_GRID, 1.0 - z), rel=1e-9)


@settings(max_examples=60, deadline=None)
@given(k=st.floats(0.01, 100.0))
def test_error_integrals_scale(k: float) -> None:
    e = 1.0 - Z_FIRST
    assert m.iae(T_GRID, k * e) == pytest.approx(k * m.iae(T_GRID, e), rel=1e-9)
    assert m.ise(T_GRID, k * e) == pytest.approx(k * k * m.ise(T_GRID, e), rel=1e-9)
    assert m.chattering_index(T_GRID, k * e) == pytest.approx(
        k * m.chattering_index(T_GRID, e), rel=1e-9
    )
