"""MAVLink telemetry log (.tlog) reader: columnar numpy tables per message type.

A tlog is a sequence of ``<8-byte big-endian µs Unix timestamp><MAVLink frame>``. The reader

1. walks the file once, frame by frame (MAVLink 1 ``FE`` and MAVLink 2 ``FD`` framing,
   signed MAVLink 2 frames included), resynchronising after damage by searching for the
   next timestamp + frame whose checksum is valid;
2. groups the frames by message id and checks every checksum at once, column by column
   with numpy (CRC-16/MCRF4XX with the message's ``crc_extra``);
3. gathers the payloads of each id (zero-padding MAVLink 2's truncated payloads) and views
   them through a numpy structured dtype built from pymavlink's message metadata
   (``ordered_fieldnames``, ``fieldtypes``, ``array_lengths``), then converts ``char``
   fields to strings the way pymavlink's ``to_dict`` does.

Frames whose checksum fails are dropped and reported per message id; so are frames of ids
the dialect does not know. Bytes between frames are reported with offset and length.
"""

from __future__ import annotations

import array
import itertools
import struct
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from mavctl.link import codec
from tools import timebase
from tools.logtypes import (
    DEFAULT_MAX_BYTES,
    RELEASE_BYTES,
    TEMP_BYTES,
    ArmingEvent,
    Damage,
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

MAGIC_V1 = 0xFE
MAGIC_V2 = 0xFD
MAGICS = frozenset((MAGIC_V1, MAGIC_V2))
TIMESTAMP_BYTES = 8
SIGNATURE_BYTES = 13
MAX_CLOCK_JUMP_S = 3 * 24 * 3600.0
"""A forward jump of the reception clock larger than this starts a new segment."""
BACKWARD_JUMP_S = 1.0
"""A backward jump of the reception clock larger than this starts a new segment (a spliced
log); isolated damaged timestamps are repaired first (tools.timebase)."""
GATHER_BYTES = TEMP_BYTES
"""Payload bytes gathered per numpy step (the index array is 8 bytes a payload byte)."""
MAX_REPAIR_ENTRIES = 20
PLAUSIBLE_UNIX_S = (946684800.0, 4102444800.0)  # 2000-01-01 .. 2100-01-01
MAV_AUTOPILOT_INVALID = 8
MAV_TYPE_GCS = 6
MAV_MODE_FLAG_SAFETY_ARMED = 128

_NUMPY_TYPES: Mapping[str, str] = {
    "float": "<f4",
    "double": "<f8",
    "int8_t": "i1",
    "uint8_t": "u1",
    "int16_t": "<i2",
    "uint16_t": "<u2",
    "int32_t": "<i4",
    "uint32_t": "<u4",
    "int64_t": "<i8",
    "uint64_t": "<u8",
}


@dataclass(frozen=True, slots=True)
class _MessageSpec:
    name: str
    crc_extra: int
    dtype: np.dtype[Any]
    fieldnames: tuple[str, ...]  # in pymavlink's (declaration) order
    char_fields: frozenset[str]
    clock: str | None = None  # the sender's own time field: time_boot_ms, else time_usec
    clock_scale: float = 0.0  # seconds per unit of ``clock``


_SPECS: dict[int, _MessageSpec] = {}


def _message_specs() -> dict[int, _MessageSpec]:
    if _SPECS:
        return _SPECS
    specs: dict[int, _MessageSpec] = {}
    for layout in codec.dialect_layouts("ardupilotmega").values():
        fields: list[tuple[Any, ...]] = []
        chars: set[str] = set()
        types: dict[str, str] = {}
        for f in layout.wire_fields:
            types[f.name] = f.ctype
            if f.ctype == "char":
                fields.append((f.name, f"S{max(f.array_length, 1)}"))
                chars.add(f.name)
            elif f.array_length:
                fields.append((f.name, _NUMPY_TYPES[f.ctype], (f.array_length,)))
            else:
                fields.append((f.name, _NUMPY_TYPES[f.ctype]))
        dtype = np.dtype(fields)
        if dtype.itemsize != layout.wire_size:
            continue  # metadata this reader does not understand; such frames count as unknown
        clock, scale = None, 0.0
        if types.get("time_boot_ms") == "uint32_t":
            clock, scale = "time_boot_ms", 1e-3
        elif types.get("time_usec") == "uint64_t":  # a 32-bit time_usec wraps in 71 min
            clock, scale = "time_usec", 1e-6
        specs[layout.msgid] = _MessageSpec(
            layout.name,
            layout.crc_extra,
            dtype,
            layout.fieldnames,
            frozenset(chars),
            clock,
            scale,
        )
    _SPECS.update(specs)
    return _SPECS


def _crc_table() -> npt.NDArray[np.uint16]:
    """Lookup table of CRC-16/MCRF4XX (the X.25 checksum MAVLink uses)."""
    table = np.zeros(256, dtype=np.uint16)
    for byte in range(256):
        tmp = byte
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        table[byte] = ((tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return table


def _crc_scalar(buf: bytes, crc_extra: int) -> int:
    crc = 0xFFFF
    for b in (*buf, crc_extra):
        tmp = b ^ (crc & 0xFF)
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


def _crc_columns(
    rows: npt.NDArray[np.uint8], crc_extra: int, table: npt.NDArray[np.uint16]
) -> npt.NDArray[np.uint16]:
    """Checksum of every row of ``rows`` (n frames × bytes covered), all rows at once."""
    crc = np.full(rows.shape[0], 0xFFFF, dtype=np.uint16)
    for j in range(rows.shape[1]):
        crc = (crc >> 8) ^ table[(rows[:, j] ^ crc) & 0xFF]
    out: npt.NDArray[np.uint16] = (crc >> 8) ^ table[(crc_extra ^ crc) & 0xFF]
    return out


@dataclass(slots=True)
class _Frames:
    offsets: npt.NDArray[np.int64]  # offset of each frame's timestamp
    damage: list[Damage]


MIN_FRAME_BYTES = TIMESTAMP_BYTES + 8
MAX_FRAME_BYTES = TIMESTAMP_BYTES + 255 + 12 + SIGNATURE_BYTES


def _frame_is_valid(data: LogBytes, ofs: int, specs: Mapping[int, _MessageSpec]) -> bool:
    """Full check of one candidate (timestamp + frame) during resynchronisation."""
    frame = ofs + TIMESTAMP_BYTES
    if frame + 8 > len(data):
        return False
    flen = codec.frame_length(data, frame)
    if not flen or frame + flen > len(data):
        return False
    (stamp_us,) = struct.unpack_from(">Q", data, ofs)
    if not PLAUSIBLE_UNIX_S[0] <= stamp_us * 1e-6 <= PLAUSIBLE_UNIX_S[1]:
        return False
    if data[frame] == MAGIC_V1:
        msg_id, covered = data[frame + 5], data[frame + 1] + 5
    else:
        msg_id = data[frame + 7] | data[frame + 8] << 8 | data[frame + 9] << 16
        covered = data[frame + 1] + 9
    spec = specs.get(msg_id)
    if spec is None:
        return False
    crc = data[frame + 1 + covered] | data[frame + 2 + covered] << 8
    return _crc_scalar(data[frame + 1 : frame + 1 + covered], spec.crc_extra) == crc


def _resync(data: LogBytes, start: int, specs: Mapping[int, _MessageSpec]) -> int:
    """Offset of the next valid (timestamp, frame) at or after ``start``; len(data) if none."""
    n = len(data)
    pos = start + TIMESTAMP_BYTES
    while pos < n:
        v1, v2 = data.find(b"\xfe", pos), data.find(b"\xfd", pos)
        cands = [c for c in (v1, v2) if c >= 0]
        if not cands:
            return n
        at = min(cands)
        if _frame_is_valid(data, at - TIMESTAMP_BYTES, specs):
            return at - TIMESTAMP_BYTES
        pos = at + 1
    return n


def _walk(
    data: LogBytes,
    specs: Mapping[int, _MessageSpec],
    start: int,
    stop: int,
    max_frames: int,
    release: Release | None,
) -> _Frames:
    """Offsets of the frames, one window of the file at a time (with ``release``, each
    window is handed back when the walk has passed it)."""
    # room for the most frames the file can hold: only the pages written become resident,
    # and there is no growing array to copy (and fragment the heap) as it grows
    offsets = np.empty((stop - start) // MIN_FRAME_BYTES + 1, dtype=np.int64)
    count = 0
    damage: list[Damage] = []
    ofs = start
    truncated = False
    while ofs + TIMESTAMP_BYTES + 8 <= stop and not truncated:
        found = array.array("q")  # raw items: a list keeps an int object per frame
        add = found.append
        base = ofs
        limit = min(stop, base + RELEASE_BYTES)
        last = stop - TIMESTAMP_BYTES - 8
        o = base
        while o < limit and o <= last:
            at = o + TIMESTAMP_BYTES
            magic = data[at]
            if magic == MAGIC_V1:
                end = at + data[at + 1] + 8
            elif magic == MAGIC_V2:
                end = at + data[at + 1] + (25 if data[at + 2] & 1 else 12)
            else:
                nxt = min(_resync(data, o, specs), stop)
                damage.append(Damage(o, nxt - o, "garbage", "no MAVLink frame here"))
                o = nxt
                break  # a new window from the next valid frame
            if end > stop:
                truncated = True
                break
            add(o)
            o = end
        ofs = o
        offsets[count : count + len(found)] = np.frombuffer(found, dtype=np.int64)
        count += len(found)
        del found
        if count > max_frames:
            raise LogError(f"more than {max_frames} frames (max_frames)")
        if release is not None:
            release(base, ofs)
    if ofs < stop:
        damage.append(Damage(ofs, stop - ofs, "truncated", "file ends inside a frame"))
    return _Frames(offsets[:count], damage)


def _frame_lengths(buf: npt.NDArray[np.uint8], offsets: npt.NDArray[np.int64]) -> Any:
    """Length of each frame (without its timestamp), from its header."""
    at = offsets + TIMESTAMP_BYTES
    v2 = buf[at] == MAGIC_V2
    signed = v2 & ((buf[at + 2] & 1) == 1)
    return buf[at + 1].astype(np.int64) + np.where(v2, 12, 8) + signed * SIGNATURE_BYTES


def read_tlog(
    path: str | Path, *, max_bytes: int = DEFAULT_MAX_BYTES, max_frames: int = 50_000_000
) -> FlightLog:
    """Read a MAVLink telemetry log.

    The file is mapped, not read into memory, and worked through in windows whose pages
    are handed back as the reader moves on (see :data:`tools.logtypes.RELEASE_BYTES`).

    Raises :class:`NotALogError` if no valid frame is found, :class:`LogTooLargeError` above
    ``max_bytes``; damage inside the log is reported in ``FlightLog.damage``.
    """
    p = Path(path)
    try:
        size = p.stat().st_size
    except OSError as exc:
        raise LogError(f"{p}: cannot read: {exc.strerror or exc}") from exc
    if size > max_bytes:
        raise LogTooLargeError(f"{p}: {size} bytes is more than the limit of {max_bytes}")
    with mapped_file(p) as (data, release):
        return _parse(data, str(p), max_frames, release)


def parse_tlog(data: bytes, *, path: str = "<bytes>", max_frames: int = 50_000_000) -> FlightLog:
    """Decode tlog bytes (see :func:`read_tlog`)."""
    return _parse(data, path, max_frames, None)


def _parse(data: LogBytes, path: str, max_frames: int, release: Release | None) -> FlightLog:
    specs = _message_specs()
    table = _crc_table()
    n = len(data)
    first = 0 if n >= 16 and _frame_is_valid(data, 0, specs) else _resync(data, 0, specs)
    if first >= n:
        raise NotALogError(f"{path}: not a MAVLink telemetry log (no valid timestamped frame)")
    damage: list[Damage] = []
    if first:
        damage.append(Damage(0, first, "garbage", "bytes before the first valid frame"))
    frames = _walk(data, specs, first, n, max_frames, release)
    damage.extend(frames.damage)
    buf = np.frombuffer(data, dtype=np.uint8)
    try:
        offsets = frames.offsets
        ok, bad = _check(buf, offsets, specs, table, damage, release)

        # frames with a bad checksum may hide good ones (a damaged length byte): scan again
        extra_offsets: list[int] = []
        if bad.size:
            good_offsets = offsets[ok]
            scanned_to = released = 0
            for i in bad.tolist():
                if release is not None and scanned_to - released > RELEASE_BYTES:
                    release(released, scanned_to)
                    released = scanned_to
                nxt = int(np.searchsorted(good_offsets, offsets[i], side="right"))
                stop = int(good_offsets[nxt]) if nxt < good_offsets.size else n
                pos = max(int(offsets[i]) + 1, scanned_to)
                while pos < stop:
                    pos = _resync(data, pos, specs)
                    length = codec.frame_length(data, pos + TIMESTAMP_BYTES) if pos < stop else 0
                    if not length or pos + TIMESTAMP_BYTES + length > stop:
                        break
                    extra_offsets.append(pos)
                    pos += TIMESTAMP_BYTES + length
                scanned_to = stop
            del good_offsets
            if release is not None:
                release(0, n)
        if not bool(ok.all()):
            offsets = offsets[ok]
        if extra_offsets:
            offsets = np.concatenate([offsets, np.asarray(extra_offsets, dtype=np.int64)])
            offsets.sort(kind="stable")
            damage.append(
                Damage(
                    extra_offsets[0],
                    0,
                    "crc",
                    f"{len(extra_offsets)} valid frames recovered inside frames with a bad "
                    "checksum",
                )
            )
        del frames, ok, bad
        if offsets.size == 0:
            raise EmptyLogError(f"{path}: no MAVLink frame with a valid checksum")
        held = [offsets]
        del offsets  # _decode drops them as soon as it can
        messages = _decode(buf, held, specs, damage, release)
    finally:
        del buf
    damage.sort(key=lambda d: d.offset)
    return _summarise(messages, damage, path, n)


def _windows(offsets: npt.NDArray[np.int64]) -> list[tuple[int, int]]:
    """Frame index ranges covering about :data:`RELEASE_BYTES` of the file each."""
    if offsets.size == 0:
        return []
    marks = np.arange(int(offsets[0]), int(offsets[-1]) + 1, RELEASE_BYTES, dtype=np.int64)
    cuts = np.unique(np.searchsorted(offsets, marks)).tolist()
    cuts = [c for c in cuts if 0 < c < offsets.size]
    edges = [0, *cuts, int(offsets.size)]
    return list(itertools.pairwise(edges))


def _rows(buf: npt.NDArray[np.uint8], starts: npt.NDArray[np.int64], width: int) -> Any:
    """The ``width`` bytes at each start (clipped to the buffer), as one (n, width) block,
    gathered in steps so the index arrays stay small."""
    block = np.empty((starts.size, width), dtype=np.uint8)
    cols = np.arange(width, dtype=np.int64)
    last = buf.size - 1
    clip = starts.size > 0 and int(starts.max()) + width > buf.size
    step = max(1, GATHER_BYTES // (8 * max(width, 1)))
    for i in range(0, starts.size, step):
        index = starts[i : i + step, None] + cols
        if clip:
            np.minimum(index, last, out=index)
        block[i : i + step] = buf[index]
    return block


def _msg_ids(
    buf: npt.NDArray[np.uint8], offsets: npt.NDArray[np.int64]
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.bool_]]:
    at = offsets + TIMESTAMP_BYTES
    v2 = buf[at] == MAGIC_V2
    ids = buf[at + 5].astype(np.int64)
    if bool(v2.any()):
        a = at[v2]
        ids[v2] = (
            buf[a + 7].astype(np.int64)
            | buf[a + 8].astype(np.int64) << 8
            | buf[a + 9].astype(np.int64) << 16
        )
    return ids, v2


def _check(
    buf: npt.NDArray[np.uint8],
    offsets: npt.NDArray[np.int64],
    specs: Mapping[int, _MessageSpec],
    table: npt.NDArray[np.uint16],
    damage: list[Damage],
    release: Release | None,
) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.intp]]:
    """Which frames have a valid checksum (a mask), and the indices of those with a bad
    one (checked a window of the file at a time, all frames of one id and length at once)."""
    ok = np.zeros(offsets.size, dtype=bool)
    crc_bad = np.zeros(offsets.size, dtype=bool)
    unknown: dict[int, list[int]] = {}  # key -> [frames, bytes, first offset]
    failed: dict[int, list[int]] = {}
    for lo, hi in _windows(offsets):
        ofs = offsets[lo:hi]
        ids, v2 = _msg_ids(buf, ofs)
        at = ofs + TIMESTAMP_BYTES
        payload_len = buf[at + 1].astype(np.int64)
        size = _frame_lengths(buf, ofs) + TIMESTAMP_BYTES
        key = (ids * 2 + v2) * 256 + payload_len
        order = np.argsort(key, kind="stable")
        bounds = np.flatnonzero(np.diff(key[order])) + 1
        for idx in np.split(order, bounds):
            if idx.size == 0:
                continue
            k = int(key[idx[0]])
            spec = specs.get(int(ids[idx[0]]))
            if spec is None:
                rec = unknown.setdefault(k, [0, 0, int(ofs[idx[0]])])
                rec[0] += int(idx.size)
                rec[1] += int(size[idx].sum())
                continue
            covered = int((10 if v2[idx[0]] else 6) - 1 + payload_len[idx[0]])
            rows = _rows(buf, at[idx] + 1, covered + 2)
            crc = _crc_columns(rows[:, :covered], spec.crc_extra, table)
            stored = (
                rows[:, covered].astype(np.uint16) | rows[:, covered + 1].astype(np.uint16) << 8
            )
            match = crc == stored
            ok[lo + idx[match]] = True
            if not bool(match.all()):
                bad = idx[~match]
                crc_bad[lo + bad] = True
                rec = failed.setdefault(k, [0, 0, int(ofs[bad].min())])
                rec[0] += int(bad.size)
                rec[1] += int(size[bad].sum())
                rec[2] = min(rec[2], int(ofs[bad].min()))
        if release is not None:
            release(int(ofs[0]), int(ofs[-1]))
    for k, (count, nbytes, first) in unknown.items():
        msg_id = k // 512
        damage.append(
            Damage(
                first,
                nbytes,
                "unknown_message",
                f"{count} frames of message id {msg_id}, not in the dialect",
            )
        )
    for k, (count, nbytes, first) in failed.items():
        msg_id = k // 512
        damage.append(
            Damage(
                first,
                nbytes,
                "crc",
                f"{count} frames of {specs[msg_id].name} (id {msg_id}) failed the checksum",
            )
        )
    return ok, np.flatnonzero(crc_bad)


@dataclass(slots=True)
class _Table:
    spec: _MessageSpec
    raw: npt.NDArray[np.void]
    offsets: npt.NDArray[np.integer[Any]]
    source_system: npt.NDArray[np.uint8]
    filled: int = 0


def _decode(
    buf: npt.NDArray[np.uint8],
    held: list[npt.NDArray[np.int64]],
    specs: Mapping[int, _MessageSpec],
    damage: list[Damage],
    release: Release | None,
) -> dict[str, MessageTable]:
    """Payloads of every frame into one structured block per message id (MAVLink 2's
    truncated payloads zero-extended), a window of the file at a time; the reception time,
    link header and the sender's clock of each frame; the time base repaired.

    ``held`` holds the frame offsets; they are taken out of it and dropped once each table
    has its own (the per-frame arrays are the largest of a read)."""
    offsets = held.pop()
    n = offsets.size
    ids: npt.NDArray[np.unsignedinteger[Any]] = np.empty(n, dtype=np.uint32)
    time_s = np.empty(n, dtype=np.float64)
    stream = np.empty(n, dtype=np.uint16)  # sysid << 8 | compid
    seq = np.empty(n, dtype=np.uint8)
    for lo, hi in _windows(offsets):
        ofs = offsets[lo:hi]
        found, v2 = _msg_ids(buf, ofs)
        ids[lo:hi] = found
        at = ofs + TIMESTAMP_BYTES
        seq_at = at + np.where(v2, 4, 2)
        seq[lo:hi] = buf[seq_at]
        stream[lo:hi] = buf[seq_at + 1].astype(np.uint16) << 8 | buf[seq_at + 2]
        stamp = np.zeros(hi - lo, dtype=np.uint64)
        for k in range(TIMESTAMP_BYTES):  # no (n, 8) int64 index array: 8 small gathers
            stamp = (stamp << np.uint64(8)) | buf[ofs + k].astype(np.uint64)
        time_s[lo:hi] = stamp.astype(np.float64) * 1e-6
    del stamp
    seen: dict[int, int] = {}
    for lo, hi in _windows(offsets):
        w_uniq, w_counts = np.unique(ids[lo:hi], return_counts=True)
        for i, c in zip(w_uniq.tolist(), w_counts.tolist(), strict=True):
            seen[i] = seen.get(i, 0) + c
    uniq = np.array(sorted(seen), dtype=np.int64)
    counts = np.array([seen[i] for i in uniq.tolist()], dtype=np.int64)
    # the frames' message ids as table numbers (2 bytes a frame)
    number: npt.NDArray[np.unsignedinteger[Any]] = np.empty(
        n, dtype=np.uint16 if uniq.size < 65536 else np.uint32
    )
    for lo, hi in _windows(offsets):
        number[lo:hi] = np.searchsorted(uniq, ids[lo:hi])
    ids = number
    del number
    msg_ids = uniq
    tables = {
        k: _Table(
            specs[int(i)],
            np.zeros(int(c), dtype=specs[int(i)].dtype),
            np.empty(int(c), dtype=offset_type(buf.size)),
            np.empty(int(c), dtype=np.uint8),
        )
        for k, (i, c) in enumerate(zip(uniq.tolist(), counts.tolist(), strict=True))
    }
    for lo, hi in _windows(offsets):
        ofs = offsets[lo:hi]
        w_ids = ids[lo:hi]
        v2 = buf[ofs + TIMESTAMP_BYTES] == MAGIC_V2
        start = ofs + TIMESTAMP_BYTES + np.where(v2, 10, 6)
        length = buf[ofs + TIMESTAMP_BYTES + 1].astype(np.int64)
        order = np.argsort(w_ids, kind="stable")
        bounds = np.flatnonzero(np.diff(w_ids[order])) + 1
        for idx in np.split(order, bounds):
            if idx.size == 0:
                continue
            tab = tables[int(w_ids[idx[0]])]
            size = tab.spec.dtype.itemsize
            rows = _rows(buf, start[idx], size)
            rows[np.arange(size) >= length[idx][:, None]] = 0  # MAVLink 2 truncation
            dest = tab.raw.view(np.uint8).reshape(-1, size)
            f = tab.filled
            dest[f : f + idx.size] = rows
            tab.offsets[f : f + idx.size] = ofs[idx]
            tab.source_system[f : f + idx.size] = stream[lo + idx] >> 8
            tab.filled += idx.size
        if release is not None:
            release(int(ofs[0]), int(ofs[-1]))
    del offsets, ofs

    def offset_of(i: int) -> int:
        """File offset of frame ``i`` (file order), from its table."""
        tab = tables[int(ids[i])]
        return int(tab.offsets[int(np.count_nonzero(ids[:i] == ids[i]))])

    def clocks(
        stream: npt.NDArray[np.uint16],
    ) -> Iterator[tuple[npt.NDArray[np.intp], npt.NDArray[np.float64]]]:
        for k, tab in tables.items():
            if tab.spec.clock is None:
                continue
            at = np.flatnonzero(ids == k)
            own = tab.raw[tab.spec.clock].astype(np.float64) * tab.spec.clock_scale
            senders = stream[at]
            for s in np.unique(senders).tolist():
                mine = senders == s
                yield at[mine], own[mine]

    time_s, rebuilt = timebase.rebuild_from_sender_clock(time_s, clocks(stream), stream, seq)
    time_s, repaired = timebase.repair_times(time_s, in_place=True)
    segment, jumps = timebase.segments(time_s, back_s=BACKWARD_JUMP_S, forward_s=MAX_CLOCK_JUMP_S)
    for j, pos in enumerate(jumps, start=1):
        step = time_s[pos] - time_s[pos - 1]
        damage.append(
            Damage(
                offset_of(pos),
                0,
                "stale_block" if step < 0 else "time_jump",
                f"the clock jumps by {step:+.3f} s (to "
                f"{time.strftime('%Y-%m-%d %H:%M:%S', time.gmtime(max(time_s[pos], 0.0)))} "
                f"UTC){_continuity(pos, stream, seq)}; later frames kept as "
                f"segment {j}",
            )
        )
    if rebuilt:
        damage.extend(_rebuild_damage(rebuilt, offset_of, msg_ids, ids, specs))
    if repaired:
        damage.extend(_time_damage(repaired, offset_of, msg_ids, ids, specs))
    del seq, stream
    messages: dict[str, MessageTable] = {}
    for k, tab in tables.items():
        idx = np.flatnonzero(ids == k)
        messages[tab.spec.name] = MessageTable(
            name=tab.spec.name,
            time_s=time_s[idx],
            offsets=tab.offsets,
            segment=segment[idx],
            columns=_columns(tab.spec, tab.raw),
            source_system=tab.source_system,
        )
    return messages


def _columns(spec: _MessageSpec, raw: npt.NDArray[np.void]) -> LazyColumns:
    """Numeric fields as views of the block; ``char`` fields decoded to str on first use,
    the way pymavlink's ``to_dict`` gives them."""

    def text(name: str) -> Callable[[], npt.NDArray[Any]]:
        def make() -> npt.NDArray[Any]:
            uniq, inverse = np.unique(raw[name], return_inverse=True)
            decoded = [bytes(u).decode(errors="backslashreplace") for u in uniq.tolist()]
            shared = np.empty(len(decoded), dtype=object)  # 8 bytes a row, str shared
            shared[:] = decoded
            out: npt.NDArray[Any] = shared[inverse.reshape(-1)]
            return out

        return make

    done = {f: raw[f] for f in spec.fieldnames if f not in spec.char_fields}
    makers = {f: text(f) for f in spec.fieldnames if f in spec.char_fields}
    return LazyColumns(makers, done, names=spec.fieldnames)


def _continuity(pos: int, stream: npt.NDArray[np.uint16], seq: npt.NDArray[np.uint8]) -> str:
    """What the frames' sequence numbers say about a jump of the reception clock."""
    s = int(stream[pos])
    before = np.flatnonzero(stream[:pos] == s)
    if before.size == 0:
        return ""
    same = int(np.count_nonzero(stream[before[-1] + 1 : pos + 1] == s))
    lost = (int(seq[pos]) - int(seq[before[-1]]) - same) % 256
    if lost <= timebase.MAX_LOST_FRAMES:
        return (
            f"; system {s >> 8} component {s & 0xFF}'s sequence numbers run on across it "
            f"({lost} frames missing), but its own clock does not"
        )
    return f"; system {s >> 8} component {s & 0xFF}'s sequence numbers restart there too"


def _rebuild_damage(
    runs: list[timebase.Repair],
    offset_of: Callable[[int], int],
    msg_ids: npt.NDArray[np.int64],
    ids: npt.NDArray[np.unsignedinteger[Any]],
    specs: Mapping[int, _MessageSpec],
) -> list[Damage]:
    out: list[Damage] = []
    for r in runs[:MAX_REPAIR_ENTRIES]:
        names = sorted({specs[i].name for i in msg_ids[ids[r.first : r.last + 1]].tolist()})
        span = offset_of(r.last) - offset_of(r.first)
        out.append(
            Damage(
                offset_of(r.first),
                0,
                "time_repaired",
                f"{r.count} frame timestamp(s) of {', '.join(names[:8])}"
                f"{' ...' if len(names) > 8 else ''} in {span + 1} bytes (frames "
                f"{r.first}-{r.last}) rebuilt, off by up to {r.largest_error_s:.6g} s: the "
                "frames' sequence numbers and their own time_boot_ms / time_usec run on "
                "across them, so the reception clock was damaged",
            )
        )
    rest = runs[MAX_REPAIR_ENTRIES:]
    if rest:
        out.append(
            Damage(
                offset_of(rest[0].first),
                0,
                "time_repaired",
                f"{sum(r.count for r in rest)} more frame timestamps in {len(rest)} more runs "
                "rebuilt from the frames' own clocks",
            )
        )
    return out


def _time_damage(
    runs: list[timebase.Repair],
    offset_of: Callable[[int], int],
    msg_ids: npt.NDArray[np.int64],
    ids: npt.NDArray[np.unsignedinteger[Any]],
    specs: Mapping[int, _MessageSpec],
) -> list[Damage]:
    out: list[Damage] = []
    for r in runs[:MAX_REPAIR_ENTRIES]:
        names = sorted({specs[i].name for i in msg_ids[ids[r.first : r.last + 1]].tolist()})
        out.append(
            Damage(
                offset_of(r.first),
                0,
                "time_repaired",
                f"{r.count} frame timestamp(s) of {', '.join(names)} replaced (off by up to "
                f"{r.largest_error_s:.6g} s), interpolated between their neighbours",
            )
        )
    rest = runs[MAX_REPAIR_ENTRIES:]
    if rest:
        out.append(
            Damage(
                offset_of(rest[0].first),
                0,
                "time_repaired",
                f"{sum(r.count for r in rest)} more frame timestamps in {len(rest)} more runs "
                "replaced",
            )
        )
    return out


def vehicle_heartbeats(messages: Mapping[str, MessageTable]) -> MessageTable | None:
    """HEARTBEAT records of the autopilot (the most frequent non-GCS autopilot system)."""
    hb = messages.get("HEARTBEAT")
    if hb is None or hb.source_system is None:
        return None
    from_vehicle = (hb["autopilot"] != MAV_AUTOPILOT_INVALID) & (hb["type"] != MAV_TYPE_GCS)
    if not bool(from_vehicle.any()):
        return None
    systems, counts = np.unique(hb.source_system[from_vehicle], return_counts=True)
    sysid = systems[int(np.argmax(counts))]
    return hb.select(from_vehicle & (hb.source_system == sysid))


def _summarise(
    messages: dict[str, MessageTable], damage: list[Damage], path: str, size: int
) -> FlightLog:
    params: dict[str, float] = {}
    if "PARAM_VALUE" in messages:
        pv = messages["PARAM_VALUE"]
        for name, value in zip(pv["param_id"].tolist(), pv["param_value"].tolist(), strict=True):
            params[name] = float(value)
    texts: list[str] = []
    if "STATUSTEXT" in messages:
        texts = [str(s) for s in messages["STATUSTEXT"]["text"].tolist()]
    firmware = next((s for s in texts if s.startswith(("APM:Copter", "ArduCopter"))), None)
    firmware = firmware or next((s for s in texts if s.startswith(("APM:", "Ardu"))), None)
    board = next((s for s in texts if s.startswith(("PX4v", "CubeSolo", "Pixhawk"))), None)
    modes: list[ModeChange] = []
    arming: list[ArmingEvent] = []
    hb = vehicle_heartbeats(messages)
    if hb is not None:
        custom = hb["custom_mode"].astype(np.int64)
        armed = (hb["base_mode"] & MAV_MODE_FLAG_SAFETY_ARMED) != 0
        change = np.flatnonzero(np.r_[True, custom[1:] != custom[:-1]])
        for i in change.tolist():
            num = int(custom[i])
            modes.append(ModeChange(float(hb.time_s[i]), copter_mode_name(num), num))
        flips = np.flatnonzero(np.r_[bool(armed[0]), armed[1:] != armed[:-1]])
        for i in flips.tolist():
            arming.append(ArmingEvent(float(hb.time_s[i]), bool(armed[i]), "HEARTBEAT"))
    return FlightLog(
        kind="tlog",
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
