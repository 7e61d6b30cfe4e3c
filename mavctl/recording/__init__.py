"""Recording a run: ``run.mcap`` (Foxglove), ``traffic.tlog`` (MAVLink tools), a manifest.

``Recorder`` is what the bridge service calls (``mavctl.run.bridge.LinkRecorder``). On the hot
path it only keeps references to the datagrams that pass (``on_rx``/``on_tx``: one list
append each). On the service's timer (every ~50 ms) it slices the new rows of the
session's ``Trace`` and a few session fields, and hands them with the datagrams to the
encoder as one ``marshal``-ed batch down a pipe to a writer child process (never
blocking: what the pipe does not take waits for the next tick). The writer decodes the
frames with its own decoder (the session's statistics stay untouched), encodes JSON with
fixed templates, appends MCAP messages to the open chunk and tlog records to a buffer. At
least every ``flush_interval_s`` (0.5 s), and as soon as it holds ``CHUNK_BYTES`` (1 MiB)
of messages after a batch, the chunk is closed, compressed and written, and the tlog buffer
is written. When the pipe reaches EOF (the last batch, or the bridge was
killed) the writer writes the summary and footer. With a live sink (or a custom opener)
the same encoder runs in the bridge process on the timer instead.

MCAP layout: schemas and channels are written once, outside chunks, before any message
(by the bridge process, so that an unwritable folder fails before the loop); then chunks,
each followed by its message indexes. A file cut anywhere keeps every whole chunk before
the cut; ``mavctl.recording.recover`` reads such a file record by record.

Log times are the wall clock at the sample (Unix ns): when the bridge received a frame or
sent one; a controller step at its sample's vehicle time carried onto the wall clock by the
latest ATTITUDE's arrival. Publish time equals log time (never later). Vehicle time is a
field of every sample (``time_boot_ms``, ``time_usec``, ``t_s``, events' ``vehicle_time_us``).
``/tf`` (foxglove.FrameTransform, ENU world to FLU body, from each ATTITUDE) drives
Foxglove's 3D panel.

Disk errors never stop the loop: the first ``OSError`` marks the recording failed
(``Recorder.error``; the writer reports it up its pipe), the MCAP file is cut back to the
last whole chunk and, if there is room, closed with a summary; nothing more is written.
If the writer itself dies, the bridge notices at its next tick, flies on, and reports it.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import marshal
import math
import os
import pickle
import platform
import select
import signal
import struct
import subprocess
import sys
import time
import zlib
from collections.abc import Callable, Iterable
from dataclasses import fields, is_dataclass
from enum import Enum
from importlib import metadata
from io import BytesIO
from pathlib import Path
from typing import IO, Any, Protocol

from mcap.data_stream import RecordBuilder
from mcap.records import (
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Schema,
    Statistics,
    SummaryOffset,
)

from mavctl import __version__
from mavctl.atomic import write_json_atomic
from mavctl.control.base import AXES
from mavctl.errors import MavctlError
from mavctl.frames import euler_zyx_from_quat, quat_from_euler_zyx, quat_multiply
from mavctl.link import codec
from mavctl.link.codec import frame_crc_ok
from mavctl.link.session import BridgeSession

MCAP_NAME = "run.mcap"
TLOG_NAME = "traffic.tlog"
MANIFEST_NAME = "manifest.json"
MCAP_MAGIC = b"\x89MCAP0\r\n"
COMPRESSIONS = ("zstd", "lz4", "none")
FLUSH_INTERVAL_S = 0.5  # data reaches the OS at least this often (the issue asks for 1 s)
# ... and a chunk is closed once it holds this many bytes of messages, so that what a crash
# can cost stays bounded however fast the loop runs (lockstep over UDP flies up to ~8x real
# time, in-process far more)
CHUNK_BYTES = 1 << 20
LINK_STATS_INTERVAL_S = 0.25  # wall time between /link/stats messages
TRUTH_RATE_HZ = 50.0  # HIL_STATE_QUATERNION rate asked of the bundled plant
_OP_MESSAGE = 0x05
_OP_CHUNK = 0x06
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log, publish
_TLOG_STAMP = struct.Struct(">Q")
_INDEX_HEAD = struct.Struct("<BQHI")
_MESSAGE_HEAD_LEN = 2 + 4 + 8 + 8


class RecordingError(MavctlError):
    """The run folder or its files cannot be written (raised before the loop starts)."""


# ---------------------------------------------------------------------------------------
# Channels: topic -> (schema name, JSON schema)


def _num(description: str) -> dict[str, Any]:
    return {"type": ["number", "null"], "description": description}


def _int(description: str) -> dict[str, Any]:
    return {"type": "integer", "description": description}


def _obj(props: dict[str, Any], description: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {"type": "object", "properties": props}
    if description:
        out["description"] = description
    return out


def _xyz(unit: str) -> dict[str, Any]:
    return _obj({k: _num(f"{k} ({unit})") for k in ("x", "y", "z")})


_AXIS = _obj(
    {
        "ref_rad": _num("the reference angle"),
        "error_rad": _num("reference minus measured angle, wrapped to ±π"),
        "sigma": _num("sliding variable (rad/s; rate error for PID)"),
        "sigma_dot": _num("its derivative as the controller used it (rad/s²)"),
        "alpha": _num("adaptive gain (null if the controller has none)"),
        "torque_nm": _num("commanded torque"),
        "saturated": {"type": "boolean", "description": "the command hit the torque limit"},
    }
)

CHANNELS: dict[str, tuple[str, dict[str, Any]]] = {
    "/telemetry/attitude": (
        "mavctl.Attitude",
        _obj(
            {
                "time_boot_ms": _int("vehicle boot time (ms)"),
                "roll_rad": _num("roll"),
                "pitch_rad": _num("pitch"),
                "yaw_rad": _num("yaw"),
                "rate_frd_rad_s": _xyz("rad/s"),
            },
            "ATTITUDE as received",
        ),
    ),
    "/telemetry/imu": (
        "mavctl.HighresImu",
        _obj(
            {
                "time_usec": _int("vehicle time (µs)"),
                "accel_frd_m_s2": _xyz("m/s²"),
                "gyro_frd_rad_s": _xyz("rad/s"),
            },
            "HIGHRES_IMU as received",
        ),
    ),
    "/command": (
        "mavctl.Command",
        _obj(
            {
                "message": {"type": "string"},
                "time_usec": _int("the stamp of the sample it answers (µs)"),
                "controls": {"type": "array", "items": {"type": "number"}},
                "body_rate_frd_rad_s": _xyz("rad/s"),
                "thrust": _num("normalised thrust"),
            },
            "the command as sent (SET_ACTUATOR_CONTROL_TARGET, HIL_ACTUATOR_CONTROLS or "
            "SET_ATTITUDE_TARGET)",
        ),
    ),
    "/controller": (
        "mavctl.ControllerDiagnostics",
        _obj(
            {"t_s": _num("scenario time"), **{a: _AXIS for a in AXES}},
            "one control step: reference, error and the controller's internal state per axis",
        ),
    ),
    "/plant/truth": (
        "mavctl.PlantTruth",
        _obj(
            {
                "time_usec": _int("vehicle time (µs)"),
                "q_frd2ned": _obj({k: _num(k) for k in ("w", "x", "y", "z")}),
                "roll_rad": _num("true roll"),
                "pitch_rad": _num("true pitch"),
                "yaw_rad": _num("true yaw"),
                "rate_frd_rad_s": _xyz("rad/s"),
            },
            "the plant's true state (HIL_STATE_QUATERNION from the bundled plant)",
        ),
    ),
    "/link/stats": (
        "mavctl.LinkStats",
        _obj(
            {
                "rx_frames_per_s": _num("frames received per wall second"),
                "tx_frames_per_s": _num("frames sent per wall second"),
                "steps_per_s": _num("control steps per wall second"),
                "realtime_factor": _num("vehicle seconds per wall second"),
                "latency_ms_mean": _num("telemetry in -> command out, this interval"),
                "latency_ms_max": _num("telemetry in -> command out, this interval"),
                "seq_lost": _int("frames missing by sequence number (cumulative)"),
                "missed_periods": _int("gaps in the sample clock (cumulative)"),
                "stale_events": _int("telemetry went stale (cumulative)"),
                "samples_skipped": _int("duplicate or old samples (cumulative)"),
                "rejected_values": _int("non-finite telemetry (cumulative)"),
                "decoder": _obj({}, "the session's DecodeStats (CRC failures: bad_crc)"),
                "vehicle_time_us": _int("the vehicle's time of the latest sample (µs)"),
            }
        ),
    ),
    "/events": (
        "mavctl.Event",
        _obj(
            {
                "kind": {"type": "string"},
                "text": {"type": "string"},
                "severity": _int("MAV_SEVERITY, where it applies"),
                "vehicle_time_us": _int("the vehicle's time of the latest sample (µs)"),
            },
            "arming, failsafe, stale telemetry, session states, acknowledgements, STATUSTEXT",
        ),
    ),
    "/tf": (
        "foxglove.FrameTransform",
        {
            "type": "object",
            "description": "the vehicle's attitude (ATTITUDE as received) for the 3D panel: "
            "parent 'world' (ENU), child 'base_link' (FLU)",
            "properties": {
                "timestamp": _obj({"sec": {"type": "integer"}, "nsec": {"type": "integer"}}),
                "parent_frame_id": {"type": "string"},
                "child_frame_id": {"type": "string"},
                "translation": _obj({k: {"type": "number"} for k in ("x", "y", "z")}),
                "rotation": _obj({k: {"type": "number"} for k in ("x", "y", "z", "w")}),
            },
        },
    ),
    "/log": (
        "foxglove.Log",
        {
            "type": "object",
            "properties": {
                "timestamp": _obj({"sec": {"type": "integer"}, "nsec": {"type": "integer"}}),
                "level": {"type": "integer"},
                "message": {"type": "string"},
                "name": {"type": "string"},
                "file": {"type": "string"},
                "line": {"type": "integer"},
            },
        },
    ),
}


# ---------------------------------------------------------------------------------------
# The MCAP file


class McapFile:
    """A minimal chunked MCAP writer whose chunks close when the caller says so."""

    def __init__(
        self,
        out: IO[bytes],
        compression: str = "zstd",
        level: int = 1,
        *,
        resume_at: int | None = None,
    ) -> None:
        """``resume_at``: continue a file whose header (and channels) are already written,
        ``out`` positioned at that offset; register the channels with ``write=False``."""
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression must be one of {COMPRESSIONS}")
        self.out = out
        self.compression = "" if compression == "none" else compression
        self._compress = _compressor(compression, level)
        self.schemas: list[Schema] = []
        self.channels: list[Channel] = []
        self.chunk_indexes: list[ChunkIndex] = []
        self.message_count = 0
        self.channel_counts: dict[int, int] = {}
        self.start_ns: int | None = None
        self.end_ns = 0
        self.offset = 0  # bytes written so far
        self.good_offset = 0  # end of the last complete record group
        self._buf = bytearray()
        self._index: dict[int, list[int]] = {}  # channel -> log time, offset, ...
        self._chunk_start = 0
        self._chunk_end = 0
        self._seq: dict[int, int] = {}
        if resume_at is not None:
            self.offset = self.good_offset = resume_at
            return
        b = RecordBuilder()
        Header(profile="", library=f"mavctl {__version__}").write(b)
        self._write(MCAP_MAGIC + _end(b))

    def _write(self, data: bytes | bytearray | memoryview) -> None:
        view = memoryview(data)
        while view:
            n = self.out.write(view)
            if n is None or n <= 0:
                raise OSError(errno.EIO, "short write")
            view = view[n:]
        self.offset += len(data)

    def add_channel(
        self, topic: str, schema_name: str, json_schema: dict[str, Any], *, write: bool = True
    ) -> int:
        sid = len(self.schemas) + 1
        data = json.dumps(json_schema, separators=(",", ":")).encode()
        schema = Schema(id=sid, name=schema_name, encoding="jsonschema", data=data)
        channel = Channel(
            id=len(self.channels), topic=topic, message_encoding="json", schema_id=sid, metadata={}
        )
        self.schemas.append(schema)
        self.channels.append(channel)
        if not write:
            return channel.id
        b = RecordBuilder()
        schema.write(b)
        channel.write(b)
        self._write(_end(b))
        self.good_offset = self.offset
        return channel.id

    def add(self, channel: int, log_ns: int, publish_ns: int, data: bytes) -> None:
        buf = self._buf
        if not buf:
            self._chunk_start = self._chunk_end = log_ns
        elif log_ns < self._chunk_start:
            self._chunk_start = log_ns
        elif log_ns > self._chunk_end:
            self._chunk_end = log_ns
        seq = self._seq.get(channel, 0)
        self._seq[channel] = seq + 1
        index = self._index.get(channel)
        if index is None:
            index = self._index[channel] = []
        index.append(log_ns)
        index.append(len(buf))
        buf += _MESSAGE_HEAD.pack(
            _OP_MESSAGE, _MESSAGE_HEAD_LEN + len(data), channel, seq, log_ns, publish_ns
        )
        buf += data

    def add_many(self, items: Iterable[tuple[int, int, int, bytes]]) -> None:
        """``add`` for (log ns, publish ns, channel, data) items, in order."""
        buf = self._buf
        index = self._index
        seqs = self._seq
        pack = _MESSAGE_HEAD.pack
        head_len = _MESSAGE_HEAD_LEN
        lo, hi = self._chunk_start, self._chunk_end
        if not buf:
            lo, hi = 2**64 - 1, 0
        for log_ns, publish_ns, channel, data in items:
            if log_ns < lo:
                lo = log_ns
            if log_ns > hi:
                hi = log_ns
            seq = seqs.get(channel, 0)
            seqs[channel] = seq + 1
            entries = index.get(channel)
            if entries is None:
                entries = index[channel] = []
            entries.append(log_ns)
            entries.append(len(buf))
            buf += pack(_OP_MESSAGE, head_len + len(data), channel, seq, log_ns, publish_ns)
            buf += data
        if buf:
            self._chunk_start, self._chunk_end = lo, hi

    @property
    def pending_bytes(self) -> int:
        return len(self._buf)

    def flush_chunk(self) -> None:
        """Close the open chunk (if any) and write it with its message indexes."""
        if not self._buf:
            return
        raw = bytes(self._buf)
        start, end = self._chunk_start, self._chunk_end
        payload = self._compress(raw)
        comp = self.compression.encode()
        head = struct.pack(
            "<BQQQQI",
            _OP_CHUNK,
            8 + 8 + 8 + 4 + 4 + len(comp) + 8 + len(payload),
            start,
            end,
            len(raw),
            zlib.crc32(raw),
        )
        chunk = head + struct.pack("<I", len(comp)) + comp + struct.pack("<Q", len(payload))
        chunk_offset = self.offset
        chunk_len = len(chunk) + len(payload)
        offsets: dict[int, int] = {}
        parts: list[bytes] = []
        pos = chunk_offset + chunk_len
        counts = self.channel_counts
        for ch, entries in self._index.items():
            # Message Index record: channel, then (log time, offset) pairs as u64
            pairs = struct.pack(f"<{len(entries)}Q", *entries)
            record = _INDEX_HEAD.pack(0x07, 2 + 4 + len(pairs), ch, len(pairs)) + pairs
            offsets[ch] = pos
            pos += len(record)
            parts.append(record)
            counts[ch] = counts.get(ch, 0) + len(entries) // 2
            self.message_count += len(entries) // 2
        indexes = b"".join(parts)
        self._write(chunk + payload + indexes)
        self.good_offset = self.offset
        self.chunk_indexes.append(
            ChunkIndex(
                message_start_time=start,
                message_end_time=end,
                chunk_start_offset=chunk_offset,
                chunk_length=chunk_len,
                message_index_offsets=offsets,
                message_index_length=len(indexes),
                compression=self.compression,
                compressed_size=len(payload),
                uncompressed_size=len(raw),
            )
        )
        if self.start_ns is None or start < self.start_ns:
            self.start_ns = start
        self.end_ns = max(self.end_ns, end)
        self._buf = bytearray()
        self._index = {}
        self._chunk_start = 0
        self._chunk_end = 0

    def finish(self) -> None:
        """Write the open chunk, the data end, the summary and the footer."""
        self.flush_chunk()
        self.write_summary()

    def write_summary(self) -> None:
        b = RecordBuilder()
        DataEnd(data_section_crc=0).write(b)
        summary_start = self.offset + b.count
        groups: list[tuple[int, int, int]] = []

        def group(opcode: int, records: Iterable[Any]) -> None:
            start = b.count
            for r in records:
                r.write(b)
            if b.count > start:
                groups.append((opcode, self.offset + start, b.count - start))

        group(0x03, self.schemas)
        group(0x04, self.channels)
        stats = Statistics(
            message_count=self.message_count,
            schema_count=len(self.schemas),
            channel_count=len(self.channels),
            attachment_count=0,
            metadata_count=0,
            chunk_count=len(self.chunk_indexes),
            message_start_time=self.start_ns or 0,
            message_end_time=self.end_ns,
            channel_message_counts=dict(self.channel_counts),
        )
        group(0x0B, [stats])
        group(0x08, self.chunk_indexes)
        offset_start = self.offset + b.count
        for opcode, start, length in groups:
            SummaryOffset(group_opcode=opcode, group_start=start, group_length=length).write(b)
        Footer(summary_start=summary_start, summary_offset_start=offset_start, summary_crc=0).write(
            b
        )
        self._write(_end(b) + MCAP_MAGIC)
        self.good_offset = self.offset


def _end(builder: RecordBuilder) -> bytes:
    return bytes(builder.end())  # type: ignore[no-untyped-call]


def _compressor(name: str, level: int) -> Callable[[bytes], bytes]:
    if name == "zstd":
        import zstandard

        c = zstandard.ZstdCompressor(level=level)
        return c.compress
    if name == "lz4":
        import lz4.frame  # type: ignore[import-untyped]

        def lz4_compress(data: bytes) -> bytes:
            return bytes(lz4.frame.compress(data))

        return lz4_compress
    return bytes


def default_compression() -> str:
    """zstd if it imports, else lz4, else none."""
    for name, module in (("zstd", "zstandard"), ("lz4", "lz4.frame")):
        try:
            __import__(module)
        except ImportError:
            continue
        return name
    return "none"


# ---------------------------------------------------------------------------------------
# JSON encoders (fixed templates: far cheaper than json.dumps of dicts)

_F = "%.9g"  # exact for the float32 wire values, 9 significant digits for the rest
_ATT = (
    '{"time_boot_ms":%d,"roll_rad":%.9g,"pitch_rad":%.9g,"yaw_rad":%.9g,'
    '"rate_frd_rad_s":{"x":%.9g,"y":%.9g,"z":%.9g}}'
)
_IMU = (
    '{"time_usec":%d,"accel_frd_m_s2":{"x":%.9g,"y":%.9g,"z":%.9g},'
    '"gyro_frd_rad_s":{"x":%.9g,"y":%.9g,"z":%.9g}}'
)
_AX = (
    '{"ref_rad":%.9g,"error_rad":%.9g,"sigma":%.9g,"sigma_dot":%.9g,"alpha":%.9g,'
    '"torque_nm":%.9g,"saturated":%s}'
)
_CTRL = '{"t_s":%.9g,"roll":' + _AX + ',"pitch":' + _AX + ',"yaw":' + _AX + "}"
_TRUTH = (
    '{"time_usec":%d,"q_frd2ned":{"w":%.9g,"x":%.9g,"y":%.9g,"z":%.9g},"roll_rad":%.9g,'
    '"pitch_rad":%.9g,"yaw_rad":%.9g,"rate_frd_rad_s":{"x":%.9g,"y":%.9g,"z":%.9g}}'
)
_SACT = (
    '{"message":"SET_ACTUATOR_CONTROL_TARGET","time_usec":%d,"controls":['
    + ",".join([_F] * 8)
    + "]}"
)
_HILACT = (
    '{"message":"HIL_ACTUATOR_CONTROLS","time_usec":%d,"controls":[' + ",".join([_F] * 16) + "]}"
)
_SATT = (
    '{"message":"SET_ATTITUDE_TARGET","time_usec":%d,'
    '"body_rate_frd_rad_s":{"x":%.9g,"y":%.9g,"z":%.9g},"thrust":%.9g}'
)
_PI = math.pi
_TAU = 2.0 * math.pi
# The messages read straight off the wire (no dataclass): msgid -> (struct, kind)
_K_ATT, _K_IMU, _K_TRUTH, _K_SACT, _K_HILACT, _K_SATT = range(6)
_HOT: dict[int, tuple[struct.Struct, int]] = {}
for _cls, _kind in (
    (codec.Attitude, _K_ATT),
    (codec.HighresImu, _K_IMU),
    (codec.HilStateQuaternion, _K_TRUTH),
    (codec.SetActuatorControlTarget, _K_SACT),
    (codec.HilActuatorControls, _K_HILACT),
    (codec.SetAttitudeTarget, _K_SATT),
):
    _st = codec.payload_struct(codec.message_id(_cls))
    if _st is not None:
        _HOT[codec.message_id(_cls)] = (_st, _kind)
_BOOL = ("false", "true")
# Vehicle times beyond this (µs, ~31 years) are not plausible: the frame is kept in the
# tlog but not plotted (counted in ``implausible``), so an MCAP log time never overflows.
MAX_VEHICLE_US = 10**15


def _json(text: str) -> bytes:
    """JSON has no NaN or infinity: write them as null (keys never contain these words)."""
    if "nan" in text or "inf" in text:
        text = text.replace("-inf", "null").replace("inf", "null").replace("nan", "null")
    return text.encode()


def _event(kind: str, text: str, severity: int | None = None, vehicle_us: int = 0) -> bytes:
    d: dict[str, Any] = {"kind": kind, "text": text}
    if severity is not None:
        d["severity"] = severity
    d["vehicle_time_us"] = vehicle_us
    return json.dumps(d).encode()


_TF = (
    '{"timestamp":{"sec":%d,"nsec":%d},"parent_frame_id":"world","child_frame_id":"base_link",'
    '"translation":{"x":0,"y":0,"z":1},"rotation":{"x":%.9g,"y":%.9g,"z":%.9g,"w":%.9g}}'
)
_H = math.sqrt(0.5)


def _transform(log_ns: int, roll_rad: float, pitch_rad: float, yaw_rad: float) -> bytes:
    """foxglove.FrameTransform of an attitude: NED/FRD (MAVLink) turned into ENU/FLU
    (Foxglove): q_enu_flu = q(NED->ENU) * q_ned_frd * q(FRD->FLU)."""
    q = quat_multiply((0.0, _H, _H, 0.0), quat_from_euler_zyx(roll_rad, pitch_rad, yaw_rad))
    w, x, y, z = quat_multiply(q, (0.0, 1.0, 0.0, 0.0))
    return _json(_TF % (log_ns // 1_000_000_000, log_ns % 1_000_000_000, x, y, z, w))


_LOG_LEVEL = {0: 5, 1: 5, 2: 5, 3: 4, 4: 3, 5: 2, 6: 2, 7: 1}  # MAV_SEVERITY -> foxglove.Log


def _log(log_ns: int, severity: int, text: str) -> bytes:
    return json.dumps(
        {
            "timestamp": {"sec": log_ns // 1_000_000_000, "nsec": log_ns % 1_000_000_000},
            "level": _LOG_LEVEL.get(severity, 2),
            "message": text,
            "name": "vehicle",
            "file": "",
            "line": 0,
        }
    ).encode()


# ---------------------------------------------------------------------------------------
# The recorder


class LiveSink(Protocol):
    """Somewhere the same messages go as they are recorded (``mavctl.recording.live``)."""

    def add_channel(self, topic: str, schema_name: str, json_schema: dict[str, Any]) -> int: ...

    def log(self, channel: int, log_ns: int, data: bytes) -> None: ...

    def close(self) -> None: ...


Opener = Callable[[Path], IO[bytes]]


def _open_raw(path: Path) -> IO[bytes]:
    return open(path, "wb", buffering=0)


# What the bridge process hands the encoder on each tick, as plain values (so that they
# cross a pipe with ``marshal``): (rx, tx, rows, snap, now_s).
#   rx: [(datagram, perf_counter s)], tx: [([datagram, ...], perf_counter s)]
#   rows: the new Trace rows, one list per column (time_s, angle_rad, ref_rad, torque_nm,
#         sigma, sigma_dot, alpha, saturated) and the new latency_s entries
#   snap: the session at the tick (state, stale, stale_events, error, first_sample_us,
#         missed_periods, stale_samples_skipped, rejected_values, decoder stats, health
#         events, their count[, the command's events since the last batch: (kind, text,
#         perf_counter s)]) or None
Batch = tuple[
    list[tuple[bytes, float]],
    list[tuple[list[bytes], float]],
    tuple[list[Any], ...],
    tuple[Any, ...] | None,
    float,
]
_NO_ROWS: tuple[list[Any], ...] = ()


MAX_NEW_HEALTH_EVENTS = 32  # health events handed over per tick at most


def _snapshot(session: BridgeSession) -> tuple[Any, ...]:
    st = session.stats
    decoder = {k: v for k, v in session.decoder.stats.as_dict().items() if k != "by_name"}
    return (
        session.state,
        session.stale,
        st.stale_events,
        session.error,
        session.first_sample_us or 0,
        st.missed_periods,
        st.stale_samples_skipped,
        st.rejected_values,
        decoder,
        # the link-health events (the list grows; the encoder writes the new ones)
        [(e["kind"], e["detail"]) for e in session.health_events[-MAX_NEW_HEALTH_EVENTS:]],
        len(session.health_events),
    )


class Recorder:
    """Records one run into ``run.mcap`` and ``traffic.tlog`` (see the module docstring).

    In the bridge process it only keeps the datagrams and, on the timer, hands them with
    the new trace rows to the encoder: by default a writer child process
    (``python -c 'mavctl.recording.writer_main()'``), so that decoding, JSON, compression
    and file writes run beside the loop instead of on its critical path. With a live sink
    or a custom ``opener`` (or ``in_process=True``) the same encoder runs in this process
    on the timer.

    The files are created (and the MCAP header, schemas and channels written) here, before
    the loop: an unwritable folder raises ``RecordingError`` at once.
    """

    def __init__(
        self,
        folder: Path,
        *,
        compression: str | None = None,
        flush_interval_s: float = FLUSH_INTERVAL_S,
        live: LiveSink | None = None,
        opener: Opener = _open_raw,
        clock: Callable[[], float] = time.perf_counter,
        in_process: bool | None = None,
    ) -> None:
        self.folder = Path(folder)
        self.flush_interval_s = flush_interval_s
        self.live = live
        self.closed = False
        self._clock = clock
        self.in_process = (
            in_process if in_process is not None else live is not None or opener is not _open_raw
        )
        unix_offset_s = time.time() - clock()  # wall (Unix) time = clock + offset
        comp = compression or default_compression()
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            mcap_out = opener(self.folder / MCAP_NAME)
            tlog_out = opener(self.folder / TLOG_NAME)
            mcap = McapFile(mcap_out, comp)
            self.topics: dict[str, int] = {}
            for topic, (name, schema) in CHANNELS.items():
                self.topics[topic] = mcap.add_channel(topic, name, schema)
        except OSError as exc:
            raise RecordingError(
                f"cannot record into {self.folder}: {exc.strerror or exc}"
            ) from None
        self.compression = mcap.compression or "none"
        self._rx: list[tuple[bytes, float]] = []
        self._tx: list[tuple[list[bytes], float]] = []
        self._events: list[tuple[str, str, float]] = []  # on_event's, for the next batch
        self._trace_cursor = 0
        self._latency_cursor = 0
        self._encoder: _Encoder | None = None
        self._writer: _WriterProcess | None = None
        self._report: dict[str, Any] | None = None
        start_s = clock()
        if self.in_process:
            self._encoder = _Encoder(
                mcap_out,
                tlog_out,
                mcap,
                flush_interval_s=flush_interval_s,
                unix_offset_s=unix_offset_s,
                start_s=start_s,
                live=live,
                clock=clock,
            )
            return
        config = {
            "mcap_fd": mcap_out.fileno(),
            "tlog_fd": tlog_out.fileno(),
            "mcap_offset": mcap.offset,
            "compression": comp,
            "flush_interval_s": flush_interval_s,
            "unix_offset_s": unix_offset_s,
            "start_s": start_s,
        }
        try:
            self._writer = _WriterProcess(config, (mcap_out.fileno(), tlog_out.fileno()))
        except OSError as exc:
            raise RecordingError(
                f"cannot start the recording writer: {exc.strerror or exc}"
            ) from None
        finally:
            for f in (mcap_out, tlog_out):  # the writer has its own copies
                with contextlib.suppress(OSError):
                    f.close()

    @property
    def error(self) -> str | None:
        """Why the recording stopped (``None`` while it is fine)."""
        if self._encoder is not None:
            return self._encoder.error
        assert self._writer is not None
        return self._writer.error

    @property
    def writer_pid(self) -> int | None:
        """The writer child's process id (``None`` when encoding in this process)."""
        return self._writer.proc.pid if self._writer is not None else None

    # --- the hot path ------------------------------------------------------------------

    def on_rx(self, datagram: bytes, t_s: float) -> None:
        self._rx.append((datagram, t_s))

    def on_tx(self, datagrams: list[bytes], t_s: float) -> None:
        self._tx.append((datagrams, t_s))

    def on_event(self, kind: str, text: str, t_s: float) -> None:
        """An event of the command around the flight (``mavctl run``'s procedure steps) at
        ``t_s`` (the recorder's clock): written to ``/events`` with the next batch."""
        self._events.append((kind, text, t_s))

    # --- the timer ---------------------------------------------------------------------

    def on_timer(self, session: BridgeSession) -> None:
        if self._writer is not None:
            self._writer.poll()
        if self.error is not None or self.closed:
            self._rx.clear()
            self._tx.clear()
            self._events.clear()
            return
        batch = self._batch(session)
        if self._encoder is not None:
            self._encoder.feed(batch)
        else:
            assert self._writer is not None
            self._writer.send(batch, end=False)

    def close(self, session: BridgeSession | None = None) -> None:
        """Hand over what is left; the encoder writes the MCAP summary and closes the files."""
        if self.closed:
            return
        self.closed = True
        batch = self._batch(session) if session is not None else None
        if self._encoder is not None:
            self._encoder.finish(batch)
            self._report = self._encoder.summary()
            if self.live is not None:
                self.live.close()
        else:
            assert self._writer is not None
            self._report = self._writer.close(batch)

    def summary(self) -> dict[str, Any]:
        """What the manifest says about the recording."""
        if self._encoder is not None:
            report = self._encoder.summary()
        else:
            report = dict(self._report or {})
        out: dict[str, Any] = {
            "mcap": MCAP_NAME,
            "tlog": TLOG_NAME,
            "compression": self.compression,
            "writer": "in-process" if self.in_process else "child process",
        }
        out.update(report)
        out["complete"] = bool(report.get("complete")) and self.closed and self.error is None
        out["error"] = self.error
        return out

    def _batch(self, session: BridgeSession) -> Batch:
        rx, self._rx = self._rx, []
        tx, self._tx = self._tx, []
        tr = session.trace
        start, end = self._trace_cursor, len(tr.time_s)
        lat_start, lat_end = self._latency_cursor, len(tr.latency_s)
        rows = _NO_ROWS
        if end > start or lat_end > lat_start:
            self._trace_cursor, self._latency_cursor = end, lat_end
            rows = (
                tr.time_s[start:end],
                tr.angle_rad[start:end],
                tr.ref_rad[start:end],
                tr.torque_nm[start:end],
                tr.sigma[start:end],
                tr.sigma_dot[start:end],
                tr.alpha[start:end],
                tr.saturated[start:end],
                tr.latency_s[lat_start:lat_end],
            )
        snap = _snapshot(session)
        if self._events:
            events, self._events = self._events, []
            snap += (events,)
        return rx, tx, rows, snap, self._clock()


