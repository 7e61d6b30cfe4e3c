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

import struct
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from pymavlink.dialects.v20 import ardupilotmega as _dialect

from mavctl.link.codec import frame_length
from tools import timebase
from tools.logtypes import (
    DEFAULT_MAX_BYTES,
    ArmingEvent,
    Damage,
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

MAGIC_V1 = 0xFE
MAGIC_V2 = 0xFD
MAGICS = frozenset((MAGIC_V1, MAGIC_V2))
TIMESTAMP_BYTES = 8
MAX_CLOCK_JUMP_S = 3 * 24 * 3600.0
"""A forward jump of the reception clock larger than this starts a new segment."""
BACKWARD_JUMP_S = 1.0
"""A backward jump of the reception clock larger than this starts a new segment (a spliced
log); isolated damaged timestamps are repaired first (tools.timebase)."""
BOOT_TIME_AGREEMENT_S = 5.0
"""A boot-time estimate of a damaged timestamp is used when it is this close to the
interpolated one (else the two clocks disagree, and interpolation is kept)."""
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


def _message_specs() -> dict[int, _MessageSpec]:
    specs: dict[int, _MessageSpec] = {}
    for msg_id, cls in _dialect.mavlink_map.items():
        types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))
        fields: list[tuple[Any, ...]] = []
        chars: set[str] = set()
        for name, length in zip(cls.ordered_fieldnames, cls.array_lengths, strict=True):
            ftype = types[name]
            if ftype == "char":
                fields.append((name, f"S{max(length, 1)}"))
                chars.add(name)
            elif length:
                fields.append((name, _NUMPY_TYPES[ftype], (length,)))
            else:
                fields.append((name, _NUMPY_TYPES[ftype]))
        dtype = np.dtype(fields)
        if dtype.itemsize != cls.unpacker.size:
            continue  # metadata this reader does not understand; such frames count as unknown
        specs[int(msg_id)] = _MessageSpec(
            cls.msgname, int(cls.crc_extra), dtype, tuple(cls.fieldnames), frozenset(chars)
        )
    return specs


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
    offsets: list[int]  # offset of the timestamp
    lengths: list[int]  # frame length (without timestamp)
    damage: list[Damage]


def _frame_is_valid(data: bytes, ofs: int, specs: Mapping[int, _MessageSpec]) -> bool:
    """Full check of one candidate (timestamp + frame) during resynchronisation."""
    frame = ofs + TIMESTAMP_BYTES
    if frame + 8 > len(data):
        return False
    flen = frame_length(data, frame)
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


def _resync(data: bytes, start: int, specs: Mapping[int, _MessageSpec]) -> int:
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
    data: bytes, specs: Mapping[int, _MessageSpec], start: int, stop: int, max_frames: int
) -> _Frames:
    offsets: list[int] = []
    lengths: list[int] = []
    damage: list[Damage] = []
    ofs = start
    while ofs + TIMESTAMP_BYTES + 8 <= stop:
        at = ofs + TIMESTAMP_BYTES
        flen = frame_length(data, at)
        if not flen:
            nxt = min(_resync(data, ofs, specs), stop)
            damage.append(Damage(ofs, nxt - ofs, "garbage", "no MAVLink frame here"))
            ofs = nxt
            continue
        end = at + flen
        if end > stop:
            break
        offsets.append(ofs)
        lengths.append(flen)
        if len(offsets) > max_frames:
            raise LogError(f"more than {max_frames} frames (max_frames)")
        ofs = end
    if ofs < stop:
        damage.append(Damage(ofs, stop - ofs, "truncated", "file ends inside a frame"))
    return _Frames(offsets, lengths, damage)


def read_tlog(
    path: str | Path, *, max_bytes: int = DEFAULT_MAX_BYTES, max_frames: int = 50_000_000
) -> FlightLog:
    """Read a MAVLink telemetry log.

    Raises :class:`NotALogError` if no valid frame is found, :class:`LogTooLargeError` above
    ``max_bytes``; damage inside the log is reported in ``FlightLog.damage``.
    """
    p = Path(path)
    try:
        size = p.stat().st_size
        if size > max_bytes:
            raise LogTooLargeError(f"{p}: {size} bytes is more than the limit of {max_bytes}")
        data = p.read_bytes()
    except OSError as exc:
        raise LogError(f"{p}: cannot read: {exc.strerror or exc}") from exc
    return parse_tlog(data, path=str(p), max_frames=max_frames)


