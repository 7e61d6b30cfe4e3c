"""The wire codec against pymavlink's own encoder and parser, and against bad bytes."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mav

from mavctl.link import codec

F32 = st.floats(-1e6, 1e6, allow_nan=False, width=32)


def pymavlink_parse(data: bytes) -> list[object]:
    m = mav.MAVLink(None)
    m.robust_parsing = True
    return [x for x in m.parse_buffer(data) or [] if x.get_type() != "BAD_DATA"]


@given(F32, F32, F32, F32, F32, F32, st.integers(0, 2**32 - 1))
@settings(max_examples=50, deadline=None)
def test_attitude_is_read_by_pymavlink(
    r: float, p: float, y: float, a: float, b: float, c: float, ms: int
) -> None:
    frame = codec.Encoder(1, 1).encode(codec.Attitude(ms, r, p, y, a, b, c))
    (msg,) = pymavlink_parse(frame)
    assert msg.get_type() == "ATTITUDE"  # type: ignore[attr-defined]
    assert (msg.time_boot_ms, msg.roll, msg.pitch, msg.yaw) == (ms, r, p, y)  # type: ignore[attr-defined]
    assert (msg.rollspeed, msg.pitchspeed, msg.yawspeed) == (a, b, c)  # type: ignore[attr-defined]


def test_every_modelled_message_round_trips_through_pymavlink() -> None:
    enc = mav.MAVLink(None, srcSystem=7, srcComponent=9)
    cases: list[tuple[object, codec.Message]] = [
        (enc.heartbeat_encode(2, 3, 129, 5, 4), codec.Heartbeat(2, 3, 129, 5, 4)),
        (enc.system_time_encode(123456789, 42), codec.SystemTime(123456789, 42)),
        (
            enc.highres_imu_encode(77, 1, 2, 3, 0.5, 0.25, 0.125, 0, 0, 0, 0, 0, 0, 0, 63),
            codec.HighresImu(77, (1.0, 2.0, 3.0), (0.5, 0.25, 0.125), 63),
        ),
        (
            enc.set_actuator_control_target_encode(
                5, 0, 1, 1, [0.5, -0.25, 0.125, 0.75, 0, 0, 0, 0]
            ),
            codec.SetActuatorControlTarget(5, (0.5, -0.25, 0.125, 0.75, 0, 0, 0, 0), 0, 1, 1),
        ),
        (
            enc.hil_actuator_controls_encode(9, [0.5] * 4 + [0.0] * 12, 1, 0),
            codec.HilActuatorControls(9, (0.5,) * 4 + (0.0,) * 12, 1, 0),
        ),
        (
            enc.set_attitude_target_encode(11, 1, 1, 128, [1, 0, 0, 0], 0.5, -0.5, 0.25, 0.5),
            codec.SetAttitudeTarget(11, (1.0, 0.0, 0.0, 0.0), (0.5, -0.5, 0.25), 0.5, 128, 1, 1),
        ),
        (
            enc.command_long_encode(1, 1, 511, 0, 30, 1000, 0, 0, 0, 0, 0),
            codec.CommandLong(511, (30.0, 1000.0, 0.0, 0.0, 0.0, 0.0, 0.0), 1, 1, 0),
        ),
        (enc.command_ack_encode(400, 0), codec.CommandAck(400, 0)),
        (enc.statustext_encode(4, b"armed"), codec.Statustext(4, "armed")),
    ]
    ours = codec.Encoder(7, 9)
    for pm, expected in cases:
        frame = pm.pack(enc)  # type: ignore[attr-defined]
        (rx,) = codec.Decoder().feed(frame)
        assert rx.msg == expected
        assert (rx.sysid, rx.compid) == (7, 9)
        # and the other way: pymavlink reads ours with the same field values
        (back,) = pymavlink_parse(ours.encode(expected))
        assert back.get_msgId() == pm.get_msgId()  # type: ignore[attr-defined]
        assert back.to_dict() == pm.to_dict()  # type: ignore[attr-defined]


def test_sequence_numbers_wrap_and_ids_are_checked() -> None:
    enc = codec.Encoder(1, 1)
    seqs = [codec.Decoder().feed(enc.encode(codec.SystemTime(0, i)))[0].seq for i in range(300)]
    assert seqs[:3] == [0, 1, 2] and seqs[256] == 0
    with pytest.raises(ValueError):
        codec.Encoder(0, 1)


def test_bad_crc_truncation_garbage_and_mavlink1_are_counted_not_raised() -> None:
    enc = codec.Encoder(1, 1)
    good = enc.encode(codec.Attitude(1, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0))
    bad = bytearray(good)
    bad[-3] ^= 0xFF
    v1 = bytes([0xFE, 9, 0, 1, 1, 0]) + bytes(9) + b"\x00\x00"
    d = codec.Decoder()
    out = d.feed(b"junk" + bytes(bad) + good + v1 + good[:-4])
    assert [r.msg for r in out] == [codec.Decoder().feed(good)[0].msg]
    s = d.stats
    assert s.bad_crc == 1 and s.mavlink1 == 1 and s.truncated >= 1 and s.garbage_bytes >= 4
    assert s.frames_ok == 1


@given(st.binary(max_size=600))
@settings(max_examples=400, deadline=None)
def test_random_datagrams_never_raise_and_valid_frames_survive(noise: bytes) -> None:
    good = codec.Encoder(1, 1).encode(codec.HighresImu(5, (0.0, 0.0, -9.81), (0.1, 0.2, 0.3)))
    d = codec.Decoder()
    d.feed(noise)
    out = d.feed(good)  # a clean datagram after any garbage still decodes
    assert len(out) == 1 and isinstance(out[0].msg, codec.HighresImu)


def test_unknown_message_ids_become_raw_or_are_counted() -> None:
    enc = mav.MAVLink(None)
    frame = enc.radio_status_encode(1, 2, 3, 4, 5, 6, 7).pack(enc)
    (rx,) = codec.Decoder().feed(frame)
    assert isinstance(rx.msg, codec.RawMessage) and rx.msgid == 109
    assert codec.message_name(109) == "RADIO_STATUS"
    fake = bytearray(frame)
    fake[7:10] = (0xFF, 0xFF, 0x7F)  # an id no dialect knows
    d = codec.Decoder()
    assert d.feed(bytes(fake)) == []
    assert d.stats.unknown_msgid == 1


def test_finite() -> None:
    assert codec.finite(1.0, -2.0)
    assert not codec.finite(1.0, math.nan)
    assert not codec.finite(math.inf)


def _datagram() -> tuple[bytes, list[bytes]]:
    """Three frames back to back (two senders; the last one marked signed) and the frames."""
    a = codec.Encoder(1, 1).encode(codec.Attitude(7, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0))
    b = codec.Encoder(2, 9).encode(codec.SystemTime(5, 42))
    c = bytearray(codec.Encoder(3, 4).encode(codec.Statustext(6, "hello")))
    c[2] |= codec.INCOMPAT_SIGNED
    c += bytes(range(codec.SIGNATURE_LEN))  # framing only: no CRC or signature is checked
    frames = [a, b, bytes(c)]
    return b"".join(frames), frames


def test_the_frame_iterator_gives_each_whole_frame_and_its_header() -> None:
    data, frames = _datagram()
    got = list(codec.iter_frames(data))
    assert [data[f.start : f.end] for f in got] == frames
    decoded = codec.Decoder().feed(frames[0] + frames[1])
    for f, r in zip(got, decoded, strict=False):
        assert (f.msgid, f.seq, f.sysid, f.compid) == (r.msgid, r.seq, r.sysid, r.compid)
    assert got[2].msgid == codec.message_id(codec.Statustext)
    assert [f.payload_len for f in got] == [fr[1] for fr in frames]
    assert [codec.frame_length(data, f.start) for f in got] == [len(fr) for fr in frames]


@given(st.integers(0, 200), st.binary(max_size=40))
@settings(max_examples=200, deadline=None)
def test_the_frame_iterator_stops_where_no_whole_frame_starts(cut: int, tail: bytes) -> None:
    data, frames = _datagram()
    head = data[: min(cut, len(data))]
    got = list(codec.iter_frames(head + tail))
    whole = 0
    for fr in frames:  # the frames wholly inside the cut are always found
        if whole + len(fr) > len(head):
            break
        whole += len(fr)
    assert sum(f.end - f.start for f in got) >= whole
    ends = [f.end for f in got]
    assert ends == sorted(ends) and all(e <= len(head) + len(tail) for e in ends)
    assert [f.start for f in got] == [0, *ends][: len(got)]  # back to back from the start


def test_frame_length_reads_the_header_only() -> None:
    v1 = bytes([codec.MAGIC_V1, 9, 0, 1, 1, 0]) + bytes(9) + b"\x00\x00"
    data, frames = _datagram()
    assert codec.frame_length(v1, 0) == len(v1)
    assert codec.frame_length(frames[2], 0) == len(frames[2])  # the signature counted
    assert codec.frame_length(frames[0][:3], 0) == len(frames[0])  # may run past the end
    assert codec.frame_length(b"\x00" + frames[0], 0) == 0  # no magic byte there
    assert codec.frame_length(frames[0][:2], 0) == 0  # a header cut short
    assert codec.frame_length(data, len(data)) == 0
