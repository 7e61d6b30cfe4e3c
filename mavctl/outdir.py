"""Output folders (``--out``) that never mix two runs.

A command owns a set of file names in its folder (``metrics.json``, ``run.mcap``, ...). Into
a folder that is new or empty it writes as usual. A folder holding an earlier output of the
same command is refused unless ``--overwrite`` is given, which removes the files that
command writes (and says which) before anything new is written, so no old ``run.mcap`` of
another controller can sit beside new metrics and no old figure beside a new report. A folder
holding anything else is always refused: it is not this command's to clear.
"""

from __future__ import annotations

import fnmatch
from collections.abc import Iterable
from pathlib import Path

from mavctl.errors import UsageError


class OutDirError(UsageError, ValueError):
    """The output folder cannot be used as it is (one line, exit status 2)."""


RUN_FILES = (
    "manifest.json",
    "metrics.json",
    "run.mcap",
    "run.mcap.*",
    "traffic.tlog",
    "plot.png",
    "plot.html",
    "*.tmp",
)


def _owned(name: str, patterns: Iterable[str]) -> bool:
    return any(fnmatch.fnmatchcase(name, p) for p in patterns)


def _listing(names: list[str]) -> str:
    shown = ", ".join(names[:4])
    return shown + (f" and {len(names) - 4} more" if len(names) > 4 else "")


def prepare_out(folder: Path, patterns: Iterable[str], *, overwrite: bool, what: str) -> list[Path]:
    """Make ``folder`` ready for a new output of the kind ``what``; the files removed.

    ``patterns`` are the shell patterns of the names the command writes there. Raises
    OutDirError when the folder holds other files, or an earlier output without
    ``overwrite``, or cannot be created.
    """
    patterns = tuple(patterns)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        entries = sorted(folder.iterdir())
    except OSError as exc:
        raise OutDirError(
            f"cannot write the output folder {folder}: {exc.strerror or exc}"
        ) from None
    ours = [p for p in entries if p.is_file() and _owned(p.name, patterns)]
    foreign = [p.name for p in entries if p not in ours]
    if foreign:
        raise OutDirError(
            f"{folder} holds files that {what} does not write ({_listing(foreign)}): "
            "choose a new or empty folder"
        )
    if ours and not overwrite:
        raise OutDirError(
            f"{folder} holds an earlier {what} ({_listing([p.name for p in ours])}): pass "
            "--overwrite to replace it, or choose another folder"
        )
    removed = []
    for path in ours:
        try:
            path.unlink()
        except OSError as exc:
            raise OutDirError(f"cannot remove {path}: {exc.strerror or exc}") from None
        removed.append(path)
    try:
        probe = folder / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise OutDirError(f"cannot write into {folder}: {exc.strerror or exc}") from None
    return removed


def fresh_default(folder: Path) -> Path:
    """``folder``, or ``folder-2``, ``folder-3``... if a run already took that name."""
    candidate, n = folder, 1
    while candidate.exists():
        n += 1
        candidate = folder.with_name(f"{folder.name}-{n}")
    return candidate
