"""The mappings of `mavctl run` towards a real autopilot (mavctl.run.vehicle_link), pure: the
AQCSM gain bound from the loop's delay, and the model of ArduCopter's onboard attitude
target that a body-rate setpoint moves."""

from __future__ import annotations

import dataclasses
import math

import pytest

from mavctl.control.aqcsm import AqcsmParams
from mavctl.frames import (
    quat_conjugate,
    quat_from_axis_angle,
    quat_from_euler_zyx,
    quat_multiply,
    quat_normalize,
    quat_to_rotation_vector,
)
from mavctl.link import codec
from mavctl.run.control_loop import OnboardTargetSession, onboard_target
from mavctl.run.runner import RunSpec, make_session
from mavctl.run.vehicle_link import ARDUCOPTER_SITL_QUAD, delay_bounded_alpha_max, profile_spec
from sitl_plant.scenario import load_scenario


def _spec(controller: str = "aqcsm", **options: object) -> RunSpec:
    spec = RunSpec(load_scenario("ardupilot-roll"), controller=controller, timing="realtime")
    spec = profile_spec(spec, "ardupilot", 200.0)
    return dataclasses.replace(spec, controller_options=dict(options))


LIMIT = (0.44, 0.44, 0.22)  # N·m, about ArduCopter SITL's I x ATC_ACCEL_*_MAX


def test_alpha_bound_is_epsilon_inertia_over_the_squared_loop_delay() -> None:
    spec = _spec()
    prm = AqcsmParams()
    got = delay_bounded_alpha_max(spec, 0.005, LIMIT)
    assert got is not None
    bound, window = got
    tau = 0.005 + 0.005  # the period at 200 Hz + the round trip
    inertia = ARDUCOPTER_SITL_QUAD.inertia_diag()
    for i in (0, 1):  # roll and pitch; yaw keeps its own
        assert bound[i] == pytest.approx(prm.epsilon[i] * inertia[i] / tau**2)
        assert bound[i] > prm.lambda_[i] * LIMIT[i]  # inside the window
    assert bound[2] == prm.alpha_max[2]
    assert window
    # a longer delay: a lower bound ...
    slower = delay_bounded_alpha_max(_spec(), 0.008, LIMIT)
    assert slower is not None and all(slower[0][i] < bound[i] for i in (0, 1))
    # ... but where it would fall under lambda x the torque limit, the loop leaves no
    # window: that axis keeps the controller's own alpha_max
    far = delay_bounded_alpha_max(_spec(), 0.030, LIMIT)
    assert far is not None and not far[1]
    assert far[0] == prm.alpha_max
    mixed = delay_bounded_alpha_max(_spec(), 0.012, (0.44, 0.01, 0.01))
    assert mixed is not None and not mixed[1]
    assert mixed[0][0] == prm.alpha_max[0] and mixed[0][1] < prm.alpha_max[1]
    # nor over the controller's own alpha_max
    fast = delay_bounded_alpha_max(profile_spec(spec, "ardupilot", 1e4), 0.0, LIMIT)
    assert fast is not None and fast[0] == prm.alpha_max
    # the operator's epsilon and lambda are the ones used; their alpha_max is kept as given
    wider = delay_bounded_alpha_max(_spec(epsilon=0.04), 0.005, LIMIT)
    assert wider is not None and wider[0][0] == pytest.approx(2.0 * bound[0])
    slow = delay_bounded_alpha_max(_spec(lambda_=[0.5, 0.5, 0.5]), 0.030, LIMIT)
    assert slow is not None and slow[0][0] == pytest.approx(prm.epsilon[0] * inertia[0] / 0.035**2)
    assert delay_bounded_alpha_max(_spec(alpha_max=3.0), 0.005, LIMIT) is None
    # only the integral law drives the torque's rate of change
    for other in ("pid", "aqcsm-tde", "aqcsm-direct", "smc"):
        assert delay_bounded_alpha_max(_spec(other), 0.005, LIMIT) is None


