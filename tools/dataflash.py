"""ArduPilot DataFlash (.BIN) reader: columnar numpy tables per message type.

A DataFlash log is a sequence of records ``A3 95 <type> <payload>``; the payload layout of
each type is given by the log's own FMT records (type 0x80). The reader

1. walks the file once, record by record, collecting the offset and format of every record
   and parsing FMT records as they appear (bytes that are not a record of a known type are
   skipped up to the next header and reported as damage);
2. gathers the payloads of each format into one contiguous block and views it through a
   numpy structured dtype (one ``np.frombuffer`` per type);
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

from array import array
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from tools import timebase
from tools.logtypes import (
    DEFAULT_MAX_BYTES,
    ArmingEvent,
    Damage,
    DamageKind,
    EmptyLogError,
    FlightLog,
    LogError,
    LogTooLargeError,
    MessageTable,
    ModeChange,
    NotALogError,
    copter_mode_name,
    frame_description,
)

HEADER = b"\xa3\x95"
FMT_TYPE = 0x80
FMT_LENGTH = 89
BACKWARD_JUMP_S = 1.0
"""A drop in boot time larger than this starts a new segment."""
MAX_DISTINCT_FORMATS = 65_536
"""More distinct FMT definitions than this is not a log (repeated identical FMTs are one)."""
GATHER_BYTES = 1 << 20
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
    offsets: array[int]
    format_ids: array[int]
    formats: list[_Format]
    damage: list[Damage]


def _skip_kind(data: bytes, start: int, stop: int) -> DamageKind:
    zeros = data.count(0, start, stop)
    return "padding" if zeros >= PADDING_ZERO_FRACTION * (stop - start) else "garbage"


def _walk(data: bytes, max_records: int) -> _Walk:
    """Find every record: one pass, FMT records parsed as they come."""
    n = len(data)
    lengths = [0] * 256
    current = [-1] * 256  # type id -> index into formats
    formats: list[_Format] = [_BOOTSTRAP_FMT]
    lengths[FMT_TYPE] = FMT_LENGTH
    current[FMT_TYPE] = 0
    offsets = array("q")
    format_ids = array("i")
    damage: list[Damage] = []
    seen: dict[bytes, _Format] = {}  # FMT body -> its parsed definition (repeats are common)
    add_offset = offsets.append
    add_format = format_ids.append
    find = data.find
    ofs = 0
    while ofs + 3 <= n:
        if data[ofs] == 0xA3 and data[ofs + 1] == 0x95:
            t = data[ofs + 2]
            length = lengths[t]
            if length:
                end = ofs + length
                if end > n:
                    damage.append(
                        Damage(ofs, n - ofs, "truncated", f"file ends inside a record of type {t}")
                    )
                    return _Walk(offsets, format_ids, formats, damage)
                add_offset(ofs)
                add_format(current[t])
                if t == FMT_TYPE:
                    fmt = None
                    if length == FMT_LENGTH:
                        body = data[ofs + 3 : ofs + 89]
                        fmt = seen.get(body)
                        if fmt is None:
                            if len(seen) >= MAX_DISTINCT_FORMATS:
                                raise LogError(
                                    f"more than {MAX_DISTINCT_FORMATS} distinct FMT records"
                                )
                            fmt = seen[body] = _make_format(body)
                    if fmt is None or fmt.length < 3:
                        offsets.pop()
                        format_ids.pop()
                        damage.append(Damage(ofs, length, "bad_format", "FMT record unusable"))
                    elif (
                        fmt.problem
                        and current[fmt.type_id] >= 0
                        and formats[current[fmt.type_id]].dtype is not None
                    ):
                        # an unusable FMT (a corrupted record, or a byte flipped into a
                        # FMT header) never replaces a usable definition of its type
                        offsets.pop()
                        format_ids.pop()
                        damage.append(
                            Damage(
                                ofs,
                                length,
                                "bad_format",
                                f"FMT of {fmt.name!r}: {fmt.problem}; the earlier "
                                f"definition of type {fmt.type_id} is kept",
                            )
                        )
                    elif current[fmt.type_id] < 0 or formats[current[fmt.type_id]] is not fmt:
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
                            damage.append(
                                Damage(ofs, 0, "bad_format", f"FMT of {fmt.name!r}: {fmt.problem}")
                            )
                        formats.append(fmt)
                        current[fmt.type_id] = len(formats) - 1
                        lengths[fmt.type_id] = fmt.length
                if len(offsets) > max_records:
                    raise LogError(f"more than {max_records} records (max_records)")
                ofs = end
                continue
        # not a record of a known type: skip to the next header of a known type
        start = ofs
        nxt = find(HEADER, ofs + 1)
        while nxt >= 0 and (nxt + 2 >= n or not lengths[data[nxt + 2]]):
            nxt = find(HEADER, nxt + 1)
        stop = n if nxt < 0 else nxt
        kind = _skip_kind(data, start, stop)
        zeros = data.count(0, start, stop)
        detail = f"no record of a known type ({zeros} of {stop - start} bytes are zero)"
        damage.append(Damage(start, stop - start, kind, detail))
        ofs = stop
    if ofs < n:
        kind = "padding" if data.count(0, ofs, n) == n - ofs else "truncated"
        damage.append(Damage(ofs, n - ofs, kind, "trailing bytes shorter than a header"))
    return _Walk(offsets, format_ids, formats, damage)


def _gather(buf: npt.NDArray[np.uint8], starts: npt.NDArray[np.int64], width: int) -> Any:
    """The ``width`` bytes at each start, as one (n, width) block, gathered in chunks so the
    index arrays stay small (an index is 8 bytes per payload byte)."""
    block = np.empty((starts.size, width), dtype=np.uint8)
    cols = np.arange(width, dtype=np.int64)
    step = max(1, GATHER_BYTES // (8 * max(width, 1)))
    for i in range(0, starts.size, step):
        block[i : i + step] = buf[starts[i : i + step, None] + cols]
    return block


def _convert(fmt: _Format, raw: npt.NDArray[np.void]) -> dict[str, npt.NDArray[Any]]:
    """Raw structured records -> columns with pymavlink's values."""
    out: dict[str, npt.NDArray[Any]] = {}
    for i, (char, col) in enumerate(zip(fmt.format, fmt.columns, strict=True)):
        values = raw[f"f{i}"]
        divisor = _FORMAT_DTYPES[char][1]
        if divisor is not None:
            out[col] = values.astype(np.float64) / divisor
        elif char in _STRING_CHARS:
            uniq, inverse = np.unique(values, return_inverse=True)
            # object array of shared str: 8 bytes a row, not 4 per character of the widest
            decoded = np.empty(uniq.size, dtype=object)
            decoded[:] = [_c_string(bytes(u)) for u in uniq.tolist()]
            out[col] = decoded[inverse.reshape(-1)] if uniq.size else decoded
        else:
            out[col] = np.ascontiguousarray(values)
    return out