# ---------------------------------------------------------------------------------------
# The writer child process

_FRAME = struct.Struct("<IB")  # payload length, flags
_F_END = 1  # the last batch: finish the files
_F_PICKLE = 2  # payload is a pickle (a value marshal refused), else marshal
WRITER_PIPE_BYTES = 1 << 20  # asked of the kernel for the pipe to the writer
WRITER_CLOSE_TIMEOUT_S = 60.0  # for the writer to finish the files after the last batch


def _pack(batch: Batch | None) -> tuple[bytes, int]:
    try:
        return marshal.dumps(batch), 0
    except ValueError:  # e.g. a numpy scalar in the trace
        return pickle.dumps(batch, protocol=pickle.HIGHEST_PROTOCOL), _F_PICKLE


def _unpack(flags: int, payload: bytes | bytearray) -> Batch | None:
    if flags & _F_PICKLE:
        return pickle.loads(payload)  # type: ignore[no-any-return]
    return marshal.loads(payload)  # type: ignore[no-any-return]


class _WriterProcess:
    """The bridge's end of the writer child: batches down a pipe, reports back up one.

    Writes never block the loop: what the pipe does not take at once stays in a backlog
    for the next tick. The child reports errors (one JSON line each) as they happen and
    its summary when it has closed the files.
    """

    def __init__(self, config: dict[str, Any], fds: tuple[int, int]) -> None:
        root = str(Path(__file__).resolve().parents[2])
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-c",
                "from mavctl.recording import writer_main; raise SystemExit(writer_main())",
                json.dumps(config),
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            pass_fds=fds,
            start_new_session=True,  # Ctrl-C goes to the bridge, which closes the pipe
            env=env,
            bufsize=0,
        )
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self._in = self.proc.stdin.fileno()
        self._out = self.proc.stdout.fileno()
        set_pipe_size = getattr(fcntl, "F_SETPIPE_SZ", None)
        if set_pipe_size is not None:
            with contextlib.suppress(OSError):
                fcntl.fcntl(self._in, set_pipe_size, WRITER_PIPE_BYTES)
        os.set_blocking(self._in, False)
        os.set_blocking(self._out, False)
        self._backlog = bytearray()
        self._replies = bytearray()
        self.error: str | None = None
        self.report: dict[str, Any] | None = None

    def send(self, batch: Batch | None, *, end: bool) -> None:
        if self.error is not None:
            return
        payload, flags = _pack(batch)
        self._backlog += _FRAME.pack(len(payload), flags | (_F_END if end else 0))
        self._backlog += payload
        self._drain()

    def _drain(self) -> None:
        try:
            n = os.write(self._in, self._backlog)
        except BlockingIOError:
            return
        except OSError:
            self._gone()
            return
        del self._backlog[:n]

    def poll(self) -> None:
        """Read what the child reported (never blocks)."""
        while True:
            try:
                data = os.read(self._out, 65536)
            except BlockingIOError:
                break
            except OSError:
                data = b""
            if not data:
                if self.report is None:
                    self._gone()
                break
            self._replies += data
        *lines, rest = self._replies.split(b"\n")
        self._replies = bytearray(rest)
        for line in lines:
            with contextlib.suppress(ValueError):
                reply = json.loads(line)
                if reply.get("error") and self.error is None:
                    self.error = str(reply["error"])
                if "summary" in reply:
                    self.report = reply["summary"]
        if self._backlog and self.error is None:
            self._drain()

    def close(self, batch: Batch | None) -> dict[str, Any]:
        """Send the last batch, wait for the child to finish the files; its summary."""
        deadline = time.monotonic() + WRITER_CLOSE_TIMEOUT_S
        self.poll()
        if self.error is None:
            self.send(batch, end=True)
            os.set_blocking(self._in, True)
            try:
                while self._backlog:
                    n = os.write(self._in, self._backlog)
                    del self._backlog[:n]
            except OSError:
                self._gone()
        if self.proc.stdin is not None:
            with contextlib.suppress(OSError):
                self.proc.stdin.close()
        while self.report is None and self.proc.poll() is None:
            left = deadline - time.monotonic()
            if left <= 0:
                self.proc.kill()
                self.error = self.error or (
                    f"recording stopped: the writer did not finish the files within "
                    f"{WRITER_CLOSE_TIMEOUT_S:g} s (mavctl recover reads what it wrote)"
                )
                break
            select.select([self._out], [], [], min(left, 0.5))
            self.poll()
        self.poll()
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        if self.report is None:
            self._gone()
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        return dict(self.report or {})

    def _gone(self) -> None:
        if self.error is None:
            code = self.proc.poll()
            how = f"exit code {code}" if code is not None else "no reply"
            self.error = (
                f"recording stopped: the writer process ended ({how}); "
                "mavctl recover reads what it wrote"
            )
        self._backlog = bytearray()