def test_onboard_target_session_makes_the_rate_loop_see_the_mapped_rate() -> None:
    """ArduCopter's body-rate input as modelled: the rate (slewed by ATC_ACCEL_*_MAX) moves
    an attitude target; its rate loop is fed that rate + ATC_ANG_P x (target - attitude).
    Flown against that model, the rate its rate loop sees must be w + tau / (I bw)."""
    params = {"ATC_ANG_RLL_P": 4.5, "ATC_ANG_PIT_P": 4.5, "ATC_ANG_YAW_P": 4.5}
    params |= {"ATC_ACCEL_R_MAX": 110000.0, "ATC_ACCEL_P_MAX": 110000.0}
    params |= {"ATC_ACCEL_Y_MAX": 27000.0}
    model = onboard_target(params)
    assert model is not None
    assert onboard_target(params | {"ATC_RATE_FF_ENAB": 0.0}) is None
    # (no latency compensation: the session's attitude is then the sample's, as here)
    spec = dataclasses.replace(_spec(), output="attitude-target", latency_compensation="off")
    session = make_session(spec, session_type=OnboardTargetSession, use_highres_imu=False)
    assert isinstance(session, OnboardTargetSession)
    session.onboard = model
    q0 = quat_from_euler_zyx(0.01, -0.02, 0.3)  # the target held at hand-over
    session.start_target(q0)
    dec = codec.Decoder()
    q_target = q0  # the vehicle's own, integrated from what it receives
    period_us = 5000
    inertia = ARDUCOPTER_SITL_QUAD.inertia_diag()
    bw = session.config.rate_loop_bandwidth_rad_s
    last: tuple[float, float, float] | None = None
    seen = 0
    session.start(0.0)
    enc = codec.Encoder(1, 1)
    hb = codec.Heartbeat(2, codec.MAV_AUTOPILOT_ARDUPILOTMEGA, 129, 20, codec.MAV_STATE_ACTIVE)
    out = session.on_datagram(enc.encode(hb), 0.0)
    for _ in range(5):  # acknowledge what it asks (stream rate, arming) until it flies
        commands = [r.msg for d in out for r in dec.feed(d)]
        acks = [
            codec.CommandAck(c.command, codec.MAV_RESULT_ACCEPTED, 255, 191)
            for c in commands
            if isinstance(c, codec.CommandLong)
        ]
        out = [d for a in acks for d in session.on_datagram(enc.encode(a), 0.0)]
    assert session.state == "flying"
    for k in range(200):
        t = k * period_us * 1e-6
        roll, pitch, yaw = 0.01 + 0.1 * math.sin(3 * t), -0.02 + 0.05 * t, 0.3
        w = (0.3 * math.cos(3 * t), 0.05, 0.0)
        if last is not None:  # the vehicle integrates the last rate over the period
            n = math.sqrt(sum(v * v for v in last))
            q_target = quat_normalize(
                quat_multiply(q_target, quat_from_axis_angle(last, n * period_us * 1e-6))
            )
        att = codec.Attitude((k + 1) * period_us // 1000, roll, pitch, yaw, *w)
        out = session.on_datagram(enc.encode(att), t)
        sent = [
            r.msg for d in out for r in dec.feed(d) if isinstance(r.msg, codec.SetAttitudeTarget)
        ]
        if not sent:
            continue
        sp = sent[-1]
        rate = sp.body_rate_frd_rad_s
        q_meas = quat_from_euler_zyx(roll, pitch, yaw)
        err = quat_to_rotation_vector(quat_multiply(quat_conjugate(q_meas), q_target))
        seen_by_rate_loop = [rate[i] + model.angle_p_1_s[i] * err[i] for i in range(3)]
        meas = session.last_measurement
        assert meas is not None
        torque = session.trace.torque_nm[-1]
        mapped = [w[i] + torque[i] / (inertia[i] * bw[i]) for i in range(3)]
        # within the vehicle's slew of the rate, the term is cancelled
        slew = [a * period_us * 1e-6 for a in model.accel_max_rad_s2 or (math.inf,) * 3]
        if last is not None and all(abs(rate[i] - last[i]) < 0.99 * slew[i] for i in range(3)):
            assert seen_by_rate_loop == pytest.approx(mapped, abs=2e-3)
            seen += 1
        last = rate
    assert seen > 100
