"""``bhr bag info``: what a bag holds (files, size, topics, types, QoS, counts, duration, start and end, custom data).

Counts and times come from the files' MCAP summaries; QoS, custom data and the distro from ``metadata.yaml``,
or for a bare ``.mcap`` from its ``rosbag2`` record (a file of a split bag: its record describes the bag as it
stood when that file closed, and the printout says so). A malformed record is a warning line.

See docs/design.md, "Experience on disk".
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

from bhr_learning.bags.reader import TopicInfo, open_bag

__all__ = ["BagInfo", "bag_info"]


@dataclass(frozen=True)
class BagInfo:
    """What ``bhr bag info`` prints."""

    path: Path
    files: tuple[Path, ...]
    size_bytes: int
    storage: str
    topics: tuple[TopicInfo, ...]
    message_count: int
    start_ns: int
    end_ns: int
    metadata_source: str = "MCAP summary"
    ros_distro: str = ""
    custom_data: dict[str, str] = field(default_factory=dict)
    bag_files: tuple[str, ...] = ()  # the files the bag metadata lists (for a bare file of a split bag: more)
    bag_message_count: int | None = None  # messages the bag metadata counts, when it comes from a record
    warnings: tuple[str, ...] = ()

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9

    def format(self) -> str:
        """Human-readable, in the layout of ``ros2 bag info``."""

        def when(ns: int) -> str:
            if not self.message_count:
                return "-"
            stamp = datetime.fromtimestamp(ns / 1e9, tz=UTC).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3]
            return f"{stamp} UTC ({ns // 1_000_000_000}.{ns % 1_000_000_000:09d})"

        width = max((len(t.name) for t in self.topics), default=0)
        tw = max((len(t.msgtype) for t in self.topics), default=0)
        lines = [
            f"Bag:               {self.path}",
            f"Files:             {', '.join(f.name for f in self.files)}",
            f"Bag size:          {_human_bytes(self.size_bytes)}",
            f"Storage id:        {self.storage}",
            f"ROS distro:        {self.ros_distro or '-'}",
            f"Metadata from:     {self.metadata_source}",
            f"Duration:          {self.duration_s:.3f} s",
            f"Start:             {when(self.start_ns)}",
            f"End:               {when(self.end_ns)}",
            f"Messages:          {self.message_count}",
            f"Topics:            {len(self.topics)}",
        ]
        for t in self.topics:
            lines.append(f"  {t.name:<{width}}  {t.msgtype:<{tw}}  {t.count:>8d} msgs  QoS {_qos_text(t.qos)}")
        own = tuple(f.name for f in self.files)
        if self.bag_files and self.bag_files != own:
            total = "" if self.bag_message_count is None else f", {self.bag_message_count} messages"
            lines.append(
                f"Part of a bag:     its rosbag2 record lists {', '.join(self.bag_files)}{total} "
                "(the bag as it stood when this file closed)"
            )
        lines.append(f"Custom data:       {len(self.custom_data)}")
        for key, value in sorted(self.custom_data.items()):
            lines.append(f"  {key}: {value}")
        for warning in self.warnings:
            lines.append(f"Warning:           {warning}")
        return "\n".join(lines)


def _qos_text(profiles: tuple[object, ...]) -> str:
    """Offered QoS in short: ``reliable/volatile/keep_last 10`` per publisher, ``-`` when none is stored."""

    def one(q: object) -> str:
        names = [getattr(getattr(q, f), "name", "?").lower() for f in ("reliability", "durability", "history")]
        return f"{'/'.join(names)} {getattr(q, 'depth', '?')}"

    return ", ".join(one(q) for q in profiles) if profiles else "-"


def _human_bytes(n: int) -> str:
    size = float(n)
    for unit in ("B", "KiB", "MiB", "GiB"):
        if size < 1024 or unit == "GiB":
            return f"{size:.1f} {unit}" if unit != "B" else f"{n} B"
        size /= 1024
    return f"{n} B"


def bag_info(path: str | os.PathLike[str]) -> BagInfo:
    """Topics, types, counts, duration, start and end of a bag directory or a bare ``.mcap``."""
    with open_bag(path) as bag:
        files = tuple(bag.files)
        storage = "mcap" if all(f.suffix == ".mcap" for f in files) else "sqlite3"
        warnings = list(bag.warnings)
        from_record = bag.metadata_source == "rosbag2 record"
        listed = tuple(Path(str(n)).name for n in bag.metadata.get("relative_file_paths") or [])
        recorded = int(bag.metadata.get("message_count", 0)) if from_record else None
        if from_record and listed == (files[0].name,) and recorded != bag.message_count:
            warnings.append(
                f"the rosbag2 record counts {recorded} messages, the MCAP summary {bag.message_count}; "
                "counts shown are the summary's"
            )
        return BagInfo(
            bag.path,
            files,
            sum(f.stat().st_size for f in files),
            storage,
            tuple(sorted(bag.topics.values(), key=lambda t: t.name)),
            bag.message_count,
            bag.start_ns,
            bag.end_ns,
            bag.metadata_source,
            bag.ros_distro,
            bag.custom_data,
            listed,
            recorded,
            tuple(warnings),
        )
