"""MAVLink 2 signing: wire format (against pymavlink), rejections, replay, persistence."""

from __future__ import annotations

import hashlib
import struct
from pathlib import Path
from typing import TypeVar

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mavctl.link import codec
from mavctl.link.signing import (
    EPOCH_2015_UNIX_S,
    NEW_STREAM_MAX_AGE_TICKS,
    RESERVE_TICKS,
    Signer,
    SigningConfig,
    SigningError,
    SigningStats,
    TimestampFile,
    Verifier,
    key_from_passphrase,
    load_key,
    signing_config,
    ticks_of,
)
from mavctl.run.control_loop import BridgeSession
from mavctl.run.loop import LoopResult, LoopStalled, run_inprocess
from mavctl.run.runner import RunSpec
from sitl_plant.scenario import load_scenario
from sitl_plant.vehicle import Vehicle

KEY = key_from_passphrase("correct horse battery staple")
OTHER_KEY = key_from_passphrase("another one")
NOW = EPOCH_2015_UNIX_S + 3.0e8  # some time in 2024
Endpoint = TypeVar("Endpoint", BridgeSession, Vehicle)


class FakeClock:
    def __init__(self, t: float = NOW) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def signed_encoder(
    key: bytes = KEY, clock: FakeClock | None = None, link_id: int = 0
) -> codec.Encoder:
    enc = codec.Encoder(1, 1)
    enc.signer = Signer(key, link_id, clock or FakeClock())
    return enc


def verifying_decoder(key: bytes = KEY, allow: frozenset[int] = frozenset()) -> codec.Decoder:
    dec = codec.Decoder()
    dec.verifier = Verifier(key, FakeClock(), allow)
    return dec


def verifier_stats(dec: codec.Decoder) -> SigningStats:
    assert isinstance(dec.verifier, Verifier)
    return dec.verifier.stats


def pymavlink_accepts(mav: mavlink2.MAVLink, frame: bytes) -> bool:
    try:
        return bool(mav.parse_buffer(frame))
    except mavlink2.MAVError:
        return False


ATT = codec.Attitude(1234, 0.1, -0.2, 0.3, 0.01, 0.02, 0.03)


def test_passphrase_key_is_sha256_and_key_files_raw_or_hex(tmp_path: Path) -> None:
    assert hashlib.sha256(b"correct horse battery staple").digest() == KEY
    raw = tmp_path / "k.bin"
    raw.write_bytes(KEY)
    hexf = tmp_path / "k.hex"
    hexf.write_text(KEY.hex() + "\n")
    assert load_key(raw) == KEY == load_key(hexf)
    bad = tmp_path / "bad"
    bad.write_text("short")
    with pytest.raises(SigningError, match="32 raw bytes"):
        load_key(bad)
    with pytest.raises(SigningError):
        signing_config(raw, "also a passphrase")
    assert signing_config(None, None) is None


def test_our_signed_frames_verify_in_pymavlink_and_pymavlink_frames_verify_here() -> None:
    frame = signed_encoder().encode(ATT)
    assert frame[2] & codec.INCOMPAT_SIGNED and len(frame) > 13
    mav = mavlink2.MAVLink(None)
    mav.signing.secret_key = KEY
    mav.signing.timestamp = ticks_of(NOW) - 1
    msgs = mav.parse_buffer(frame)
    assert msgs and msgs[0].get_type() == "ATTITUDE" and abs(msgs[0].roll - 0.1) < 1e-6
    # the other way: pymavlink signs, we verify
    sender = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    sender.signing.secret_key = KEY
    sender.signing.link_id = 3
    sender.signing.sign_outgoing = True
    sender.signing.timestamp = ticks_of(NOW)
    theirs = sender.heartbeat_encode(2, 3, 0, 0, 4).pack(sender)
    dec = verifying_decoder()
    (rx,) = dec.feed(bytes(theirs))
    assert rx.signed and isinstance(rx.msg, codec.Heartbeat)
    assert verifier_stats(dec).accepted == 1


def test_forged_replayed_unsigned_and_wrong_key_frames_are_each_rejected_and_counted() -> None:
    enc = signed_encoder()
    dec = verifying_decoder()
    v = dec.verifier
    assert isinstance(v, Verifier)
    good = enc.encode(ATT)
    assert len(dec.feed(good)) == 1
    # replayed: the very same frame again
    assert dec.feed(good) == [] and v.stats.replayed == 1
    # forged: a valid frame with its signature bytes replaced
    forged = good[:-6] + bytes(6)
    assert dec.feed(forged) == [] and v.stats.bad_signature == 1
    # forged payload with the CRC fixed but the old signature kept
    body = bytearray(good[: -13 - 2])
    body[10] ^= 0xFF
    crc = codec._crc16(bytes((codec._CRC_EXTRA[30],)), codec._crc16(bytes(body[1:])))
    tampered = bytes(body) + struct.pack("<H", crc) + good[-13:]
    assert dec.feed(tampered) == [] and v.stats.bad_signature == 2
    # unsigned
    assert dec.feed(codec.Encoder(1, 1).encode(ATT)) == [] and v.stats.unsigned_rejected == 1
    # signed with another key
    assert dec.feed(signed_encoder(OTHER_KEY).encode(ATT)) == [] and v.stats.bad_signature == 3
    assert dec.stats.signature_rejected == 5
    # and the genuine stream still flows
    assert len(dec.feed(enc.encode(ATT))) == 1 and v.stats.accepted == 2