def writer_main(argv: list[str] | None = None) -> int:
    """The writer child: read batches from stdin until the last one (or EOF), write files.

    EOF without a last batch means the bridge went away (killed): the child still closes
    the files properly with what it received.
    """
    cpu0 = time.process_time()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "SIGXFSZ"):  # a file size limit fails the write instead of killing
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    args = sys.argv[1:] if argv is None else argv
    cfg = json.loads(args[0])
    mcap_out = os.fdopen(cfg["mcap_fd"], "wb", buffering=0)
    tlog_out = os.fdopen(cfg["tlog_fd"], "wb", buffering=0)
    mcap = McapFile(mcap_out, cfg["compression"], resume_at=cfg["mcap_offset"])
    for topic, (name, schema) in CHANNELS.items():
        mcap.add_channel(topic, name, schema, write=False)
    enc = _Encoder(
        mcap_out,
        tlog_out,
        mcap,
        flush_interval_s=cfg["flush_interval_s"],
        unix_offset_s=cfg["unix_offset_s"],
        start_s=cfg["start_s"],
    )
    reported: list[str | None] = [None]

    def reply(record: dict[str, Any]) -> None:
        with contextlib.suppress(OSError):
            _write_all(sys.stdout.buffer, (json.dumps(record) + "\n").encode())

    def report_error() -> None:
        if enc.error is not None and reported[0] is None:
            reported[0] = enc.error
            reply({"error": enc.error})

    fd = sys.stdin.fileno()
    buf = bytearray()
    ended = False
    while not ended:
        wait = max(0.0, enc.next_flush_s - time.perf_counter())
        ready, _, _ = select.select([fd], [], [], wait)
        if not ready:
            enc.flush_if_due()
            report_error()
            continue
        data = os.read(fd, 1 << 20)
        if not data:
            break
        buf += data
        pos, size = 0, len(buf)
        while size - pos >= _FRAME.size:
            n, flags = _FRAME.unpack_from(buf, pos)
            start = pos + _FRAME.size
            if size - start < n:
                break
            batch = _unpack(flags, buf[start : start + n])
            pos = start + n
            if flags & _F_END:
                enc.finish(batch)
                ended = True
                break
            if batch is not None:
                enc.feed(batch)
        del buf[:pos]
        report_error()
    if not ended:
        enc.finish(None)
    report_error()
    summary = enc.summary()
    summary["writer_cpu_s"] = round(time.process_time() - cpu0, 4)
    summary["bridge_gone"] = not ended
    reply({"summary": summary})
    return 0


