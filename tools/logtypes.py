"""Shared types and errors of the flight-log readers.

Both readers (:mod:`tools.dataflash` and :mod:`tools.tlog`) return a :class:`FlightLog`: one
:class:`MessageTable` of numpy columns per message type, plus parameters, named flight modes,
arming events, firmware and frame strings, and a list of :class:`Damage` records describing
every part of the file that could not be decoded.
"""

from __future__ import annotations

import contextlib
import ctypes
import mmap
import os
import platform
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeAlias

import numpy as np
import numpy.typing as npt

from mavctl.errors import InputError

DEFAULT_MAX_BYTES = 1 << 30
"""Default size limit of a log file, in bytes (1 GiB)."""


class LogError(InputError):
    """Base class of every error raised by the log readers."""


class NotALogError(LogError):
    """The input does not look like a log of the requested kind at all."""


class LogTooLargeError(LogError):
    """The input is larger than the size limit given to the reader."""


class EmptyLogError(LogError):
    """The input is a log, but holds no decodable message."""


DamageKind = Literal[
    "padding",  # a run of zero bytes between records
    "garbage",  # bytes that are not a record of a known type
    "truncated",  # the file ends inside a record
    "bad_format",  # a FMT record that cannot describe a decodable message
    "undecodable",  # records of a type whose FMT is broken or unsupported
    "crc",  # a MAVLink frame whose checksum does not match
    "unknown_message",  # a MAVLink frame of an id not in the dialect
    "stale_block",  # records after time went backwards (left over from an earlier log)
    "time_repaired",  # damaged timestamps replaced from neighbours / the message's own clock
    "time_jump",  # the clock jumps forward implausibly far (records kept, new segment)
]


@dataclass(frozen=True, slots=True)
class Damage:
    """One damaged region of a log file.

    ``offset`` is the byte offset where the damage starts and ``bytes_skipped`` how many bytes
    were not decoded because of it (0 where the records are kept, as for a stale block).
    """

    offset: int
    bytes_skipped: int
    kind: DamageKind
    detail: str


@dataclass(frozen=True, slots=True)
class ModeChange:
    """The vehicle entered flight mode ``name`` (``number`` is the firmware's mode number)."""

    time_s: float
    name: str
    number: int


@dataclass(frozen=True, slots=True)
class ArmingEvent:
    """The vehicle armed (``armed`` true) or disarmed at ``time_s``."""

    time_s: float
    armed: bool
    source: str


FloatArray = npt.NDArray[np.float64]
AnyArray = npt.NDArray[Any]
LogBytes: TypeAlias = bytes | mmap.mmap
"""The bytes of a log: in memory, or the file mapped (see :func:`mapped_file`)."""
Release: TypeAlias = Callable[[int, int], None]
"""``release(start, stop)``: the reader is done with these bytes of a mapped file."""

TEMP_BYTES = 1 << 17
"""The readers' temporaries stay under this (128 KiB, glibc's default mmap threshold): once
malloc frees a mapped block it serves blocks up to that size from the heap, where freed
memory stays resident; small steps keep the large arrays mapped and returned when freed."""
TEMP_ITEMS = TEMP_BYTES // 8
RELEASE_BYTES = 1 << 20
"""The readers work through a mapped file in windows of about this size and hand each one
back to the kernel when they are done with it, so the file's pages never all stay
resident at once."""


class LazyColumns(Mapping[str, AnyArray]):
    """Columns made on first access and then kept: a column is converted (scaled to
    float64, strings decoded, a selection applied) only when something reads it."""

    __slots__ = ("_done", "_makers", "_names")

    def __init__(
        self,
        makers: Mapping[str, Callable[[], AnyArray]],
        done: Mapping[str, AnyArray] | None = None,
        names: tuple[str, ...] | None = None,
    ) -> None:
        self._names = names if names is not None else tuple(dict.fromkeys([*(done or {}), *makers]))
        self._makers = dict(makers)
        self._done: dict[str, AnyArray] = dict(done or {})

    def __getitem__(self, key: str) -> AnyArray:
        value = self._done.get(key)
        if value is None:
            make = self._makers.pop(key)  # KeyError for a column that does not exist
            value = self._done[key] = make()
        return value

    def __contains__(self, key: object) -> bool:
        return key in self._done or key in self._makers

    def __iter__(self) -> Iterator[str]:
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)


def offset_type(size: int) -> type[np.unsignedinteger[Any]] | type[np.signedinteger[Any]]:
    """The dtype of record offsets in a file of ``size`` bytes: uint32 below 4 GiB (4 bytes
    a record instead of 8), else int64."""
    return np.uint32 if size < 1 << 32 else np.int64


M_MMAP_THRESHOLD = -3
"""glibc's ``mallopt`` parameter number for the mmap threshold (malloc.h)."""
_malloc_fixed = False


MMAP_THRESHOLD_BYTES = RELEASE_BYTES
"""The fixed mmap threshold: blocks above a window's size are mapped. A lower one (128 KiB)
saves about 0.1x the file more on the 15-30 MB logs but maps and faults in the per-window
temporaries every time: 20-30 % more CPU time."""


