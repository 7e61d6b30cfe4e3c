"""The ArduCopter-style PID on a simulated plant with known behaviour.

The plant is I omega' = u + d per body axis (no gyroscopic coupling) with the Euler angles
integrated from the body rates through H^-1. When only one axis moves it is exactly the
single-axis double integrator I theta'' = u + d (integrated exactly under a zero-order
hold); the multi-axis scenario keeps the kinematic coupling the controller's H mapping
expects.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mavctl.control.base import (
    EMPTY_DIAGNOSTICS,
    Controller,
    ControllerContext,
    Measurement,
    Reference,
)
from mavctl.control.pid import (
    SOLO_GAINS,
    AxisRateGains,
    PidController,
    PidGains,
    RatePid,
    lowpass_alpha,
    shape_angle,
    sqrt_controller,
)
from mavctl.frames import Vec3, euler_rates_from_body_rates, wrap_pi
from tests.shared_logs import SOLO, needs

INERTIA_KGM2: Vec3 = (8.85e-3, 15.5e-3, 23.09e-3)  # paper Table 1
# Torque authority used for the tests: about l*m*g/2 on roll and pitch (PAPER_NOTES, open
# point 6) and a modest yaw authority. The Solo's gains were tuned for its real authority,
# so the tests use values of that order.
TORQUE_LIMIT_NM: Vec3 = (1.5, 1.5, 0.5)
CONTEXT = ControllerContext(inertia_kgm2=INERTIA_KGM2, torque_limit_nm=TORQUE_LIMIT_NM)
RATE_HZ = 400.0  # the Solo's loop rate (SCHED_LOOP_RATE)
PLANT_SUBSTEPS = 4
SLEW_YAW_RAD_S = math.radians(60.0)  # ATC_SLEW_YAW 6000 cdeg/s


@dataclass
class Trace:
    t_s: list[float]
    angle_rad: list[Vec3]
    rate_rad_s: list[Vec3]
    torque_nm: list[Vec3]
    integrator: list[Vec3]
    saturated: list[tuple[bool, bool, bool]]
    target_euler_rate_rad_s: list[Vec3]


def simulate(
    controller: PidController,
    reference: Callable[[float], Reference],
    *,
    duration_s: float = 4.0,
    disturbance_nm: Callable[[float], Vec3] = lambda t: (0.0, 0.0, 0.0),
    times_s: list[float] | None = None,
    start_angle_rad: Vec3 = (0.0, 0.0, 0.0),
) -> Trace:
    """Three decoupled axes I theta'' = u + d, exact under a zero-order hold between samples."""
    if times_s is None:
        n = round(duration_s * RATE_HZ)
        times_s = [k / RATE_HZ for k in range(n + 1)]
    angle = list(start_angle_rad)
    rate = [0.0, 0.0, 0.0]
    tr = Trace([], [], [], [], [], [], [])
    for k, t in enumerate(times_s):
        meas = Measurement(t, angle[0], angle[1], angle[2], (rate[0], rate[1], rate[2]))
        torque = controller.update(t, meas, reference(t)).torque_frd_nm
        tr.t_s.append(t)
        tr.angle_rad.append((angle[0], angle[1], angle[2]))
        tr.rate_rad_s.append((rate[0], rate[1], rate[2]))
        tr.torque_nm.append(torque)
        tr.integrator.append(controller.integrators)
        d = controller.diagnostics
        tr.saturated.append((d.roll.saturated, d.pitch.saturated, d.yaw.saturated))
        tr.target_euler_rate_rad_s.append(controller.target_euler_rate_rad_s)
        if k + 1 == len(times_s):
            break
        dist = disturbance_nm(t)
        acc = [(torque[i] + dist[i]) / INERTIA_KGM2[i] for i in range(3)]
        h = (times_s[k + 1] - t) / PLANT_SUBSTEPS
        for _ in range(PLANT_SUBSTEPS):
            # Midpoint body rate over the substep: exact for constant acceleration.
            mid = (
                rate[0] + 0.5 * acc[0] * h,
                rate[1] + 0.5 * acc[1] * h,
                rate[2] + 0.5 * acc[2] * h,
            )
            euler_rates = euler_rates_from_body_rates(angle[0], angle[1], mid)
            for i in range(3):
                angle[i] += euler_rates[i] * h
                rate[i] += acc[i] * h
    return tr


def settling_time_s(tr: Trace, axis: int, target: float, step_time_s: float, step: float) -> float:
    last_outside = step_time_s
    for t, a in zip(tr.t_s, tr.angle_rad, strict=True):
        if abs(wrap_pi(a[axis] - target)) > 0.02 * abs(step):
            last_outside = t
    return last_outside - step_time_s


def yaw_step(t: float) -> Reference:
    return Reference(yaw_rad=math.radians(45.0) if t >= 0.5 else 0.0)


def paper_steps(t: float) -> Reference:
    """The paper's nominal scenario: roll -10, pitch +10 deg at 0.5 s; yaw 45 deg at 2 s."""
    return Reference(
        roll_rad=math.radians(-10.0) if t >= 0.5 else 0.0,
        pitch_rad=math.radians(10.0) if t >= 0.5 else 0.0,
        yaw_rad=math.radians(45.0) if t >= 2.0 else 0.0,
    )


