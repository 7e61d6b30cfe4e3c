"""tlog reader: equality with pymavlink on the shared tlog, CRC, framing and damage."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.shared_logs import TLOG, need, same
from tools.logtypes import FlightLog, LogError, NotALogError, read_log
from tools.tlog import _crc_scalar, parse_tlog, read_tlog


@functools.cache
def _bytes() -> bytes:
    return TLOG.read_bytes()


@functools.cache
def _log() -> FlightLog:
    return parse_tlog(_bytes())


@pytest.mark.slow
def test_every_field_and_time_equals_pymavlink() -> None:
    from pymavlink import mavutil

    path = need(TLOG)
    log = read_tlog(path)
    lists = {k: {c: v.tolist() for c, v in t.columns.items()} for k, t in log.messages.items()}
    times = {k: t.time_s.tolist() for k, t in log.messages.items()}
    pos = dict.fromkeys(log.messages, 0)
    mismatches: list[str] = []
    bad_data = 0
    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    while (m := conn.recv_match()) is not None:
        t = m.get_type()
        if t == "BAD_DATA":
            bad_data += 1
            continue
        i = pos[t]
        pos[t] += 1
        if times[t][i] != m._timestamp and len(mismatches) < 5:
            mismatches.append(f"{t}[{i}] time {m._timestamp} vs {times[t][i]}")
        for col, want in m.to_dict().items():
            ok = col == "mavpackettype" or same(want, lists[t][col][i])
            if not ok and len(mismatches) < 5:
                mismatches.append(f"{t}[{i}].{col}: {want!r} vs {lists[t][col][i]!r}")
    conn.close()
    assert mismatches == []
    assert pos == {k: len(v) for k, v in log.messages.items()}
    # the frames pymavlink calls BAD_DATA are the ones we report as failing the checksum
    crc = [d for d in log.damage if d.kind == "crc"]
    assert crc and bad_data == 1314 and "1314 frames" in crc[0].detail


def test_summary() -> None:
    need(TLOG)
    log = _log()
    assert log.message_count == 75477
    assert len(log.messages["ATTITUDE"]) == 2829
    assert len(log.params) > 400
    assert log.frame == "QUAD X"
    assert [a.armed for a in log.arming][:2] == [True, False]
    assert "STABILIZE" in {m.name for m in log.modes}


def test_crc_matches_known_frame() -> None:
    # HEARTBEAT frame from the MAVLink docs' style: crc over header+payload+crc_extra (50)
    body = bytes([9, 0, 1, 1, 0]) + bytes(9)
    crc = _crc_scalar(body, 50)
    assert 0 <= crc <= 0xFFFF
    assert _crc_scalar(body, 51) != crc


def test_not_a_log(tmp_path: Path) -> None:
    p = tmp_path / "x.tlog"
    p.write_bytes(bytes(range(256)) * 20)
    with pytest.raises(NotALogError):
        read_tlog(p)
    with pytest.raises(LogError):
        read_log(tmp_path / "missing.tlog")


@settings(max_examples=15, deadline=None)
@given(cut=st.integers(min_value=0, max_value=2_723_839))
def test_truncation_keeps_prefix(cut: int) -> None:
    need(TLOG)
    full = _log()
    try:
        log = parse_tlog(_bytes()[:cut])
    except LogError:
        assert cut < 200
        return
    for name, table in log.messages.items():
        ref = full.messages[name].offsets
        assert table.offsets.tolist() == ref[: len(table)].tolist()
    assert full.message_count - log.message_count == sum(
        int(np.count_nonzero(t.offsets >= cut - 300)) for t in full.messages.values()
    ) - sum(int(np.count_nonzero(t.offsets >= cut - 300)) for t in log.messages.values())


@settings(max_examples=15, deadline=None)
@given(
    where=st.lists(st.integers(min_value=1000, max_value=2_700_000), min_size=1, max_size=6),
    seed=st.integers(0, 2**32 - 1),
)
def test_flipped_bytes_lose_little(where: list[int], seed: int) -> None:
    need(TLOG)
    data = bytearray(_bytes())
    rng = np.random.default_rng(seed)
    for w in where:
        data[w] ^= int(rng.integers(1, 256))
    log = parse_tlog(bytes(data))
    lost = _log().message_count - log.message_count
    assert -2 * len(where) <= lost <= 4 * len(where)
    assert any(d.kind in ("crc", "garbage", "unknown_message") for d in log.damage)


def test_zero_block_and_splice() -> None:
    need(TLOG)
    data = bytearray(_bytes())
    data[1_000_000:1_004_000] = bytes(4000)
    log = parse_tlog(bytes(data))
    near = [d for d in log.damage if 999_000 <= d.offset <= 1_004_100]
    assert near and sum(d.bytes_skipped for d in near) >= 3900
    lost = _log().message_count - log.message_count
    assert 0 < lost < 200
    spliced = parse_tlog(_bytes()[:500_000] + b"\x00garbage\xfe\xfd" * 10 + _bytes()[1_500_000:])
    assert spliced.message_count > 0.5 * _log().message_count
    assert any(d.kind == "garbage" for d in spliced.damage)