def _time_column(name: str, columns: dict[str, npt.NDArray[Any]]) -> npt.NDArray[np.float64] | None:
    if "TimeUS" in columns:
        return columns["TimeUS"].astype(np.float64) * 1e-6
    if name.startswith("GPS") and "T" in columns:
        return columns["T"].astype(np.float64) * 1e-3  # TimeMS is GPS time of week there
    if "TimeMS" in columns and not name.startswith("GPS"):
        return columns["TimeMS"].astype(np.float64) * 1e-3
    return None


def read_dataflash(
    path: str | Path,
    *,
    max_bytes: int = DEFAULT_MAX_BYTES,
    max_records: int = 50_000_000,
) -> FlightLog:
    """Read a DataFlash ``.BIN`` log.

    Raises :class:`NotALogError` if no DataFlash record is found, :class:`LogTooLargeError`
    above ``max_bytes``; damage inside a log is reported in ``FlightLog.damage``.
    """
    p = Path(path)
    try:
        size = p.stat().st_size
        if size > max_bytes:
            raise LogTooLargeError(f"{p}: {size} bytes is more than the limit of {max_bytes}")
        data = p.read_bytes()
    except OSError as exc:
        raise LogError(f"{p}: cannot read: {exc.strerror or exc}") from exc
    return parse_dataflash(data, path=str(p), max_records=max_records)


