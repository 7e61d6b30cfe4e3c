"""Latency compensation (mavctl.link.predict) and its use by the bridge session."""

from __future__ import annotations

import math
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavctl.link.faults import DirectionFaults, LinkFaults
from mavctl.link.predict import LatencyPredictor, PredictorConfig
from mavctl.run.netloop import NetLoopResult, run_simulated
from mavctl.run.runner import RunSpec, compensates_latency, make_session
from sitl_plant.scenario import load_scenario

INERTIA = (0.00885, 0.0155, 0.02309)


def test_age_is_measured_against_the_fastest_delivery() -> None:
    p = LatencyPredictor(INERTIA, PredictorConfig(drift=0.0))
    offset = 123.456  # the two clocks' offset plus the link's smallest delay
    assert p.observe(offset + 0.000, 0.000) == 0.0
    assert p.observe(offset + 0.004, 0.001) == pytest.approx(0.003)
    assert p.observe(offset + 0.002, 0.002) == pytest.approx(0.0)
    # a faster delivery than any before lowers the floor: later ages count from it
    assert p.observe(offset + 0.0025, 0.003) == pytest.approx(0.0)
    assert p.observe(offset + 0.0045, 0.004) == pytest.approx(0.001)


def test_the_floor_follows_a_clock_that_drifts_upwards() -> None:
    p = LatencyPredictor(INERTIA, PredictorConfig(drift=1e-3))
    p.observe(10.0, 0.0)
    # 1 s later the offset is 0.5 ms larger (the vehicle's clock runs slow): the floor has
    # risen by up to 1 ms/s, so the new sample is not taken as 0.5 ms old
    assert p.observe(11.0005, 1.0) == pytest.approx(0.0)


def test_command_delay_is_the_mean_age_unless_given() -> None:
    p = LatencyPredictor(INERTIA, PredictorConfig(drift=0.0, mean_samples=50))
    for k in range(200):  # fresh samples, in order, every other one 0.5 ms late
        stamp = k * 0.001
        p.observe(stamp + (0.0005 if k % 2 else 0.0), stamp)
    assert p.command_delay_s() == pytest.approx(0.00025, abs=5e-5)
    fixed = LatencyPredictor(INERTIA, PredictorConfig(command_delay_s=0.004))
    fixed.observe(1.0, 0.0)
    assert fixed.command_delay_s() == 0.004
    assert fixed.target_s(1.0) == pytest.approx(0.004)


def test_constant_rates_without_torque_move_the_angles() -> None:
    p = LatencyPredictor(INERTIA)
    angles, rates, h = p.predict(0.0, (0.0, 0.0, 0.0), (0.2, 0.0, 0.0), 0.005)
    assert h == pytest.approx(0.005)
    assert angles[0] == pytest.approx(0.2 * 0.005)
    assert rates == pytest.approx((0.2, 0.0, 0.0))


@settings(max_examples=50, deadline=None)
@given(
    torque=st.floats(-2.0, 2.0),
    horizon=st.floats(0.0002, 0.02),
    axis=st.integers(0, 2),
)
def test_a_held_torque_accelerates_as_the_rigid_body(
    torque: float, horizon: float, axis: int
) -> None:
    """From rest, one axis, constant torque: ω = τh/J and angle = τh²/2J exactly."""
    p = LatencyPredictor(INERTIA)
    tq = tuple(torque if i == axis else 0.0 for i in range(3))
    p.commanded(-1.0, (tq[0], tq[1], tq[2]))
    angles, rates, h = p.predict(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), horizon)
    j = INERTIA[axis]
    assert h == pytest.approx(horizon)
    assert rates[axis] == pytest.approx(torque * horizon / j, rel=1e-9, abs=1e-12)
    assert angles[axis] == pytest.approx(torque * horizon**2 / (2 * j), rel=1e-9, abs=1e-12)


def test_a_command_acts_only_from_its_own_arrival() -> None:
    p = LatencyPredictor(INERTIA)
    p.commanded(-1.0, (0.0, 0.0, 0.0))
    p.commanded(0.003, (0.1, 0.0, 0.0))  # arrives 3 ms after the sample
    _, rates, _ = p.predict(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.005)
    assert rates[0] == pytest.approx(0.1 * 0.002 / INERTIA[0])
    # a later estimate that lands earlier replaces the one it overtakes
    p.commanded(0.001, (0.2, 0.0, 0.0))
    _, rates, _ = p.predict(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.005)
    assert rates[0] == pytest.approx(0.2 * 0.004 / INERTIA[0])


def test_no_prediction_backwards_beyond_the_horizon_or_through_the_singularity() -> None:
    p = LatencyPredictor(INERTIA, PredictorConfig(max_horizon_s=0.01))
    state = ((0.1, 0.2, 0.3), (0.4, 0.5, 0.6))
    assert p.predict(1.0, *state, 0.9) == (state[0], state[1], 0.0)
    assert p.predict(1.0, *state, 1.0 + 1e-9) == (state[0], state[1], 0.0)
    _, _, h = p.predict(1.0, *state, 1.5)
    assert h == 0.01 and p.stats.clipped == 1
    up = (0.0, 0.5 * math.pi, 0.0)
    assert p.predict(1.0, up, state[1], 1.005) == (up, state[1], 0.0)
    assert p.stats.failed == 1


