"""Recovering a damaged MCAP file: keep every whole record before the damage.

A process killed mid-run leaves ``run.mcap`` without its summary and footer, and possibly
with a half-written chunk at the end. Indexed readers may then return nothing. ``recover``
reads the file record by record from the start (schemas, channels, chunks, loose
messages), stops at the first record that is cut short or fails its CRC, and writes a new,
complete, indexed file with every message it could read.
"""

from __future__ import annotations

import contextlib
import struct
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import BinaryIO

from mcap.exceptions import EndOfFile
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from mavctl.errors import InputError

MAGIC = b"\x89MCAP0\r\n"
MAX_RECORD = 1 << 30  # no record of ours comes near this


class RecoverError(InputError):
    """The input is not an MCAP file (or cannot be read at all)."""


@dataclass(slots=True)
class RecoverResult:
    messages: int = 0
    chunks: int = 0
    schemas: int = 0
    channels: int = 0
    bytes_read: int = 0  # up to the end of the last whole record
    file_bytes: int = 0
    damage: str | None = None  # what stopped the reading, if it did not reach the end
    per_topic: dict[str, int] = field(default_factory=dict)


def _records(f: BinaryIO, result: RecoverResult) -> list[object]:
    """Whole records in order, stopping at damage (a truncated or corrupt record)."""
    out: list[object] = []
    while True:
        start = f.tell()
        head = f.read(9)
        if not head or head[:8] == MAGIC:
            return out  # the end, or the closing magic after the footer
        if len(head) < 9:
            result.damage = f"record header cut short at byte {start}"
            return out
        opcode, length = struct.unpack("<BQ", head)
        if length > MAX_RECORD:
            result.damage = f"implausible record length {length} at byte {start}"
            return out
        body = f.read(length)
        if len(body) < length:
            result.damage = f"record (opcode 0x{opcode:02x}) cut short at byte {start}"
            return out
        try:
            recs = _parse(head + body)
        except Exception as exc:  # mcap raises several kinds on bad bytes
            result.damage = f"unreadable record (opcode 0x{opcode:02x}) at byte {start}: {exc}"
            return out
        for rec in recs:
            if isinstance(rec, Chunk):
                if rec.uncompressed_crc != 0:
                    try:
                        inner = breakup_chunk(rec, validate_crc=True)
                    except Exception as exc:
                        result.damage = f"chunk at byte {start} is damaged: {exc}"
                        return out
                else:
                    inner = breakup_chunk(rec)
                result.chunks += 1
                out.extend(inner)
            else:
                out.append(rec)
        result.bytes_read = f.tell()


def _parse(record: bytes) -> list[object]:
    """The records in ``record`` (one whole record; a chunk is returned unopened)."""
    out: list[object] = []
    with contextlib.suppress(EndOfFile):  # the reader ends a footer-less stream this way
        out.extend(StreamReader(BytesIO(record), skip_magic=True, emit_chunks=True).records)
    return out


def recover(source: Path, target: Path) -> RecoverResult:
    """Write ``target`` with every message of ``source`` that can be read; see the module."""
    result = RecoverResult()
    try:
        with open(source, "rb") as f:
            result.file_bytes = f.seek(0, 2)
            f.seek(0)
            if f.read(8) != MAGIC:
                raise RecoverError(f"{source} is not an MCAP file (no magic at the start)")
            records = _records(f, result)
    except OSError as exc:
        raise RecoverError(f"cannot read {source}: {exc.strerror or exc}") from None
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[Message] = []
    for rec in records:
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
        elif isinstance(rec, Message):
            messages.append(rec)
    result.schemas, result.channels = len(schemas), len(channels)
    try:
        with open(target, "wb") as out:
            w = Writer(out, compression=CompressionType.ZSTD)
            w.start(profile="", library="mavctl recover")
            sid: dict[int, int] = {}
            for s in schemas.values():
                sid[s.id] = w.register_schema(s.name, s.encoding, s.data)
            cid: dict[int, int] = {}
            topics: dict[int, str] = {}
            for c in channels.values():
                cid[c.id] = w.register_channel(
                    c.topic, c.message_encoding, sid.get(c.schema_id, 0), c.metadata
                )
                topics[c.id] = c.topic
            for m in messages:
                if m.channel_id not in cid:
                    continue
                w.add_message(cid[m.channel_id], m.log_time, m.data, m.publish_time, m.sequence)
                result.messages += 1
                topic = topics[m.channel_id]
                result.per_topic[topic] = result.per_topic.get(topic, 0) + 1
            w.finish()  # type: ignore[no-untyped-call]
    except OSError as exc:
        raise RecoverError(f"cannot write {target}: {exc.strerror or exc}") from None
    return result