# --- gains --------------------------------------------------------------------------------


def read_log_params(path: Path) -> dict[str, float]:
    mavutil = pytest.importorskip("pymavlink.mavutil")
    wanted = set(PidGains.param_names())
    log = mavutil.mavlink_connection(str(path))
    params: dict[str, float] = {}
    while not wanted <= params.keys():
        msg = log.recv_match(type="PARM")
        if msg is None:
            break
        params[msg.Name] = float(msg.Value)
    log.close()
    return params


@needs(SOLO)
def test_default_gains_are_the_solo_log_parameters() -> None:
    params = read_log_params(SOLO)
    gains = PidGains.from_params(params, require_all=True)
    for name, path in PidGains.param_names().items():
        obj: object = SOLO_GAINS
        logged: object = gains
        for part in path.split("."):
            obj, logged = getattr(obj, part), getattr(logged, part)
        assert float(obj) == pytest.approx(params[name], rel=1e-7), name  # type: ignore[arg-type]
        assert float(obj) == pytest.approx(float(logged), rel=1e-7), name  # type: ignore[arg-type]


def test_gain_values_quoted_from_the_log() -> None:
    assert SOLO_GAINS.angle_yaw_p == 7.0
    assert SOLO_GAINS.rate_yaw.p == 0.5949
    assert SOLO_GAINS.rate_yaw.filt_e_hz == 7.6
    assert SOLO_GAINS.angle_roll_p == 9.5
    assert SOLO_GAINS.rate_roll.d == 0.0065
    assert SOLO_GAINS.slew_yaw_cdeg_s == 6000.0
    assert SOLO_GAINS.accel_yaw_max_cdeg_s2 == 7000.0
    assert SOLO_GAINS.input_tc_s == 0.25


def test_from_params_overrides_known_names_only() -> None:
    gains = PidGains.from_params(
        {"ATC_RAT_YAW_P": 0.3, "ATC_ANG_RLL_P": 4.5, "ATC_RATE_FF_ENAB": 0.0, "FOO": 1.0}
    )
    assert gains.rate_yaw.p == 0.3
    assert gains.rate_yaw.i == SOLO_GAINS.rate_yaw.i
    assert gains.angle_roll_p == 4.5
    assert gains.rate_ff_enabled is False
    assert gains.rate_pitch == SOLO_GAINS.rate_pitch
    base = replace(SOLO_GAINS, input_tc_s=0.15)
    assert PidGains.from_params({}, base=base).input_tc_s == 0.15
    with pytest.raises(KeyError, match="ATC_RAT_PIT_P"):
        PidGains.from_params({"ATC_RAT_YAW_P": 0.3}, require_all=True)
    with pytest.raises(ValueError, match=r"3\.3-and-older"):
        PidGains.from_params({"RATE_RLL_P": 0.15, "ATC_SLEW_YAW": 1000.0})
    with pytest.raises(ValueError, match=r"rate_yaw\.p"):
        PidGains.from_params({"ATC_RAT_YAW_P": -0.3})


