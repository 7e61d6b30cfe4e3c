"""The bridge session, sans I/O: handshake, sample pairing, stale telemetry, bad values."""

from __future__ import annotations

import math

import pytest

from mavctl.link import codec
from mavctl.link.session import (
    ARMING,
    ATTITUDE_ID,
    CONFIGURING,
    FLYING,
    HIGHRES_IMU_ID,
    WAIT_HEARTBEAT,
)
from mavctl.run.control_loop import BridgeSession
from mavctl.run.runner import RunSpec, make_session
from sitl_plant.scenario import load_scenario

VEH = codec.Encoder(1, 1)


def session(output: str = "torque") -> BridgeSession:
    return make_session(RunSpec(load_scenario("paper-nominal"), output=output))


def stale(s: BridgeSession) -> bool:
    """Read afresh after a call that changes it (a type checker keeps an attribute narrowed by
    an earlier assert across method calls)."""
    return s.stale


def decode(frames: list[bytes]) -> list[codec.Message]:
    d = codec.Decoder()
    return [rx.msg for f in frames for rx in d.feed(f)]


def fly(s: BridgeSession) -> None:
    hb = codec.Heartbeat(codec.MAV_TYPE_QUADROTOR, codec.MAV_AUTOPILOT_GENERIC)
    s.on_datagram(VEH.encode(hb), 0.0)
    ok = codec.MAV_RESULT_ACCEPTED
    for _ in range(2):
        s.on_datagram(VEH.encode(codec.CommandAck(codec.MAV_CMD_SET_MESSAGE_INTERVAL, ok)), 0.0)
    s.on_datagram(VEH.encode(codec.CommandAck(codec.MAV_CMD_COMPONENT_ARM_DISARM, ok)), 0.0)
    assert s.state == FLYING