def fix_mmap_threshold() -> bool:
    """Fix glibc's mmap threshold at :data:`MMAP_THRESHOLD_BYTES` for this process (once).

    By default glibc raises the threshold (up to 32 MiB) each time a mapped block is freed,
    so the next blocks of that size come from the heap, where freed memory stays resident:
    the readers' large arrays' temporaries and the blocks freed between passes then add
    to the peak resident set. A fixed threshold keeps every block above it mapped and
    returned to the kernel when freed, the same as ``MALLOC_MMAP_THRESHOLD_=1048576`` in
    the environment. It is a process-wide
    setting (glibc has no per-call form); elsewhere than glibc nothing is changed. True
    when the threshold is fixed."""
    global _malloc_fixed
    if _malloc_fixed:
        return True
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    try:
        libc = ctypes.CDLL(None)
        _malloc_fixed = bool(libc.mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES))
    except (OSError, AttributeError):
        return False
    return _malloc_fixed


@contextlib.contextmanager
def mapped_file(path: Path) -> Iterator[tuple[LogBytes, Release | None]]:
    """The file mapped read-only, with a ``release`` that drops a byte range's pages from
    this process's resident set (they stay in the page cache; reading them again maps them
    back). An empty file gives ``b""``. Fixes malloc's mmap threshold first
    (:func:`fix_mmap_threshold`)."""
    fix_mmap_threshold()
    try:
        with path.open("rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            if size == 0:
                mm = None
            else:
                mm = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
    except (OSError, ValueError) as exc:
        raise LogError(f"{path}: cannot read: {getattr(exc, 'strerror', None) or exc}") from exc
    if mm is None:
        yield b"", None
        return
    page = mmap.PAGESIZE
    mapped = mm

    def release(start: int, stop: int) -> None:
        lo = -(-max(start, 0) // page) * page  # whole pages inside [start, stop) only
        hi = min(stop, size) // page * page
        if hi > lo:
            mapped.madvise(mmap.MADV_DONTNEED, lo, hi - lo)

    try:
        yield mm, release
    finally:
        with contextlib.suppress(BufferError):  # a view still open: closed when collected
            mm.close()


@dataclass(frozen=True, slots=True)
class MessageTable:
    """All records of one message type, as columns.

    ``time_s`` is the log time of each record in seconds (DataFlash: time since boot; tlog:
    Unix time of reception). ``offsets`` are the byte offsets of the records in the file
    (uint32 below 4 GiB) and ``segment`` numbers the time-continuous segment each record
    belongs to (0 is the main log; a later segment starts where time goes backwards; int8
    below 127 segments, else int16).
    ``columns`` hold the values with the same meaning and scaling as pymavlink gives them,
    in file order; a column is converted (scaled, decoded) the first time it is read.
    """

    name: str
    time_s: FloatArray
    offsets: npt.NDArray[np.integer[Any]]
    segment: npt.NDArray[np.signedinteger[Any]]
    columns: Mapping[str, AnyArray]
    units: Mapping[str, str] = field(default_factory=dict)
    source_system: npt.NDArray[np.uint8] | None = None
    """MAVLink system id of each record (tlogs only)."""

    def __len__(self) -> int:
        return int(self.time_s.shape[0])

    def __getitem__(self, column: str) -> AnyArray:
        return self.columns[column]

    def __contains__(self, column: object) -> bool:
        return column in self.columns

    @property
    def column_names(self) -> tuple[str, ...]:
        return tuple(self.columns)

    def select(self, which: npt.NDArray[np.bool_] | npt.NDArray[np.intp]) -> MessageTable:
        """The records where the mask ``which`` is true, or at the indices ``which`` (in
        that order)."""
        return MessageTable(
            name=self.name,
            time_s=self.time_s[which],
            offsets=self.offsets[which],
            segment=self.segment[which],
            columns=_selected(self.columns, which),
            units=self.units,
            source_system=None if self.source_system is None else self.source_system[which],
        )

    def rows(self) -> Iterator[dict[str, Any]]:
        """Records one by one as dicts of Python values (slow; for export and tests)."""
        lists = {k: v.tolist() for k, v in self.columns.items()}
        for i in range(len(self)):
            yield {k: col[i] for k, col in lists.items()}


def _selected(
    columns: Mapping[str, AnyArray], mask: npt.NDArray[np.bool_] | npt.NDArray[np.intp]
) -> LazyColumns:
    def pick(name: str) -> Callable[[], AnyArray]:
        return lambda: columns[name][mask]

    return LazyColumns({name: pick(name) for name in columns})


LogKind = Literal["dataflash", "tlog"]


@dataclass(frozen=True, slots=True)
class FlightLog:
    """A decoded flight log of either kind."""

    kind: LogKind
    path: str
    size_bytes: int
    messages: Mapping[str, MessageTable]
    params: Mapping[str, float]
    modes: tuple[ModeChange, ...]
    arming: tuple[ArmingEvent, ...]
    firmware: str | None
    board: str | None
    frame: str | None
    damage: tuple[Damage, ...]
    vehicle: str = "copter"

    def __contains__(self, name: object) -> bool:
        return name in self.messages

    def __getitem__(self, name: str) -> MessageTable:
        return self.messages[name]

    def main(self, name: str) -> MessageTable:
        """Records of type ``name`` in the main time segment (stale leftovers removed)."""
        table = self.messages[name]
        mask = table.segment == 0
        return table if bool(mask.all()) else table.select(mask)

    @property
    def message_count(self) -> int:
        return sum(len(t) for t in self.messages.values())

    @property
    def time_range_s(self) -> tuple[float, float]:
        """First and last record time of the main segment (NaN if there is none)."""
        lo, hi = np.inf, -np.inf
        for table in self.messages.values():
            t = table.time_s[(table.segment == 0) & np.isfinite(table.time_s)]
            if t.size:
                lo, hi = min(lo, float(t.min())), max(hi, float(t.max()))
        if lo > hi:
            return float("nan"), float("nan")
        return lo, hi

    @property
    def bytes_damaged(self) -> int:
        return sum(d.bytes_skipped for d in self.damage)


# ArduCopter flight-mode numbers (ArduCopter/mode.h), used by both readers.
COPTER_MODES: Mapping[int, str] = {
    0: "STABILIZE",
    1: "ACRO",
    2: "ALT_HOLD",
    3: "AUTO",
    4: "GUIDED",
    5: "LOITER",
    6: "RTL",
    7: "CIRCLE",
    9: "LAND",
    11: "DRIFT",
    13: "SPORT",
    14: "FLIP",
    15: "AUTOTUNE",
    16: "POSHOLD",
    17: "BRAKE",
    18: "THROW",
    19: "AVOID_ADSB",
    20: "GUIDED_NOGPS",
    21: "SMART_RTL",
    22: "FLOWHOLD",
    23: "FOLLOW",
    24: "ZIGZAG",
    25: "SYSTEMID",
    26: "AUTOROTATE",
    27: "AUTO_RTL",
}

# FRAME_CLASS / FRAME_TYPE (ArduCopter 3.5+) and the older FRAME parameter.
FRAME_CLASSES: Mapping[int, str] = {
    0: "UNDEFINED",
    1: "QUAD",
    2: "HEXA",
    3: "OCTA",
    4: "OCTAQUAD",
    5: "Y6",
    6: "HELI",
    7: "TRI",
    8: "SINGLECOPTER",
    9: "COAXCOPTER",
    10: "BICOPTER",
    11: "HELI_DUAL",
    12: "DODECAHEXA",
    13: "HELI_QUAD",
    14: "DECA",
}
FRAME_TYPES: Mapping[int, str] = {
    0: "PLUS",
    1: "X",
    2: "V",
    3: "H",
    4: "V_TAIL",
    5: "A_TAIL",
    10: "Y6B",
    11: "Y6F",
    12: "BF_X",
    13: "DJI_X",
    14: "CW_X",
    15: "I",
    16: "NYT_PLUS",
    17: "NYT_X",
    18: "BF_X_REV",
}


def copter_mode_name(number: int) -> str:
    """Name of an ArduCopter mode number (``MODE_<n>`` if unknown)."""
    return COPTER_MODES.get(number, f"MODE_{number}")


def frame_description(params: Mapping[str, float], messages: list[str]) -> str | None:
    """Frame string from FRAME_CLASS/FRAME_TYPE, the old FRAME parameter or a 'Frame:' text."""
    if "FRAME_CLASS" in params:
        cls = int(params["FRAME_CLASS"])
        name = FRAME_CLASSES.get(cls, f"CLASS_{cls}")
        if "FRAME_TYPE" in params:
            typ = int(params["FRAME_TYPE"])
            name += " " + FRAME_TYPES.get(typ, f"TYPE_{typ}")
        return name
    text_frame = next(
        (m.split(":", 1)[1].strip() for m in messages if m.startswith("Frame:")), None
    )
    if "FRAME" in params:
        typ = int(params["FRAME"])
        return f"{text_frame or 'QUAD'} {FRAME_TYPES.get(typ, f'TYPE_{typ}')}"
    return text_frame


def read_log(path: str | Path, *, max_bytes: int = DEFAULT_MAX_BYTES) -> FlightLog:
    """Read a DataFlash (.BIN) or MAVLink telemetry (.tlog) log, chosen by its content."""
    from tools import dataflash, tlog  # local import: the readers import this module

    p = Path(path)
    try:
        with p.open("rb") as fh:
            head = fh.read(16)
    except OSError as exc:
        raise LogError(f"{p}: cannot read: {exc.strerror or exc}") from exc
    if head[:2] == dataflash.HEADER:
        return dataflash.read_dataflash(p, max_bytes=max_bytes)
    if len(head) > 8 and head[8] in tlog.MAGICS:
        return tlog.read_tlog(p, max_bytes=max_bytes)
    if p.suffix.lower() == ".tlog":
        return tlog.read_tlog(p, max_bytes=max_bytes)
    return dataflash.read_dataflash(p, max_bytes=max_bytes)
