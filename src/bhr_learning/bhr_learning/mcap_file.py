"""MCAP files written so that a crash loses at most the last chunk, and scanned back after one did.

This is the storage layer under :mod:`bhr_learning.bags` (which adds the rosbag2 directory, metadata.yaml
and the ROS types). Why not the ``rosbags`` MCAP writer: in rosbags 0.11.9 it closes a chunk only at a fixed
1 MiB, writes through a buffered file it never flushes, leaves every CRC at 0 and writes one file per bag,
so a killed recorder can lose megabytes (or, for a 50 Hz joint_states topic, minutes) and splits are
impossible. This writer follows the MCAP specification (https://mcap.dev/spec) directly:

- schema and channel records go into the data section as soon as a topic is added, outside chunks, so a
  scan of a cut-off file always knows every channel that has messages;
- messages collect in an in-memory chunk that is written (one unbuffered ``write`` per part, optionally
  ``fsync``'ed) when it reaches ``chunk_size`` bytes or has been open ``chunk_period_s`` seconds, each with
  its CRC-32 and message index records; so what is on disk is always whole, checksummed chunks plus at
  most one partly written one;
- :meth:`McapWriter.finish` writes the summary (schemas, channels, statistics, chunk and metadata indexes,
  summary offsets) and a footer with the summary CRC; the data section CRC is kept as well.

:func:`scan_mcap` walks a file record by record from the start, returns every message of every chunk whose
CRC checks, and reports where and why it stopped; :mod:`bhr_learning.bags` uses it to recover bags.
"""

from __future__ import annotations

import os
import struct
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import IntEnum
from pathlib import Path

__all__ = [
    "MAGIC",
    "ChannelRecord",
    "McapError",
    "McapWriter",
    "Op",
    "ScanReport",
    "SchemaRecord",
    "scan_mcap",
]

MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEAD = struct.Struct("<BQ")  # opcode, content length
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, length, channel id, sequence, log time, publish time
_CHUNK_HEAD = struct.Struct("<QQQI")  # message start/end time, uncompressed size, uncompressed CRC


class Op(IntEnum):
    """MCAP record opcodes."""

    HEADER = 0x01
    FOOTER = 0x02
    SCHEMA = 0x03
    CHANNEL = 0x04
    MESSAGE = 0x05
    CHUNK = 0x06
    MESSAGE_INDEX = 0x07
    CHUNK_INDEX = 0x08
    ATTACHMENT = 0x09
    ATTACHMENT_INDEX = 0x0A
    STATISTICS = 0x0B
    METADATA = 0x0C
    METADATA_INDEX = 0x0D
    SUMMARY_OFFSET = 0x0E
    DATA_END = 0x0F


class McapError(ValueError):
    """A file is not MCAP, or a record in it is malformed."""


@dataclass(frozen=True)
class SchemaRecord:
    """An MCAP schema: for ROS 2, the message type and its ``ros2msg`` definition."""

    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class ChannelRecord:
    """An MCAP channel: one topic with its schema, message encoding and user metadata."""

    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]


# -- encoding ---------------------------------------------------------------------------------------
def _string(text: str) -> bytes:
    raw = text.encode()
    return struct.pack("<I", len(raw)) + raw


def _string_map(items: dict[str, str]) -> bytes:
    body = b"".join(_string(k) + _string(v) for k, v in items.items())
    return struct.pack("<I", len(body)) + body


def _record(op: Op, body: bytes) -> bytes:
    return _RECORD_HEAD.pack(op, len(body)) + body


def _schema_body(schema: SchemaRecord) -> bytes:
    return (
        struct.pack("<H", schema.id)
        + _string(schema.name)
        + _string(schema.encoding)
        + struct.pack("<I", len(schema.data))
        + schema.data
    )


def _channel_body(channel: ChannelRecord) -> bytes:
    return (
        struct.pack("<HH", channel.id, channel.schema_id)
        + _string(channel.topic)
        + _string(channel.message_encoding)
        + _string_map(channel.metadata)
    )


