"""Hostile peers on the plant's link: who may command, what a stranger's frame does.

Each test is one attack of the adversarial list in docs/link.md ("Attacks and outcomes"):
the attacker is another source (another UDP address) in the same process, so the tests
are deterministic. They fail on a plant that decides from a frame's ids alone.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import pytest

from mavctl.link import codec
from mavctl.link.signing import SigningConfig, key_from_passphrase
from sitl_plant.scenario import load_scenario
from sitl_plant.vehicle import (
    ATTITUDE_ID,
    HIGHRES_IMU_ID,
    Vehicle,
    VehicleConfig,
    plant_params_for,
)

BRIDGE_ADDR = ("127.0.0.1", 40000)
ATTACKER_ADDR = ("127.0.0.1", 40001)
BRIDGE = codec.Encoder(255, 191)
SPOOF = codec.Encoder(255, 191)  # the very same ids, from another address
MAVSDK = codec.Encoder(245, 190)
STRANGER = codec.Encoder(42, 1)
ARM = codec.CommandLong(codec.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,) + (0.0,) * 6)
DISARM = codec.CommandLong(codec.MAV_CMD_COMPONENT_ARM_DISARM, (0.0,) + (0.0,) * 6)


def vehicle(timing: str = "realtime", **kw: object) -> Vehicle:
    sc = load_scenario("paper-nominal")
    return Vehicle(sc, plant_params_for(sc), VehicleConfig(timing=timing, **kw))  # type: ignore[arg-type]


def armed(v: Vehicle) -> bool:
    """Read afresh after a call that changes it (a type checker keeps an attribute narrowed by
    an earlier assert across method calls)."""
    return v.armed


def acks(frames: list[bytes]) -> list[codec.CommandAck]:
    dec = codec.Decoder()
    return [rx.msg for f in frames for rx in dec.feed(f) if isinstance(rx.msg, codec.CommandAck)]


def flying(timing: str = "realtime") -> Vehicle:
    v = vehicle(timing)
    v.on_datagram(BRIDGE.encode(ARM), 0.0, BRIDGE_ADDR)
    assert v.armed and v.commander == (BRIDGE_ADDR, 255, 191)
    v.advance_to(0.01) if timing == "realtime" else v.step_lockstep()
    return v


def fly_bridge(v: Vehicle, seconds: float, control: float = 0.0) -> None:
    """The genuine bridge commands a small torque each millisecond of vehicle time."""
    for _ in range(round(seconds * 1000)):
        v.on_datagram(
            BRIDGE.encode(
                codec.SetActuatorControlTarget(v.time_us, (control, 0.0, 0.0, 0.5) + (0.0,) * 4)
            ),
            v.time_s,
            BRIDGE_ADDR,
        )
        v.advance_to(v.time_s + 0.001)


def tilt_deg(v: Vehicle) -> float:
    _w, x, y, _z = v.state.quat
    # angle between body z and NED down
    return math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y)))))


def test_spoofed_full_scale_torque_from_another_address_does_nothing() -> None:
    v = flying()
    for _ in range(2000):
        t = v.time_us
        spoof = SPOOF.encode(codec.SetActuatorControlTarget(t, (1.0, 1.0, 1.0, 1.0) + (0.0,) * 4))
        v.on_datagram(spoof, v.time_s, ATTACKER_ADDR)
        fly_bridge(v, 0.001)
    assert v.link.refused_commander == 2000
    assert tilt_deg(v) < 1.0 and v.armed


def test_spoofed_motor_and_attitude_target_commands_do_nothing() -> None:
    v = flying()
    for _ in range(1000):
        t = v.time_us
        motors = SPOOF.encode(codec.HilActuatorControls(t, (1.0, 0.0, 1.0, 0.0) + (0.0,) * 12))
        q = (0.0, 1.0, 0.0, 0.0)  # upside down
        att = SPOOF.encode(codec.SetAttitudeTarget(t // 1000, q, (0.0, 0.0, 0.0), 1.0))
        v.on_datagram(motors + att, v.time_s, ATTACKER_ADDR)
        fly_bridge(v, 0.001)
    assert v.link.refused_commander == 2000
    assert tilt_deg(v) < 1.0


def test_spoofed_disarm_is_denied_and_answered_to_the_sender_only() -> None:
    v = flying()
    out = v.on_datagram(SPOOF.encode(DISARM), v.time_s, ATTACKER_ADDR)
    assert v.armed
    assert not acks(out)  # nothing for every peer
    (ack,) = acks(v.direct)
    assert ack.result == codec.MAV_RESULT_DENIED and ack.target_system == 255
    assert v.link.denied_commands == 1
    # the genuine commander still disarms, which releases the vehicle
    out = v.on_datagram(BRIDGE.encode(DISARM), v.time_s, BRIDGE_ADDR)
    assert not armed(v) and v.commander is None
    assert [a.result for a in acks(out)] == [codec.MAV_RESULT_ACCEPTED]


def test_spoofed_message_interval_cannot_switch_the_control_stream_off() -> None:
    v = flying()
    period = v.streams[HIGHRES_IMU_ID].interval_us
    off = codec.CommandLong(codec.MAV_CMD_SET_MESSAGE_INTERVAL, (HIGHRES_IMU_ID, -1.0) + (0.0,) * 5)
    v.on_datagram(SPOOF.encode(off), v.time_s, ATTACKER_ADDR)
    assert v.streams[HIGHRES_IMU_ID].interval_us == period
    assert [a.result for a in acks(v.direct)] == [codec.MAV_RESULT_DENIED]


def test_ids_outside_the_accepted_set_are_denied_even_before_binding() -> None:
    v = vehicle()
    v.on_datagram(STRANGER.encode(ARM), 0.0, ATTACKER_ADDR)
    assert not v.armed and v.commander is None and v.link.foreign_sender == 1
    assert [a.result for a in acks(v.direct)] == [codec.MAV_RESULT_DENIED]
    v.on_datagram(MAVSDK.encode(ARM), 0.0, BRIDGE_ADDR)  # 245 is accepted by default
    assert armed(v) and v.commander == (BRIDGE_ADDR, 245, 190)


def test_the_commander_is_bound_to_its_address_and_ids() -> None:
    v = flying()
    # the same address but other ids (another component of that host) is not the commander
    v.on_datagram(MAVSDK.encode(DISARM), v.time_s, BRIDGE_ADDR)
    assert v.armed and v.link.refused_commander == 1


def test_a_rate_raised_for_one_flight_is_reset_after_it() -> None:
    v = flying()
    fast = codec.CommandLong(
        codec.MAV_CMD_SET_MESSAGE_INTERVAL, (codec.message_id(codec.Heartbeat), 1000.0) + (0.0,) * 5
    )
    v.on_datagram(BRIDGE.encode(fast), v.time_s, BRIDGE_ADDR)
    hb = codec.message_id(codec.Heartbeat)
    assert v.streams[hb].interval_us == 1000
    v.on_datagram(BRIDGE.encode(DISARM), v.time_s, BRIDGE_ADDR)
    assert v.streams[hb].interval_us == 1_000_000


def test_message_intervals_have_floors_and_a_stream_budget() -> None:
    v = vehicle()
    enc = BRIDGE

    def ask(msgid: float, interval_us: float) -> int:
        cmd = codec.CommandLong(
            codec.MAV_CMD_SET_MESSAGE_INTERVAL, (msgid, interval_us) + (0.0,) * 5
        )
        out = v.on_datagram(enc.encode(cmd), 0.0, BRIDGE_ADDR)
        return acks(out)[0].result

    hb = codec.message_id(codec.Heartbeat)
    assert ask(hb, 100.0) == codec.MAV_RESULT_DENIED  # below the 1 ms floor of other streams
    assert ask(ATTITUDE_ID, 100.0) == codec.MAV_RESULT_ACCEPTED  # 10 kHz control stream
    assert ask(HIGHRES_IMU_ID, 100.0) == codec.MAV_RESULT_ACCEPTED
    # seven streams at their floors would exceed the per-copy budget: the last are refused
    results = [ask(m, 1000.0) for m in v.streams if m not in (ATTITUDE_ID, HIGHRES_IMU_ID)]
    assert codec.MAV_RESULT_DENIED in results
    assert v.stream_bytes_per_s() <= 1_500_000
    assert v.link.denied_intervals >= 2
    assert ask(hb, 3e38) == codec.MAV_RESULT_DENIED and ask(2.0**40, 1e4) == codec.MAV_RESULT_DENIED


def test_with_signing_the_first_authenticated_frame_binds_and_unsigned_is_ignored() -> None:
    key = key_from_passphrase("test key")
    cfg = SigningConfig(key)
    v = vehicle()
    v.decoder.verifier = cfg.verifier(lambda: 1.8e9)
    signed = codec.Encoder(255, 191)
    signed.signer = cfg.signer(lambda: 1.8e9)
    v.on_datagram(STRANGER.encode(ARM), 0.0, ATTACKER_ADDR)  # unsigned: never decoded
    hb = signed.encode(codec.Heartbeat())
    v.on_datagram(hb, 0.0, BRIDGE_ADDR)
    assert v.commander == (BRIDGE_ADDR, 255, 191) and v.last_authenticated
    assert not v.armed
    # another key holder on another address cannot take over
    other = codec.Encoder(255, 191)
    other.signer = SigningConfig(key, link_id=1).signer(lambda: 1.8e9)
    v.on_datagram(other.encode(ARM), 0.0, ATTACKER_ADDR)
    assert not v.armed and v.link.refused_commander == 1
    v.on_datagram(signed.encode(ARM), 0.0, BRIDGE_ADDR)
    assert v.armed


# ---------------------------------------------------------------------------------------
# Signing: a key holder with a wrong clock


def test_a_far_future_signed_timestamp_is_refused_and_does_not_lock_the_stream() -> None:
    """One frame with the right key and a timestamp an hour ahead used to make every
    later genuine frame of the stream a 'replay' (the vehicle stayed in failsafe)."""
    from mavctl.link.signing import MAX_FUTURE_TICKS, Signer, Verifier, ticks_of

    key = key_from_passphrase("k")
    now = 1.8e9
    genuine = codec.Encoder(255, 191)
    genuine.signer = Signer(key, 0, lambda: now)
    wrong_clock = codec.Encoder(255, 191)
    wrong_clock.signer = Signer(key, 0, lambda: now + 3600.0)
    dec = codec.Decoder()
    verifier = Verifier(key, lambda: now)
    dec.verifier = verifier
    assert len(dec.feed(genuine.encode(codec.Heartbeat()))) == 1
    assert dec.feed(wrong_clock.encode(codec.Heartbeat())) == []
    assert verifier.stats.future_timestamp == 1
    for _ in range(100):
        assert len(dec.feed(genuine.encode(codec.Heartbeat()))) == 1
    assert verifier.stats.replayed == 0
    # within the tolerance (a signer restarted from its state file starts ahead) it passes
    ahead = codec.Encoder(255, 191)
    ahead.signer = Signer(key, 1, lambda: now + 0.9 * MAX_FUTURE_TICKS / 100_000)
    assert len(dec.feed(ahead.encode(codec.Heartbeat()))) == 1
    assert ticks_of(now) > 0


def test_manifest_argv_hides_the_passphrase() -> None:
    from mavctl.flags import redact_argv

    argv = ["mavctl", "sitl", "--signing-passphrase", "hunter2", "--signing-passphrase=x2"]
    shown = redact_argv(argv)
    assert "hunter2" not in shown and "--signing-passphrase=x2" not in shown
    assert shown[:3] == argv[:3]


# ---------------------------------------------------------------------------------------
# Campaign specs: a huge count is a clear error before anything is allocated


def _campaign(tmp_path: object, **extra: object) -> dict[str, object]:
    table: dict[str, object] = {
        "name": "huge",
        "scenario": "paper-nominal",
        "controllers": ["pid"],
        "seed": 1,
        "vary": {"payload_kg": {"distribution": "uniform", "low": 0.0, "high": 0.5}},
        "samples": 10,
    }
    table.update(extra)
    return table


def test_huge_campaign_counts_are_refused_in_one_line(tmp_path: Path, capsys: Any) -> None:
    from mavctl import campaign as cmp
    from mavctl.cli import main as cli_main

    with pytest.raises(cmp.CampaignError, match="cap of 1,000,000"):
        cmp.parse_campaign(_campaign(tmp_path, samples=10**15))
    grid = {"distribution": "grid", "low": 0.0, "high": 0.5, "count": 10**12}
    with pytest.raises(cmp.CampaignError, match="cap of 10000"):
        cmp.parse_campaign(_campaign(tmp_path, vary={"payload_kg": grid}))
    # grids whose product is huge (the default sample count is the number of cells)
    table = _campaign(
        tmp_path,
        vary={
            "payload_kg": {"distribution": "grid", "low": 0.0, "high": 0.5, "count": 10_000},
            "gyro_noise_deg_s": {"distribution": "grid", "low": 0.0, "high": 0.1, "count": 10_000},
        },
    )
    table.pop("samples")
    with pytest.raises(cmp.CampaignError, match="samples is more than the cap"):
        cmp.parse_campaign(table)
    spec = tmp_path / "huge.toml"
    spec.write_text(
        'name = "huge"\nscenario = "paper-nominal"\ncontrollers = ["pid"]\nseed = 1\n'
        "samples = 1000000000000\n[vary.payload_kg]\n"
        'distribution = "uniform"\nlow = 0.0\nhigh = 0.5\n',
        encoding="utf-8",
    )
    code = cli_main(["campaign", str(spec), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "cap" in err[0]
    big = tmp_path / "big.toml"
    big.write_bytes(b"# " + b"x" * (2 << 20) + b"\n")
    with pytest.raises(cmp.CampaignError, match="cap of"):
        cmp.load_campaign(str(big))


# ---------------------------------------------------------------------------------------
# Forged telemetry at the bridge


def test_one_far_future_sample_neither_ends_the_flight_nor_blocks_genuine_ones() -> None:
    """A forged ATTITUDE + HIGHRES_IMU stamped far ahead used to end the scenario and
    disarm (6 s of 15); now it is refused and the genuine samples go on being answered."""
    from mavctl.link.session import FLYING
    from mavctl.run.control_loop import BridgeSession
    from mavctl.run.runner import RunSpec, make_session

    vehicle_enc = codec.Encoder(1, 1)
    for timing in ("lockstep", "realtime"):
        s = make_session(RunSpec(scenario=load_scenario("paper-nominal"), timing=timing))
        s.start(0.0)
        s.on_datagram(vehicle_enc.encode(codec.Heartbeat(codec.MAV_TYPE_QUADROTOR)), 0.0)
        for _ in range(4):
            ack = codec.CommandAck(codec.MAV_CMD_SET_MESSAGE_INTERVAL, codec.MAV_RESULT_ACCEPTED)
            s.on_datagram(vehicle_enc.encode(ack), 0.0)
        arm = codec.CommandAck(codec.MAV_CMD_COMPONENT_ARM_DISARM, codec.MAV_RESULT_ACCEPTED)
        s.on_datagram(vehicle_enc.encode(arm), 0.0)
        assert s.state == FLYING, timing

        def sample(t_us: int, now_s: float, s: BridgeSession = s) -> list[bytes]:
            att = vehicle_enc.encode_attitude(t_us // 1000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            imu = vehicle_enc.encode_highres_imu(t_us, (0.0, 0.0, -9.8), (0.0, 0.0, 0.0))
            return s.on_datagram(att + imu, now_s)

        answered = 0
        for k in range(200):
            t_us = 1_000_000 + k * 1000
            if k == 100:  # forged: six seconds (and, next, 2^40 µs) ahead
                assert sample(t_us + 6_000_000, 1.0 + k * 1e-3) == []
                assert sample(2**40, 1.0 + k * 1e-3) == []
            answered += bool(sample(t_us, 1.0 + k * 1e-3))
        assert answered == 200 and s.state == FLYING and s.stats.future_samples == 2, timing


# ---------------------------------------------------------------------------------------
# The plant's peers and its output, on fake time and a fake transport


class FakeTransport:
    def __init__(self) -> None:
        self.sent: list[tuple[bytes, tuple[str, int]]] = []

    def sendto(self, data: bytes, addr: tuple[str, int]) -> None:
        self.sent.append((data, addr))

    def is_closing(self) -> bool:
        return False


def _protocol(monkeypatch: pytest.MonkeyPatch, clock: list[float]) -> Any:
    from sitl_plant import server

    monkeypatch.setattr(time, "monotonic", lambda: clock[0])
    proto = server.PlantProtocol(vehicle("lockstep"))
    proto.transport = FakeTransport()  # type: ignore[assignment]
    return proto


def test_silent_peers_are_forgotten_and_the_table_frees_up(monkeypatch: pytest.MonkeyPatch) -> None:
    from sitl_plant.server import MAX_PEERS, PEER_IDLE_S

    clock = [100.0]
    proto = _protocol(monkeypatch, clock)
    hb = STRANGER.encode(codec.Heartbeat())
    for port in range(1000):  # a thousand fake peers
        proto.datagram_received(hb, ("127.0.0.1", 20000 + port))
    assert len(proto.peers) == MAX_PEERS and proto.stats.peers_refused == 1000 - MAX_PEERS
    clock[0] += PEER_IDLE_S + 1.0
    proto.datagram_received(hb, ("127.0.0.1", 30000))
    assert list(proto.peers) == [("127.0.0.1", 30000)]
    assert proto.stats.peers_expired == MAX_PEERS


def test_the_bound_commander_never_expires(monkeypatch: pytest.MonkeyPatch) -> None:
    from sitl_plant.server import PEER_IDLE_S

    clock = [100.0]
    proto = _protocol(monkeypatch, clock)
    proto.datagram_received(BRIDGE.encode(ARM), BRIDGE_ADDR)
    assert proto.vehicle.commander is not None
    clock[0] += 10 * PEER_IDLE_S
    proto.datagram_received(STRANGER.encode(codec.Heartbeat()), ATTACKER_ADDR)
    assert BRIDGE_ADDR in proto.peers


def test_output_beyond_the_budget_goes_to_the_commander_only(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from sitl_plant.server import OUTPUT_BUDGET_B_S

    clock = [100.0]
    proto = _protocol(monkeypatch, clock)
    proto.datagram_received(BRIDGE.encode(ARM), BRIDGE_ADDR)
    for port in range(5):
        proto.datagram_received(STRANGER.encode(codec.Heartbeat()), ("127.0.0.1", 21000 + port))
    transport = proto.transport
    transport.sent.clear()
    datagram = bytes(1400)
    sends = 2 * OUTPUT_BUDGET_B_S // (6 * len(datagram))  # twice the budget, within 1 s
    for _ in range(sends):
        proto._send_now(datagram)
    total = sum(len(d) for d, _ in transport.sent)
    to_bridge = sum(len(d) for d, a in transport.sent if a == BRIDGE_ADDR)
    assert total - to_bridge <= OUTPUT_BUDGET_B_S  # the others stop at the budget
    assert to_bridge == sends * len(datagram)  # the commander loses nothing
    assert proto.stats.budget_skipped > 0
    clock[0] += 1.0  # a new window
    transport.sent.clear()
    proto._send_now(datagram)
    assert len(transport.sent) == 6


def test_one_bad_highres_imu_from_a_stranger_does_not_kill_the_recorder(tmp_path: Path) -> None:
    """The 28-byte HIGHRES_IMU: time_usec 2^63, a bad CRC, a stranger's ids. It used to
    raise struct.error in the writer and lose the rest of the recording."""
    import struct

    from mavctl.recording.recorder import Recorder
    from mavctl.run.runner import RunSpec, make_session

    payload = struct.pack("<Q", 2**63) + bytes(8)
    frame = bytearray(STRANGER.encode(codec.RawMessage(105, payload + bytes(47))))
    frame[-1] ^= 0xFF  # the CRC no longer matches
    datagram = bytes(frame)
    session = make_session(RunSpec(scenario=load_scenario("paper-nominal")))
    rec = Recorder(tmp_path / "run", in_process=True)
    vehicle_enc = codec.Encoder(1, 1)
    rec.on_rx(datagram, 0.0)
    good = codec.RawMessage(105, payload + bytes(47))  # valid CRC, absurd time
    rec.on_rx(vehicle_enc.encode(good), 0.0)
    rec.on_rx(vehicle_enc.encode_attitude(5, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0), 0.01)
    rec.on_timer(session)
    rec.close(session)
    summary = rec.summary()
    assert summary["complete"] and summary["error"] is None, summary
    assert summary["implausible"] == 1 and summary["tlog_frames_in"] >= 2
