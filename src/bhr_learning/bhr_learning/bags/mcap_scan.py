"""MCAP files scanned from the start, record by record, without trusting a summary a crash never wrote.

:func:`scan_mcap` returns every message of every chunk whose CRC checks and reports where and why it
stopped; :mod:`bhr_learning.bags.recover` uses it to rebuild bags cut off by SIGKILL or a power loss
(docs/design.md, "Experience on disk").
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from bhr_learning.bags.mcap_records import (
    CHUNK_HEAD,
    MAGIC,
    RECORD_HEAD,
    ChannelRecord,
    McapError,
    Op,
    SchemaRecord,
    decompress,
    parse_channel,
    parse_schema,
    read_map,
    read_string,
)

__all__ = ["MessageSink", "ScanReport", "scan_mcap"]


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
    data_end_at: int | None = None  # byte offset of the data end record, when the scan reached one
    problems: list[str] = field(default_factory=list)
    lost_time_range: tuple[int, int] | None = None  # message times of a partly written chunk, if readable

    @property
    def trailing_bytes(self) -> int:
        """Bytes after the last whole record (a cut-off record or garbage)."""
        return self.size - self.valid_bytes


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
            op, length = RECORD_HEAD.unpack(rec_head)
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
                if op == Op.DATA_END:
                    report.data_end_at = pos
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
        schema = parse_schema(body)
        report.schemas[schema.id] = schema
    elif op == Op.CHANNEL:
        channel = parse_channel(body)
        report.channels[channel.id] = channel
    elif op == Op.METADATA:
        name, p = read_string(body, 0)
        items, _ = read_map(body, p)
        report.metadata.append((name, items))
    elif op == Op.MESSAGE:
        cid, _seq, log_time, publish_time = struct.unpack_from("<HIQQ", body, 0)
        report.messages += 1
        if on_message is not None:
            on_message(cid, log_time, publish_time, body[22:])
    elif op == Op.CHUNK:
        _start, _end, usize, crc = CHUNK_HEAD.unpack_from(body, 0)
        compression, p = read_string(body, CHUNK_HEAD.size)
        (csize,) = struct.unpack_from("<Q", body, p)
        data = body[p + 8 : p + 8 + csize]
        if len(data) != csize:
            raise McapError("compressed data runs past the chunk record")
        records = memoryview(decompress(compression, bytes(data) if compression else data, usize))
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
            inner_op, length = RECORD_HEAD.unpack_from(records, q)
            inner = records[q + 9 : q + 9 + length]
            if len(inner) != length:
                raise McapError("a record inside the chunk runs past it")
            if inner_op == Op.MESSAGE:
                cid, _seq, log_time, publish_time = struct.unpack_from("<HIQQ", inner, 0)
                found.append((cid, log_time, publish_time, inner[22:]))
            elif inner_op == Op.SCHEMA:
                schemas.append(parse_schema(inner))
            elif inner_op == Op.CHANNEL:
                channels.append(parse_channel(inner))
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


#: Footer record: opcode, length 20, summary_start, summary_offset_start, summary_crc; then the closing magic.
_FOOTER = struct.Struct("<BQQQI")


def check_end(path: str | os.PathLike[str], report: ScanReport) -> list[str]:
    """What is wrong with the part of a completely scanned file that holds no messages (empty: nothing).

    The scan reads the data section and trusts nothing after it; a reader trusts exactly that part, so it is
    checked here in full: the data end record's CRC of the data section, the footer's layout, where it says
    the summary starts, the summary's records (each one's length within the summary) and the footer's CRC of
    the summary. A CRC stored as 0 means "not computed" (the MCAP specification) and is not checked.
    """
    path = Path(path)
    size = path.stat().st_size
    problems: list[str] = []
    tail = 9 + 20 + len(MAGIC)
    with open(path, "rb") as f:
        if size < len(MAGIC) + tail:
            return ["the file is too short to hold a footer"]
        f.seek(size - tail)
        end = f.read(tail)
        if end[-len(MAGIC) :] != MAGIC:
            return ["the file does not end with the MCAP magic: the footer is missing or damaged"]
        op, length, summary_start, offset_start, summary_crc = _FOOTER.unpack(end[: _FOOTER.size])
        if op != Op.FOOTER or length != 20:
            return [f"the footer record is damaged (opcode {op:#x}, length {length})"]
        footer_at = size - tail
        if report.data_end_at is not None:
            f.seek(report.data_end_at)
            head = f.read(9 + 4)
            d_op, d_len = RECORD_HEAD.unpack(head[:9])
            if d_op != Op.DATA_END or d_len != 4:
                problems.append(f"the data end record at byte {report.data_end_at} is damaged")
            else:
                (data_crc,) = struct.unpack("<I", head[9:])
                if data_crc and _crc_of(f, 0, report.data_end_at) != data_crc:
                    problems.append("the data section's CRC does not match its bytes")
            after_data = report.data_end_at + 9 + 4
        else:
            after_data = footer_at
        if summary_start == 0:
            if offset_start:
                problems.append("the footer says there is no summary but gives summary offsets")
            return problems
        if not after_data <= summary_start <= footer_at or not summary_start <= offset_start <= footer_at:
            problems.append(f"the footer points outside the file's summary (summary_start {summary_start})")
            return problems
        f.seek(summary_start)
        summary = f.read(footer_at - summary_start)
        pos = 0
        while pos < len(summary):
            if pos + 9 > len(summary):
                problems.append(f"the summary's record at byte {summary_start + pos} is cut off")
                break
            r_op, r_len = RECORD_HEAD.unpack_from(summary, pos)
            if r_op == 0 or pos + 9 + r_len > len(summary):
                problems.append(f"the summary's record at byte {summary_start + pos} is damaged")
                break
            pos += 9 + r_len
        if summary_crc and zlib.crc32(end[: _FOOTER.size - 4], zlib.crc32(summary)) != summary_crc:
            problems.append("the summary's CRC does not match its bytes")
    return problems


def _crc_of(f, start: int, stop: int, block: int = 1 << 20) -> int:
    """CRC32 of the bytes [start, stop) of the open file ``f``."""
    f.seek(start)
    crc, left = 0, stop - start
    while left > 0:
        chunk = f.read(min(block, left))
        if not chunk:
            break
        crc = zlib.crc32(chunk, crc)
        left -= len(chunk)
    return crc
