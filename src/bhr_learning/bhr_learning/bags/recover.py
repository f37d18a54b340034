"""``bhr bag recover``: a bag cut off by SIGKILL or a power loss, rebuilt from the intact chunks of its files.

Each file is scanned from the start (:func:`~bhr_learning.bags.mcap_scan.scan_mcap`), every intact chunk
(CRC checked) is kept, the file is rewritten with a summary and index (the original is kept beside it as
``<file>.damaged``), and ``metadata.yaml`` is rebuilt from what was recovered. What a crash loses is at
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

from bhr_learning.bags.common import BagError, TopicSpec, parse_qos
from bhr_learning.bags.mcap_records import MAGIC, McapError
from bhr_learning.bags.mcap_scan import scan_mcap
from bhr_learning.bags.mcap_writer import McapWriter
from bhr_learning.bags.writer import FileStats, metadata_yaml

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


@dataclass
class RecoveryReport:
    """What :func:`recover_bag` found and did."""

    path: Path
    files: list[FileRecovery] = field(default_factory=list)
    metadata_written: bool = False
    listed_before: int | None = None  # messages the old metadata.yaml counted (written while recording)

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

    channels: dict[int, Any]
    schemas: dict[int, Any]
    counts: collections.Counter[int]
    stats: FileStats


def _recover_file(path: Path) -> tuple[FileRecovery, _Found]:
    """Scan one file and, unless it is intact, rewrite it from its intact chunks."""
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
    intact = scan.complete and not scan.problems and not scan.chunks_damaged and _has_footer(path)
    backup = None
    if not intact:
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
            out.add_metadata(name, items)
        out.finish()
        backup = path.with_name(path.name + ".damaged")
        path.replace(backup)
        tmp.replace(path)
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
        backup,
        problems,
        scan.lost_time_range,
        times[1] if counts else 0,
    )
    stats = FileStats(path.name, times[0] if counts else 0, times[1] if counts else 0, result.messages)
    return result, _Found(scan.channels, scan.schemas, counts, stats)


def _has_footer(path: Path) -> bool:
    with open(path, "rb") as f:
        f.seek(-8, os.SEEK_END)
        return f.read(8) == MAGIC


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
    if path.is_file():
        result, _ = _recover_file(path)
        report.files.append(result)
        return report
    old_custom: dict[str, str] = {}
    listed: list[str] = []
    meta_path = path / "metadata.yaml"
    if meta_path.exists():
        with contextlib.suppress(Exception):
            info = yaml.safe_load(meta_path.read_text())["rosbag2_bagfile_information"]
            listed = [Path(n).name for n in info.get("relative_file_paths") or []]
            old_custom = dict(info.get("custom_data") or {})
            report.listed_before = int(info.get("message_count", 0))
    names = sorted({*listed, *(p.name for p in path.glob("*.mcap"))}, key=_split_index)
    names = [n for n in names if (path / n).exists()]
    if not names:
        raise BagError(f"{path}: nothing to recover (no .mcap file in the directory)")
    topics: dict[str, TopicSpec] = {}
    counts: collections.Counter[str] = collections.Counter()
    files: list[FileStats] = []
    for name in names:
        result, found = _recover_file(path / name)
        report.files.append(result)
        for cid, ch in found.channels.items():
            schema = found.schemas.get(ch.schema_id)
            msgtype = schema.name if schema is not None else ""
            if ch.topic not in topics:
                qos = parse_qos(ch.metadata.get("offered_qos_profiles", ""))
                msgdef = schema.data.decode(errors="replace") if schema is not None else ""
                topics[ch.topic] = TopicSpec(ch.topic, msgtype, qos, msgdef, ch.metadata.get("topic_type_hash", ""))
            counts[ch.topic] += found.counts.get(cid, 0)
        files.append(found.stats)
    specs = list(topics.values())
    old_custom["bhr.recovered"] = f"{report.messages} messages recovered by bhr bag recover"
    text = metadata_yaml(specs, [counts[t.name] for t in specs], files, old_custom)
    if meta_path.exists():
        meta_path.replace(path / "metadata.yaml.before-recover")
    meta_path.write_text(text)
    report.metadata_written = True
    return report