def test_context_options_override_gains() -> None:
    context = ControllerContext(options={"ATC_RAT_YAW_P": 0.25, "ATC_INPUT_TC": "0.15", "x": 1})
    gains = PidController(context).gains
    assert (gains.rate_yaw.p, gains.input_tc_s) == (0.25, 0.15)
    assert PidController(CONTEXT).gains is SOLO_GAINS
    with pytest.raises(ValueError, match="ATC_RAT_YAW_Q"):
        PidController(ControllerContext(options={"ATC_RAT_YAW_Q": 1.0}))
    with pytest.raises(ValueError, match="number"):
        PidController(ControllerContext(options={"ATC_RAT_YAW_P": "fast"}))


def test_every_parameter_maps_to_a_field() -> None:
    names = PidGains.param_names()
    assert len(names) == 12 + 3 * 8
    for path in names.values():
        obj: object = SOLO_GAINS
        for part in path.split("."):
            obj = getattr(obj, part)


# --- building blocks ----------------------------------------------------------------------


@given(
    error=st.floats(-3.0, 3.0),
    p=st.floats(0.5, 20.0),
    accel=st.floats(0.1, 20.0),
)
def test_sqrt_controller_is_odd_monotone_and_continuous(
    error: float, p: float, accel: float
) -> None:
    rate = sqrt_controller(error, p, accel, 0.0)
    assert sqrt_controller(-error, p, accel, 0.0) == pytest.approx(-rate)
    assert sqrt_controller(error + 1e-3, p, accel, 0.0) >= rate
    edge = accel / (p * p)
    inside = sqrt_controller(edge * (1 - 1e-9), p, accel, 0.0)
    outside = sqrt_controller(edge * (1 + 1e-9), p, accel, 0.0)
    assert inside == pytest.approx(outside, rel=1e-6)
    # The rate is never more than what stops the error within one step.
    assert abs(sqrt_controller(error, p, accel, 0.01)) <= abs(error) / 0.01 + 1e-12


def test_shaping_limits_the_change_of_rate() -> None:
    assert shape_angle(1.0, 0.25, 2.0, 0.0, 0.01) == pytest.approx(0.02)
    assert shape_angle(-1.0, 0.25, 2.0, 0.0, 0.01) == pytest.approx(-0.02)
    assert shape_angle(1e-4, 0.25, 2.0, 0.0, 0.01) == pytest.approx(4e-4)  # linear zone, 1/tc


@given(cutoff=st.floats(0.1, 200.0), dt=st.floats(1e-4, 0.05))
def test_filter_is_exact_for_any_split_of_the_interval(cutoff: float, dt: float) -> None:
    # Two half steps of a first-order low-pass decay as much as one full step.
    half = lowpass_alpha(cutoff, dt / 2.0)
    assert (1.0 - half) ** 2 == pytest.approx(1.0 - lowpass_alpha(cutoff, dt), rel=1e-9)
    assert lowpass_alpha(0.0, dt) == 1.0


def test_rate_pid_integrator_only_unwinds_while_limited() -> None:
    pid = RatePid(
        AxisRateGains(
            p=0.1, i=1.0, d=0.0, ff=0.0, imax=0.5, filt_t_hz=0.0, filt_e_hz=0.0, filt_d_hz=0.0
        )
    )
    pid.update(1.0, 0.0, 0.0, False)  # first sample primes the filters
    pid.update(1.0, 0.0, 0.1, False)
    assert pid.integrator == pytest.approx(0.1)
    pid.update(1.0, 0.0, 0.1, True)  # limited, same sign: frozen
    assert pid.integrator == pytest.approx(0.1)
    pid.update(-1.0, 0.0, 0.1, True)  # limited, opposite sign: may shrink
    assert pid.integrator == pytest.approx(0.0)
    for _ in range(100):
        pid.update(1.0, 0.0, 0.1, False)
    assert pid.integrator == pytest.approx(0.5)  # IMAX


# --- closed loop --------------------------------------------------------------------------


def test_conforms_to_the_controller_protocol() -> None:
    controller: Controller = PidController(CONTEXT)
    assert controller.name == "pid"