def _compressor(name: str) -> Callable[[bytes], bytes]:
    if name == "":
        return bytes
    if name == "zstd":
        from backports import zstd

        return zstd.compress
    if name == "lz4":
        import lz4.frame

        return lz4.frame.compress
    raise ValueError(f"unknown MCAP chunk compression {name!r}; expected one of '', 'zstd', 'lz4'")


def _decompress(name: str, data: bytes, size: int) -> bytes:
    if name == "":
        return data
    if name == "zstd":
        from backports import zstd

        return zstd.decompress(data)
    if name == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    raise McapError(f"unsupported chunk compression {name!r}")


@dataclass
class _ChunkIndex:
    start: int
    end: int
    offset: int
    length: int
    index_offsets: dict[int, int]
    index_length: int
    compression: str
    compressed_size: int
    uncompressed_size: int

    def body(self) -> bytes:
        offsets = b"".join(struct.pack("<HQ", cid, off) for cid, off in self.index_offsets.items())
        return (
            struct.pack("<QQQQ", self.start, self.end, self.offset, self.length)
            + struct.pack("<I", len(offsets))
            + offsets
            + struct.pack("<Q", self.index_length)
            + _string(self.compression)
            + struct.pack("<QQ", self.compressed_size, self.uncompressed_size)
        )


