"""The real flight logs the tests read from ../shared/flightlogs (never copied into the
repository), and what the log tests compare them with.

A test that needs a log calls :func:`need` (or carries :func:`needs`): without the shared
folder it is skipped, saying which log is missing. The fixtures built on them are in
tests/conftest.py.
"""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

FLIGHTLOGS = Path(__file__).resolve().parents[1].parent / "shared" / "flightlogs"
SOLO = FLIGHTLOGS / "solo_opensolo-4.0.1_guided_yaw_turns.BIN"  # ArduCopter 3.x (OpenSolo)
AC32 = FLIGHTLOGS / "arducopter-3.2.1_quad_multimode.BIN"
TLOG = FLIGHTLOGS / "arducopter-3.3dev_quad_flight.tlog"


def need(path: Path) -> Path:
    """``path``, or skip the test when the shared log is not there."""
    if not path.is_file():
        pytest.skip(f"shared flight log {path.name} not found in {FLIGHTLOGS}")
    return path


def needs(path: Path) -> pytest.MarkDecorator:
    """Skip the decorated test when the shared log ``path`` is not there."""
    return pytest.mark.skipif(
        not path.is_file(), reason=f"shared flight log {path.name} not found in {FLIGHTLOGS}"
    )


def same(a: Any, b: Any) -> bool:
    """Equal values of the same type, NaN equal to NaN (a decoded field against the
    reference reader's)."""
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return type(a) is type(b) and a == b


@contextlib.contextmanager
def quiet_fd2() -> Iterator[None]:
    """Silence file descriptor 2 (pymavlink's C indexer prints "bad header" lines there)."""
    saved, devnull = os.dup(2), os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)