def test_tracks_a_45_deg_yaw_step_within_the_slew_limit() -> None:
    tr = simulate(PidController(CONTEXT), yaw_step, duration_s=4.0)
    target = math.radians(45.0)
    assert abs(tr.angle_rad[-1][2] - target) < math.radians(0.1)
    # 45 deg at no more than 60 deg/s takes at least 0.75 s.
    assert 0.75 < settling_time_s(tr, 2, target, 0.5, target) < 2.0
    assert max(abs(v[2]) for v in tr.target_euler_rate_rad_s) <= SLEW_YAW_RAD_S * (1 + 1e-12)
    assert max(abs(r[2]) for r in tr.rate_rad_s) <= SLEW_YAW_RAD_S
    overshoot = max(a[2] for a in tr.angle_rad) - target
    assert overshoot < 0.02 * target
    assert not any(s[2] for s in tr.saturated)
    # Roll and pitch are not disturbed.
    assert max(abs(a[0]) + abs(a[1]) for a in tr.angle_rad) < 1e-12


def test_yaw_slew_limit_bounds_the_target_in_a_large_turn() -> None:
    turn = math.radians(139.0)  # the largest turn of the Solo log
    tr = simulate(PidController(CONTEXT), lambda t: Reference(yaw_rad=turn), duration_s=5.0)
    assert max(abs(v[2]) for v in tr.target_euler_rate_rad_s) <= SLEW_YAW_RAD_S * (1 + 1e-12)
    # The vehicle cruises at the slew rate; catching up with the target (the angle loop's
    # correction adds to the feed-forward, as in ArduCopter) it briefly exceeds it a little.
    cruise = [r[2] for t, r in zip(tr.t_s, tr.rate_rad_s, strict=True) if 1.5 < t < 2.0]
    assert all(abs(r - SLEW_YAW_RAD_S) < 0.02 * SLEW_YAW_RAD_S for r in cruise)
    assert max(abs(r[2]) for r in tr.rate_rad_s) <= SLEW_YAW_RAD_S * 1.1
    assert abs(tr.angle_rad[-1][2] - turn) < math.radians(0.2)


def test_rate_max_limits_the_angle_loop_correction() -> None:
    # ATC_RATE_Y_MAX bounds the angle loop's rate demand and the shaped target separately.
    gains = replace(SOLO_GAINS, rate_yaw_max_deg_s=20.0, slew_yaw_cdeg_s=0.0)
    controller = PidController(CONTEXT, gains)
    tr = simulate(controller, lambda t: Reference(yaw_rad=1.0), duration_s=0.5)
    assert max(abs(v[2]) for v in tr.target_euler_rate_rad_s) <= math.radians(20.0) * 1.000001
    gains = replace(SOLO_GAINS, rate_yaw_max_deg_s=20.0, rate_ff_enabled=False)
    controller = PidController(CONTEXT, gains)
    controller.update(0.0, Measurement(0.0, 0.0, 0.0, 0.0, (0.0, 0.0, 0.0)), Reference(yaw_rad=1.0))
    assert controller.rate_target_frd_rad_s[2] == pytest.approx(math.radians(20.0))


def test_tracks_the_paper_scenario_on_all_axes() -> None:
    tr = simulate(PidController(CONTEXT), paper_steps, duration_s=5.0)
    final = tr.angle_rad[-1]
    for axis, (value_deg, step_time) in enumerate(((-10.0, 0.5), (10.0, 0.5), (45.0, 2.0))):
        target = math.radians(value_deg)
        assert abs(final[axis] - target) < math.radians(0.1), axis
        assert settling_time_s(tr, axis, target, step_time, target) < 2.0, axis


def test_integrator_removes_a_constant_disturbance() -> None:
    dist: Vec3 = (0.3, -0.3, 0.05)  # N·m; within IMAX times the authority on each axis
    # The Solo's yaw integrator is slow (ATC_RAT_YAW_I 0.0594): about 10 s time constant.
    tr = simulate(
        PidController(CONTEXT),
        lambda t: Reference(),
        duration_s=30.0,
        disturbance_nm=lambda t: dist,
    )
    for axis, (tolerance_deg, rel) in enumerate(((0.01, 0.02), (0.01, 0.02), (0.1, 0.06))):
        assert abs(tr.angle_rad[-1][axis]) < math.radians(tolerance_deg), axis
        # The integrator carries the disturbance: I_term * authority = -d.
        held = tr.integrator[-1][axis] * TORQUE_LIMIT_NM[axis]
        assert held == pytest.approx(-dist[axis], rel=rel), axis