def parse_dataflash(
    data: bytes, *, path: str = "<bytes>", max_records: int = 50_000_000
) -> FlightLog:
    """Decode DataFlash log bytes (see :func:`read_dataflash`)."""
    walk = _walk(data, max_records)
    if not walk.offsets or len(walk.formats) == 1:
        raise NotALogError(f"{path}: not a DataFlash log (no FMT and data records found)")
    buf = np.frombuffer(data, dtype=np.uint8)
    offsets = np.frombuffer(walk.offsets, dtype=np.int64) if walk.offsets else np.zeros(0, np.int64)
    fids = (
        np.frombuffer(walk.format_ids, dtype=np.int32) if walk.format_ids else np.zeros(0, np.int32)
    )
    damage = list(walk.damage)

    # group by format definition; identical re-definitions of a name share one table
    order = np.argsort(fids, kind="stable")
    bounds = np.flatnonzero(np.diff(fids[order])) + 1
    groups = np.split(order, bounds)
    by_name: dict[str, list[tuple[_Format, npt.NDArray[np.intp]]]] = {}
    for idx in groups:
        fmt = walk.formats[int(fids[idx[0]])]
        if fmt.dtype is None:
            lost = int(idx.size) * fmt.length
            damage.append(
                Damage(
                    int(offsets[idx[0]]),
                    lost,
                    "undecodable",
                    f"{idx.size} records of {fmt.name!r} dropped: {fmt.problem}",
                )
            )
            continue
        by_name.setdefault(fmt.name, []).append((fmt, idx))

    n_rec = offsets.size
    rec_time = np.full(n_rec, np.nan)
    decoded: list[tuple[str, npt.NDArray[np.intp], dict[str, npt.NDArray[Any]]]] = []
    for name, parts in by_name.items():
        layouts: dict[tuple[str, tuple[str, ...]], list[tuple[_Format, npt.NDArray[np.intp]]]] = {}
        for fmt, idx in parts:
            layouts.setdefault((fmt.format, fmt.columns), []).append((fmt, idx))
        for k, same in enumerate(layouts.values()):
            fmt = same[0][0]
            idx = np.sort(np.concatenate([i for _, i in same]))
            block = _gather(buf, offsets[idx] + 3, fmt.length - 3)
            assert fmt.dtype is not None  # undecodable formats were set aside above
            cols = _convert(fmt, block.view(fmt.dtype).reshape(-1)) if fmt.format else {}
            table_name = name if k == 0 else f"{name}#{k}"
            if k:
                damage.append(
                    Damage(
                        int(offsets[idx[0]]),
                        0,
                        "bad_format",
                        f"{name!r} redefined with another layout; kept as {table_name!r}",
                    )
                )
            t = _time_column(name, cols)
            if t is not None:
                rec_time[idx] = t
            decoded.append((table_name, idx, cols))

    # repair damaged timestamps from their neighbours in record order (tools.timebase)
    have = np.isfinite(rec_time)
    stamped = np.flatnonzero(have)
    if stamped.size:
        fixed, runs = timebase.repair_times(rec_time[stamped])
        if runs:
            rec_time[stamped] = fixed
            damage.extend(_repair_damage(runs, stamped, offsets, decoded, n_rec))

    # records without a time field take the time of the last timestamped record before them
    # (int32 positions and in-place steps: these arrays are per record, the largest
    # temporaries of a read)
    last = np.where(have, np.arange(n_rec, dtype=np.int32), np.int32(-1))
    np.maximum.accumulate(last, out=last)
    first_time = rec_time[stamped[0]] if stamped.size else np.nan
    filled = rec_time[np.maximum(last, 0)]
    filled[last < 0] = first_time
    del last

    segment = np.zeros(n_rec, dtype=np.int16)
    if stamped.size > 1:
        t_stamped = rec_time[stamped]
        seg_of_stamped, jumps = timebase.segments(t_stamped, back_s=BACKWARD_JUMP_S)
        for j, pos in enumerate(jumps, start=1):
            rec = int(stamped[pos])
            damage.append(
                Damage(
                    int(offsets[rec]),
                    0,
                    "stale_block",
                    f"time goes back from {t_stamped[pos - 1]:.3f} s to "
                    f"{t_stamped[pos]:.3f} s; later records kept as segment {j}",
                )
            )
        if jumps:
            seg_idx = np.where(have, np.arange(n_rec, dtype=np.int32), np.int32(0))
            np.maximum.accumulate(seg_idx, out=seg_idx)
            lookup = np.zeros(n_rec, dtype=np.int16)
            lookup[stamped] = seg_of_stamped
            segment = lookup[seg_idx]
            del seg_idx, lookup

    messages: dict[str, MessageTable] = {}
    for table_name, idx, cols in decoded:
        messages[table_name] = MessageTable(
            name=table_name,
            time_s=filled[idx],
            offsets=offsets[idx],
            segment=segment[idx],
            columns=cols,
        )
    if not messages:
        raise EmptyLogError(f"{path}: no decodable DataFlash messages")
    damage.sort(key=lambda d: d.offset)
    return _summarise(messages, damage, path, len(data))


MAX_REPAIR_ENTRIES = 20
"""Runs of repaired times reported one by one; the rest are summed in one more entry."""


def _repair_damage(
    runs: list[timebase.Repair],
    stamped: npt.NDArray[np.intp],
    offsets: npt.NDArray[np.int64],
    decoded: list[tuple[str, npt.NDArray[np.intp], dict[str, npt.NDArray[Any]]]],
    n_rec: int,
) -> list[Damage]:
    """One ``time_repaired`` entry per run of repaired record times (the first
    :data:`MAX_REPAIR_ENTRIES`), with the record types, count and largest correction."""
    name_of = np.zeros(n_rec, dtype=np.int32)
    names = [n for n, _, _ in decoded]
    for k, (_, idx, _) in enumerate(decoded):
        name_of[idx] = k
    out: list[Damage] = []
    for r in runs[:MAX_REPAIR_ENTRIES]:
        recs = stamped[r.first : r.last + 1]
        types = sorted({names[int(k)] for k in name_of[recs].tolist()})
        out.append(
            Damage(
                int(offsets[recs[0]]),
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
                int(offsets[stamped[rest[0].first]]),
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
