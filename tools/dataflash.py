"""ArduPilot DataFlash (.BIN) reader: columnar numpy tables per message type.

A DataFlash log is a sequence of records ``A3 95 <type> <payload>``; the payload layout of
each type is given by the log's own FMT records (type 0x80). The reader

1. walks the file once, record by record, collecting the offset and format of every record
   and parsing FMT records as they appear (bytes that are not a record of a known type are
   skipped up to the next header and reported as damage);
2. gathers the payloads of each format into one structured block, window by window, and
   at the end splits each block into one array per field (the field's dtype from the
   format characters);
3. converts the columns to the values pymavlink's ``DFReader`` gives: scaled types
   ('c', 'C', 'e', 'E' ×0.01, 'L' ×1e-7) become float64, strings are decoded, 'a' is an
   int16 array of 32.

Time is ``TimeUS`` × 1e-6 s or ``TimeMS`` × 1e-3 s (boot time); records without a time field
take the time of the last timestamped record before them. Where time goes backwards by more
than :data:`BACKWARD_JUMP_S` (a stale block left from an earlier log after the padding at
the end of a Solo log, or two logs spliced together) a new segment starts; its records are
kept, marked with their segment number and reported as damage.
"""

from __future__ import annotations

import array
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from tools import timebase
from tools.logtypes import (
    DEFAULT_MAX_BYTES,
    RELEASE_BYTES,
    TEMP_BYTES,
    TEMP_ITEMS,
    ArmingEvent,
    Damage,
    DamageKind,
    EmptyLogError,
    FlightLog,
    LazyColumns,
    LogBytes,
    LogError,
    LogTooLargeError,
    MessageTable,
    ModeChange,
    NotALogError,
    Release,
    copter_mode_name,
    frame_description,
    mapped_file,
    offset_type,
)

HEADER = b"\xa3\x95"
FMT_TYPE = 0x80
FMT_LENGTH = 89
BACKWARD_JUMP_S = 1.0
"""A drop in boot time larger than this starts a new segment."""
MAX_DISTINCT_FORMATS = 65_536
"""More distinct FMT definitions than this is not a log (repeated identical FMTs are one)."""
GATHER_BYTES = TEMP_BYTES
"""Index memory per gathering step: payloads are copied out in chunks of about this size."""
PADDING_ZERO_FRACTION = 0.95
"""Skipped bytes count as padding when at least this fraction of them are zero."""

EV_ARMED = 10
EV_DISARMED = 11

# format char -> (numpy dtype, divisor applied the way pymavlink applies its multiplier)
_FORMAT_DTYPES: dict[str, tuple[Any, float | None]] = {
    "b": ("i1", None),
    "B": ("u1", None),
    "h": ("<i2", None),
    "H": ("<u2", None),
    "i": ("<i4", None),
    "I": ("<u4", None),
    "f": ("<f4", None),
    "d": ("<f8", None),
    "g": ("<f2", None),
    "q": ("<i8", None),
    "Q": ("<u8", None),
    "M": ("i1", None),
    "n": ("S4", None),
    "N": ("S16", None),
    "Z": ("S64", None),
    "a": (("<i2", (32,)), None),
    "c": ("<i2", 1 / 0.01),
    "C": ("<u2", 1 / 0.01),
    "e": ("<i4", 1 / 0.01),
    "E": ("<u4", 1 / 0.01),
    "L": ("<i4", 1 / 1.0e-7),
}
_STRING_CHARS = frozenset("nNZ")


@dataclass(frozen=True, slots=True)
class _Format:
    """One FMT definition as found in the log."""

    type_id: int
    name: str
    length: int
    format: str
    columns: tuple[str, ...]
    dtype: np.dtype[Any] | None  # None: the definition cannot be decoded
    problem: str
    warning: str = ""  # decodable, but with repaired column names


def _c_string(raw: bytes) -> str:
    text = _decode(raw)
    cut = text.find("\0")
    return text if cut < 0 else text[:cut]


def _decode(raw: bytes) -> str:
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        return raw.decode("ISO-8859-1")


