"""Columns of the bridge's trace: compact arrays, full chunks optionally spilled to a file.

A Python list of 3-tuples costs about 130 bytes a row per column (the tuple and its three
float objects), so the nine columns of a trace took about 1.3 KB per control step: a
1-hour realtime run at 1 kHz would need 4.6 GB. A ``Column`` keeps each row as raw
``float64`` (or ``int8`` for flags) in an ``array``: 24 bytes for a 3-vector. That is still
about 200 bytes a step in all, 0.7 GB an hour, so a long run gives its trace a ``Spill``
(an anonymous temporary file, unlinked as it is created: nothing is left behind): every
full chunk of ``CHUNK_ROWS`` rows is written there and dropped from memory, and read back
when the metrics are computed. Memory per column is then one chunk, whatever the length.
If the spill file cannot be written (disk full) the chunks stay in memory (counted in
``Spill.failed_writes``): the run goes on and nothing is lost.

A column reads like the list it replaces: ``len``, indexing, slicing (a list), iteration
(tuples, or floats for a scalar column), ``==`` with another column or a list, ``repr``
(that of the list, so fingerprints of traces are unchanged), and ``np.asarray`` /
``to_numpy`` (one copy, no per-row objects).
"""

from __future__ import annotations

import struct
from array import array
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any, Final, overload

import numpy as np

from mavctl.trace_spill import Spill

__all__ = ["CHUNK_ROWS", "Column", "Spill", "column"]

CHUNK_ROWS: Final = 4096


class Column:
    """Rows of ``width`` numbers (``typecode`` 'd' float64, 'b' flags read as bools)."""

    __slots__ = (
        "_add",
        "_chunks",
        "_cur",
        "_full",
        "_item",
        "_n",
        "_pack",
        "code",
        "spill",
        "width",
    )

    def __init__(
        self, width: int = 3, code: str = "d", rows: Iterable[Any] = (), spill: Spill | None = None
    ) -> None:
        self.width = width
        self.code = code
        self._item = array(code).itemsize * width  # bytes per row
        self._cur: array[Any] = array(code)
        self._full = CHUNK_ROWS * width  # values in a full chunk
        # A float row goes in as its raw bytes (struct in the array's own native layout:
        # the same float64 values as extend, without converting each number on its own);
        # numbers and flag rows are appended or extended as they are.
        self._pack: Callable[..., bytes] | None = (
            struct.Struct(f"@{width}d").pack if code == "d" and width > 1 else None
        )
        # the current chunk's method that takes a row, bound once per chunk
        self._add: Callable[[Any], None] = self._adder()
        # full chunks: (offset in the spill file, None) or (None, the chunk's array)
        self._chunks: list[tuple[int | None, array[Any] | None]] = []
        self._n = 0
        self.spill = spill
        for r in rows:
            self.append(r)

    def _adder(self) -> Callable[[Any], None]:
        cur = self._cur
        if self.width == 1:
            return cur.append
        return cur.extend if self._pack is None else cur.frombytes

    def append(self, row: Any) -> None:
        pack = self._pack
        if pack is None:
            self._add(row)
        else:
            self._add(pack(*row))
        self._n += 1
        if len(self._cur) >= self._full:
            self._seal()

    def _seal(self) -> None:
        cur = self._cur
        self._cur = array(self.code)
        self._add = self._adder()
        spill = self.spill
        offset = spill.write(cur.tobytes()) if spill is not None else None
        self._chunks.append((offset, None) if offset is not None else (None, cur))

    def __len__(self) -> int:
        return self._n

    def _chunk(self, k: int) -> array[Any]:
        if k == len(self._chunks):
            return self._cur
        offset, data = self._chunks[k]
        if data is not None:
            return data
        assert offset is not None and self.spill is not None
        out = array(self.code)
        out.frombytes(self.spill.read(offset, CHUNK_ROWS * self._item))
        return out

    def _rows_of(self, data: array[Any], lo: int = 0, hi: int | None = None) -> list[Any]:
        w = self.width
        n = len(data) // w
        hi = n if hi is None else hi
        if w == 1:
            vals = data[lo:hi].tolist()
            return [bool(v) for v in vals] if self.code == "b" else vals
        flat = data[lo * w : hi * w].tolist()
        if self.code == "b":
            flat = [bool(v) for v in flat]
        return [tuple(flat[i : i + w]) for i in range(0, len(flat), w)]

    def __iter__(self) -> Iterator[Any]:
        for k in range(len(self._chunks) + 1):
            yield from self._rows_of(self._chunk(k))

    @overload
    def __getitem__(self, index: int) -> Any: ...

    @overload
    def __getitem__(self, index: slice) -> list[Any]: ...

    def __getitem__(self, index: int | slice) -> Any:
        if isinstance(index, slice):
            start, stop, step = index.indices(self._n)
            if step != 1:
                return [self[i] for i in range(start, stop, step)]
            out: list[Any] = []
            k = start // CHUNK_ROWS
            while start < stop:
                base = k * CHUNK_ROWS
                hi = min(stop, base + CHUNK_ROWS)
                out.extend(self._rows_of(self._chunk(k), start - base, hi - base))
                start = hi
                k += 1
            return out
        i = index + self._n if index < 0 else index
        if not 0 <= i < self._n:
            raise IndexError("trace column index out of range")
        k, r = divmod(i, CHUNK_ROWS)
        return self._rows_of(self._chunk(k), r, r + 1)[0]

    def to_numpy(self) -> np.ndarray:
        """All rows as one (n,) or (n, width) array (float64, or bool for flags)."""
        return self.rows_numpy(0, self._n)

    def rows_numpy(self, start: int, stop: int) -> np.ndarray:
        """Rows ``start`` to ``stop`` (clipped to the column) as one (k,) or (k, width)
        array (float64, or bool for flags), filled chunk by chunk: the only memory it
        takes beyond the result is one chunk read back from the spill file."""
        start = max(0, min(start, self._n))
        stop = max(start, min(stop, self._n))
        w = self.width
        dtype = np.float64 if self.code == "d" else np.int8
        flat = np.empty((stop - start) * w, dtype=dtype)
        row = start
        while row < stop:
            k, r = divmod(row, CHUNK_ROWS)
            hi = min(stop, (k + 1) * CHUNK_ROWS)
            data = np.frombuffer(self._chunk(k), dtype=dtype)
            flat[(row - start) * w : (hi - start) * w] = data[r * w : (r + hi - row) * w]
            row = hi
        out = flat.astype(bool) if self.code == "b" else flat
        return out if w == 1 else out.reshape(-1, w)

    def __array__(self, dtype: Any = None, copy: Any = None) -> np.ndarray:
        a = self.to_numpy()
        return a if dtype is None else a.astype(dtype)

    def __eq__(self, other: object) -> bool:
        if isinstance(other, Column | list | tuple):
            return len(self) == len(other) and list(self) == list(other)
        return NotImplemented

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return repr(list(self))

    def memory_bytes(self) -> int:
        """Bytes of row data held in memory (not spilled)."""
        held = sum(len(d) for _, d in self._chunks if d is not None) + len(self._cur)
        return held * array(self.code).itemsize


def column(rows: Sequence[Any] | Column | None, width: int, code: str = "d") -> Column:
    if isinstance(rows, Column):
        return rows
    return Column(width, code, rows or ())
