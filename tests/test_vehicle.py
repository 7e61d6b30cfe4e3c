"""The simulated vehicle's MAVLink behaviour, driven sans I/O (no sockets, no clocks)."""

from __future__ import annotations

import math

import pytest

from mavctl.frames import euler_zyx_from_quat
from mavctl.link import codec
from sitl_plant.scenario import load_scenario
from sitl_plant.vehicle import Vehicle, VehicleConfig, plant_params_for

GCS = codec.Encoder(255, 190)


def vehicle(timing: str = "lockstep", scenario: str = "paper-nominal", **kw: float) -> Vehicle:
    sc = load_scenario(scenario)
    return Vehicle(sc, plant_params_for(sc), VehicleConfig(timing=timing, **kw))  # type: ignore[arg-type]


def decode(frames: list[bytes]) -> list[codec.Message]:
    d = codec.Decoder()
    return [rx.msg for f in frames for rx in d.feed(f)]


def command(v: Vehicle, cmd: int, *params: float) -> list[codec.Message]:
    p = (tuple(params) + (0.0,) * 7)[:7]
    return decode(v.on_datagram(GCS.encode(codec.CommandLong(cmd, p)), 0.0))  # type: ignore[arg-type]


# The vehicle's state read afresh after a call that changes it: a type checker keeps an
# attribute or property narrowed by an earlier assert across method calls.
def armed(v: Vehicle) -> bool:
    return v.armed


def ready(v: Vehicle) -> bool:
    return v.lockstep_ready


def in_failsafe(v: Vehicle) -> bool:
    return v.failsafe


def arm(v: Vehicle) -> list[codec.Message]:
    return command(v, codec.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)


def test_greeting_is_a_quadrotor_heartbeat_disarmed() -> None:
    (hb,) = decode(vehicle().greet())
    assert isinstance(hb, codec.Heartbeat)
    assert hb.type == codec.MAV_TYPE_QUADROTOR and not hb.armed
    assert hb.system_status == codec.MAV_STATE_STANDBY


def test_arming_is_acknowledged_and_announced() -> None:
    v = vehicle()
    out = arm(v)
    acks = [m for m in out if isinstance(m, codec.CommandAck)]
    texts = [m.text for m in out if isinstance(m, codec.Statustext)]
    assert acks == [codec.CommandAck(codec.MAV_CMD_COMPONENT_ARM_DISARM, codec.MAV_RESULT_ACCEPTED)]
    assert texts == ["armed"] and v.armed
    (hb,) = decode(v.greet())
    assert isinstance(hb, codec.Heartbeat) and hb.armed
    out = command(v, codec.MAV_CMD_COMPONENT_ARM_DISARM, 0.0)
    assert not armed(v) and "disarmed" in [m.text for m in out if isinstance(m, codec.Statustext)]


def test_message_interval_is_honoured_and_bad_requests_refused() -> None:
    v = vehicle()
    att = codec.message_id(codec.Attitude)
    (ack,) = [
        m
        for m in command(v, codec.MAV_CMD_SET_MESSAGE_INTERVAL, att, 2000)
        if isinstance(m, codec.CommandAck)
    ]
    assert ack.result == codec.MAV_RESULT_ACCEPTED and v.period_us == 2000
    for msgid, interval, result in [
        (codec.message_id(codec.CommandAck), 1000, codec.MAV_RESULT_UNSUPPORTED),
        (att, 10, codec.MAV_RESULT_DENIED),  # faster than 10 kHz
        (att, -1, codec.MAV_RESULT_DENIED),  # ATTITUDE is the loop's clock
        (att, math.nan, codec.MAV_RESULT_DENIED),
    ]:
        acks = [
            m
            for m in command(v, codec.MAV_CMD_SET_MESSAGE_INTERVAL, msgid, interval)
            if isinstance(m, codec.CommandAck)
        ]
        assert acks[0].result == result
    assert command(v, 12345)[0] == codec.CommandAck(12345, codec.MAV_RESULT_UNSUPPORTED)