def _make_format(body: bytes) -> _Format:
    """Parse the 86-byte body of a FMT record (Type, Length, Name, Format, Columns)."""
    type_id, length = body[0], body[1]
    name = _c_string(body[2:6])
    fmt = _c_string(body[6:22])
    columns = tuple(c for c in _c_string(body[22:86]).split(",")) if body[22] else ()
    problem = ""
    dtype: np.dtype[Any] | None = None
    bad_chars = sorted({c for c in fmt if c not in _FORMAT_DTYPES})
    if not name or not name.isprintable():
        problem = f"unprintable name {name!r}"
    elif bad_chars:
        problem = f"unsupported format characters {''.join(bad_chars)!r}"
    else:
        dtype = np.dtype([(f"f{i}", _FORMAT_DTYPES[c][0]) for i, c in enumerate(fmt)])
        if dtype.itemsize + 3 != length:
            problem = f"format {fmt!r} needs {dtype.itemsize + 3} bytes, FMT says {length}"
            dtype = None
        else:
            # damaged column names still decode (as pymavlink does): names are made up for
            # missing columns, extra ones dropped, duplicates numbered; usable, but reported
            columns, warning = _repair_columns(columns, len(fmt))
            if warning:
                return _Format(type_id, name, length, fmt, columns, dtype, "", warning)
    return _Format(type_id, name, length, fmt, columns, dtype, problem)


def _repair_columns(columns: tuple[str, ...], n: int) -> tuple[tuple[str, ...], str]:
    notes = []
    cols = list(columns[:n])
    if len(columns) != n:
        notes.append(f"{n} format characters but {len(columns)} columns")
        cols += [f"col{i}" for i in range(len(cols), n)]
    seen: dict[str, int] = {}
    for i, c in enumerate(cols):
        if not c or c in seen:
            seen[c] = seen.get(c, 0) + 1
            cols[i] = f"{c or 'col'}#{seen[c]}" if c else f"col{i}"
            notes.append(f"duplicate or empty column name {c!r}")
        else:
            seen[c] = 0
    return tuple(cols), "; ".join(dict.fromkeys(notes))


_BOOTSTRAP_FMT = _Format(
    FMT_TYPE,
    "FMT",
    FMT_LENGTH,
    "BBnNZ",
    ("Type", "Length", "Name", "Format", "Columns"),
    np.dtype([(f"f{i}", _FORMAT_DTYPES[c][0]) for i, c in enumerate("BBnNZ")]),
    "",
)


@dataclass(slots=True)
class _Walk:
    windows: list[tuple[npt.NDArray[np.integer[Any]], npt.NDArray[np.uint8]]]  # offsets, types
    changes: list[tuple[int, int, int]]  # (first record, type id, format index) in order
    formats: list[_Format]
    damage: list[Damage]
    count: int


def _skip_kind(zeros: int, length: int) -> DamageKind:
    return "padding" if zeros >= PADDING_ZERO_FRACTION * length else "garbage"


def _zeros(data: LogBytes, start: int, stop: int) -> int:
    """Zero bytes in ``data[start:stop]`` (a mapped file has no ``count``)."""
    if isinstance(data, bytes):
        return data.count(0, start, stop)
    chunk = np.frombuffer(data, dtype=np.uint8, count=stop - start, offset=start)
    return int(chunk.size - np.count_nonzero(chunk))


