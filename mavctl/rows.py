"""A flight's trace read by windows of rows: what the judge and the metrics of a long run
work on, so that an hour at 1 kHz is never held whole (pure, numpy only).

- :class:`Rows`: the protocol (the whole time column; any other column by row ranges).
- :class:`ArrayRows`: ``Rows`` over arrays in memory (``mavctl.run.runner.TraceRows`` reads
  a bridge's trace, spilled chunks included).
- :func:`spans`: the windows; :func:`unwrap_rows`: ``np.unwrap`` by windows, bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

WINDOW_ROWS = 65536  # rows worked on at a time (the judge's verdict is the same for any size)


def columns_3(values: ArrayLike | None, n: int, name: str, dtype: type = np.float64) -> Any:
    if values is None:
        return None
    a: Any = np.asarray(values, dtype=dtype)
    if a.ndim == 1 and a.shape[0] == n:
        a = np.repeat(a[:, None], 3, axis=1)
    if a.shape != (n, 3):
        raise ValueError(f"{name} has shape {a.shape}, expected ({n}, 3)")
    return a


class Rows(Protocol):
    """A flight's trace as the judge reads it: the whole time column, and the other
    columns by windows of rows, so a long trace (an hour at 1 kHz) is never held whole.
    Keys: ``ref_rad``, ``angle_rad`` and, where ``has`` says so, ``rate_rad_s``,
    ``torque_nm``, ``saturated`` (bool), ``alpha``, ``disturbed`` (bool), ``sigma``."""

    def time(self) -> FloatArray: ...

    def has(self, key: str) -> bool: ...

    def rows(self, key: str, start: int, stop: int) -> NDArray[Any]:
        """Rows ``start`` to ``stop`` of the (n, 3) column ``key``."""
        ...


class ArrayRows:
    """``Rows`` over arrays held in memory: ``time_s`` (n,), the others (n, 3), or (n,)
    for one value on every axis."""

    def __init__(self, time_s: ArrayLike, columns: Mapping[str, ArrayLike | None]) -> None:
        self._t = np.asarray(time_s, dtype=np.float64).reshape(-1)
        n = int(self._t.size)
        self._cols: dict[str, Any] = {}
        for key, values in columns.items():
            if values is not None:
                dtype = bool if key in BOOL_KEYS else np.float64
                self._cols[key] = columns_3(values, n, key, dtype)

    def time(self) -> FloatArray:
        return self._t

    def has(self, key: str) -> bool:
        return key in self._cols

    def rows(self, key: str, start: int, stop: int) -> NDArray[Any]:
        return np.asarray(self._cols[key][start:stop])


BOOL_KEYS = frozenset({"saturated", "disturbed"})


def spans(n: int, window: int) -> Iterator[tuple[int, int]]:
    """(start, stop) of consecutive windows of at most ``window`` rows covering ``n``."""
    step = max(1, int(window))
    for a in range(0, n, step):
        yield a, min(n, a + step)


def unwrap_rows(values: Callable[[int, int], FloatArray], n: int, window: int) -> FloatArray:
    """``np.unwrap`` (period 2 pi) of the ``n`` values that ``values(a, b)`` gives by
    windows of rows, bit for bit: the same corrections, accumulated in the same order
    (``cumsum`` adds one value at a time, so the running sum carried from one window into
    the next is the one the whole array would have reached there)."""
    out = np.empty(n, dtype=np.float64)
    carry: float | None = None
    last = 0.0
    for a, b in spans(n, window):
        p = np.asarray(values(a, b), dtype=np.float64)
        q = p if a == 0 else np.concatenate(([last], p))
        dd = np.diff(q)
        ddmod = np.mod(dd + math.pi, 2.0 * math.pi) - math.pi
        np.copyto(ddmod, math.pi, where=(ddmod == -math.pi) & (dd > 0))
        ph_correct = ddmod - dd
        np.copyto(ph_correct, 0, where=abs(dd) < math.pi)
        if carry is None:
            cs = ph_correct.cumsum()
        else:
            cs = np.concatenate(([carry], ph_correct)).cumsum()[1:]
        if a == 0:
            out[0] = p[0]
            out[1:b] = p[1:] + cs
        else:
            out[a:b] = p + cs
        if cs.size:
            carry = float(cs[-1])
        last = float(p[-1])
    return out
