"""``bhr bag recover``: a bag cut off by SIGKILL or a power loss, rebuilt from the intact chunks of its files.

Each file is scanned from the start (:func:`~bhr_learning.bags.mcap_scan.scan_mcap`), every intact chunk
(CRC checked) is kept, the file is rewritten with a summary, an index and a fresh ``rosbag2`` metadata record
(the original is kept beside it as ``<file>.damaged``), and ``metadata.yaml`` is rebuilt from what was
recovered. Custom data (the recorder's drop counts) and offered QoS come from the old ``metadata.yaml``, or,
when it is missing or damaged, from the last readable ``rosbag2`` record in the files
(:mod:`~bhr_learning.bags.bag_record`). What a crash loses is at
most the chunk that was still in memory, plus a chunk that was being written at that instant.
See docs/design.md, "Experience on disk".
"""

from __future__ import annotations

import collections
import contextlib
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from bhr_learning.bags.bag_record import RECORD_NAME, BagRecord, BagRecordError, parse_record, record_items
from bhr_learning.bags.common import BagError, TopicSpec, parse_qos, topic_spec
from bhr_learning.bags.mcap_records import McapError, SchemaRecord
from bhr_learning.bags.mcap_scan import ScanReport, check_end, scan_mcap
from bhr_learning.bags.mcap_writer import McapWriter
from bhr_learning.bags.writer import FileStats, bag_metadata, metadata_yaml

__all__ = ["FileRecovery", "RecoveryReport", "recover_bag"]


@dataclass
class FileRecovery:
    """Recovery of one ``.mcap`` file."""

    path: Path
    messages: int
    per_topic: dict[str, int]
    chunks_ok: int
    chunks_damaged: int
    trailing_bytes: int
    rewritten: bool
    backup: Path | None
    problems: list[str]
    lost_time_range: tuple[int, int] | None
    end_ns: int
    #: Damage outside the messages (the data section's CRC, the summary, the footer), repaired by the rewrite.
    damaged_end: list[str] = field(default_factory=list)


@dataclass
class RecoveryReport:
    """What :func:`recover_bag` found and did."""

    path: Path
    files: list[FileRecovery] = field(default_factory=list)
    metadata_written: bool = False
    listed_before: int | None = None  # messages the old metadata.yaml counted (written while recording)
    metadata_from: str = ""  # where custom data and QoS came from: metadata.yaml, a file's rosbag2 record, or none
    warnings: list[str] = field(default_factory=list)

    @property
    def messages(self) -> int:
        return sum(f.messages for f in self.files)

    @property
    def per_topic(self) -> dict[str, int]:
        total: collections.Counter[str] = collections.Counter()
        for f in self.files:
            total.update(f.per_topic)
        return dict(total)

    def format(self) -> str:
        lines = [f"Recovered {self.messages} messages from {self.path}"]
        for f in self.files:
            state = "rewritten with a new index" if f.rewritten else "intact, left as it was"
            lines.append(f"  {f.path.name}: {f.messages} messages in {f.chunks_ok} intact chunks; {state}")
            if f.backup is not None:
                lines.append(f"    the original is kept as {f.backup.name}")
            if f.end_ns:
                lines.append(f"    last recovered message at {f.end_ns} ns")
            for problem in f.problems:
                lines.append(f"    lost: {problem}")
            for problem in f.damaged_end:
                lines.append(f"    damaged, rebuilt: {problem}")
            if f.chunks_damaged:
                lines.append(f"    lost: {f.chunks_damaged} damaged chunk(s) (CRC or structure)")
            if f.trailing_bytes:
                lines.append(f"    lost: {f.trailing_bytes} bytes after the last whole record")
            if f.lost_time_range is not None:
                a, b = f.lost_time_range
                lines.append(f"    lost: the partly written chunk held messages from {a} to {b} ns")
        for topic, n in sorted(self.per_topic.items()):
            lines.append(f"  {topic}: {n}")
        if self.listed_before is not None:
            lines.append(f"  (metadata.yaml written during recording listed {self.listed_before} messages on disk)")
        if self.metadata_from:
            lines.append(f"  custom data and QoS kept from {self.metadata_from}")
        for warning in self.warnings:
            lines.append(f"  warning: {warning}")
        lines.append(
            "  Messages still in the recorder's memory (its open chunk) when it died were never on disk "
            "and cannot be recovered."
        )
        if self.metadata_written:
            lines.append(f"  wrote {self.path / 'metadata.yaml'}")
        return "\n".join(lines)


