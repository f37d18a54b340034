"""MCAP records, both ways: opcodes, the schema and channel records, and their byte encoding and parsing.

The codec under :mod:`bhr_learning.bags.mcap_writer` (which writes files chunk by chunk) and
:mod:`bhr_learning.bags.mcap_scan` (which reads them back record by record), following the MCAP
specification (https://mcap.dev/spec): little-endian integers, strings and maps prefixed by their byte length,
every record an opcode and a content length followed by its body. See docs/design.md, "Experience on disk".
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum

__all__ = [
    "CHUNK_HEAD",
    "MAGIC",
    "MAX_CHUNK_BYTES",
    "MESSAGE_HEAD",
    "RECORD_HEAD",
    "ChannelRecord",
    "McapError",
    "Op",
    "SchemaRecord",
    "channel_body",
    "compressor",
    "decompress",
    "encode_map",
    "encode_string",
    "parse_channel",
    "parse_schema",
    "read_map",
    "read_string",
    "record",
    "schema_body",
]

MAGIC = b"\x89MCAP0\r\n"
RECORD_HEAD = struct.Struct("<BQ")  # opcode, content length
MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, length, channel id, sequence, log time, publish time
CHUNK_HEAD = struct.Struct("<QQQI")  # message start/end time, uncompressed size, uncompressed CRC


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
def encode_string(text: str) -> bytes:
    """``text`` as an MCAP string: its UTF-8 byte length (uint32) and the bytes."""
    raw = text.encode()
    return struct.pack("<I", len(raw)) + raw


def encode_map(items: dict[str, str]) -> bytes:
    """A string-to-string map: its byte length (uint32), then key and value strings in order."""
    body = b"".join(encode_string(k) + encode_string(v) for k, v in items.items())
    return struct.pack("<I", len(body)) + body


def record(op: Op, body: bytes) -> bytes:
    """A whole record: opcode, content length (uint64) and ``body``."""
    return RECORD_HEAD.pack(op, len(body)) + body


def schema_body(schema: SchemaRecord) -> bytes:
    """The body of a schema record (id, name, encoding, data)."""
    return (
        struct.pack("<H", schema.id)
        + encode_string(schema.name)
        + encode_string(schema.encoding)
        + struct.pack("<I", len(schema.data))
        + schema.data
    )


def channel_body(channel: ChannelRecord) -> bytes:
    """The body of a channel record (id, schema id, topic, message encoding, metadata)."""
    return (
        struct.pack("<HH", channel.id, channel.schema_id)
        + encode_string(channel.topic)
        + encode_string(channel.message_encoding)
        + encode_map(channel.metadata)
    )


def compressor(name: str) -> Callable[[bytes], bytes]:
    """The chunk compression function for ``name`` (``""``, ``"zstd"`` or ``"lz4"``).

    Raises
    ------
    ValueError
        For any other name, listing the valid ones.
    """
    if name == "":
        return bytes
    if name == "zstd":
        from backports import zstd

        return zstd.compress
    if name == "lz4":
        import lz4.frame

        return lz4.frame.compress
    raise ValueError(f"unknown MCAP chunk compression {name!r}; expected one of '', 'zstd', 'lz4'")


#: The largest chunk this reader unpacks (uncompressed bytes). rosbag2 closes a chunk at 768 KiB by default, so a
#: chunk is that or one large message; a chunk stating more than 2 GiB is damaged (or hostile), not a recording.
MAX_CHUNK_BYTES = 1 << 31
#: Decompressed bytes taken per step, so a chunk whose data unpacks to more than it states stops at once.
_DECOMPRESS_STEP = 1 << 20


def decompress(name: str, data: bytes, size: int) -> bytes:
    """Chunk records compressed by ``name`` back to bytes (``size``: the uncompressed size the chunk states).

    Decompressed a step at a time and stopped as soon as the output passes ``size``, so memory stays within what
    the chunk states (itself at most :data:`MAX_CHUNK_BYTES`) whatever the compressed bytes hold.

    Raises
    ------
    McapError
        For a compression this reader does not support, a stated size above :data:`MAX_CHUNK_BYTES`, or
        compressed bytes that do not decompress to ``size`` bytes (a damaged chunk: its CRC covers the
        uncompressed records, so damage shows here first).
    """
    if size > MAX_CHUNK_BYTES:
        raise McapError(f"the chunk states {size} bytes uncompressed, more than the {MAX_CHUNK_BYTES} a chunk may hold")
    if name == "":
        return data
    if name == "zstd":
        from backports import zstd

        new, failure = zstd.ZstdDecompressor, zstd.ZstdError
    elif name == "lz4":
        import lz4.frame

        new, failure = lz4.frame.LZ4FrameDecompressor, RuntimeError
    else:
        raise McapError(f"unsupported chunk compression {name!r}")
    parts: list[bytes] = []
    total = 0
    try:
        # One frame after another (a writer may end a frame and start the next), a step of output at a time.
        while data:
            decompressor = new()
            out = decompressor.decompress(data, max_length=_DECOMPRESS_STEP)
            while True:
                parts.append(out)
                total += len(out)
                if total > size:
                    raise McapError(f"{name} data decompresses to more than the {size} bytes the chunk says")
                if decompressor.eof or decompressor.needs_input:
                    break
                out = decompressor.decompress(b"", max_length=_DECOMPRESS_STEP)
            if not decompressor.eof:
                break  # the frame is cut off: what came out is short, said below
            data = decompressor.unused_data
    except (failure, ValueError, EOFError) as exc:
        raise McapError(f"{name} data does not decompress ({exc})") from None
    out = b"".join(parts)
    if len(out) != size:
        raise McapError(f"{name} data decompresses to {len(out)} bytes, the chunk says {size}")
    return out


# -- decoding ---------------------------------------------------------------------------------------
def read_string(buf: bytes | memoryview, pos: int) -> tuple[str, int]:
    """The string at ``pos`` in ``buf`` and the position after it.

    Raises
    ------
    McapError
        If the string runs past the end of ``buf`` (its record).
    """
    (n,) = struct.unpack_from("<I", buf, pos)
    end = pos + 4 + n
    if end > len(buf):
        raise McapError("string runs past its record")
    return bytes(buf[pos + 4 : end]).decode(), end


def read_map(buf: bytes | memoryview, pos: int) -> tuple[dict[str, str], int]:
    """The string map at ``pos`` in ``buf`` and the position after it (McapError if it runs past ``buf``)."""
    (n,) = struct.unpack_from("<I", buf, pos)
    end = pos + 4 + n
    if end > len(buf):
        raise McapError("map runs past its record")
    items = {}
    pos += 4
    while pos < end:
        key, pos = read_string(buf, pos)
        value, pos = read_string(buf, pos)
        items[key] = value
    return items, end


def parse_schema(body: bytes | memoryview) -> SchemaRecord:
    """A schema record from its body (McapError or struct.error when malformed)."""
    (sid,) = struct.unpack_from("<H", body, 0)
    name, pos = read_string(body, 2)
    encoding, pos = read_string(body, pos)
    (n,) = struct.unpack_from("<I", body, pos)
    if pos + 4 + n > len(body):
        raise McapError("schema data runs past its record")
    return SchemaRecord(sid, name, encoding, bytes(body[pos + 4 : pos + 4 + n]))


def parse_channel(body: bytes | memoryview) -> ChannelRecord:
    """A channel record from its body (McapError or struct.error when malformed)."""
    cid, sid = struct.unpack_from("<HH", body, 0)
    topic, pos = read_string(body, 4)
    encoding, pos = read_string(body, pos)
    metadata, _ = read_map(body, pos)
    return ChannelRecord(cid, sid, topic, encoding, metadata)
