"""Atomic file writes: the file is whole or absent, never half written.

Each writes a temporary file beside the target and renames it over the target
(``os.replace``, atomic on POSIX); on any error the temporary file is removed, so a full disk
leaves no empty ``.tmp`` files behind.
"""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path
from typing import Any


def write_bytes_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    try:
        with tmp.open("wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def write_text_atomic(path: Path, text: str) -> None:
    write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: Path, data: Any, *, allow_nan: bool = True) -> None:
    write_text_atomic(path, json.dumps(data, indent=2, allow_nan=allow_nan) + "\n")