def _walk(data: LogBytes, max_records: int, release: Release | None) -> _Walk:
    """Find every record: one pass, FMT records parsed as they come, one window of the
    file at a time (with ``release``, each window is handed back once the walk has passed
    it)."""
    n = len(data)
    lengths = [0] * 256
    current = [-1] * 256  # type id -> index into formats
    formats: list[_Format] = [_BOOTSTRAP_FMT]
    lengths[FMT_TYPE] = FMT_LENGTH
    current[FMT_TYPE] = 0
    windows: list[tuple[npt.NDArray[np.integer[Any]], npt.NDArray[np.uint8]]] = []
    changes: list[tuple[int, int, int]] = [(0, FMT_TYPE, 0)]
    damage: list[Damage] = []
    seen: dict[bytes, _Format] = {}  # FMT body -> its parsed definition (repeats are common)
    count = 0
    ofs = 0
    done = False
    while ofs + 3 <= n and not done:
        base = ofs
        limit = min(n, base + RELEASE_BYTES)
        # raw 8- and 1-byte items, not lists: a list keeps an int object (32 bytes of
        # small-object arena) per record until the window ends, and partly used arenas stay
        offsets = array.array("q")
        types = array.array("B")
        add_offset, add_type = offsets.append, types.append
        o = base
        while o < limit and o + 3 <= n:
            if data[o] == 0xA3 and data[o + 1] == 0x95:
                t = data[o + 2]
                length = lengths[t]
                if length:
                    end = o + length
                    if end > n:
                        damage.append(
                            Damage(o, n - o, "truncated", f"file ends inside a record of type {t}")
                        )
                        done = True
                        break
                    if t == FMT_TYPE:
                        record = count + len(offsets)
                        keep = _fmt_record(
                            data[o + 3 : o + 89] if length == FMT_LENGTH else None,
                            o,
                            length,
                            record,
                            seen,
                            formats,
                            current,
                            lengths,
                            changes,
                            damage,
                        )
                        if keep:
                            add_offset(o)
                            add_type(t)
                    else:
                        add_offset(o)
                        add_type(t)
                    o = end
                    continue
            # not a record of a known type: skip to the next header of a known type
            start = o
            nxt = data.find(HEADER, start + 1)
            while nxt >= 0 and (nxt + 2 >= n or not lengths[data[nxt + 2]]):
                nxt = data.find(HEADER, nxt + 1)
            stop = n if nxt < 0 else nxt
            zeros = _zeros(data, start, stop)
            kind = _skip_kind(zeros, stop - start)
            detail = f"no record of a known type ({zeros} of {stop - start} bytes are zero)"
            damage.append(Damage(start, stop - start, kind, detail))
            o = stop
            break  # a new window from the next record
        if offsets:
            windows.append(
                (
                    np.frombuffer(offsets, dtype=np.int64).copy(),
                    np.frombuffer(types, dtype=np.uint8).copy(),
                )
            )
            count += len(offsets)
        del offsets, types
        ofs = o
        if count > max_records:
            raise LogError(f"more than {max_records} records (max_records)")
        if release is not None:
            release(base, ofs)
    if ofs < n and not done:
        kind = "padding" if _zeros(data, ofs, n) == n - ofs else "truncated"
        damage.append(Damage(ofs, n - ofs, kind, "trailing bytes shorter than a header"))
    return _Walk(windows, changes, formats, damage, count)


def _fmt_record(
    body: bytes | None,
    ofs: int,
    length: int,
    record: int,
    seen: dict[bytes, _Format],
    formats: list[_Format],
    current: list[int],
    lengths: list[int],
    changes: list[tuple[int, int, int]],
    damage: list[Damage],
) -> bool:
    """Take in one FMT record; false when the record itself is not kept (unusable)."""
    fmt = None
    if body is not None:
        fmt = seen.get(body)
        if fmt is None:
            if len(seen) >= MAX_DISTINCT_FORMATS:
                raise LogError(f"more than {MAX_DISTINCT_FORMATS} distinct FMT records")
            fmt = seen[body] = _make_format(body)
    if fmt is None or fmt.length < 3:
        damage.append(Damage(ofs, length, "bad_format", "FMT record unusable"))
        return False
    if (
        fmt.problem
        and current[fmt.type_id] >= 0
        and formats[current[fmt.type_id]].dtype is not None
    ):
        # an unusable FMT (a corrupted record, or a byte flipped into a FMT header) never
        # replaces a usable definition of its type
        damage.append(
            Damage(
                ofs,
                length,
                "bad_format",
                f"FMT of {fmt.name!r}: {fmt.problem}; the earlier "
                f"definition of type {fmt.type_id} is kept",
            )
        )
        return False
    if current[fmt.type_id] < 0 or formats[current[fmt.type_id]] is not fmt:
        if fmt.warning:
            damage.append(
                Damage(
                    ofs,
                    0,
                    "bad_format",
                    f"FMT of {fmt.name!r}: {fmt.warning}; decoded with "
                    f"columns {','.join(fmt.columns)}",
                )
            )
        if fmt.problem:
            damage.append(Damage(ofs, 0, "bad_format", f"FMT of {fmt.name!r}: {fmt.problem}"))
        formats.append(fmt)
        current[fmt.type_id] = len(formats) - 1
        lengths[fmt.type_id] = fmt.length
        changes.append((record + 1, fmt.type_id, len(formats) - 1))
    return True