class McapWriter:
    """A chunked, indexed MCAP file with CRCs, written so that completed chunks are always on disk.

    Parameters
    ----------
    path : path-like
        The file to create (it must not exist).
    profile : str
        MCAP profile (``"ros2"`` for rosbag2 storage).
    library : str
        Writer name stored in the header.
    chunk_size : int
        A chunk is written once its records reach this many bytes.
    chunk_period_s : float
        ... or once it has been open this long (wall clock), so a slow topic is on disk within this time.
        0 disables the time limit.
    compression : str
        Chunk compression: ``""`` (none), ``"zstd"`` or ``"lz4"``.
    fsync : bool
        ``os.fsync`` after every chunk, so a power loss (not only a killed process) keeps every written chunk.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        profile: str = "ros2",
        library: str = "bhr_learning",
        chunk_size: int = 1 << 20,
        chunk_period_s: float = 0.5,
        compression: str = "",
        fsync: bool = False,
    ) -> None:
        if chunk_size <= 0:
            raise ValueError(f"chunk_size must be positive, got {chunk_size}")
        self.path = Path(path)
        self.chunk_size = int(chunk_size)
        self.chunk_period_s = float(chunk_period_s)
        self.compression = compression
        self._compress = _compressor(compression)
        self.fsync = fsync
        # Unbuffered: each write reaches the OS at once, so a killed process leaves whole chunks behind.
        self._file = open(self.path, "xb", buffering=0)  # noqa: SIM115 - closed in finish()/abort()
        self._offset = 0
        self._data_crc = 0
        self.schemas: dict[int, SchemaRecord] = {}
        self.channels: dict[int, ChannelRecord] = {}
        self._chunk = bytearray()
        self._chunk_indexes: dict[int, list[tuple[int, int]]] = {}
        self._chunk_start = 0
        self._chunk_end = 0
        self._chunk_opened = 0.0
        self._chunks: list[_ChunkIndex] = []
        self._metadata_indexes: list[tuple[int, int, str]] = []
        self.message_count = 0
        self.channel_counts: dict[int, int] = {}
        # What is on disk in closed chunks (what survives a crash); updated when a chunk is written.
        self.flushed_counts: dict[int, int] = {}
        self.flushed_start = 0
        self.flushed_end = 0
        self.start_time = 0
        self.end_time = 0
        self.closed = False
        self._write(MAGIC)
        self._write(_record(Op.HEADER, _string(profile) + _string(library)))

    # -- low level --------------------------------------------------------------------------------
    def _write(self, data: bytes | bytearray | memoryview) -> None:
        view = memoryview(data)
        while view:
            written = self._file.write(view)
            view = view[written:]
        self._data_crc = zlib.crc32(data, self._data_crc)
        self._offset += len(data)

    @property
    def bytes_written(self) -> int:
        """Bytes on disk so far (not counting the open chunk)."""
        return self._offset

    @property
    def pending_bytes(self) -> int:
        """Bytes in the open chunk (lost if the process dies now)."""
        return len(self._chunk)

    # -- records ----------------------------------------------------------------------------------
    def add_schema(self, name: str, encoding: str, data: bytes, schema_id: int | None = None) -> int:
        """Write a schema record now; returns its id."""
        sid = schema_id if schema_id is not None else len(self.schemas) + 1
        if sid in self.schemas or not 0 < sid < 1 << 16:
            raise ValueError(f"schema id {sid} already used or out of range")
        schema = SchemaRecord(sid, name, encoding, bytes(data))
        self.schemas[sid] = schema
        self._write(_record(Op.SCHEMA, _schema_body(schema)))
        return sid

    def add_channel(
        self,
        topic: str,
        schema_id: int,
        message_encoding: str = "cdr",
        metadata: dict[str, str] | None = None,
        channel_id: int | None = None,
    ) -> int:
        """Write a channel record now; returns its id."""
        cid = channel_id if channel_id is not None else len(self.channels) + 1
        if cid in self.channels or not 0 < cid < 1 << 16:
            raise ValueError(f"channel id {cid} already used or out of range")
        if schema_id and schema_id not in self.schemas:
            raise ValueError(f"channel {topic}: unknown schema id {schema_id}")
        channel = ChannelRecord(cid, schema_id, topic, message_encoding, dict(metadata or {}))
        self.channels[cid] = channel
        self.channel_counts[cid] = 0
        self.flushed_counts[cid] = 0
        self._write(_record(Op.CHANNEL, _channel_body(channel)))
        return cid

    def add_message(
        self,
        channel_id: int,
        log_time: int,
        data: bytes | bytearray | memoryview,
        publish_time: int | None = None,
        sequence: int = 0,
    ) -> None:
        """Add one message to the open chunk (written out when the chunk is full or old)."""
        if channel_id not in self.channels:
            raise ValueError(f"unknown channel id {channel_id}")
        if not self._chunk:
            self._chunk_start = self._chunk_end = log_time
            self._chunk_opened = time.monotonic()
        self._chunk_indexes.setdefault(channel_id, []).append((log_time, len(self._chunk)))
        self._chunk += _MESSAGE_HEAD.pack(
            Op.MESSAGE,
            22 + len(data),
            channel_id,
            sequence,
            log_time,
            log_time if publish_time is None else publish_time,
        )
        self._chunk += data
        self._chunk_start = min(self._chunk_start, log_time)
        self._chunk_end = max(self._chunk_end, log_time)
        if self.message_count == 0:
            self.start_time = self.end_time = log_time
        self.start_time = min(self.start_time, log_time)
        self.end_time = max(self.end_time, log_time)
        self.message_count += 1
        self.channel_counts[channel_id] += 1
        if len(self._chunk) >= self.chunk_size:
            self.close_chunk()

    def chunk_due(self, now: float | None = None) -> bool:
        """True when the open chunk has been open longer than ``chunk_period_s``."""
        if not self._chunk or self.chunk_period_s <= 0:
            return False
        return (time.monotonic() if now is None else now) - self._chunk_opened >= self.chunk_period_s

    def close_chunk(self) -> bool:
        """Write the open chunk (if any) with its message indexes; returns whether one was written."""
        if not self._chunk:
            return False
        records = self._chunk
        compressed = self._compress(bytes(records)) if self.compression else records
        chunk_offset = self._offset
        head = _CHUNK_HEAD.pack(self._chunk_start, self._chunk_end, len(records), zlib.crc32(records))
        head += _string(self.compression) + struct.pack("<Q", len(compressed))
        self._write(_RECORD_HEAD.pack(Op.CHUNK, len(head) + len(compressed)) + head)
        self._write(compressed)
        chunk_length = self._offset - chunk_offset
        index_offsets = {}
        for cid, entries in self._chunk_indexes.items():
            index_offsets[cid] = self._offset
            pairs = b"".join(struct.pack("<QQ", t, off) for t, off in entries)
            self._write(_record(Op.MESSAGE_INDEX, struct.pack("<HI", cid, len(pairs)) + pairs))
        self._chunks.append(
            _ChunkIndex(
                self._chunk_start,
                self._chunk_end,
                chunk_offset,
                chunk_length,
                index_offsets,
                self._offset - chunk_offset - chunk_length,
                self.compression,
                len(compressed),
                len(records),
            )
        )
        if self.fsync:
            os.fsync(self._file.fileno())
        if not any(self.flushed_counts.values()):
            self.flushed_start = self._chunk_start
        self.flushed_start = min(self.flushed_start, self._chunk_start)
        self.flushed_end = max(self.flushed_end, self._chunk_end)
        for cid, entries in self._chunk_indexes.items():
            self.flushed_counts[cid] += len(entries)
        self._chunk = bytearray()
        self._chunk_indexes = {}
        return True

    def add_metadata(self, name: str, items: dict[str, str]) -> None:
        """Write a metadata record (indexed in the summary)."""
        self.close_chunk()  # keep message time order across chunks simple: metadata sits between chunks
        offset = self._offset
        self._write(_record(Op.METADATA, _string(name) + _string_map(items)))
        self._metadata_indexes.append((offset, self._offset - offset, name))

    # -- end --------------------------------------------------------------------------------------
    def finish(self) -> None:
        """Write the last chunk, the summary and the footer, and close the file."""
        if self.closed:
            return
        self.close_chunk()
        self._write(_record(Op.DATA_END, struct.pack("<I", self._data_crc)))
        summary_start = self._offset
        summary = bytearray()
        groups: list[tuple[Op, int, int]] = []

        def group(op: Op, records: list[bytes]) -> None:
            if not records:
                return
            start = summary_start + len(summary)
            for body in records:
                summary.extend(_record(op, body))
            groups.append((op, start, summary_start + len(summary) - start))

        group(Op.SCHEMA, [_schema_body(s) for s in self.schemas.values()])
        group(Op.CHANNEL, [_channel_body(c) for c in self.channels.values()])
        counts = b"".join(struct.pack("<HQ", cid, n) for cid, n in sorted(self.channel_counts.items()))
        stats = struct.pack(
            "<QHIIIIQQ",
            self.message_count,
            len(self.schemas),
            len(self.channels),
            0,
            len(self._metadata_indexes),
            len(self._chunks),
            self.start_time,
            self.end_time,
        )
        group(Op.STATISTICS, [stats + struct.pack("<I", len(counts)) + counts])
        group(Op.CHUNK_INDEX, [c.body() for c in self._chunks])
        group(
            Op.METADATA_INDEX,
            [struct.pack("<QQ", off, length) + _string(name) for off, length, name in self._metadata_indexes],
        )
        summary_offset_start = summary_start + len(summary)
        for op, start, length in groups:
            summary.extend(_record(Op.SUMMARY_OFFSET, struct.pack("<BQQ", op, start, length)))
        footer_head = struct.pack("<BQQQ", Op.FOOTER, 20, summary_start, summary_offset_start)
        summary_crc = zlib.crc32(footer_head, zlib.crc32(summary))
        self._write(summary)
        self._write(footer_head + struct.pack("<I", summary_crc))
        self._write(MAGIC)
        if self.fsync:
            os.fsync(self._file.fileno())
        self._file.close()
        self.closed = True

    def abort(self) -> None:
        """Close the file as it is (no summary); what was written stays recoverable."""
        if not self.closed:
            self._file.close()
            self.closed = True


# -- scanning ---------------------------------------------------------------------------------------
@dataclass
class ScanReport:
    """What :func:`scan_mcap` found in one file."""

    path: Path
    size: int
    schemas: dict[int, SchemaRecord] = field(default_factory=dict)
    channels: dict[int, ChannelRecord] = field(default_factory=dict)
    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    messages: int = 0
    chunks_ok: int = 0
    chunks_damaged: int = 0
    valid_bytes: int = 0
    complete: bool = False  # a data end record or footer was reached: nothing was cut off
    problems: list[str] = field(default_factory=list)
    lost_time_range: tuple[int, int] | None = None  # message times of a partly written chunk, if readable

    @property
    def trailing_bytes(self) -> int:
        """Bytes after the last whole record (a cut-off record or garbage)."""
        return self.size - self.valid_bytes


def _read_string(buf: bytes | memoryview, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    end = pos + 4 + n
    if end > len(buf):
        raise McapError("string runs past its record")
    return bytes(buf[pos + 4 : end]).decode(), end


def _read_map(buf: bytes | memoryview, pos: int) -> tuple[dict[str, str], int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    end = pos + 4 + n
    if end > len(buf):
        raise McapError("map runs past its record")
    items = {}
    pos += 4
    while pos < end:
        key, pos = _read_string(buf, pos)
        value, pos = _read_string(buf, pos)
        items[key] = value
    return items, end


def _parse_schema(body: bytes | memoryview) -> SchemaRecord:
    (sid,) = struct.unpack_from("<H", body, 0)
    name, pos = _read_string(body, 2)
    encoding, pos = _read_string(body, pos)
    (n,) = struct.unpack_from("<I", body, pos)
    if pos + 4 + n > len(body):
        raise McapError("schema data runs past its record")
    return SchemaRecord(sid, name, encoding, bytes(body[pos + 4 : pos + 4 + n]))


def _parse_channel(body: bytes | memoryview) -> ChannelRecord:
    cid, sid = struct.unpack_from("<HH", body, 0)
    topic, pos = _read_string(body, 4)
    encoding, pos = _read_string(body, pos)
    metadata, _ = _read_map(body, pos)
    return ChannelRecord(cid, sid, topic, encoding, metadata)


MessageSink = Callable[[int, int, int, memoryview], None]


def scan_mcap(path: str | os.PathLike[str], on_message: MessageSink | None = None) -> ScanReport:
    """Read an MCAP file from the start, record by record, without trusting its summary.

    Parameters
    ----------
    path : path-like
        The file.
    on_message : callable, optional
        Called as ``on_message(channel_id, log_time, publish_time, data)`` for every message of every
        intact chunk (CRC checked when the writer stored one) and every message outside chunks, in file
        order.

    Returns
    -------
    ScanReport
        Schemas, channels, counts, and where and why the scan stopped.

    Raises
    ------
    McapError
        If the file is empty or does not start like an MCAP file.
    """
    path = Path(path)
    size = path.stat().st_size
    report = ScanReport(path, size)
    if size == 0:
        raise McapError("the file is empty")
    with open(path, "rb") as f:
        head = f.read(8)
        if head != MAGIC:
            raise McapError(f"not an MCAP file (starts with {head!r}, expected {MAGIC!r})")
        pos = 8
        report.valid_bytes = 8
        while True:
            rec_head = f.read(9)
            if not rec_head:
                report.problems.append("the file ends without a data end record or footer")
                break
            if len(rec_head) < 9:
                report.problems.append(f"a record header at byte {pos} is cut off")
                break
            op, length = _RECORD_HEAD.unpack(rec_head)
            if op == 0:
                report.problems.append(f"invalid record (opcode 0) at byte {pos}: garbage or zero fill")
                break
            if pos + 9 + length > size:
                what = Op(op).name.lower() if op in Op._value2member_map_ else f"opcode {op:#x}"
                report.problems.append(
                    f"a {what} record at byte {pos} needs {length} bytes but the file ends after {size - pos - 9}"
                )
                if op == Op.CHUNK and size - pos - 9 >= 16:
                    start, end = struct.unpack("<QQ", f.read(16))
                    report.lost_time_range = (start, end)
                break
            if op in (Op.DATA_END, Op.FOOTER):
                # The rest is the summary and footer: nothing after this point holds messages.
                report.valid_bytes = size
                report.complete = True
                break
            if op in (Op.SCHEMA, Op.CHANNEL, Op.METADATA, Op.MESSAGE, Op.CHUNK):
                body = f.read(length)
                try:
                    _scan_record(op, memoryview(body), report, on_message, pos)
                except (McapError, struct.error, UnicodeDecodeError) as exc:
                    if op == Op.CHUNK:
                        report.chunks_damaged += 1
                        report.problems.append(f"chunk at byte {pos} skipped: {exc}")
                    else:
                        report.problems.append(f"{Op(op).name.lower()} record at byte {pos} unreadable: {exc}")
            else:
                f.seek(length, os.SEEK_CUR)
            pos += 9 + length
            report.valid_bytes = pos
    return report


def _scan_record(op: int, body: memoryview, report: ScanReport, on_message: MessageSink | None, pos: int) -> None:
    if op == Op.SCHEMA:
        schema = _parse_schema(body)
        report.schemas[schema.id] = schema
    elif op == Op.CHANNEL:
        channel = _parse_channel(body)
        report.channels[channel.id] = channel
    elif op == Op.METADATA:
        name, p = _read_string(body, 0)
        items, _ = _read_map(body, p)
        report.metadata.append((name, items))
    elif op == Op.MESSAGE:
        cid, _seq, log_time, publish_time = struct.unpack_from("<HIQQ", body, 0)
        report.messages += 1
        if on_message is not None:
            on_message(cid, log_time, publish_time, body[22:])
    elif op == Op.CHUNK:
        _start, _end, usize, crc = _CHUNK_HEAD.unpack_from(body, 0)
        compression, p = _read_string(body, _CHUNK_HEAD.size)
        (csize,) = struct.unpack_from("<Q", body, p)
        data = body[p + 8 : p + 8 + csize]
        if len(data) != csize:
            raise McapError("compressed data runs past the chunk record")
        records = memoryview(_decompress(compression, bytes(data) if compression else data, usize))
        if len(records) != usize:
            raise McapError(f"chunk holds {len(records)} bytes, its header says {usize}")
        if crc and zlib.crc32(records) != crc:
            raise McapError("CRC mismatch")
        # Parse the whole chunk before handing out any message, so a damaged chunk yields nothing.
        found: list[tuple[int, int, int, memoryview]] = []
        schemas: list[SchemaRecord] = []
        channels: list[ChannelRecord] = []
        q = 0
        while q < usize:
            if q + 9 > usize:
                raise McapError("a record inside the chunk is cut off")
            inner_op, length = _RECORD_HEAD.unpack_from(records, q)
            inner = records[q + 9 : q + 9 + length]
            if len(inner) != length:
                raise McapError("a record inside the chunk runs past it")
            if inner_op == Op.MESSAGE:
                cid, _seq, log_time, publish_time = struct.unpack_from("<HIQQ", inner, 0)
                found.append((cid, log_time, publish_time, inner[22:]))
            elif inner_op == Op.SCHEMA:
                schemas.append(_parse_schema(inner))
            elif inner_op == Op.CHANNEL:
                channels.append(_parse_channel(inner))
            q += 9 + length
        for schema in schemas:
            report.schemas[schema.id] = schema
        for channel in channels:
            report.channels[channel.id] = channel
        report.chunks_ok += 1
        report.messages += len(found)
        if on_message is not None:
            for item in found:
                on_message(*item)
