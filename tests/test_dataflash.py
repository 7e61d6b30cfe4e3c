"""DataFlash reader: equality with pymavlink on real logs, and damage handling."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from tests.shared_logs import AC32, FLIGHTLOGS, SOLO, need, quiet_fd2, same
from tools.dataflash import parse_dataflash, read_dataflash
from tools.logtypes import FlightLog, LogError, LogTooLargeError, NotALogError


@pytest.mark.slow
@pytest.mark.parametrize("name", [SOLO.name, AC32.name])
def test_every_field_equals_pymavlink(name: str) -> None:
    from pymavlink import DFReader

    path = need(FLIGHTLOGS / name)
    log = read_dataflash(path)
    lists = {k: {c: v.tolist() for c, v in t.columns.items()} for k, t in log.messages.items()}
    pos = dict.fromkeys(log.messages, 0)
    with quiet_fd2():
        ref = DFReader.DFReader_binary(str(path))
        mismatches: list[str] = []
        while (m := ref.recv_msg()) is not None:
            t = m.get_type()
            i = pos[t]
            pos[t] += 1
            for col in m._fieldnames:
                want = getattr(m, col)
                want = want.tolist() if hasattr(want, "tolist") else want
                got = lists[t][col][i]
                if not same(want, got) and len(mismatches) < 5:
                    mismatches.append(f"{t}[{i}].{col}: pymavlink {want!r}, ours {got!r}")
        ref.close()
    assert mismatches == []
    assert pos == {k: len(v) for k, v in log.messages.items()}


def test_solo_summary() -> None:
    log = read_dataflash(need(SOLO))
    assert log.message_count == 26499
    assert len(log.messages) == 61
    assert log.firmware == "ArduCopter V4.0.1 (61f191de)"
    assert log.frame == "QUAD X"
    assert log.params["FRAME_CLASS"] == 1.0
    assert len(log.messages["PARM"]) == 1047
    assert [m.name for m in log.modes] == ["GUIDED", "LAND", "LOITER"]
    assert [a.armed for a in log.arming] == [False]
    kinds = [d.kind for d in log.damage]
    assert "padding" in kinds and "stale_block" in kinds
    pad = next(d for d in log.damage if d.kind == "padding")
    assert pad.offset == 1074222 and pad.bytes_skipped == 125814
    # the stale block is kept but not in the main segment; main time never goes backwards
    att = log.main("ATT")
    assert len(att) < len(log.messages["ATT"])
    assert bool(np.all(np.diff(att.time_s) >= 0))


def test_scaled_types_on_32_log() -> None:
    log = read_dataflash(need(AC32))
    gps = log.messages["GPS"]
    assert gps["Lat"].dtype == np.float64  # 'L' scaled by 1e-7
    assert 1.0 < abs(float(np.nanmedian(gps["Lat"][gps["Lat"] != 0]))) <= 90.0
    assert log.messages["ATT"]["Roll"].dtype == np.float64  # 'c' scaled by 0.01
    assert log.messages["MODE"]["Mode"].dtype == np.int8  # 'M' stays an integer
    assert log.frame == "QUAD X"
    assert [d.kind for d in log.damage] == []


def test_not_a_log(tmp_path: Path) -> None:
    p = tmp_path / "notes.BIN"
    p.write_text("hello, this is not a flight log\n" * 50)
    with pytest.raises(NotALogError):
        read_dataflash(p)
    with pytest.raises(NotALogError):
        parse_dataflash(b"")


def test_size_limit(tmp_path: Path) -> None:
    p = tmp_path / "x.BIN"
    p.write_bytes(b"\0" * 1000)
    with pytest.raises(LogTooLargeError):
        read_dataflash(p, max_bytes=100)


def _counts(log: FlightLog) -> dict[str, int]:
    return {k: len(v) for k, v in log.messages.items()}


@functools.cache
def _solo_bytes() -> bytes:
    return SOLO.read_bytes()


@functools.cache
def _solo_log() -> FlightLog:
    return parse_dataflash(_solo_bytes())


@pytest.fixture
def solo_bytes() -> bytes:
    need(SOLO)
    return _solo_bytes()


@pytest.fixture
def solo_log() -> FlightLog:
    need(SOLO)
    return _solo_log()


@settings(max_examples=25, deadline=None)
@given(cut=st.integers(min_value=0, max_value=1_205_799))
def test_truncation_keeps_prefix(cut: int) -> None:
    need(SOLO)
    solo_bytes, solo_log = _solo_bytes(), _solo_log()
    try:
        log = parse_dataflash(solo_bytes[:cut])
    except LogError:
        assert cut < 20_000  # only a cut inside the FMT header block leaves nothing
        return
    fmt = solo_log.messages["FMT"]
    length = dict(zip(fmt["Name"].tolist(), fmt["Length"].tolist(), strict=True))
    for name, ref in solo_log.messages.items():
        complete = ref.offsets[ref.offsets + length[name] <= cut]
        kept = log.messages[name].offsets if name in log.messages else np.zeros(0, np.int64)
        assert kept.tolist() == complete.tolist(), name  # every complete record, no other
    lost = sum(d.bytes_skipped for d in log.damage)
    assert lost < 130_000 + 400


@settings(max_examples=20, deadline=None)
@given(
    where=st.lists(st.integers(min_value=30_000, max_value=1_000_000), min_size=1, max_size=8),
    seed=st.integers(0, 2**32 - 1),
)
@example(where=[95777], seed=0)  # a type byte turned into FMT's (see the test below)
def test_flipped_bytes_lose_little(where: list[int], seed: int) -> None:
    need(SOLO)
    solo_bytes, solo_log = _solo_bytes(), _solo_log()
    data = bytearray(solo_bytes)
    rng = np.random.default_rng(seed)
    for w in where:
        data[w] ^= int(rng.integers(1, 256))
    log = parse_dataflash(bytes(data))
    before, after = solo_log.message_count, log.message_count
    # each flipped byte costs at most a few records (resync at the next header)
    assert after >= before - 40 * len(where)
    assert after <= before + 5 * len(where)


@pytest.mark.parametrize("name", ["XKF9", "IMU", "ATT"])
def test_a_byte_flipped_into_a_fmt_header_keeps_the_earlier_format(
    solo_bytes: bytes, solo_log: FlightLog, name: str
) -> None:
    """A record whose type byte turns into FMT's (0x80) reads as a FMT with a garbage
    name. It used to replace the real format of the type it named, and every later
    record of that type was dropped (4,320 of 26,499 records, found by Hypothesis)."""
    data = bytearray(solo_bytes)
    for ofs in solo_log.messages[name].offsets[[10, len(solo_log.messages[name].offsets) // 2]]:
        data[int(ofs) + 2] = 0x80
    log = parse_dataflash(bytes(data))
    assert log.message_count >= solo_log.message_count - 2 * 40
    assert sum(d.kind == "bad_format" for d in log.damage) == 2  # both reported
    assert not [d for d in log.damage if d.kind == "undecodable"]  # no type lost


def test_zeroed_block_is_reported(solo_bytes: bytes, solo_log: FlightLog) -> None:
    data = bytearray(solo_bytes)
    data[500_000:510_000] = bytes(10_000)
    log = parse_dataflash(bytes(data))
    hits = [d for d in log.damage if 495_000 <= d.offset <= 510_000]
    assert hits and sum(d.bytes_skipped for d in hits) >= 9_900
    lost = solo_log.message_count - log.message_count
    assert 0 < lost < 400  # about 10 kB worth of records, nothing else


def test_spliced_logs_start_a_segment(solo_bytes: bytes) -> None:
    ac32 = need(AC32).read_bytes()
    log = parse_dataflash(ac32[:300_000] + solo_bytes[:400_000])
    assert "ATT" in log.messages and len(log.messages["ATT"]) > 0
    # the second log's formats replace the first's; both parts are decoded
    assert any(name.startswith("ATT") for name in log.messages)
    assert log.message_count > 10_000


def test_broken_fmt_is_reported(solo_bytes: bytes) -> None:
    data = bytearray(solo_bytes)
    # find the FMT record of ATT and corrupt its format string with an unknown character
    pos = data.find(b"\xa3\x95\x80\xa6")
    assert pos >= 0
    data[pos + 3 + 2 + 4] = ord("x")
    log = parse_dataflash(bytes(data))
    assert "ATT" not in log.messages
    assert any(d.kind == "bad_format" for d in log.damage)
    assert any(d.kind == "undecodable" and "ATT" in d.detail for d in log.damage)
    assert "RATE" in log.messages
