"""A minimal chunked MCAP writer whose chunks close when the caller says so."""

from __future__ import annotations

import errno
import json
import struct
import zlib
from collections.abc import Callable, Iterable
from typing import IO, Any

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

MCAP_MAGIC = b"\x89MCAP0\r\n"
COMPRESSIONS = ("zstd", "lz4", "none")
_OP_MESSAGE = 0x05
_OP_CHUNK = 0x06
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log, publish
_INDEX_HEAD = struct.Struct("<BQHI")
_MESSAGE_HEAD_LEN = 2 + 4 + 8 + 8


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
