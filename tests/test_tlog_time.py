"""tlog time base: reception stamps (outside the checksum) rebuilt from the frames' own
clocks and sequence numbers; the log readers' lazily made columns. (That the codec is the
only pymavlink import is tests/test_dependencies.py's.)"""

from __future__ import annotations

import struct

import numpy as np
import pytest

from tools import synthlog
from tools.logtypes import FlightLog, LazyColumns
from tools.tlog import parse_tlog

YEARS_3_US = int(3 * 365.25 * 86400 * 1e6)
FRAMES_PER_STEP = 6  # synthlog.tlog_bytes: HEARTBEAT ... SERVO_OUTPUT_RAW per sample


def _clean() -> bytes:
    return synthlog.tlog_bytes(synthlog.step_flight(), attitude_hz=10.0)


def _frame_offsets(log: FlightLog) -> list[int]:
    return sorted(int(o) for t in log.messages.values() for o in t.offsets.tolist())


def _shift(data: bytes, offsets: list[int], frames: range, by_us: int) -> bytes:
    out = bytearray(data)
    for k in frames:
        (stamp,) = struct.unpack_from(">Q", out, offsets[k])
        struct.pack_into(">Q", out, offsets[k], stamp + by_us)
    return bytes(out)


def _times(log: FlightLog) -> dict[str, list[float]]:
    return {name: t.time_s.tolist() for name, t in log.messages.items()}


def _close(a: FlightLog, b: FlightLog, tol_s: float) -> bool:
    ta, tb = _times(a), _times(b)
    return ta.keys() == tb.keys() and all(
        np.allclose(ta[k], tb[k], rtol=0.0, atol=tol_s) for k in ta
    )


def test_sequence_numbers_run_on() -> None:
    data = _clean()
    log = parse_tlog(data)
    seqs = [data[o + 8 + 4] for o in _frame_offsets(log)]
    assert seqs[:3] == [0, 1, 2] and seqs[256] == 0  # one sender, one 8-bit sequence


def test_a_long_run_of_damaged_stamps_is_rebuilt_from_the_frames_own_clocks() -> None:
    data = _clean()
    clean = parse_tlog(data)
    offsets = _frame_offsets(clean)
    damaged = range(100 * FRAMES_PER_STEP, 200 * FRAMES_PER_STEP)  # 10 s of frames, +3 years
    log = parse_tlog(_shift(data, offsets, damaged, YEARS_3_US))
    assert log.time_range_s == pytest.approx(clean.time_range_s)
    # frames with time_boot_ms are exact to its millisecond; the others lie between them
    att, ref = log.messages["ATTITUDE"], clean.messages["ATTITUDE"]
    assert np.allclose(att.time_s, ref.time_s, rtol=0.0, atol=1.5e-3)
    assert _close(log, clean, 0.1)
    assert all(bool((t.segment == 0).all()) for t in log.messages.values())
    rebuilt = [d for d in log.damage if d.kind == "time_repaired"]
    assert len(rebuilt) == 1
    detail = rebuilt[0].detail
    assert detail.startswith(f"{len(damaged)} frame timestamp(s)")
    assert f"frames {damaged.start}-{damaged.stop - 1}" in detail
    assert rebuilt[0].offset == offsets[damaged.start]
    assert "sequence numbers" in detail and "off by up to 9.4" in detail
    assert not [d for d in log.damage if d.kind in ("stale_block", "time_jump")]


def test_a_reception_clock_set_back_for_the_rest_of_the_log_is_rebuilt() -> None:
    data = _clean()
    clean = parse_tlog(data)
    offsets = _frame_offsets(clean)
    n = len(offsets)
    tail = range(int(n * 0.4) // FRAMES_PER_STEP * FRAMES_PER_STEP, n)
    log = parse_tlog(_shift(data, offsets, tail, -YEARS_3_US))
    # the senders' clocks and sequence numbers run on across the step, so it is one log:
    # its frames are put on one clock, the one most of them (the last 60 %) carry
    shifted = parse_tlog(_shift(data, offsets, range(n), -YEARS_3_US))
    assert _close(log, shifted, 0.1)
    assert [d.kind for d in log.damage] == ["time_repaired"]
    assert f"frames 0-{tail.start - 1}" in log.damage[0].detail
    assert log.time_range_s[1] - log.time_range_s[0] == pytest.approx(
        clean.time_range_s[1] - clean.time_range_s[0], abs=0.1
    )


def test_a_splice_of_two_logs_is_a_segment_not_a_repair() -> None:
    part = _clean()
    older = synthlog.tlog_bytes(synthlog.step_flight(), attitude_hz=10.0, unix_t0_s=1.6e9)
    log = parse_tlog(part + older)
    jumps = [d for d in log.damage if d.kind == "stale_block"]
    assert len(jumps) == 1 and "2020-" in jumps[0].detail
    assert "sequence numbers restart" in jumps[0].detail  # the second log starts at seq 0
    assert not [d for d in log.damage if d.kind == "time_repaired"]


def test_small_damage_is_left_to_the_neighbour_repair() -> None:
    data = _clean()
    clean = parse_tlog(data)
    offsets = _frame_offsets(clean)
    k = 50 * FRAMES_PER_STEP + 1  # one ATTITUDE frame, 5 s late: under REBUILD_MIN_S
    log = parse_tlog(_shift(data, offsets, range(k, k + 1), 5_000_000))
    assert _close(log, clean, 0.1)
    (fix,) = [d for d in log.damage if d.kind == "time_repaired"]
    assert "interpolated between their neighbours" in fix.detail


def test_columns_are_made_on_first_use_and_kept() -> None:
    made: list[str] = []

    def make() -> np.ndarray:
        made.append("b")
        return np.arange(3)

    cols = LazyColumns({"b": make}, {"a": np.zeros(3)}, names=("b", "a"))
    assert list(cols) == ["b", "a"] and len(cols) == 2 and "b" in cols and "c" not in cols
    assert made == []
    assert cols["b"] is cols["b"] and made == ["b"]
    with pytest.raises(KeyError):
        cols["c"]