# ---------------------------------------------------------------------------------------
# The encoder: batches -> MCAP messages and tlog records


class _Encoder:
    """Turns batches into ``run.mcap`` and ``traffic.tlog`` (in the writer, or in-process).

    It decodes the frames with its own decoder (the session's statistics stay untouched),
    encodes JSON with fixed templates, appends MCAP messages to the open chunk and tlog
    records to a buffer; at least every ``flush_interval_s`` the chunk is closed,
    compressed and written, and the tlog buffer is written.
    """

    def __init__(
        self,
        mcap_out: IO[bytes],
        tlog_out: IO[bytes],
        mcap: McapFile,
        *,
        flush_interval_s: float,
        unix_offset_s: float,
        start_s: float,
        live: LiveSink | None = None,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self._mcap_out = mcap_out
        self._tlog_out = tlog_out
        self.mcap = mcap
        self.flush_interval_s = flush_interval_s
        self.chunk_bytes = CHUNK_BYTES  # a chunk closes at this size too
        self.live = live
        self.error: str | None = None
        self.closed = False
        self._clock = clock
        self._unix_offset_s = unix_offset_s
        t = {ch.topic: ch.id for ch in mcap.channels}
        self._live_ids: dict[int, int] = {}
        if live is not None:
            for topic, cid in t.items():
                name, schema = CHANNELS[topic]
                self._live_ids[cid] = live.add_channel(topic, name, schema)
        self._ch_att = t["/telemetry/attitude"]
        self._ch_imu = t["/telemetry/imu"]
        self._ch_cmd = t["/command"]
        self._ch_ctrl = t["/controller"]
        self._ch_truth = t["/plant/truth"]
        self._ch_link = t["/link/stats"]
        self._ch_event = t["/events"]
        self._ch_log = t["/log"]
        self._ch_tf = t["/tf"]
        self._wall_minus_vehicle_ns: int | None = None  # at the latest ATTITUDE's arrival
        self._rx_decoder = codec.Decoder()
        self._tx_decoder = codec.Decoder()
        self._tlog = bytearray()
        self._tlog_bytes = 0
        self._pending: list[tuple[int, int, int, bytes]] = []  # log ns, publish ns, ch, data
        self._vehicle_us = 0
        self.implausible = 0  # hot frames with a vehicle time beyond MAX_VEHICLE_US
        self.unrecordable = 0  # datagrams that raised while being recorded (should be 0)
        self._steps_total = 0
        self._latency: list[float] = []
        self._state: str | None = None
        self._stale = False
        self._stale_events = 0
        self._health_events = 0  # link-health events written so far
        self._vehicle_armed: bool | None = None
        self._vehicle_failsafe = False
        self._last_seq: dict[int, int] = {}
        self.seq_lost = 0
        self.rx_frames = 0
        self.tx_frames = 0
        self._last_flush = clock()
        self._last_stats = start_s
        self._stats_rx = 0
        self._stats_tx = 0
        self._stats_steps = 0
        self._stats_vehicle_us = 0

    @property
    def next_flush_s(self) -> float:
        return self._last_flush + self.flush_interval_s

    def feed(self, batch: Batch) -> None:
        if self.error is not None or self.closed:
            return
        rx, tx, rows, snap, now = batch
        self._collect(rx, tx, rows, snap)
        if snap is not None and now - self._last_stats >= LINK_STATS_INTERVAL_S:
            self._link_stats(snap, now)
        self._emit()
        self.flush_if_due()

    def flush_if_due(self) -> None:
        if self._clock() >= self.next_flush_s or self.mcap.pending_bytes >= self.chunk_bytes:
            self.flush()

    def flush(self) -> None:
        """Write what is buffered (a whole chunk and the tlog records) to the files."""
        self._last_flush = self._clock()
        if self.error is not None:
            return
        try:
            self.mcap.flush_chunk()
            if self._tlog:
                _write_all(self._tlog_out, self._tlog)
                self._tlog_bytes += len(self._tlog)
                self._tlog = bytearray()
        except OSError as exc:
            self._fail(exc)

    def finish(self, batch: Batch | None) -> None:
        """Record the last batch, write the MCAP summary, close both files."""
        if self.closed:
            return
        if self.error is None and batch is not None:
            rx, tx, rows, snap, now = batch
            self._collect(rx, tx, rows, snap)
            if snap is not None:
                self._link_stats(snap, now)
            self._emit()
        self.flush()
        if self.error is None:
            try:
                self.mcap.write_summary()
            except OSError as exc:
                self._fail(exc)
        self.closed = True
        for f in (self._mcap_out, self._tlog_out):
            with contextlib.suppress(OSError):
                f.close()

    def summary(self) -> dict[str, Any]:
        extra = {
            k: v
            for k, v in (("implausible", self.implausible), ("unrecordable", self.unrecordable))
            if v
        }
        return extra | {
            "messages": self.mcap.message_count,
            "chunks": len(self.mcap.chunk_indexes),
            "channel_messages": {
                ch.topic: self.mcap.channel_counts.get(ch.id, 0) for ch in self.mcap.channels
            },
            "tlog_frames_in": self.rx_frames,
            "tlog_frames_out": self.tx_frames,
            "mcap_bytes": self.mcap.good_offset,
            "tlog_bytes": self._tlog_bytes,
            "complete": self.closed and self.error is None,
            "error": self.error,
        }

    # --- internals ---------------------------------------------------------------------

    def _fail(self, exc: OSError) -> None:
        self.error = f"recording stopped: {exc.strerror or exc}"
        # Cut the MCAP file back to its last whole chunk and try to close it properly.
        mcap = self.mcap
        with contextlib.suppress(OSError, ValueError, AttributeError):
            self._mcap_out.truncate(mcap.good_offset)
            self._mcap_out.seek(mcap.good_offset)
            mcap.offset = mcap.good_offset
            mcap.write_summary()
        with contextlib.suppress(OSError, ValueError, AttributeError):
            self._mcap_out.truncate(mcap.good_offset)
        self._tlog = bytearray()

    def _collect(
        self,
        rx: list[tuple[bytes, float]],
        tx: list[tuple[list[bytes], float]],
        rows: tuple[list[Any], ...],
        snap: tuple[Any, ...] | None,
    ) -> None:
        offset_s = self._unix_offset_s
        # frames in and out, merged by arrival time so that the tlog is in order
        batch: list[tuple[float, int, bytes]] = [(t, 0, d) for d, t in rx]
        for datagrams, t in tx:
            batch.extend((t, 1, d) for d in datagrams)
        if rx and tx:
            batch.sort(key=_arrival)
        for t, direction, data in batch:
            unix_us = int((t + offset_s) * 1e6)
            try:
                self._datagram(data, direction, unix_us)
            except (struct.error, OverflowError, ValueError):
                # a value no check above foresaw: the datagram is lost, not the recording
                self.unrecordable += 1
        if rows:
            self._steps(rows, snap[4] if snap is not None else 0)
        if snap is not None:
            self._session_events(snap)

    def _datagram(self, data: bytes, direction: int, unix_us: int) -> None:
        """Split one datagram into frames: tlog records, and the messages that are plotted."""
        tlog = self._tlog
        pending = self._pending
        ts = _TLOG_STAMP.pack(unix_us)
        pub_ns = unix_us * 1000
        hot = _HOT
        last_seq = self._last_seq
        n = len(data)
        i = 0
        while i < n:
            if data[i] != codec.MAGIC_V2 or i + codec.HEADER_V2_LEN > n:
                self._slow(data[i:], direction, ts, pub_ns)  # MAVLink 1 or damage
                return
            plen = data[i + 1]
            end = i + codec.HEADER_V2_LEN + plen + 2
            if data[i + 2] & codec.INCOMPAT_SIGNED:
                end += codec.SIGNATURE_LEN
            if end > n:
                self._slow(data[i:], direction, ts, pub_ns)
                return
            tlog += ts
            tlog += data[i:end]
            msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
            if direction:
                self.tx_frames += 1
            else:
                self.rx_frames += 1
                key = (data[i + 5] << 8) | data[i + 6]
                seq = data[i + 4]
                last = last_seq.get(key)
                if last is not None and (seq - last - 1) & 0xFF:
                    self.seq_lost += (seq - last - 1) & 0xFF
                last_seq[key] = seq
            entry = hot.get(msgid)
            if entry is None:
                self._slow_frame(data[i:end], direction, pub_ns)
                i = end
                continue
            st, kind = entry
            if not frame_crc_ok(data, i, msgid):
                self._slow_frame(data[i:end], direction, pub_ns)  # counted, not plotted
                i = end
                continue
            start = i + codec.HEADER_V2_LEN
            if plen >= st.size:
                v = st.unpack_from(data, start)
            else:
                v = st.unpack(data[start : start + plen] + bytes(st.size - plen))
            i = end
            if v[0] > MAX_VEHICLE_US:
                self.implausible += 1
                continue
            # log time = publish time = the wall clock at arrival (or sending)
            if direction == 0:
                if kind == _K_ATT:
                    self._vehicle_us = v[0] * 1000
                    self._wall_minus_vehicle_ns = pub_ns - v[0] * 1_000_000
                    pending.append((pub_ns, pub_ns, self._ch_att, _json(_ATT % v)))
                    if math.isfinite(v[1] + v[2] + v[3]):  # no pose for a vehicle's inf/NaN
                        tf = _transform(pub_ns, *v[1:4])
                        pending.append((pub_ns, pub_ns, self._ch_tf, tf))
                elif kind == _K_IMU:
                    self._vehicle_us = v[0]
                    pending.append((pub_ns, pub_ns, self._ch_imu, _json(_IMU % v[:7])))
                elif kind == _K_TRUTH:
                    self._vehicle_us = v[0]
                    q = (v[1], v[2], v[3], v[4])
                    text = _TRUTH % (v[0], *q, *euler_zyx_from_quat(q), v[5], v[6], v[7])
                    pending.append((pub_ns, pub_ns, self._ch_truth, _json(text)))
            elif kind == _K_SACT:
                pending.append((pub_ns, pub_ns, self._ch_cmd, _json(_SACT % v[:9])))
            elif kind == _K_HILACT:
                text = _HILACT % (v[0], *v[2:18])
                pending.append((pub_ns, pub_ns, self._ch_cmd, _json(text)))
            elif kind == _K_SATT:
                text = _SATT % (v[0] * 1000, v[5], v[6], v[7], v[8])
                pending.append((pub_ns, pub_ns, self._ch_cmd, _json(text)))

    def _slow(self, rest: bytes, direction: int, ts: bytes, pub_ns: int) -> None:
        """Bytes the fast path cannot frame: the codec's decoder finds what is valid."""
        decoder = self._tx_decoder if direction else self._rx_decoder
        for r in decoder.feed(rest):
            self._tlog += ts
            self._tlog += r.frame
            if direction:
                self.tx_frames += 1
                self._tx_message(r.msg)
            else:
                self.rx_frames += 1
                self._rx_message(r, pub_ns)

    def _slow_frame(self, frame: bytes, direction: int, pub_ns: int) -> None:
        decoder = self._tx_decoder if direction else self._rx_decoder
        for r in decoder.feed(frame):
            if direction:
                self._tx_message(r.msg)
            else:
                self._rx_message(r, pub_ns)

    def _rx_message(self, r: codec.Received, pub_ns: int) -> None:
        m = r.msg
        pending = self._pending
        if isinstance(m, codec.SystemTime):
            if m.time_boot_ms * 1000 <= MAX_VEHICLE_US:
                self._vehicle_us = max(self._vehicle_us, m.time_boot_ms * 1000)
        elif isinstance(m, codec.Heartbeat):
            armed = m.armed
            if armed != self._vehicle_armed:
                if self._vehicle_armed is not None or armed:
                    self._add_event("armed" if armed else "disarmed", "vehicle heartbeat")
                self._vehicle_armed = armed
            failsafe = m.system_status == codec.MAV_STATE_CRITICAL
            if failsafe != self._vehicle_failsafe:
                self._vehicle_failsafe = failsafe
                self._add_event(
                    "failsafe" if failsafe else "failsafe-cleared", "vehicle state critical"
                )
        elif isinstance(m, codec.Statustext):
            kind = "failsafe" if m.text.startswith("failsafe") else "statustext"
            event = _event(kind, m.text, m.severity, self._vehicle_us)
            pending.append((pub_ns, pub_ns, self._ch_event, event))
            pending.append((pub_ns, pub_ns, self._ch_log, _log(pub_ns, m.severity, m.text)))
        elif isinstance(m, codec.CommandAck):
            self._add_event("ack", f"command {m.command} result {m.result}")

    def _tx_message(self, m: codec.Message) -> None:
        if isinstance(m, codec.CommandLong):
            name = {
                codec.MAV_CMD_COMPONENT_ARM_DISARM: "arm" if m.params[0] >= 0.5 else "disarm",
                codec.MAV_CMD_SET_MESSAGE_INTERVAL: "set-message-interval",
            }.get(m.command, f"command-{m.command}")
            self._add_event("command", f"{name} {list(m.params[:2])}")

    def _add_event(self, kind: str, text: str, severity: int | None = None) -> None:
        now = time.time_ns()
        event = _event(kind, text, severity, self._vehicle_us)
        self._pending.append((now, now, self._ch_event, event))

    def _steps(self, rows: tuple[list[Any], ...], t0: int) -> None:
        (times, angle, ref, torque, sigma, sigma_dot, alpha, saturated, latency) = rows
        self._steps_total += len(times)
        self._latency.extend(latency)
        if not times:
            return
        offset = self._wall_minus_vehicle_ns
        if offset is None:  # no ATTITUDE yet: the steps are placed at the wall clock now
            offset = time.time_ns() - (t0 + round(times[-1] * 1e6)) * 1000
        ch_ctrl = self._ch_ctrl
        append = self._pending.append
        b = _BOOL
        pi, tau = _PI, _TAU
        for t, a, r, tq, sg, sd, al, sat in zip(
            times, angle, ref, torque, sigma, sigma_dot, alpha, saturated, strict=True
        ):
            log_ns = (t0 + round(t * 1e6)) * 1000 + offset
            text = _CTRL % (
                t,
                r[0],
                (r[0] - a[0] + pi) % tau - pi,
                sg[0],
                sd[0],
                al[0],
                tq[0],
                b[sat[0]],
                r[1],
                (r[1] - a[1] + pi) % tau - pi,
                sg[1],
                sd[1],
                al[1],
                tq[1],
                b[sat[1]],
                r[2],
                (r[2] - a[2] + pi) % tau - pi,
                sg[2],
                sd[2],
                al[2],
                tq[2],
                b[sat[2]],
            )
            append((log_ns, log_ns, ch_ctrl, _json(text)))

    def _session_events(self, snap: tuple[Any, ...]) -> None:
        state, stale, stale_events, error = snap[0], snap[1], snap[2], snap[3]
        if state != self._state:
            self._add_event("state", f"bridge {state}")
            self._state = state
        if stale_events != self._stale_events:
            self._add_event("stale-telemetry", f"no fresh sample ({stale_events} so far)")
            self._stale_events = stale_events
        if self._stale and not stale:
            self._add_event("telemetry-back", "fresh samples again")
        self._stale = stale
        if len(snap) > 10 and snap[10] != self._health_events:
            new, total = snap[9], snap[10]
            for kind, detail in new[max(0, len(new) - (total - self._health_events)) :]:
                self._add_event(f"health:{kind}", detail)  # docs/link.md, the health record
            self._health_events = total
        if error and self._state != "error":
            self._add_event("error", error)
            self._state = "error"
        if len(snap) > 11:  # the command's own events (Recorder.on_event), at their time
            for kind, text, t in snap[11]:
                log_ns = int((t + self._unix_offset_s) * 1e9)
                event = _event(kind, text, None, self._vehicle_us)
                self._pending.append((log_ns, log_ns, self._ch_event, event))

    def _link_stats(self, snap: tuple[Any, ...], now: float) -> None:
        dt = now - self._last_stats
        self._last_stats = now
        if dt <= 0.0:
            return
        steps = self._steps_total
        lat, self._latency = self._latency, []
        vehicle_us = self._vehicle_us
        record = {
            "rx_frames_per_s": (self.rx_frames - self._stats_rx) / dt,
            "tx_frames_per_s": (self.tx_frames - self._stats_tx) / dt,
            "steps_per_s": (steps - self._stats_steps) / dt,
            "realtime_factor": (vehicle_us - self._stats_vehicle_us) * 1e-6 / dt,
            "latency_ms_mean": (sum(lat) / len(lat) * 1e3) if lat else None,
            "latency_ms_max": (max(lat) * 1e3) if lat else None,
            "seq_lost": self.seq_lost,
            "missed_periods": snap[5],
            "stale_events": snap[2],
            "samples_skipped": snap[6],
            "rejected_values": snap[7],
            "decoder": snap[8],
        }
        self._stats_rx, self._stats_tx, self._stats_steps = self.rx_frames, self.tx_frames, steps
        self._stats_vehicle_us = vehicle_us
        now = time.time_ns()
        record["vehicle_time_us"] = vehicle_us
        self._pending.append((now, now, self._ch_link, json.dumps(record).encode()))

    def _emit(self) -> None:
        pending = self._pending
        if not pending:
            return
        self._pending = []
        pending.sort()
        self.mcap.add_many(pending)
        live = self.live
        if live is not None:
            ids = self._live_ids
            for log_ns, _, ch, data in pending:
                live.log(ids[ch], log_ns, data)


def _arrival(item: tuple[float, int, bytes]) -> float:
    return item[0]


def _write_all(out: IO[bytes], data: bytes | bytearray) -> None:
    view = memoryview(data)
    while view:
        n = out.write(view)
        if n is None or n <= 0:
            raise OSError(errno.EIO, "short write")
        view = view[n:]


def check_writable(folder: Path) -> None:
    """Raise ``RecordingError`` unless ``folder`` can be created and written."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / ".write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise RecordingError(
            f"cannot write the run folder {folder}: {exc.strerror or exc}"
        ) from None


# ---------------------------------------------------------------------------------------
# The manifest

DEPENDENCIES = ("pymavlink", "numpy", "mcap", "zstandard", "lz4", "fastcrc", "foxglove-sdk")


def jsonable(value: Any) -> Any:
    """Dataclasses, tuples, enums and paths as plain JSON values (NaN and inf as null)."""
    if is_dataclass(value) and not isinstance(value, type):
        return {f.name: jsonable(getattr(value, f.name)) for f in fields(value)}
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, Enum):
        return jsonable(value.value)
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if value is None or isinstance(value, bool | int | str):
        return value
    return str(value)


def content_hash(value: Any) -> str:
    """sha256 of the canonical JSON of ``value``."""
    text = json.dumps(jsonable(value), sort_keys=True, separators=(",", ":"))
    return "sha256:" + hashlib.sha256(text.encode()).hexdigest()


def git_commit(path: Path | None = None) -> dict[str, Any] | None:
    """The commit (and whether the tree is dirty) of the checkout holding ``path``, if any."""
    where = path if path is not None else Path(__file__).resolve().parent
    try:
        head = subprocess.run(
            ["git", "-C", str(where), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
        if head.returncode != 0:
            return None
        status = subprocess.run(
            ["git", "-C", str(where), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return {
        "commit": head.stdout.strip(),
        "dirty": bool(status.stdout.strip()) if status.returncode == 0 else None,
    }


def dependency_versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {}
    for name in DEPENDENCIES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def _scenario_file_hash(source: str) -> str | None:
    try:
        if source.startswith("bundled:"):
            from importlib import resources

            name = source.removeprefix("bundled:")
            data = (resources.files("sitl_plant") / "scenarios" / f"{name}.toml").read_bytes()
        else:
            data = Path(source).read_bytes()
    except (OSError, ValueError):
        return None
    return "sha256:" + hashlib.sha256(data).hexdigest()


def build_manifest(
    *,
    command: str,
    argv: list[str],
    spec: Any,
    session_config: Any = None,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The manifest of a run that is starting (``finish_manifest`` completes it)."""
    scenario = getattr(spec, "scenario", None)
    config = jsonable(spec)
    if isinstance(config, dict) and scenario is not None:
        config.pop("scenario", None)
    source = str(getattr(scenario, "source", ""))
    return {
        "format": "mavctl-run/1",
        "mavctl_version": __version__,
        "git": git_commit(),
        "python": {
            "version": platform.python_version(),
            "implementation": platform.python_implementation(),
            "executable": sys.executable,
        },
        "platform": platform.platform(),
        "dependencies": dependency_versions(),
        # the per-step modules compiled (mavctl accel) or run from source: same results
        "compiled_hot_path": _accel_state(),
        "command": command,
        "argv": list(argv),
        "cwd": os.getcwd(),
        "config": config,
        "config_hash": content_hash(config),
        "session": jsonable(session_config),
        "scenario": jsonable(scenario),
        "scenario_hash": content_hash(scenario),
        "scenario_source": source,
        "scenario_file_hash": _scenario_file_hash(source) if source else None,
        "seeds": {"sensor_noise": getattr(getattr(scenario, "sensors", None), "seed", None)},
        "started_utc": _utc_now(),
        "ended_utc": None,
        "status": "running",
        "exit_code": None,
        **(extra or {}),
    }


def _accel_state() -> dict[str, Any]:
    from mavctl import accel

    s = accel.state()
    return {"active": s.active, "key": s.key}


def finish_manifest(
    manifest: dict[str, Any],
    *,
    status: str,
    exit_code: int,
    recording: dict[str, Any] | None = None,
    error: str | None = None,
) -> dict[str, Any]:
    manifest = dict(manifest)
    manifest.update(ended_utc=_utc_now(), status=status, exit_code=exit_code)
    if recording is not None:
        manifest["recording"] = recording
    if error is not None:
        manifest["error"] = error
    return manifest


# Space set aside in the run folder while a flight runs (a file of zeros, allocated at the
# start) and freed just before metrics.json and the final manifest are written: a disk
# that fills up mid-run still has room for them.
RESERVE_NAME = ".space-reserve"
RESERVE_BYTES = 1 << 20


def _utc_now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def read_tlog_frames(data: bytes) -> Iterable[tuple[int, bytes]]:
    """(µs timestamp, frame) pairs of a tlog written by the recorder (for tests and tools)."""
    stream = BytesIO(data)
    while True:
        head = stream.read(8 + HEADER_PEEK)
        if len(head) < 8 + HEADER_PEEK:
            return
        (t_us,) = _TLOG_STAMP.unpack_from(head)
        plen = head[9]
        signed = head[10] & codec.INCOMPAT_SIGNED
        rest = plen + 2 + (codec.SIGNATURE_LEN if signed else 0)
        tail = stream.read(rest)
        if len(tail) < rest:
            return
        yield t_us, head[8:] + tail


HEADER_PEEK = codec.HEADER_V2_LEN


# ---------------------------------------------------------------------------------------
# One run folder: manifest + recorder, for every command that flies


class RunRecording:
    """The run folder's manifest and (unless ``record`` is false) its recorder.

    ``start`` writes ``manifest.json`` with status "running" and opens the recorder (a
    clear ``RecordingError`` if it cannot); ``finish`` closes the recorder and completes
    the manifest. Commands that fly (``sitl``, ``run`` and any other) use it the same way.
    """

    def __init__(
        self,
        folder: Path,
        manifest: dict[str, Any],
        *,
        record: bool = True,
        live: LiveSink | None = None,
        compression: str | None = None,
    ) -> None:
        self.folder = Path(folder)
        self.manifest = manifest
        self.record = record
        self.live = live
        self.compression = compression
        self.recorder: Recorder | None = None
        self.error: str | None = None
        self.lost: list[str] = []  # what could not be written, said in the manifest
        self.exit_code: int | None = None  # as finally recorded in the manifest

    def reserve_space(self) -> None:
        """Set ``RESERVE_BYTES`` aside for the files written at the end (best effort)."""
        path = self.folder / RESERVE_NAME
        try:
            fd = os.open(path, os.O_CREAT | os.O_WRONLY | os.O_TRUNC, 0o600)
        except OSError:
            return
        try:
            os.posix_fallocate(fd, 0, RESERVE_BYTES)
        except (OSError, AttributeError):
            with contextlib.suppress(OSError):
                os.unlink(path)
        finally:
            os.close(fd)

    def release_space(self) -> None:
        """Free the reserved space (before the final files are written)."""
        with contextlib.suppress(OSError):
            os.unlink(self.folder / RESERVE_NAME)

    def start(self) -> Recorder | None:
        check_writable(self.folder)
        self.reserve_space()
        self.manifest["recording"] = {"enabled": self.record}
        try:
            write_json_atomic(self.folder / MANIFEST_NAME, self.manifest)
        except OSError as exc:
            raise RecordingError(f"cannot write the manifest: {exc.strerror or exc}") from None
        if self.record:
            self.recorder = Recorder(self.folder, compression=self.compression, live=self.live)
        return self.recorder

    def finish(
        self,
        session: BridgeSession | None,
        *,
        status: str,
        exit_code: int,
        error: str | None = None,
    ) -> None:
        summary: dict[str, Any] = {"enabled": self.record}
        if self.recorder is not None:
            self.recorder.close(session)
            summary.update(self.recorder.summary())
            self.error = self.recorder.error
        elif self.live is not None:
            self.live.close()
        self.release_space()
        if self.error and exit_code == 0:
            exit_code = 1  # the flight flew but its recording is incomplete: a failure
        self.exit_code = exit_code
        self.manifest = finish_manifest(
            self.manifest, status=status, exit_code=exit_code, recording=summary, error=error
        )
        if self.lost:
            self.manifest["lost"] = list(self.lost)
        try:
            write_json_atomic(self.folder / MANIFEST_NAME, self.manifest)
        except OSError as exc:
            lost = f"manifest.json not completed (it still says 'running'): {exc.strerror or exc}"
            self.error = f"{self.error}; {lost}" if self.error else lost