def test_no_windup_while_saturated() -> None:
    # A yaw disturbance beyond the authority: the vehicle spins, the output saturates.
    dist = 0.8
    tr = simulate(
        PidController(CONTEXT),
        lambda t: Reference(),
        duration_s=3.0,
        disturbance_nm=lambda t: (0.0, 0.0, dist),
    )
    assert sum(s[2] for s in tr.saturated) > 0.9 * len(tr.t_s)
    for k in range(1, len(tr.t_s)):
        if tr.saturated[k - 1][2]:
            assert abs(tr.integrator[k][2]) <= abs(tr.integrator[k - 1][2]) + 1e-15
    # It froze long before IMAX (0.222), which it would have reached within the run.
    assert abs(tr.integrator[-1][2]) < 0.5 * SOLO_GAINS.rate_yaw.imax


def test_reset_clears_all_state() -> None:
    controller = PidController(CONTEXT)
    first = simulate(
        controller, paper_steps, duration_s=2.5, disturbance_nm=lambda t: (0.1, 0.1, 0.1)
    )
    controller.reset()
    assert controller.integrators == (0.0, 0.0, 0.0)
    assert controller.diagnostics is EMPTY_DIAGNOSTICS
    again = simulate(
        controller, paper_steps, duration_s=2.5, disturbance_nm=lambda t: (0.1, 0.1, 0.1)
    )
    assert again.torque_nm == first.torque_nm


def test_first_sample_does_not_kick() -> None:
    controller = PidController(CONTEXT)
    start = Measurement(0.0, 0.1, -0.2, 2.0, (0.0, 0.0, 0.0))
    # A large reference step on the very first sample.
    cmd = controller.update(0.0, start, Reference(-0.3, 0.3, -2.0))
    assert cmd.torque_frd_nm == (0.0, 0.0, 0.0)
    assert controller.attitude_target_rad == (0.1, -0.2, 2.0)
    # The next sample: at most the acceleration-limited rate change times the rate P.
    cmd = controller.update(0.0025, start, Reference(-0.3, 0.3, -2.0))
    accel_y = math.radians(70.0)  # ATC_ACCEL_Y_MAX
    assert abs(cmd.torque_frd_nm[2]) < 2 * SOLO_GAINS.rate_yaw.p * accel_y * 0.0025 * 0.5
    # A measured rate on the first sample is damped (P on rate error), no derivative spike.
    fresh = PidController(CONTEXT)
    cmd = fresh.update(5.0, Measurement(5.0, 0.0, 0.0, 0.0, (1.0, 0.0, 0.0)), Reference())
    assert cmd.torque_frd_nm[0] == pytest.approx(-SOLO_GAINS.rate_roll.p * TORQUE_LIMIT_NM[0])


def test_variable_sample_times() -> None:
    rng = random.Random(7)
    times = [0.0]
    while times[-1] < 5.0:
        times.append(times[-1] + rng.uniform(0.0015, 0.0035))  # 290-670 Hz jitter
    jittered = simulate(PidController(CONTEXT), paper_steps, times_s=times)
    fixed = simulate(PidController(CONTEXT), paper_steps, duration_s=5.0)
    for axis, value_deg in enumerate((-10.0, 10.0, 45.0)):
        assert abs(jittered.angle_rad[-1][axis] - math.radians(value_deg)) < math.radians(0.2)
        # The trajectories agree at matching times.
        for t_check in (1.0, 2.5, 3.0):
            kj = min(range(len(times)), key=lambda k: abs(times[k] - t_check))
            kf = round(jittered.t_s[kj] * RATE_HZ)
            dt_gap = abs(jittered.t_s[kj] - fixed.t_s[kf])
            tolerance = math.radians(0.5) + SLEW_YAW_RAD_S * dt_gap
            assert abs(jittered.angle_rad[kj][axis] - fixed.angle_rad[kf][axis]) < tolerance


def test_repeated_timestamp_changes_nothing() -> None:
    controller = PidController(CONTEXT)
    m0 = Measurement(0.0, 0.0, 0.0, 0.0, (0.0, 0.0, 0.0))
    controller.update(0.0, m0, Reference(yaw_rad=1.0))
    m1 = Measurement(0.01, 0.0, 0.0, 0.0, (0.0, 0.0, 0.1))
    cmd = controller.update(0.01, m1, Reference(yaw_rad=1.0))
    target = controller.attitude_target_rad
    again = controller.update(0.01, m1, Reference(yaw_rad=1.0))
    assert again == cmd
    assert controller.attitude_target_rad == target


