"""The recorder's settings and bookkeeping, ROS-free: its parameters, where a bag goes, what a recording held.

The ``recorder`` node (:mod:`bhr_learning.bags.recorder_node`) declares :class:`RecorderParams`, checks its
output with :func:`output_problem` before anything is written, and at the end logs :func:`closing_lines`.
See docs/design.md, "Experience on disk".
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

from bhr_driver.params import param
from bhr_learning.bags.writer import BagSummary

__all__ = ["CLOCK_RUNNING", "RecorderParams", "closing_lines", "default_output", "output_problem"]

#: The recorder logs this once under sim time, when its first /clock has come (then ``at T s``).
CLOCK_RUNNING = "sim clock running"


@dataclass(frozen=True)
class RecorderParams:
    """The recorder's parameters (config/recorder.yaml)."""

    output: str = param("", "Bag directory to create; '' = $BHR_RUN_DIR/bags/recording_<time>, else ./rosbag2_<time>")
    topics: list[str] = param(
        [""], "Topics to record (relative names resolve in the node's namespace); [''] = every topic seen"
    )
    split_size_mb: float = param(
        0.0, "Start a new .mcap file in the bag after this many MB (0 = no split)", value_range=(0.0, 1e6)
    )
    split_duration_s: float = param(
        0.0, "Start a new .mcap file after this much bag time (0 = no split)", value_range=(0.0, 1e6)
    )
    storage: str = param("mcap", "Storage format; only 'mcap'", choices=("mcap",))
    chunk_size_kb: int = param(1024, "MCAP chunk size: a crash loses at most one chunk", value_range=(4, 65536))
    chunk_period_s: float = param(
        0.5, "Write a chunk once it is this old even if not full (0 = when full)", value_range=(0.0, 60.0)
    )
    compression: str = param("", "MCAP chunk compression: '' (none), 'zstd' or 'lz4'", choices=("", "zstd", "lz4"))
    fsync: bool = param(True, "fsync every chunk, so a power loss keeps every written chunk")
    queue_size_mb: int = param(
        256,
        "Bound on the bytes waiting for the writer thread; beyond it messages are dropped (counted)",
        value_range=(1, 65536),
    )
    qos_depth: int = param(100, "History depth of each recording subscription", value_range=(1, 100000))
    discovery_period_s: float = param(0.5, "How often the graph is checked for new topics", value_range=(0.05, 60.0))
    metadata_period_s: float = param(
        2.0,
        "Rewrite metadata.yaml at most this often while recording (0 = at start, splits, end)",
        value_range=(0.0, 3600.0),
    )

    @property
    def topic_names(self) -> list[str]:
        """The topics asked for; empty = every topic seen (``topics:=['']``)."""
        return [t for t in self.topics if t]

    @property
    def queue_bytes(self) -> int:
        """The writer queue's bound in bytes."""
        return self.queue_size_mb * 1024 * 1024

    def bag_settings(self) -> dict[str, Any]:
        """The keyword arguments of :class:`~bhr_learning.bags.writer.BagWriter` these parameters give."""
        return {
            "chunk_size": self.chunk_size_kb * 1024,
            "chunk_period_s": self.chunk_period_s,
            "compression": self.compression,
            "split_size": int(self.split_size_mb * 1e6),
            "split_duration_ns": int(self.split_duration_s * 1e9),
            "fsync": self.fsync,
            "metadata_period_s": self.metadata_period_s,
        }


def default_output(now: datetime | None = None) -> Path:
    """Where ``output:=''`` records: ``$BHR_RUN_DIR/bags/recording_<time>`` or ``./rosbag2_<time>``.

    The pipeline runner sets ``BHR_RUN_DIR`` to its run folder; by hand, the bag lands in the current
    directory under the name ``ros2 bag record`` would give it.
    """
    now = now or datetime.now()
    run_dir = os.environ.get("BHR_RUN_DIR")
    if run_dir:
        return Path(run_dir) / "bags" / f"recording_{now:%Y%m%d-%H%M%S}"
    return Path.cwd() / f"rosbag2_{now:%Y_%m_%d-%H_%M_%S}"


def output_problem(path: Path) -> str | None:
    """Why a bag could not be created at ``path`` (one sentence), or None when it can."""
    if path.exists() and (not path.is_dir() or any(path.iterdir())):
        return f"{path} exists already and is not an empty directory"
    parent = path
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        return f"cannot create {path} ({parent} is not a writable directory)"
    return None


def closing_lines(summary: BagSummary, dropped: Mapping[str, int], before_clock: int) -> list[str]:
    """What the recorder logs when its bag is closed: the totals, then one line per topic.

    Parameters
    ----------
    summary : BagSummary
        The closed bag.
    dropped : mapping
        Topic -> messages dropped because the writer queue was full (topics without drops may be absent).
    before_clock : int
        Messages received under sim time that no /clock followed (not recorded: they had no bag time).
    """
    lines = [
        f"bag {summary.path} closed: {summary.message_count} messages in "
        f"{len(summary.files)} file(s), {sum(dropped.values())} dropped (writer queue full)"
        + (f", {before_clock} received with no /clock after them" if before_clock else "")
    ]
    for topic, count in sorted(summary.counts.items()):
        extra = f" (dropped {dropped[topic]})" if dropped.get(topic) else ""
        lines.append(f"  {topic}: {count} messages{extra}")
    return lines