def _gather(
    buf: npt.NDArray[np.uint8], starts: npt.NDArray[np.integer[Any]], width: int, out: Any
) -> None:
    """The ``width`` bytes at each start into ``out`` (n, width), gathered in chunks so the
    index arrays stay small (an index is 8 bytes per payload byte)."""
    cols = np.arange(width, dtype=np.int64)
    step = max(1, GATHER_BYTES // (8 * max(width, 1)))
    for i in range(0, starts.size, step):
        out[i : i + step] = buf[starts[i : i + step, None] + cols]


def _columns(fmt: _Format, raw: dict[str, npt.NDArray[Any]]) -> LazyColumns:
    """Columns with pymavlink's values, from the stored fields (one array each) on first
    use: scaled types ('c', 'C', 'e', 'E', 'L') as float64, strings decoded; the other
    numeric columns are the stored arrays. A converted field's stored array is held only by
    its maker, so it is freed once the column is made."""

    def scaled(src: npt.NDArray[Any], divisor: float) -> Callable[[], npt.NDArray[Any]]:
        def make() -> npt.NDArray[Any]:
            out: npt.NDArray[Any] = src.astype(np.float64)
            out /= divisor  # in place: the same values as ``/``, one array instead of two
            return out

        return make

    def text(src: npt.NDArray[Any]) -> Callable[[], npt.NDArray[Any]]:
        def make() -> npt.NDArray[Any]:
            uniq, inverse = np.unique(src, return_inverse=True)
            # object array of shared str: 8 bytes a row, not 4 per character of the widest
            decoded = np.empty(uniq.size, dtype=object)
            decoded[:] = [_c_string(bytes(u)) for u in uniq.tolist()]
            out: npt.NDArray[Any] = decoded[inverse.reshape(-1)] if uniq.size else decoded
            return out

        return make

    done: dict[str, npt.NDArray[Any]] = {}
    makers: dict[str, Callable[[], npt.NDArray[Any]]] = {}
    for i, (char, col) in enumerate(zip(fmt.format, fmt.columns, strict=True)):
        divisor = _FORMAT_DTYPES[char][1]
        if divisor is not None:
            makers[col] = scaled(raw[f"f{i}"], divisor)
        elif char in _STRING_CHARS:
            makers[col] = text(raw[f"f{i}"])
        else:
            done[col] = raw[f"f{i}"]
    return LazyColumns(makers, done, names=fmt.columns)


def _time_field(name: str, fmt: _Format) -> tuple[str, float] | None:
    """The structured field holding a record's time, and its scale to seconds."""
    cols = fmt.columns
    if "TimeUS" in cols:
        return f"f{cols.index('TimeUS')}", 1e-6
    if name.startswith("GPS") and "T" in cols:
        return f"f{cols.index('T')}", 1e-3  # TimeMS is GPS time of week there
    if "TimeMS" in cols and not name.startswith("GPS"):
        return f"f{cols.index('TimeMS')}", 1e-3
    return None


def read_dataflash(
    path: str | Path,
    *,
    max_bytes: int = DEFAULT_MAX_BYTES,
    max_records: int = 50_000_000,
) -> FlightLog:
    """Read a DataFlash ``.BIN`` log.

    The file is mapped, not read into memory, and worked through in windows whose pages
    are handed back as the reader moves on (see :data:`tools.logtypes.RELEASE_BYTES`).

    Raises :class:`NotALogError` if no DataFlash record is found, :class:`LogTooLargeError`
    above ``max_bytes``; damage inside a log is reported in ``FlightLog.damage``.
    """
    p = Path(path)
    try:
        size = p.stat().st_size
    except OSError as exc:
        raise LogError(f"{p}: cannot read: {exc.strerror or exc}") from exc
    if size > max_bytes:
        raise LogTooLargeError(f"{p}: {size} bytes is more than the limit of {max_bytes}")
    with mapped_file(p) as (data, release):
        return _parse(data, str(p), max_records, release)


def parse_dataflash(
    data: bytes, *, path: str = "<bytes>", max_records: int = 50_000_000
) -> FlightLog:
    """Decode DataFlash log bytes (see :func:`read_dataflash`)."""
    return _parse(data, path, max_records, None)


@dataclass(slots=True)
class _Table:
    name: str
    fmt: _Format
    raw: npt.NDArray[np.void]  # the payloads, one structured block (until split)
    offsets: npt.NDArray[np.integer[Any]]
    time: tuple[str, float] | None
    filled: int = 0


def _parse(data: LogBytes, path: str, max_records: int, release: Release | None) -> FlightLog:
    walk = _walk(data, max_records, release)
    if not walk.count or len(walk.formats) == 1:
        raise NotALogError(f"{path}: not a DataFlash log (no FMT and data records found)")
    buf = np.frombuffer(data, dtype=np.uint8)
    try:
        return _tables(buf, walk, path, len(data), release)
    finally:
        del buf


def _tables(
    buf: npt.NDArray[np.uint8], walk: _Walk, path: str, size: int, release: Release | None
) -> FlightLog:
    damage = list(walk.damage)
    formats = walk.formats
    n_rec = walk.count

    # the format of each record: the last definition of its type before it
    epochs: dict[int, list[tuple[int, int]]] = {}  # type id -> [(first record, format)]
    for first, type_id, fid in walk.changes:
        epochs.setdefault(type_id, []).append((first, fid))
    # tables: identical layouts of a name share one table (in the order formats appear)
    table_of: dict[int, int] = {}  # format index -> table number (-1: undecodable)
    layouts: dict[tuple[str, str, tuple[str, ...]], int] = {}
    names: list[str] = []
    fmts: list[_Format] = []
    used = sorted({fid for spans in epochs.values() for _, fid in spans})
    for fid in used:
        fmt = formats[fid]
        if fmt.dtype is None:
            table_of[fid] = -1
            continue
        key = (fmt.name, fmt.format, fmt.columns)
        if key not in layouts:
            layouts[key] = len(names)
            names.append(fmt.name)
            fmts.append(fmt)
        table_of[fid] = layouts[key]
    wide = len(names) >= np.iinfo(np.int16).max
    rt = np.empty(n_rec, dtype=np.int32 if wide else np.int16)  # table of each record
    first_type = np.full(256, -1, dtype=rt.dtype)
    multi: list[tuple[int, int, int, int]] = []  # (type, first, end, table) of later epochs
    for type_id, spans in epochs.items():
        first_type[type_id] = table_of[spans[0][1]]
        ends = [s for s, _ in spans[1:]] + [n_rec]
        for (lo, fid), hi in zip(spans, ends, strict=True):
            if len(spans) > 1:
                multi.append((type_id, lo, hi, table_of[fid]))
    dropped: dict[int, list[int]] = {}  # format index -> [records, first offset]
    g0 = 0
    for ofs_w, types_w in walk.windows:
        g1 = g0 + ofs_w.size
        rt_w = first_type[types_w]
        for type_id, lo, hi, k in multi:
            a, b = max(lo, g0) - g0, min(hi, g1) - g0
            if a < b:
                part = rt_w[a:b]
                part[types_w[a:b] == type_id] = k
        rt[g0:g1] = rt_w
        if bool((rt_w < 0).any()):
            for type_id, spans in epochs.items():
                ends = [s for s, _ in spans[1:]] + [n_rec]
                for (lo, fid), hi in zip(spans, ends, strict=True):
                    a, b = max(lo, g0) - g0, min(hi, g1) - g0
                    if table_of[fid] >= 0 or a >= b:
                        continue
                    hit = np.flatnonzero(types_w[a:b] == type_id)
                    if hit.size:
                        rec = dropped.setdefault(fid, [0, int(ofs_w[a + hit[0]])])
                        rec[0] += int(hit.size)
        g0 = g1
    for fid, (count, first_ofs) in dropped.items():
        fmt = formats[fid]
        damage.append(
            Damage(
                first_ofs,
                count * fmt.length,
                "undecodable",
                f"{count} records of {fmt.name!r} dropped: {fmt.problem}",
            )
        )
    counts = np.zeros(len(names) + 1, dtype=np.int64)
    for i in range(0, n_rec, TEMP_ITEMS):
        counts += np.bincount(rt[i : i + TEMP_ITEMS].astype(np.int64) + 1, minlength=len(names) + 1)
    per_name: dict[str, int] = {}  # a name's layouts with records: NAME, NAME#1, ...
    for k in range(len(names)):
        if counts[k + 1]:
            j = per_name.get(names[k], 0)
            per_name[names[k]] = j + 1
            names[k] = names[k] if j == 0 else f"{names[k]}#{j}"
    tables = []
    for k, fmt in enumerate(fmts):
        assert fmt.dtype is not None  # undecodable formats have no table
        c = int(counts[k + 1])
        tables.append(
            _Table(
                names[k],
                fmt,
                np.empty(c, dtype=fmt.dtype),
                np.empty(c, dtype=offset_type(size)),
                _time_field(names[k].split("#")[0], fmt),
            )
        )

    # payloads into one structured block per table, a window of the file at a time; the
    # times of the timestamped records into one array, in record order
    timed = np.array([False] + [tab.time is not None for tab in tables])
    have = np.empty(n_rec, dtype=bool)
    for i in range(0, n_rec, TEMP_ITEMS):
        have[i : i + TEMP_ITEMS] = timed[rt[i : i + TEMP_ITEMS].astype(np.int64) + 1]
    stamped = np.empty(int(np.count_nonzero(have)), dtype=np.float64)
    g0 = s0 = 0
    windows = walk.windows
    while windows:
        ofs_w, _ = windows.pop(0)  # each window's arrays are dropped once used
        g1 = g0 + ofs_w.size
        rt_w = rt[g0:g1]
        spos = np.cumsum(have[g0:g1]) - 1 + s0  # position among the timestamped records
        order = np.argsort(rt_w, kind="stable")
        bounds = np.flatnonzero(np.diff(rt_w[order])) + 1
        for idx in np.split(order, bounds):
            k = int(rt_w[idx[0]]) if idx.size else -1
            if k < 0:
                continue
            tab = tables[k]
            width = tab.fmt.length - 3
            f = tab.filled
            if width:
                dest = tab.raw.view(np.uint8).reshape(-1, width)[f : f + idx.size]
                _gather(buf, ofs_w[idx] + 3, width, dest)
                if tab.time is not None:
                    field, scale = tab.time
                    stamped[spos[idx]] = tab.raw[field][f : f + idx.size].astype(np.float64) * scale
            tab.offsets[f : f + idx.size] = ofs_w[idx]
            tab.filled += idx.size
        if release is not None and ofs_w.size:
            release(int(ofs_w[0]), int(ofs_w[-1]))
        s0 += int(np.count_nonzero(have[g0:g1]))
        g0 = g1
        del ofs_w, rt_w, order, spos

    def offset_of(i: int) -> int:
        """File offset of record ``i`` (record order), from its table."""
        k = int(rt[i])
        return int(tables[k].offsets[int(np.count_nonzero(rt[:i] == k))])

    def record_of(pos: int, have: npt.NDArray[np.bool_] = have) -> int:
        """Record index of the ``pos``-th timestamped record."""
        return _nth_true(have, pos)

    # repair damaged timestamps from their neighbours in record order (tools.timebase)
    changed = np.zeros(0, dtype=np.intp)
    if stamped.size:
        _, runs = timebase.repair_times(stamped, in_place=True)
        if runs:
            changed = np.concatenate([np.arange(r.first, r.last + 1) for r in runs])
            damage.extend(_repair_damage(runs, record_of, have, offset_of, rt, names))

    _, jumps = timebase.segments(stamped, back_s=BACKWARD_JUMP_S)
    jump_records = np.array([record_of(pos) for pos in jumps], dtype=np.int64)
    for j, pos in enumerate(jumps, start=1):
        damage.append(
            Damage(
                offset_of(int(jump_records[j - 1])),
                0,
                "stale_block",
                f"time goes back from {stamped[pos - 1]:.3f} s to "
                f"{stamped[pos]:.3f} s; later records kept as segment {j}",
            )
        )

    # a record without a time field takes the time of the last timestamped record before
    # it (the first one's if there is none); the repaired times, by record
    times: dict[int, npt.NDArray[np.float64]] = {}
    untimed = [k for k, tab in enumerate(tables) if tab.time is None and tab.offsets.size]
    if untimed:
        wanted = np.zeros(len(tables), dtype=bool)
        wanted[untimed] = True
        prev: dict[int, list[npt.NDArray[np.int64]]] = {k: [] for k in untimed}
        seen = 0  # timestamped records before the chunk
        for i in range(0, n_rec, TEMP_ITEMS):
            part = rt[i : i + TEMP_ITEMS].astype(np.int64)
            hit = np.flatnonzero(wanted[np.maximum(part, 0)] & (part >= 0))
            if hit.size:
                before = np.cumsum(have[i : i + TEMP_ITEMS])[hit] + seen - 1
                for k in untimed:
                    prev[k].append(before[part[hit] == k])
            seen += int(np.count_nonzero(have[i : i + TEMP_ITEMS]))
        for k in untimed:
            at = np.concatenate(prev.pop(k))
            if stamped.size:
                times[k] = stamped[np.maximum(at, 0)]
            else:
                times[k] = np.full(at.size, np.nan)
    fixes_at = np.flatnonzero(have)[changed] if changed.size else changed
    fixes = stamped[changed]
    del stamped, have

    # rows of each table before each jump: where its segments start
    starts = _rows_before(rt, jump_records, len(tables))
    messages: dict[str, MessageTable] = {}
    for k, tab in enumerate(tables):
        if not tab.offsets.size:
            continue  # a format no record uses
        if tab.time is not None:
            field, scale = tab.time
            t = tab.raw[field].astype(np.float64)
            t *= scale
            mine = rt[fixes_at] == k
            if bool(mine.any()):
                t[np.searchsorted(np.flatnonzero(rt == k), fixes_at[mine])] = fixes[mine]
        else:
            t = times.pop(k)
        segment = np.zeros(t.size, dtype=timebase.segment_dtype(len(jumps)))
        for j, row in enumerate(starts[:, k + 1].tolist(), start=1):
            segment[row:] = j
        # the block split into one array per field, then dropped: a field converted later
        # (scaled, decoded) is then freed once its column is made
        fields = {name: tab.raw[name].copy() for name in tab.raw.dtype.names or ()}
        tab.raw = np.empty(0, dtype=tab.raw.dtype)  # not a view: the block is freed
        messages[tab.name] = MessageTable(
            name=tab.name,
            time_s=t,
            offsets=tab.offsets,
            segment=segment,
            columns=_columns(tab.fmt, fields) if tab.fmt.format else LazyColumns({}),
        )
        del fields
    for k in range(len(names)):
        if "#" in names[k] and tables[k].offsets.size:
            damage.append(
                Damage(
                    int(tables[k].offsets[0]) if tables[k].offsets.size else 0,
                    0,
                    "bad_format",
                    f"{names[k].split('#')[0]!r} redefined with another layout; kept as "
                    f"{names[k]!r}",
                )
            )
    if not messages:
        raise EmptyLogError(f"{path}: no decodable DataFlash messages")
    damage.sort(key=lambda d: d.offset)
    return _summarise(messages, damage, path, size)


MAX_REPAIR_ENTRIES = 20
"""Runs of repaired times reported one by one; the rest are summed in one more entry."""


def _rows_before(
    rt: npt.NDArray[Any], positions: npt.NDArray[np.int64], n_tables: int
) -> npt.NDArray[np.int64]:
    """For each (ascending) record position, how many records of each table come before it
    (column ``k + 1`` is table ``k``; column 0 counts the dropped records); one pass."""
    out = np.zeros((positions.size, n_tables + 1), dtype=np.int64)
    if not positions.size:
        return out
    running = np.zeros(n_tables + 1, dtype=np.int64)
    j = 0
    for i in range(0, rt.size, TEMP_ITEMS):
        chunk = rt[i : i + TEMP_ITEMS].astype(np.int64) + 1
        while j < positions.size and positions[j] < i + chunk.size:
            out[j] = running + np.bincount(chunk[: positions[j] - i], minlength=n_tables + 1)
            j += 1
        running += np.bincount(chunk, minlength=n_tables + 1)
    return out


def _nth_true(mask: npt.NDArray[np.bool_], k: int) -> int:
    """Index of the ``k``-th (from 0) true element of ``mask``."""
    step = TEMP_ITEMS
    for i in range(0, mask.size, step):
        part = mask[i : i + step]
        c = int(np.count_nonzero(part))
        if k < c:
            return i + int(np.flatnonzero(part)[k])
        k -= c
    raise IndexError(k)


def _repair_damage(
    runs: list[timebase.Repair],
    record_of: Callable[[int], int],
    have: npt.NDArray[np.bool_],
    offset_of: Callable[[int], int],
    rt: npt.NDArray[Any],
    names: list[str],
) -> list[Damage]:
    """One ``time_repaired`` entry per run of repaired record times (the first
    :data:`MAX_REPAIR_ENTRIES`), with the record types, count and largest correction."""
    out: list[Damage] = []
    for r in runs[:MAX_REPAIR_ENTRIES]:
        first, last = record_of(r.first), record_of(r.last)
        recs = np.flatnonzero(have[first : last + 1]) + first
        types = sorted({names[int(k)] for k in rt[recs].tolist()})
        out.append(
            Damage(
                offset_of(first),
                0,
                "time_repaired",
                f"{r.count} record time(s) of {', '.join(types)} replaced from their "
                f"neighbours in record order (off by up to {r.largest_error_s:.6g} s)",
            )
        )
    rest = runs[MAX_REPAIR_ENTRIES:]
    if rest:
        out.append(
            Damage(
                offset_of(record_of(rest[0].first)),
                0,
                "time_repaired",
                f"{sum(r.count for r in rest)} more record times in {len(rest)} more runs "
                "replaced from their neighbours",
            )
        )
    return out


def _numeric(values: npt.NDArray[Any]) -> bool:
    return values.dtype.kind in "iuf" and values.ndim == 1


def _summarise(
    messages: dict[str, MessageTable], damage: list[Damage], path: str, size: int
) -> FlightLog:
    params: dict[str, float] = {}
    if (
        "PARM" in messages
        and {"Name", "Value"} <= set(messages["PARM"].columns)
        and _numeric(messages["PARM"]["Value"])
    ):
        parm = messages["PARM"]
        main = parm.segment == 0
        for name, value in zip(
            parm["Name"][main].tolist(), parm["Value"][main].tolist(), strict=True
        ):
            params[name] = float(value)
    texts: list[str] = []
    if "MSG" in messages and "Message" in messages["MSG"]:
        msg = messages["MSG"]
        texts = [str(s) for s in msg["Message"][msg.segment == 0].tolist()]
    firmware = next((s for s in texts if s.startswith(("ArduCopter", "APM:Copter"))), None)
    firmware = firmware or next((s for s in texts if s.startswith(("Ardu", "APM:"))), None)
    board = next(
        (s for s in texts if s.split(" ")[0] in ("CubeSolo", "PX4v2", "PX4v3", "fmuv3")), None
    )
    board = board or next((s for s in texts[1:3] if "NuttX" not in s and "ChibiOS" not in s), None)
    modes: list[ModeChange] = []
    mode_key = next((k for k in ("ModeNum", "Mode") if k in messages.get("MODE", ())), None)
    if "MODE" in messages and mode_key is not None and _numeric(messages["MODE"][mode_key]):
        mode = messages["MODE"]
        key = mode_key
        main = mode.segment == 0
        for t, num in zip(mode.time_s[main].tolist(), mode[key][main].tolist(), strict=True):
            if modes and modes[-1].number == int(num):
                continue
            modes.append(ModeChange(float(t), copter_mode_name(int(num)), int(num)))
    arming: list[ArmingEvent] = []
    if "EV" in messages and "Id" in messages["EV"] and _numeric(messages["EV"]["Id"]):
        ev = messages["EV"]
        main = ev.segment == 0
        for t, ev_id in zip(ev.time_s[main].tolist(), ev["Id"][main].tolist(), strict=True):
            if ev_id in (EV_ARMED, EV_DISARMED):
                arming.append(ArmingEvent(float(t), ev_id == EV_ARMED, "EV"))
    return FlightLog(
        kind="dataflash",
        path=path,
        size_bytes=size,
        messages=messages,
        params=params,
        modes=tuple(modes),
        arming=tuple(arming),
        firmware=firmware,
        board=board,
        frame=frame_description(params, texts),
        damage=tuple(damage),
    )