@pytest.mark.parametrize(
    "kwargs",
    [
        {"drift": -1.0},
        {"mean_samples": 0},
        {"command_delay_s": 2.0},
        {"max_horizon_s": 0.0},
        {"max_step_s": 1.0},
    ],
)
def test_config_is_checked(kwargs: dict[str, Any]) -> None:
    with pytest.raises(ValueError):
        PredictorConfig(**kwargs)


def test_auto_is_on_in_realtime_for_smooth_torques_and_off_in_lockstep() -> None:
    sc = load_scenario("paper-nominal")
    smooth = {"smooth_torque": True}
    assert compensates_latency(RunSpec(sc, timing="realtime"), **smooth)
    assert not compensates_latency(RunSpec(sc, timing="lockstep"), **smooth)
    off = RunSpec(sc, timing="realtime", latency_compensation="off")
    assert not compensates_latency(off, **smooth)
    assert make_session(RunSpec(sc, timing="lockstep")).predictor is None

    def predicts(controller: str, mode: str = "auto") -> bool:
        spec = RunSpec(sc, controller=controller, timing="realtime", latency_compensation=mode)
        return make_session(spec).predictor is not None

    assert predicts("aqcsm") and predicts("aqcsm-integral") and predicts("pid")
    for switching in ("smc", "smc-bl", "aqcsm-tde", "aqcsm-direct"):
        assert not predicts(switching) and predicts(switching, "on"), switching
    with pytest.raises(ValueError, match="needs timing = 'realtime'"):
        RunSpec(sc, timing="lockstep", latency_compensation="on")
    with pytest.raises(ValueError, match="latency_compensation must be one of"):
        RunSpec(sc, timing="realtime", latency_compensation="maybe")


def _fly(
    seed: int, compensation: str, loss: float = 0.1
) -> tuple[dict[str, float | None], NetLoopResult]:
    spec = RunSpec(
        load_scenario("paper-nominal"), timing="realtime", latency_compensation=compensation
    )
    f = DirectionFaults(loss=loss, jitter_ms=5.0, duplicate=0.01)
    r = run_simulated(spec, LinkFaults.both(f, seed))
    return {a: r.metrics["axes"][a]["settling_time_s"] for a in ("roll", "pitch", "yaw")}, r


def test_without_faults_nothing_is_predicted_and_nothing_changes() -> None:
    spec_on = RunSpec(load_scenario("paper-nominal"), timing="realtime")
    spec_off = RunSpec(
        load_scenario("paper-nominal"), timing="realtime", latency_compensation="off"
    )
    quiet = LinkFaults.both(DirectionFaults(delay_ms=1.0), 0)  # fixed delay: no jitter
    on = run_simulated(spec_on, quiet)
    off = run_simulated(spec_off, quiet)
    assert on.session.predictor is not None and on.session.predictor.stats.predicted == 0
    assert on.session.trace.angle_rad == off.session.trace.angle_rad
    assert on.session.trace.torque_nm == off.session.trace.torque_nm


def test_jittery_lossy_link_settles_with_compensation_and_the_trace_stays_honest() -> None:
    """docs/link.md's case on the simulated clock: 10 % loss, 5 ms jitter, 1 % duplication
    both ways. With compensation every axis settles within 2.5 s; the trace compares each
    measured sample with the reference at the sample's own time (not the predicted one)."""
    for seed in (2, 4):
        times, r = _fly(seed, "auto")
        assert all(t is not None and t <= 2.5 for t in times.values()), (seed, times)
        pred = r.session.predictor
        assert pred is not None
        assert pred.stats.predicted > 1000
        assert 1.0 < pred.stats.horizon_mean_s * 1e3 < 8.0
        trace = r.session.trace
        for t, ref in zip(trace.time_s, trace.ref_rad, strict=True):
            if abs(t - 0.5) < 0.01 or abs(t - 2.0) < 0.01:
                assert ref == r.spec.scenario.reference_at(t)


def test_command_delay_is_bounded_whatever_the_ages() -> None:
    """A starved bridge once took its own backlog for a 1.1 s link: the estimate never
    exceeds max_command_delay_s."""
    p = LatencyPredictor(INERTIA, PredictorConfig(drift=0.0, max_command_delay_s=0.05))
    p.observe(0.0, 0.0)
    for k in range(1, 500):
        p.observe(k * 0.001 + 1.0, k * 0.001)  # every sample a second late
    assert p.command_delay_s() == 0.05
    with pytest.raises(ValueError, match="max command delay"):
        PredictorConfig(max_command_delay_s=2.0)


def test_time_in_the_bridges_own_queue_is_not_taken_for_link_delay() -> None:
    """The session hands the predictor the datagram's arrival at the socket: samples that
    waited 30 ms in the bridge's queue leave the command delay at the link's (zero here)."""
    s = make_session(RunSpec(load_scenario("paper-nominal"), timing="realtime"))
    from tests.test_session import fly, sample

    fly(s)
    for k in range(100):
        queued = 0.03 if k >= 10 else 0.0
        sample(s, 1000 * k, now=k * 0.001 + queued, queued=queued)
    assert s.predictor is not None
    assert s.predictor.command_delay_s() == pytest.approx(0.0, abs=1e-9)