def test_realtime_streams_come_at_the_requested_rates() -> None:
    v = vehicle("realtime")
    command(v, codec.MAV_CMD_SET_MESSAGE_INTERVAL, codec.message_id(codec.Attitude), 5000)  # 200 Hz
    command(
        v, codec.MAV_CMD_SET_MESSAGE_INTERVAL, codec.message_id(codec.HighresImu), 10000
    )  # 100 Hz
    arm(v)
    counts: dict[str, int] = {}
    for k in range(1, 401):  # 2 s in 5 ms periods
        for m in decode(v.advance_to(k * 0.005)):
            counts[type(m).__name__] = counts.get(type(m).__name__, 0) + 1
    # every stream starts at arming; the first sample of the slower ones is due at once
    assert counts["Attitude"] == 400
    assert counts["HighresImu"] == 201
    assert counts["Heartbeat"] == 3 and counts["SystemTime"] == 3  # at 0, 1 and 2 s
    assert counts["AttitudeQuaternion"] == 21


def test_lockstep_time_moves_only_with_answers() -> None:
    v = vehicle()
    assert not v.lockstep_ready  # not armed: time frozen
    arm(v)
    first = decode(v.step_lockstep())
    att = [m for m in first if isinstance(m, codec.Attitude)]
    imu = [m for m in first if isinstance(m, codec.HighresImu)]
    assert att and imu and att[0].time_boot_ms == 0
    assert not v.lockstep_ready and v.step_lockstep() == []
    # a command for some other sample does not release the step
    v.on_datagram(GCS.encode(codec.SetActuatorControlTarget(999, (0.0,) * 8)), 0.0)
    assert not ready(v)
    v.on_datagram(GCS.encode(codec.SetActuatorControlTarget(imu[0].time_usec, (0.0,) * 8)), 0.0)
    assert ready(v)
    nxt = decode(v.step_lockstep())
    (a2,) = [m for m in nxt if isinstance(m, codec.Attitude)]
    assert a2.time_boot_ms == v.period_us // 1000 == 20  # default 50 Hz ATTITUDE


def test_ideal_torque_command_moves_the_vehicle_and_clipping_is_reported() -> None:
    v = vehicle()
    arm(v)
    v.step_lockstep()
    out = decode(
        v.on_datagram(
            GCS.encode(codec.SetActuatorControlTarget(0, (1.5, 0, 0, 0.5, 0, 0, 0, 0))), 0.0
        )
    )
    assert any(isinstance(m, codec.Statustext) and m.text.startswith("saturation") for m in out)
    v.step_lockstep()
    # clipped to full scale (5 N·m) over one 20 ms period: p = 5 / Ixx * 0.02
    assert v.state.p == pytest.approx(5.0 / 8.85e-3 * 0.02, rel=1e-3)
    assert v.stats.torque_saturated_steps == 1


def test_non_finite_commands_are_rejected() -> None:
    v = vehicle()
    arm(v)
    v.step_lockstep()
    v.on_datagram(GCS.encode(codec.SetActuatorControlTarget(0, (math.nan,) + (0.0,) * 7)), 0.0)
    v.on_datagram(GCS.encode(codec.HilActuatorControls(0, (math.inf,) + (0.0,) * 15)), 0.0)
    q = (0.5, 0.5, 0.5, 0.9)  # not a unit quaternion
    v.on_datagram(GCS.encode(codec.SetAttitudeTarget(0, q, (0.0, 0.0, 0.0), 0.5)), 0.0)
    assert v.stats.commands_rejected == 3 and not v.lockstep_ready


def test_realtime_failsafe_levels_the_vehicle_and_says_so() -> None:
    sc = load_scenario("paper-nominal")
    from dataclasses import replace

    tilted = replace(sc, initial_rad=(math.radians(20.0), math.radians(-15.0), 0.3))
    v = Vehicle(
        tilted, plant_params_for(tilted), VehicleConfig(timing="realtime", failsafe_timeout_s=0.5)
    )
    arm(v)
    texts: list[str] = []
    status: list[int] = []
    for k in range(1, 301):  # 3 s, no command at all
        for m in decode(v.advance_to(k * 0.01)):
            if isinstance(m, codec.Statustext):
                texts.append(m.text)
            if isinstance(m, codec.Heartbeat):
                status.append(m.system_status)
    assert v.failsafe and v.stats.failsafe_events == 1
    assert any(t.startswith("failsafe") for t in texts)
    assert codec.MAV_STATE_CRITICAL in status
    roll, pitch, yaw = euler_zyx_from_quat(v.state.quat)
    assert abs(roll) < math.radians(1.0) and abs(pitch) < math.radians(1.0)
    assert yaw == pytest.approx(0.3, abs=math.radians(2.0))  # yaw held
    # a fresh command clears it
    fresh = codec.SetActuatorControlTarget(v.time_us, (0.0,) * 8)  # answers the latest sample
    out = decode(v.on_datagram(GCS.encode(fresh), 0.0))
    assert not in_failsafe(v) and any(
        isinstance(m, codec.Statustext) and "cleared" in m.text for m in out
    )


