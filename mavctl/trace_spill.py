"""The spill file of a trace (``mavctl.trace``): full chunks of its columns go here.

Its own module, not compiled with the hot path (``mavctl accel``): the file is closed by a
``weakref.finalize`` on the spill, and a class compiled by mypyc takes no weak references.
"""

from __future__ import annotations

import os
import tempfile
import weakref
from typing import IO


class Spill:
    """One anonymous temporary file the columns of a trace write full chunks to."""

    def __init__(self, directory: str | None = None) -> None:
        self._file: IO[bytes] | None = tempfile.TemporaryFile(  # noqa: SIM115 (lives with self)
            prefix="mavctl-trace-", dir=directory
        )
        self._end = 0
        self.bytes_written = 0
        self.failed_writes = 0
        # closed with the trace that uses it (or by ``close``), never left to a warning
        self._finalizer = weakref.finalize(self, self._file.close)

    def write(self, data: bytes) -> int | None:
        """Append ``data``; its offset, or None when it could not be written."""
        f = self._file
        if f is None:
            self.failed_writes += 1
            return None
        try:
            n = os.pwrite(f.fileno(), data, self._end)
            if n != len(data):
                raise OSError("short write")
        except OSError:
            self.failed_writes += 1
            return None
        offset = self._end
        self._end += len(data)
        self.bytes_written += len(data)
        return offset

    def read(self, offset: int, size: int) -> bytes:
        f = self._file
        if f is None:
            raise ValueError("the trace's spill file is closed")
        return os.pread(f.fileno(), size, offset)

    def close(self) -> None:
        self._finalizer()
        self._file = None