def parse_tlog(data: bytes, *, path: str = "<bytes>", max_frames: int = 50_000_000) -> FlightLog:
    """Decode tlog bytes (see :func:`read_tlog`)."""
    specs = _message_specs()
    table = _crc_table()
    n = len(data)
    first = 0 if n >= 16 and _frame_is_valid(data, 0, specs) else _resync(data, 0, specs)
    if first >= n:
        raise NotALogError(f"{path}: not a MAVLink telemetry log (no valid timestamped frame)")
    damage: list[Damage] = []
    if first:
        damage.append(Damage(0, first, "garbage", "bytes before the first valid frame"))
    frames = _walk(data, specs, first, n, max_frames)
    damage.extend(frames.damage)
    buf = np.frombuffer(data, dtype=np.uint8)
    offsets = np.asarray(frames.offsets, dtype=np.int64)
    flen = np.asarray(frames.lengths, dtype=np.int64)
    good, bad = _check(buf, offsets, flen, specs, table, damage)

    # frames with a bad checksum may hide good ones (a damaged length byte): scan again
    if bad.size:
        good_offsets = offsets[good]
        extra_offsets: list[int] = []
        extra_lengths: list[int] = []
        scanned_to = 0
        for i in bad.tolist():
            nxt = int(np.searchsorted(good_offsets, offsets[i], side="right"))
            stop = int(good_offsets[nxt]) if nxt < good_offsets.size else n
            pos = max(int(offsets[i]) + 1, scanned_to)
            while pos < stop:
                pos = _resync(data, pos, specs)
                length = frame_length(data, pos + TIMESTAMP_BYTES) if pos < stop else 0
                if not length or pos + TIMESTAMP_BYTES + length > stop:
                    break
                extra_offsets.append(pos)
                extra_lengths.append(length)
                pos += TIMESTAMP_BYTES + length
            scanned_to = stop
        offsets, flen = offsets[good], flen[good]
        if extra_offsets:
            offsets = np.concatenate([offsets, np.asarray(extra_offsets, dtype=np.int64)])
            flen = np.concatenate([flen, np.asarray(extra_lengths, dtype=np.int64)])
            order = np.argsort(offsets, kind="stable")
            offsets, flen = offsets[order], flen[order]
            damage.append(
                Damage(
                    extra_offsets[0],
                    0,
                    "crc",
                    f"{len(extra_offsets)} valid frames recovered inside frames with a bad "
                    "checksum",
                )
            )
    else:
        offsets, flen = offsets[good], flen[good]
    if offsets.size == 0:
        raise EmptyLogError(f"{path}: no MAVLink frame with a valid checksum")
    messages = _decode(buf, offsets, flen, specs, damage)
    damage.sort(key=lambda d: d.offset)
    return _summarise(messages, damage, path, n)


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
    flen: npt.NDArray[np.int64],
    specs: Mapping[int, _MessageSpec],
    table: npt.NDArray[np.uint16],
    damage: list[Damage],
) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]]:
    """Indices of frames with a valid checksum, and of frames with a bad one."""
    ids, v2 = _msg_ids(buf, offsets)
    at = offsets + TIMESTAMP_BYTES
    payload_len = buf[at + 1].astype(np.int64)
    header = np.where(v2, 10, 6)
    ok = np.zeros(offsets.size, dtype=bool)
    crc_bad = np.zeros(offsets.size, dtype=bool)
    key = (ids * 2 + v2) * 256 + payload_len
    order = np.argsort(key, kind="stable")
    bounds = np.flatnonzero(np.diff(key[order])) + 1
    for idx in np.split(order, bounds):
        if idx.size == 0:
            continue
        msg_id = int(ids[idx[0]])
        spec = specs.get(msg_id)
        if spec is None:
            damage.append(
                Damage(
                    int(offsets[idx[0]]),
                    int((flen[idx] + TIMESTAMP_BYTES).sum()),
                    "unknown_message",
                    f"{idx.size} frames of message id {msg_id}, not in the dialect",
                )
            )
            continue
        covered = int(header[idx[0]] - 1 + payload_len[idx[0]])
        rows = buf[(at[idx] + 1)[:, None] + np.arange(covered + 2, dtype=np.int64)]
        crc = _crc_columns(rows[:, :covered], spec.crc_extra, table)
        stored = rows[:, covered].astype(np.uint16) | rows[:, covered + 1].astype(np.uint16) << 8
        match = crc == stored
        ok[idx[match]] = True
        if not bool(match.all()):
            bad = idx[~match]
            crc_bad[bad] = True
            damage.append(
                Damage(
                    int(offsets[bad].min()),
                    int((flen[bad] + TIMESTAMP_BYTES).sum()),
                    "crc",
                    f"{bad.size} frames of {spec.name} (id {msg_id}) failed the checksum",
                )
            )
    return np.flatnonzero(ok), np.flatnonzero(crc_bad)