def test_no_failsafe_in_realtime_while_commands_keep_coming() -> None:
    v = vehicle("realtime")
    arm(v)
    for k in range(1, 201):
        v.advance_to(k * 0.01)
        v.on_datagram(GCS.encode(codec.SetActuatorControlTarget(v.time_us, (0.0,) * 8)), 0.0)
    assert not v.failsafe


def test_attitude_target_rates_are_flown_by_the_inner_loop() -> None:
    v = vehicle()
    arm(v)
    v.step_lockstep()
    for _ in range(50):  # 1 s at 50 Hz
        att = codec.SetAttitudeTarget(
            v.time_us // 1000,
            (1.0, 0.0, 0.0, 0.0),
            (0.0, 0.0, 0.5),
            0.5,
            codec.ATTITUDE_TARGET_IGNORE_ATTITUDE,
        )
        v.on_datagram(GCS.encode(att), 0.0)
        v.step_lockstep()
    assert v.state.r == pytest.approx(0.5, abs=0.02)
    assert abs(v.state.p) < 1e-3 and abs(v.state.q) < 1e-3


def test_realtime_gap_after_a_stall_is_integrated_in_bounded_steps_as_failsafe() -> None:
    """A plant process paused 3 s wakes and advances over the whole gap: in steps of at
    most max_integration_step_s, the failsafe checked before each, so the held command
    acts only until the failsafe time-out and the vehicle levels itself for the rest
    (one step over the gap spun it at 127 rad/s)."""
    v = vehicle("realtime", failsafe_timeout_s=0.5)
    arm(v)
    v.advance_to(0.001)
    roll_torque = codec.SetActuatorControlTarget(v.time_us, (0.3, 0.0, 0.0, 0.5) + (0.0,) * 4)
    v.on_datagram(GCS.encode(roll_torque), 0.0)
    v.advance_to(3.001)  # the stall: one call over 3 s
    assert v.link.gap_substeps >= 299  # 10 ms steps
    assert v.failsafe and v.link.failsafe_seconds == pytest.approx(2.5, abs=0.011)
    assert max(abs(w) for w in v.state.rate_frd_rad_s) < 1.0
    roll, pitch, _ = euler_zyx_from_quat(v.state.quat)
    assert abs(roll) < math.radians(5.0) and abs(pitch) < math.radians(5.0)


def test_realtime_setpoints_older_than_the_maximum_age_are_refused() -> None:
    v = vehicle("realtime", max_setpoint_age_s=0.5)
    arm(v)
    v.advance_to(2.0)
    old = codec.SetActuatorControlTarget(v.time_us - 600_000, (0.5,) + (0.0,) * 7)
    v.on_datagram(GCS.encode(old), 0.0)
    assert v.link.expired_commands == 1 and v.stats.commands == 0
    recent = codec.SetActuatorControlTarget(v.time_us - 400_000, (0.5,) + (0.0,) * 7)
    v.on_datagram(GCS.encode(recent), 0.0)
    assert v.link.expired_commands == 1 and v.stats.commands == 1
    with pytest.raises(ValueError, match="max setpoint age"):
        VehicleConfig(max_setpoint_age_s=0.0)


def test_lockstep_setpoints_have_no_maximum_age() -> None:
    v = vehicle("lockstep", max_setpoint_age_s=0.001)
    arm(v)
    v.step_lockstep()
    for _ in range(10):
        v.on_datagram(GCS.encode(codec.SetActuatorControlTarget(v.time_us, (0.0,) * 8)), 0.0)
        v.step_lockstep()
    v.on_datagram(GCS.encode(codec.SetActuatorControlTarget(v.time_us - 5000, (0.0,) * 8)), 0.0)
    assert v.link.expired_commands == 0