def _split_index(name: str) -> tuple[int, str]:
    match = re.search(r"_(\d+)\.mcap$", name)
    return (int(match.group(1)) if match else -1, name)


@dataclass
class _Found:
    """What one scanned file holds: its channels and schemas, messages per channel, time range."""

    scan: ScanReport
    counts: collections.Counter[int]
    stats: FileStats
    intact: bool
    result: FileRecovery

    @property
    def per_topic(self) -> dict[str, int]:
        return self.result.per_topic


def _scan_file(path: Path) -> _Found:
    """Scan one file from the start: what it holds and whether it is intact."""
    counts: collections.Counter[int] = collections.Counter()
    times = [2**63, 0]

    def count(cid: int, log_time: int, _pub: int, _data: memoryview) -> None:
        counts[cid] += 1
        times[0] = min(times[0], log_time)
        times[1] = max(times[1], log_time)

    try:
        scan = scan_mcap(path, count)
    except McapError as exc:
        raise BagError(f"{path}: {exc}") from None
    except OSError as exc:
        raise BagError(f"{path}: cannot read: {exc}") from None
    end_problems = check_end(path, scan) if scan.complete else []
    intact = scan.complete and not scan.problems and not scan.chunks_damaged and not end_problems
    per_topic = {scan.channels[c].topic: n for c, n in counts.items() if c in scan.channels}
    orphans = sum(n for c, n in counts.items() if c not in scan.channels)
    problems = list(scan.problems)
    if orphans:
        problems.append(f"{orphans} messages on channels without a channel record")
    result = FileRecovery(
        path,
        sum(counts.values()) - orphans,
        per_topic,
        scan.chunks_ok,
        scan.chunks_damaged,
        scan.trailing_bytes,
        not intact,
        None,
        problems,
        scan.lost_time_range,
        times[1] if counts else 0,
        end_problems,
    )
    stats = FileStats(path.name, times[0] if counts else 0, times[1] if counts else 0, result.messages)
    return _Found(scan, counts, stats, intact, result)


def _rewrite_file(found: _Found, record: dict[str, str]) -> None:
    """Rewrite a damaged file from its intact chunks, with a summary, an index and a fresh ``rosbag2`` record."""
    path, scan = found.result.path, found.scan
    tmp = path.with_name(path.name + ".recovering")
    tmp.unlink(missing_ok=True)
    out = McapWriter(tmp, library="bhr_learning recover", chunk_size=4 << 20, chunk_period_s=0)
    for sid, schema in sorted(scan.schemas.items()):
        out.add_schema(schema.name, schema.encoding, schema.data, schema_id=sid)
    for cid, ch in sorted(scan.channels.items()):
        schema_id = ch.schema_id if ch.schema_id in scan.schemas else 0
        out.add_channel(ch.topic, schema_id, ch.message_encoding, ch.metadata, channel_id=cid)

    def copy(cid: int, log_time: int, pub: int, data: memoryview) -> None:
        if cid in out.channels:
            out.add_message(cid, log_time, data, publish_time=pub)

    scan_mcap(path, copy)
    for name, items in scan.metadata:
        if name != RECORD_NAME:  # the old rosbag2 records described the bag before the crash
            out.add_metadata(name, items)
    out.add_metadata(RECORD_NAME, record)
    out.finish()
    backup = path.with_name(path.name + ".damaged")
    path.replace(backup)
    tmp.replace(path)
    found.result.backup = backup