def test_far_future_forged_timestamp_does_not_block_the_stream() -> None:
    """The attack on pymavlink: one forged frame with a far-future timestamp. pymavlink
    stores the timestamp before checking the signature, so the genuine stream that
    follows looks replayed; we check the signature first, so it changes nothing."""
    enc = signed_encoder()
    genuine = enc.encode(ATT)
    far = (ticks_of(NOW) + 10 * 365 * 86400 * 100_000).to_bytes(6, "little")
    forged = genuine[:-12] + far + bytes(6)  # same link id, future timestamp, bad signature
    later = enc.encode(ATT)

    dec = verifying_decoder()
    assert len(dec.feed(genuine)) == 1
    assert dec.feed(forged) == []
    assert len(dec.feed(later)) == 1  # the link survives
    v = dec.verifier
    assert isinstance(v, Verifier) and v.stats.bad_signature == 1 and v.stats.replayed == 0

    # pymavlink on the same three frames (the behaviour our verifier avoids)
    mav = mavlink2.MAVLink(None)
    mav.signing.secret_key = KEY
    mav.signing.timestamp = ticks_of(NOW) - 1
    assert pymavlink_accepts(mav, genuine)
    assert not pymavlink_accepts(mav, forged)
    assert not pymavlink_accepts(mav, later)  # pymavlink now refuses the genuine stream


def test_new_stream_more_than_a_minute_old_is_refused() -> None:
    old_clock = FakeClock(NOW - 2 * NEW_STREAM_MAX_AGE_TICKS / 100_000)
    frame = signed_encoder(clock=old_clock).encode(ATT)
    dec = verifying_decoder()
    assert dec.feed(frame) == []
    assert verifier_stats(dec).stale_stream == 1


def test_allow_list_admits_only_heartbeat_and_radio_status_unsigned() -> None:
    cfg = SigningConfig(KEY, allow_unsigned_heartbeat=True)
    dec = codec.Decoder()
    dec.verifier = cfg.verifier(FakeClock())
    plain = codec.Encoder(1, 1)
    assert len(dec.feed(plain.encode(codec.Heartbeat()))) == 1
    radio = plain.encode(codec.RawMessage(109, bytes(9)))
    assert len(dec.feed(radio)) == 1
    assert dec.feed(plain.encode(ATT)) == []
    st = verifier_stats(dec)
    assert st.unsigned_allowed == 2 and st.unsigned_rejected == 1


def test_timestamps_strictly_increase_and_a_restart_never_reuses_one(tmp_path: Path) -> None:
    state = TimestampFile(tmp_path / "ts")
    clock = FakeClock()
    s1 = Signer(KEY, 0, clock, state)
    used = [s1.next_timestamp() for _ in range(1000)]  # the clock stands still
    assert used == sorted(set(used))
    # a crash (no close) and a restart with the wall clock set back by an hour
    clock.t -= 3600.0
    s2 = Signer(KEY, 0, clock, state)
    assert s2.next_timestamp() > used[-1]
    assert state.load() >= used[-1] + 1
    # reservations are written ahead, not per frame
    s3 = Signer(KEY, 0, FakeClock(NOW), TimestampFile(tmp_path / "ts2"))
    s3.next_timestamp()
    first = TimestampFile(tmp_path / "ts2").load()
    for _ in range(100):
        s3.next_timestamp()
    assert TimestampFile(tmp_path / "ts2").load() == first
    assert first - s3.last_timestamp < RESERVE_TICKS + 1


def _run_signed(
    key_bridge: bytes, key_vehicle: bytes, max_exchanges: int | None = None
) -> LoopResult:
    from mavctl.run.loop import make_vehicle
    from mavctl.run.runner import make_session

    spec = RunSpec(load_scenario("paper-nominal"))
    return run_inprocess(
        spec,
        max_exchanges,
        session=_signed(make_session(spec), key_bridge, 1),
        vehicle=_signed(make_vehicle(spec), key_vehicle, 2),
    )


def _signed(endpoint: Endpoint, key: bytes, link_id: int) -> Endpoint:
    endpoint.encoder.signer = Signer(key, link_id, FakeClock())
    endpoint.decoder.verifier = Verifier(key, FakeClock())
    return endpoint


def test_signed_closed_loop_flies_the_same_and_a_wrong_key_stays_on_the_ground() -> None:
    plain = run_inprocess(RunSpec(load_scenario("paper-nominal")))
    signed = _run_signed(KEY, KEY)
    assert signed.session.trace.torque_nm == plain.session.trace.torque_nm
    st = signed.session.decoder.stats
    assert st.signed == st.frames_ok > 10_000
    with pytest.raises(LoopStalled):
        _run_signed(KEY, OTHER_KEY, max_exchanges=400)
