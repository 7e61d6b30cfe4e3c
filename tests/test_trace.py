"""The trace's compact columns: list behaviour, spilled chunks, bounded memory."""

from __future__ import annotations

import numpy as np
import pytest

from mavctl.run.control_loop import Trace
from mavctl.trace import CHUNK_ROWS, Column, Spill


def test_a_column_reads_like_the_list_it_replaces_also_when_spilled() -> None:
    rows = [(i * 0.5, -i * 1e-3, float(i) ** 0.5) for i in range(3 * CHUNK_ROWS + 17)]
    spill = Spill()
    col = Column(3, spill=spill)
    for r in rows:
        col.append(r)
    assert len(col) == len(rows) and col == rows and repr(col) == repr(rows)
    assert col[0] == rows[0] and col[-1] == rows[-1] and col[CHUNK_ROWS] == rows[CHUNK_ROWS]
    assert col[CHUNK_ROWS - 3 : 2 * CHUNK_ROWS + 5] == rows[CHUNK_ROWS - 3 : 2 * CHUNK_ROWS + 5]
    assert np.array_equal(np.asarray(col), np.asarray(rows))
    assert spill.bytes_written == 3 * CHUNK_ROWS * 24
    assert col.memory_bytes() == 17 * 24  # only the open chunk stays in memory
    flags = Column(3, "b", [(True, False, True)] * 5)
    assert flags[2] == (True, False, True) and flags.to_numpy().dtype == bool
    spill.close()


def test_a_long_trace_keeps_one_chunk_per_column_in_memory() -> None:
    tr = Trace()
    tr.spill_to(Spill())
    steps = 10 * CHUNK_ROWS
    for i in range(steps):
        v = (float(i), 0.0, 0.0)
        tr.time_s.append(i * 1e-3)
        for c in (tr.angle_rad, tr.ref_rad, tr.torque_nm, tr.sigma, tr.alpha):
            c.append(v)
        tr.saturated.append((False, False, False))
    assert tr.memory_bytes() < 11 * CHUNK_ROWS * 24  # a chunk per column at most
    assert tr.time_s[-1] == (steps - 1) * 1e-3 and tr.angle_rad[steps // 2][0] == steps // 2


def test_when_the_spill_file_cannot_be_written_the_rows_stay_in_memory() -> None:
    spill = Spill()
    spill.close()  # every write now fails, as on a full disk
    col = Column(1, spill=spill)
    for i in range(2 * CHUNK_ROWS):
        col.append(float(i))
    assert list(col) == [float(i) for i in range(2 * CHUNK_ROWS)]
    assert spill.failed_writes == 2 and spill.bytes_written == 0


def test_columns_names_every_column_of_the_trace() -> None:
    from mavctl.run.control_loop import Trace

    slots = getattr(Trace, "__slots__", None)
    if slots is None:
        pytest.skip("the compiled Trace has no __slots__ to compare with (mavctl accel)")
    trace = Trace()
    assert {id(c) for c in trace.columns()} == {id(getattr(trace, n)) for n in slots}
    assert len(trace.columns()) == len(slots)