def _last_record(found: list[_Found], warnings: list[str]) -> tuple[BagRecord | None, str]:
    """The last readable ``rosbag2`` record in file order (a malformed one is a warning), and its file's name."""
    last: tuple[BagRecord | None, str] = (None, "")
    for f in found:
        for name, items in f.scan.metadata:
            if name != RECORD_NAME:
                continue
            try:
                record = parse_record(items, str(f.result.path))
            except BagRecordError as exc:
                warnings.append(f"{exc}; not used")
                continue
            if record.info:  # a record with the distro alone (rosbag2 before 0.25) holds nothing to keep
                last = (record, f.result.path.name)
    return last


#: Schema encodings of ROS 2 bags (rosbag2 writes ros2msg, or ros2idl for IDL-only types).
_SCHEMA_ENCODINGS = ("ros2msg", "ros2idl")
_TYPE_NAME = re.compile(r"[A-Za-z]\w*/(?:msg|srv|action)/[A-Za-z]\w*")


def _schema_problem(schema: SchemaRecord) -> str | None:
    """What is wrong with a schema record a scan read without error (its bytes carry no CRC), or None."""
    if schema.encoding not in _SCHEMA_ENCODINGS:
        return f"unknown encoding {schema.encoding!r}"
    if not _TYPE_NAME.fullmatch(schema.name):
        return f"type name {schema.name!r} is not package/msg/Name"
    try:
        schema.data.decode("utf-8")
    except UnicodeDecodeError:
        return "its definition is not UTF-8 text"
    return None


def _repair_schemas(f: _Found, listed: dict[str, dict[str, Any]]) -> None:
    """Replace each damaged schema of ``f`` by the type store's definition of the type the bag metadata names
    for its topics; a schema whose type is unknown is dropped with its channels and their messages (said)."""
    scan, result = f.scan, f.result
    for sid, schema in sorted(scan.schemas.items()):
        problem = _schema_problem(schema)
        if problem is None:
            continue
        users = [ch for ch in scan.channels.values() if ch.schema_id == sid]
        types = sorted({str(listed.get(ch.topic, {}).get("type", "")) for ch in users} - {""})
        spec = None
        if len(types) == 1:
            with contextlib.suppress(BagError):
                spec = topic_spec(users[0].topic, types[0])
        f.intact, result.rewritten = False, True
        if spec is not None and spec.defined:
            scan.schemas[sid] = SchemaRecord(sid, spec.msgtype, "ros2msg", spec.msgdef.encode())
            result.damaged_end.append(f"schema {sid} ({problem}); its definition is the type store's {spec.msgtype}")
            continue
        del scan.schemas[sid]
        for ch in users:
            lost = f.counts.pop(ch.id, 0)
            del scan.channels[ch.id]
            result.messages -= lost
            result.per_topic.pop(ch.topic, None)
            result.problems.append(
                f"{lost} messages on {ch.topic}: its schema record is damaged ({problem}) and the bag metadata "
                "does not name its type"
            )
        f.stats = FileStats(f.stats.path, f.stats.start, f.stats.end, result.messages)


def _topics(found: list[_Found], listed: dict[str, dict[str, Any]], warnings: list[str]) -> list[TopicSpec]:
    """The topics of the scanned files; QoS and type hash fall back to ``listed`` (the bag metadata's topics)."""
    topics: dict[str, TopicSpec] = {}
    for f in found:
        for ch in f.scan.channels.values():
            if ch.topic in topics:
                continue
            schema = f.scan.schemas.get(ch.schema_id)
            known = listed.get(ch.topic, {})
            qos_text = ch.metadata.get("offered_qos_profiles") or known.get("offered_qos_profiles") or ""
            try:
                qos = parse_qos(qos_text)
            except Exception as exc:  # a QoS text rosbags cannot parse: keep the topic, say so
                warnings.append(f"{ch.topic}: offered QoS unreadable ({exc}); written without QoS")
                qos = ()
            topics[ch.topic] = TopicSpec(
                ch.topic,
                schema.name if schema is not None else str(known.get("type", "")),
                qos,
                schema.data.decode(errors="replace") if schema is not None else "",
                ch.metadata.get("topic_type_hash") or str(known.get("type_description_hash") or ""),
            )
    return list(topics.values())