def _decode(
    buf: npt.NDArray[np.uint8],
    offsets: npt.NDArray[np.int64],
    flen: npt.NDArray[np.int64],
    specs: Mapping[int, _MessageSpec],
    damage: list[Damage],
) -> dict[str, MessageTable]:
    ids, v2 = _msg_ids(buf, offsets)
    at = offsets + TIMESTAMP_BYTES
    payload_start = at + np.where(v2, 10, 6)
    payload_len = buf[at + 1].astype(np.int64)
    src = buf[at + np.where(v2, 5, 3)]
    stamp = np.zeros(offsets.size, dtype=">u8")
    for k in range(TIMESTAMP_BYTES):  # no (n, 8) int64 index array: 8 small gathers
        stamp = (stamp << np.uint64(8)) | buf[offsets + k].astype(np.uint64)
    time_s = stamp.astype(np.float64) * 1e-6
    time_s, repaired = timebase.repair_times(time_s)
    boot_fix: dict[int, npt.NDArray[np.intp]] = {}
    if repaired:
        bad = np.concatenate([np.arange(r.first, r.last + 1) for r in repaired])
        for msg_id in np.unique(ids[bad]).tolist():
            spec = specs.get(int(msg_id))
            if spec is not None and "time_boot_ms" in spec.fieldnames:
                boot_fix[int(msg_id)] = bad[ids[bad] == msg_id]
    segment, jumps = timebase.segments(time_s, back_s=BACKWARD_JUMP_S, forward_s=MAX_CLOCK_JUMP_S)
    for j, pos in enumerate(jumps, start=1):
        step = time_s[pos] - time_s[pos - 1]
        damage.append(
            Damage(
                int(offsets[pos]),
                0,
                "stale_block" if step < 0 else "time_jump",
                f"the clock jumps by {step:+.3f} s (to "
                f"{time.strftime('%Y-%m-%d %H:%M:%S', time.gmtime(max(time_s[pos], 0.0)))} "
                f"UTC); later frames kept as segment {j}",
            )
        )
    zero_at = buf.size  # index of the padding zero appended below
    padded = np.concatenate([buf, np.zeros(1, dtype=np.uint8)])
    order = np.argsort(ids, kind="stable")
    bounds = np.flatnonzero(np.diff(ids[order])) + 1
    messages: dict[str, MessageTable] = {}
    for idx in np.split(order, bounds):
        spec = specs[int(ids[idx[0]])]
        size = spec.dtype.itemsize
        cols = np.arange(size, dtype=np.int64)
        gather = payload_start[idx][:, None] + cols
        gather = np.where(cols < payload_len[idx][:, None], gather, zero_at)
        raw = np.ascontiguousarray(padded[gather]).view(spec.dtype).reshape(-1)
        columns: dict[str, npt.NDArray[Any]] = {}
        for name in spec.fieldnames:
            values = raw[name]
            if name in spec.char_fields:
                uniq, inverse = np.unique(values, return_inverse=True)
                text = [bytes(u).decode(errors="backslashreplace") for u in uniq.tolist()]
                shared = np.empty(len(text), dtype=object)  # 8 bytes a row, str shared
                shared[:] = text
                columns[name] = shared[inverse.reshape(-1)]
            else:
                columns[name] = np.ascontiguousarray(values)
        fix = boot_fix.get(int(ids[idx[0]]))
        if fix is not None:
            _from_boot_time(time_s, idx, fix, columns["time_boot_ms"])
        messages[spec.name] = MessageTable(
            name=spec.name,
            time_s=time_s[idx],
            offsets=offsets[idx],
            segment=segment[idx],
            columns=columns,
            source_system=src[idx],
        )
    if repaired:
        damage.extend(_time_damage(repaired, offsets, ids, specs))
    return messages


def _time_damage(
    runs: list[timebase.Repair],
    offsets: npt.NDArray[np.int64],
    ids: npt.NDArray[np.int64],
    specs: Mapping[int, _MessageSpec],
) -> list[Damage]:
    out: list[Damage] = []
    for r in runs[:MAX_REPAIR_ENTRIES]:
        names = sorted(
            {specs[i].name if i in specs else str(i) for i in ids[r.first : r.last + 1].tolist()}
        )
        out.append(
            Damage(
                int(offsets[r.first]),
                0,
                "time_repaired",
                f"{r.count} frame timestamp(s) of {', '.join(names)} replaced (off by up to "
                f"{r.largest_error_s:.6g} s): from the frame's time_boot_ms where it has one, "
                "else interpolated between its neighbours",
            )
        )
    rest = runs[MAX_REPAIR_ENTRIES:]
    if rest:
        out.append(
            Damage(
                int(offsets[rest[0].first]),
                0,
                "time_repaired",
                f"{sum(r.count for r in rest)} more frame timestamps in {len(rest)} more runs "
                "replaced",
            )
        )
    return out


def _from_boot_time(
    time_s: npt.NDArray[np.float64],
    idx: npt.NDArray[np.intp],
    fix: npt.NDArray[np.intp],
    boot_ms: npt.NDArray[Any],
) -> None:
    """Repaired times of frames carrying ``time_boot_ms``: the nearest good frame of the same
    message, moved by the difference of the two frames' own (checksummed) boot times."""
    bad = np.isin(idx, fix)
    good = np.flatnonzero(~bad)
    if good.size == 0:
        return
    boot = boot_ms.astype(np.float64) * 1e-3
    for k in np.flatnonzero(bad).tolist():
        j = good[np.argmin(np.abs(good - k))]
        est = time_s[idx[j]] + (boot[k] - boot[j])
        if abs(est - time_s[idx[k]]) <= BOOT_TIME_AGREEMENT_S:
            time_s[idx[k]] = est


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