def sample(
    s: BridgeSession,
    t_us: int,
    now: float = 0.0,
    roll: float = 0.0,
    queued: float = 0.0,
    newer: bool = False,
) -> list[codec.Message]:
    """One sample as the vehicle sends it: ATTITUDE and HIGHRES_IMU in one datagram."""
    pair = VEH.encode(codec.Attitude(t_us // 1000, roll, 0.0, 0.0, 0.0, 0.0, 0.0))
    pair += VEH.encode(codec.HighresImu(t_us, (0.0, 0.0, -9.81), (0.0, 0.0, 0.0)))
    return decode(s.on_datagram(pair, now, queued, newer))


def test_handshake_requests_intervals_then_arms() -> None:
    s = session()
    (hb,) = decode(s.start(0.0))
    assert isinstance(hb, codec.Heartbeat) and s.state == WAIT_HEARTBEAT
    out = decode(s.on_datagram(VEH.encode(codec.Heartbeat(codec.MAV_TYPE_QUADROTOR)), 0.0))
    reqs = [m for m in out if isinstance(m, codec.CommandLong)]
    assert [(m.command, m.params[0], m.params[1]) for m in reqs] == [
        (codec.MAV_CMD_SET_MESSAGE_INTERVAL, 30.0, 1000.0),
        (codec.MAV_CMD_SET_MESSAGE_INTERVAL, 105.0, 1000.0),
    ]
    assert s.state == CONFIGURING
    # unanswered requests are resent by the timer
    again = [m for m in decode(s.handle_timer(0.3)) if isinstance(m, codec.CommandLong)]
    assert len(again) == 2
    ok = codec.MAV_RESULT_ACCEPTED
    ack = codec.CommandAck(codec.MAV_CMD_SET_MESSAGE_INTERVAL, ok)
    s.on_datagram(VEH.encode(ack), 0.0)
    out = decode(s.on_datagram(VEH.encode(ack), 0.0))
    # ACKs do not say which request they answer: after a resend the pairing is not
    # certain, so the whole round is asked again before arming
    assert s.state == CONFIGURING and s.stats.config_rounds == 1
    assert [m.params[0] for m in out if isinstance(m, codec.CommandLong)] == [30.0, 105.0]
    s.on_datagram(VEH.encode(ack), 0.0)
    out = decode(s.on_datagram(VEH.encode(ack), 0.0))
    assert s.state == ARMING and s.stats.duplicate_acks == 0
    assert [m.params[0] for m in out if isinstance(m, codec.CommandLong)] == [1.0]


def test_a_duplicated_ack_datagram_counts_once() -> None:
    s = session()
    s.on_datagram(VEH.encode(codec.Heartbeat(codec.MAV_TYPE_QUADROTOR)), 0.0)
    frame = VEH.encode(codec.CommandAck(codec.MAV_CMD_SET_MESSAGE_INTERVAL, 0))
    s.on_datagram(frame, 0.0)
    s.on_datagram(frame, 0.0)  # the link delivered it twice
    assert s.state == CONFIGURING and s.stats.duplicate_acks == 1


def test_refused_interval_ends_the_session_with_a_reason() -> None:
    s = session()
    s.on_datagram(VEH.encode(codec.Heartbeat(codec.MAV_TYPE_QUADROTOR)), 0.0)
    s.on_datagram(
        VEH.encode(codec.CommandAck(codec.MAV_CMD_SET_MESSAGE_INTERVAL, codec.MAV_RESULT_DENIED)),
        0.0,
    )
    assert s.done and s.error is not None and "refused" in s.error


def test_one_command_per_sample_pair_stamped_with_the_sample_time() -> None:
    s = session()
    fly(s)
    out = sample(s, 0)
    (cmd,) = out
    assert isinstance(cmd, codec.SetActuatorControlTarget) and cmd.time_usec == 0
    (cmd,) = sample(s, 1000)
    assert isinstance(cmd, codec.SetActuatorControlTarget) and cmd.time_usec == 1000
    # a HIGHRES_IMU without its ATTITUDE does nothing
    assert (
        decode(
            s.on_datagram(VEH.encode(codec.HighresImu(5000, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))), 0.0)
        )
        == []
    )


def test_duplicates_and_old_samples_never_move_the_state_back() -> None:
    s = session()
    fly(s)
    sample(s, 0)
    answer = sample(s, 1000)
    # the latest sample again: the same answer again (its command may have been lost),
    # computed once; an older sample: nothing
    assert sample(s, 1000) == answer and sample(s, 500) == []
    assert s.stats.stale_samples_skipped == 2 and s.stats.commands_resent == 1
    assert s.stats.samples == 2
    sample(s, 5000)  # three periods lost
    assert s.stats.missed_periods == 3
    assert s.trace.time_s == [0.0, 0.001, 0.005]


def test_stale_telemetry_stops_commanding_and_is_reported() -> None:
    s = session()
    fly(s)
    sample(s, 0, now=0.0)
    s.handle_timer(0.1)
    assert not s.stale
    s.handle_timer(0.3)  # stale timeout 0.25 s
    assert stale(s) and s.stats.stale_events == 1
    s.handle_timer(0.4)
    assert s.stats.stale_events == 1  # reported once per outage
    sample(s, 1000, now=0.5)
    assert not s.stale


def test_non_finite_telemetry_is_rejected() -> None:
    s = session()
    fly(s)
    (held,) = sample(s, 0, roll=math.nan)
    # never given to the controller; answered with the held (here still zero) torque
    assert isinstance(held, codec.SetActuatorControlTarget) and held.controls[:3] == (0.0,) * 3
    assert s.stats.rejected_values == 1 and s.stats.samples == 0
    assert s.stats.commands_held == 1


def test_outputs_encode_the_three_command_paths() -> None:
    for output, kind in [
        ("torque", codec.SetActuatorControlTarget),
        ("motors", codec.HilActuatorControls),
        ("attitude-target", codec.SetAttitudeTarget),
    ]:
        s = session(output)
        fly(s)
        (cmd,) = sample(s, 0)
        assert isinstance(cmd, kind)
    s = session("motors")
    fly(s)
    (cmd,) = sample(s, 0)
    assert isinstance(cmd, codec.HilActuatorControls)
    assert all(0.0 <= c <= 1.0 for c in cmd.controls[:4])
    assert sum(cmd.controls[:4]) > 0.0  # hover thrust


def test_session_finishes_and_disarms_after_the_duration() -> None:
    s = session()
    fly(s)
    out: list[codec.Message] = []
    t = 0
    while not s.done:
        out = sample(s, t)
        t += 1000
    assert any(
        isinstance(m, codec.CommandLong)
        and m.command == codec.MAV_CMD_COMPONENT_ARM_DISARM
        and m.params[0] == 0.0
        for m in out
    )
    assert s.trace.time_s[-1] >= 5.0


def test_a_refused_sample_is_answered_with_the_held_torque_so_lockstep_goes_on() -> None:
    s = session()
    fly(s)
    (first,) = sample(s, 0, roll=0.1)
    assert isinstance(first, codec.SetActuatorControlTarget)
    # body rates beyond any plausible value: refused, never given to the controller
    out = s.on_datagram(VEH.encode(codec.Attitude(1, 0.1, 0.0, 0.0, 5000.0, 0.0, 0.0)), 0.0)
    out += s.on_datagram(
        VEH.encode(codec.HighresImu(1000, (0.0, 0.0, -9.81), (5000.0, 0.0, 0.0))), 0.0
    )
    (held,) = decode(out)
    assert isinstance(held, codec.SetActuatorControlTarget)
    assert held.time_usec == 1000  # answers the refused sample: the vehicle may step
    assert held.controls[:3] == first.controls[:3]  # the last torque, held
    assert s.stats.rejected_values == 1 and s.stats.commands_held == 1
    assert s.stats.samples == 1  # the controller ran once only


def realtime_session() -> BridgeSession:
    s = make_session(
        RunSpec(load_scenario("paper-nominal"), timing="realtime", latency_compensation="off")
    )
    fly(s)
    return s


def test_realtime_samples_older_than_the_stale_timeout_are_dropped_not_answered() -> None:
    """A bridge resumed after a stall finds its queue full of old samples: it drops them
    (counted, one event per run of drops) and answers the first fresh one."""
    s = realtime_session()
    assert sample(s, 0, now=0.0)  # answered: sets the clock floor
    answers = [sample(s, 1000 * k, now=3.0, queued=3.0 - 0.001 * k) for k in range(1, 50)]
    assert not any(answers)
    h = s.health
    assert h.dropped_stale_samples == 49 and h.max_queue_wait_s == pytest.approx(2.999)
    assert [e["kind"] for e in h.events].count("dropped-stale") == 1
    assert h.behind_s == 0.0 or "behind" in [e["kind"] for e in h.events]
    assert sample(s, 3_000_000, now=3.0)  # fresh again: answered


def test_realtime_late_and_superseded_samples_are_skipped_and_make_the_session_behind() -> None:
    s = realtime_session()
    sample(s, 0, now=0.0)
    assert not sample(s, 1000, now=0.001, newer=True)  # a newer one waits behind it
    assert not sample(s, 2000, now=0.002 + 0.08, queued=0.08)  # 80 ms in our queue: late
    assert sample(s, 90_000, now=0.090)  # on time
    h = s.health
    assert h.dropped_late_samples == 1 and h.superseded_samples == 1
    assert h.dropped_stale_samples == 0
    assert [e["kind"] for e in h.events] == ["behind"]


def test_lockstep_never_drops_old_samples() -> None:
    s = session()
    fly(s)
    sample(s, 0, now=0.0)
    assert sample(s, 1000, now=10.0, queued=5.0)  # lockstep: time is the vehicle's
    assert s.health.dropped_stale_samples == 0 and s.health.events == []


def _behind_for(s: BridgeSession, seconds: float, t0: float = 0.0) -> list[bytes]:
    """Feed samples at 1 kHz of which the bridge answers only every third (superseded)."""
    out: list[bytes] = []
    for k in range(int(seconds * 1000)):
        t = t0 + k * 0.001
        pair = VEH.encode(codec.Attitude(round(t * 1000), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        pair += VEH.encode(codec.HighresImu(round(t * 1e6), (0.0, 0.0, -9.81), (0.0,) * 3))
        out += s.on_datagram(pair, t, 0.0, k % 3 != 0)
    return out


def test_behind_for_long_enough_asks_for_half_the_rate_and_reads_the_ack() -> None:
    s = realtime_session()
    out = decode(_behind_for(s, 1.2))
    asks = [m for m in out if isinstance(m, codec.CommandLong)]
    assert [int(m.params[0]) for m in asks] == [ATTITUDE_ID, HIGHRES_IMU_ID]
    assert all(m.command == codec.MAV_CMD_SET_MESSAGE_INTERVAL for m in asks)
    assert {m.params[1] for m in asks} == {2000.0}  # 500 Hz
    assert s.health.granted_rate_hz == 1000.0  # not before the vehicle says so
    ok = codec.MAV_RESULT_ACCEPTED
    for _ in asks:
        s.on_datagram(VEH.encode(codec.CommandAck(codec.MAV_CMD_SET_MESSAGE_INTERVAL, ok)), 1.2)
    h = s.health
    assert h.granted_rate_hz == 500.0 and h.requested_rate_hz == 1000.0
    kinds = [e["kind"] for e in h.events]
    assert kinds == ["behind", "rate-requested", "rate-granted"]


def test_a_refused_lower_rate_is_said_and_not_asked_again() -> None:
    s = realtime_session()
    asks = [m for m in decode(_behind_for(s, 1.2)) if isinstance(m, codec.CommandLong)]
    assert asks
    denied = codec.MAV_RESULT_DENIED
    s.on_datagram(VEH.encode(codec.CommandAck(codec.MAV_CMD_SET_MESSAGE_INTERVAL, denied)), 1.2)
    assert s.health.granted_rate_hz == 1000.0
    assert [e["kind"] for e in s.health.events][-1] == "rate-refused"
    later = decode(_behind_for(s, 1.5, t0=1.2) + s.handle_timer(2.8))
    assert not any(isinstance(m, codec.CommandLong) for m in later)
    assert s.state == FLYING  # a refused lower rate does not end the flight