def _rebuild(found: list[_Found], specs: list[TopicSpec], custom: dict[str, str]) -> None:
    """Rewrite every damaged file; each gets the record of the bag as it stood when that file closes (as rosbag2)."""
    totals: collections.Counter[str] = collections.Counter()
    for i, f in enumerate(found):
        totals.update(f.per_topic)
        if f.intact:
            continue
        info = bag_metadata(specs, [totals[t.name] for t in specs], [g.stats for g in found[: i + 1]], custom)
        _rewrite_file(f, record_items(info))


def recover_bag(path: str | os.PathLike[str]) -> RecoveryReport:
    """Rebuild a cut-off bag from the intact chunks of its files.

    Parameters
    ----------
    path : path-like
        A bag directory (with or without metadata.yaml) or a bare ``.mcap`` file.

    Returns
    -------
    RecoveryReport
        Messages recovered per file and topic, and what was lost (``format()`` for a printout).
    """
    path = Path(path)
    if not path.exists():
        raise BagError(f"{path}: no such file or directory")
    report = RecoveryReport(path)
    meta_path = path / "metadata.yaml"
    meta: dict[str, Any] | None = None
    if path.is_dir() and meta_path.exists():
        try:
            meta = yaml.safe_load(meta_path.read_text())["rosbag2_bagfile_information"]
            if not isinstance(meta, dict):
                raise TypeError("rosbag2_bagfile_information is not a mapping")
            report.listed_before = int(meta.get("message_count", 0))
        except Exception as exc:  # any damage: fall back to the files' rosbag2 records
            report.warnings.append(f"{meta_path} is unreadable ({type(exc).__name__}: {exc}); not used")
            meta = None
    if path.is_file():
        names, folder = [path.name], path.parent
    else:
        listed = [Path(str(n)).name for n in (meta or {}).get("relative_file_paths") or []]
        names = sorted({*listed, *(p.name for p in path.glob("*.mcap"))}, key=_split_index)
        names = [n for n in names if (path / n).exists()]
        folder = path
    if not names:
        raise BagError(f"{path}: nothing to recover (no .mcap file in the directory)")
    found = [_scan_file(folder / name) for name in names]
    report.files = [f.result for f in found]
    if meta is not None:
        report.metadata_from = "metadata.yaml"
    else:
        record, where = _last_record(found, report.warnings)
        if record is not None:
            meta = record.info
            report.metadata_from = f"the rosbag2 record in {where}"
    meta = meta or {}
    custom = {str(k): str(v) for k, v in (meta.get("custom_data") or {}).items()}
    listed_topics = {
        t["topic_metadata"]["name"]: t["topic_metadata"]
        for t in meta.get("topics_with_message_count") or []
        if isinstance(t, dict) and isinstance(t.get("topic_metadata"), dict) and "name" in t["topic_metadata"]
    }
    for f in found:
        _repair_schemas(f, listed_topics)
    custom["bhr.recovered"] = f"{report.messages} messages recovered by bhr bag recover"
    specs = _topics(found, listed_topics, report.warnings)
    _rebuild(found, specs, custom)
    if path.is_file():
        return report
    totals: collections.Counter[str] = collections.Counter()
    for f in found:
        totals.update(f.per_topic)
    text = metadata_yaml(specs, [totals[t.name] for t in specs], [f.stats for f in found], custom)
    if meta_path.exists():
        meta_path.replace(path / "metadata.yaml.before-recover")
    meta_path.write_text(text)
    report.metadata_written = True
    return report
