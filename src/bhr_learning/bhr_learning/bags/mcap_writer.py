"""MCAP files written so that a crash loses at most the last chunk.

The storage layer under :mod:`bhr_learning.bags.writer` (which adds the rosbag2 directory, metadata.yaml and
the ROS types), written from the MCAP specification (https://mcap.dev/spec):

- schema and channel records go into the data section, outside chunks, as soon as a topic is added;
- messages collect in a chunk written (unbuffered, optionally ``fsync``'ed) at ``chunk_size`` bytes or after
  ``chunk_period_s``, with its CRC-32 and message indexes: on disk are whole chunks plus at most one partial;
- :meth:`McapWriter.finish` writes the summary, summary offsets and a footer with the summary CRC; the data
  section CRC is kept too.

:func:`bhr_learning.bags.mcap_scan.scan_mcap` reads such a file back after a crash.
See docs/design.md, "Experience on disk".
"""

from __future__ import annotations

import os
import struct
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

from bhr_learning.bags.mcap_records import (
    CHUNK_HEAD,
    MAGIC,
    MESSAGE_HEAD,
    RECORD_HEAD,
    ChannelRecord,
    Op,
    SchemaRecord,
    channel_body,
    compressor,
    encode_map,
    encode_string,
    record,
    schema_body,
)

__all__ = ["McapWriter"]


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
            + encode_string(self.compression)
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
        self._compress = compressor(compression)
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
        self._write(record(Op.HEADER, encode_string(profile) + encode_string(library)))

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
        self._write(record(Op.SCHEMA, schema_body(schema)))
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
        if cid in self.channels or not 0 <= cid < 1 << 16:  # 0 is a valid channel id (only schema id 0 is reserved)
            raise ValueError(f"channel id {cid} already used or out of range")
        if schema_id and schema_id not in self.schemas:
            raise ValueError(f"channel {topic}: unknown schema id {schema_id}")
        channel = ChannelRecord(cid, schema_id, topic, message_encoding, dict(metadata or {}))
        self.channels[cid] = channel
        self.channel_counts[cid] = 0
        self.flushed_counts[cid] = 0
        self._write(record(Op.CHANNEL, channel_body(channel)))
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
        self._chunk += MESSAGE_HEAD.pack(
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
        head = CHUNK_HEAD.pack(self._chunk_start, self._chunk_end, len(records), zlib.crc32(records))
        head += encode_string(self.compression) + struct.pack("<Q", len(compressed))
        self._write(RECORD_HEAD.pack(Op.CHUNK, len(head) + len(compressed)) + head)
        self._write(compressed)
        chunk_length = self._offset - chunk_offset
        index_offsets = {}
        for cid, entries in self._chunk_indexes.items():
            index_offsets[cid] = self._offset
            pairs = b"".join(struct.pack("<QQ", t, off) for t, off in entries)
            self._write(record(Op.MESSAGE_INDEX, struct.pack("<HI", cid, len(pairs)) + pairs))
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
        self._write(record(Op.METADATA, encode_string(name) + encode_map(items)))
        self._metadata_indexes.append((offset, self._offset - offset, name))

    # -- end --------------------------------------------------------------------------------------
    def finish(self) -> None:
        """Write the last chunk, the summary and the footer, and close the file."""
        if self.closed:
            return
        self.close_chunk()
        self._write(record(Op.DATA_END, struct.pack("<I", self._data_crc)))
        summary_start = self._offset
        summary = bytearray()
        groups: list[tuple[Op, int, int]] = []

        def group(op: Op, records: list[bytes]) -> None:
            if not records:
                return
            start = summary_start + len(summary)
            for body in records:
                summary.extend(record(op, body))
            groups.append((op, start, summary_start + len(summary) - start))

        group(Op.SCHEMA, [schema_body(s) for s in self.schemas.values()])
        group(Op.CHANNEL, [channel_body(c) for c in self.channels.values()])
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
            [struct.pack("<QQ", off, length) + encode_string(name) for off, length, name in self._metadata_indexes],
        )
        summary_offset_start = summary_start + len(summary)
        for op, start, length in groups:
            summary.extend(record(Op.SUMMARY_OFFSET, struct.pack("<BQQ", op, start, length)))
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
