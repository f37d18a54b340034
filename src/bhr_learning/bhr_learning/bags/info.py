"""``bhr bag info``: what a bag holds (files, size, topics, types, counts, duration, start and end).

See docs/design.md, "Experience on disk".
"""

from __future__ import annotations

import os
from dataclasses import dataclass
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
            f"Duration:          {self.duration_s:.3f} s",
            f"Start:             {when(self.start_ns)}",
            f"End:               {when(self.end_ns)}",
            f"Messages:          {self.message_count}",
            f"Topics:            {len(self.topics)}",
        ]
        for t in self.topics:
            lines.append(f"  {t.name:<{width}}  {t.msgtype:<{tw}}  {t.count:>8d} msgs")
        return "\n".join(lines)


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
        return BagInfo(
            bag.path,
            files,
            sum(f.stat().st_size for f in files),
            storage,
            tuple(sorted(bag.topics.values(), key=lambda t: t.name)),
            bag.message_count,
            bag.start_ns,
            bag.end_ns,
        )