def test_non_finite_input_commands_nothing_and_keeps_state() -> None:
    controller = PidController(CONTEXT)
    simulate(controller, yaw_step, duration_s=1.0)
    integrators = controller.integrators
    bad = Measurement(1.1, math.nan, 0.0, 0.0, (0.0, 0.0, 0.0))
    assert controller.update(1.1, bad, Reference()).torque_frd_nm == (0.0, 0.0, 0.0)
    assert controller.integrators == integrators


def test_yaw_goes_the_short_way_across_pi() -> None:
    start = math.radians(170.0)
    ref = Reference(yaw_rad=math.radians(-170.0))
    tr = simulate(
        PidController(CONTEXT), lambda t: ref, duration_s=3.0, start_angle_rad=(0.0, 0.0, start)
    )
    yaw = tr.angle_rad[-1][2]
    assert abs(wrap_pi(yaw - ref.yaw_rad)) < math.radians(0.1)
    assert yaw == pytest.approx(math.radians(190.0), abs=math.radians(0.1))  # +20 deg, not -340


def test_diagnostics() -> None:
    controller = PidController(CONTEXT)
    tr = simulate(controller, paper_steps, duration_s=0.6)
    d = controller.diagnostics
    cmd_torque = tuple(a.torque_nm for a in d.axes())
    assert all(math.isnan(a.sigma_dot) and math.isnan(a.alpha) for a in d.axes())
    assert d.roll.error_rad < 0.0 < d.pitch.error_rad  # the -10 / +10 deg steps are under way
    assert abs(d.yaw.error_rad) < math.radians(0.05)
    # sigma is the rate error the rate loop acts on (target minus measured, filtered).
    assert d.roll.sigma != 0.0
    assert cmd_torque == tr.torque_nm[-1]


def test_mapping_scales_with_the_torque_authority() -> None:
    small = PidController(ControllerContext(torque_limit_nm=(1.0, 1.0, 1.0)))
    large = PidController(ControllerContext(torque_limit_nm=(2.0, 3.0, 4.0)))
    m = Measurement(0.0, 0.0, 0.0, 0.0, (0.2, -0.1, 0.05))
    a = small.update(0.0, m, Reference()).torque_frd_nm
    b = large.update(0.0, m, Reference()).torque_frd_nm
    assert b == pytest.approx((2.0 * a[0], 3.0 * a[1], 4.0 * a[2]))
    assert a == pytest.approx(small.normalised_output)
    with pytest.raises(ValueError, match="torque limits"):
        PidController(ControllerContext(torque_limit_nm=(1.0, 0.0, 1.0)))


def test_update_target_skips_the_shaping() -> None:
    # The angle loop acts on the given target directly: a 0.01 rad yaw error is in the
    # square-root controller's linear region (ATC_ACCEL_Y_MAX / 2 / P^2 = 0.0125 rad), so
    # the body yaw-rate target is ATC_ANG_YAW_P x error + the feed-forward rate (level).
    controller = PidController(CONTEXT)
    m = Measurement(0.0, 0.0, 0.0, 0.3, (0.0, 0.0, 0.0))
    controller.update_target(0.0, m, (0.0, 0.0, 0.31), (0.0, 0.0, 1.0))
    controller.update_target(0.0025, m, (0.0, 0.0, 0.31), (0.0, 0.0, 1.0))
    assert controller.attitude_target_rad == (0.0, 0.0, 0.31)
    wz = controller.rate_target_frd_rad_s[2]
    assert wz == pytest.approx(SOLO_GAINS.angle_yaw_p * 0.01 + 1.0)
    # update() with the same value as a reference shapes it: the target starts at the
    # measured attitude and moves towards the reference at an acceleration-limited rate.
    shaped = PidController(CONTEXT)
    shaped.update(0.0, m, Reference(0.0, 0.0, 0.31))
    shaped.update(0.0025, m, Reference(0.0, 0.0, 0.31))
    assert shaped.attitude_target_rad[2] < 0.301
    assert shaped.rate_target_frd_rad_s[2] < 0.1 * wz
