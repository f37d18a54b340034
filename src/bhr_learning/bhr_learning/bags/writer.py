"""rosbag2 bags written so that a crash loses at most the last chunk: the recorder's storage, ROS-free.

A bag is a rosbag2 directory (``metadata.yaml``, version 9, plus one or more ``<name>_<n>.mcap`` files)
that a real ``ros2 bag play`` accepts. :class:`BagWriter` writes through
:class:`~bhr_learning.bags.mcap_writer.McapWriter` (chunks of at most ``chunk_size`` bytes or
``chunk_period_s`` seconds, each written whole with its CRC as soon as it closes) with message
definitions, type hashes and QoS in the form rosbags and rosbag2 write them. ``metadata.yaml`` is written
when the bag opens and again every ``metadata_period_s`` while recording, counting only messages already
on disk, so even a bag cut off by SIGKILL or a power loss lists its files and topics. Every ``.mcap`` file also
carries the same metadata in a ``rosbag2`` MCAP metadata record (:mod:`~bhr_learning.bags.bag_record`), written
when the file opens and again just before it closes, as rosbag2 does, so a bare file still describes its bag.
:class:`ThreadedBagWriter` feeds a writer from subscription callbacks through a bounded queue.
See docs/design.md, "Experience on disk".
"""

from __future__ import annotations

import collections
import contextlib
import os
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from bhr_learning.bags.bag_record import RECORD_NAME, ROS_DISTRO, record_items
from bhr_learning.bags.common import BagError, TopicSpec, qos_dicts, qos_text
from bhr_learning.bags.mcap_records import compressor
from bhr_learning.bags.mcap_writer import McapWriter

__all__ = [
    "METADATA_VERSION",
    "BagSummary",
    "BagWriter",
    "FileStats",
    "ThreadedBagWriter",
    "bag_metadata",
    "metadata_yaml",
]

METADATA_VERSION = 9


@dataclass
class BagSummary:
    """What a closed bag holds."""

    path: Path
    files: list[str]
    counts: dict[str, int]
    start_ns: int
    end_ns: int

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())


@dataclass
class FileStats:
    """One storage file as ``metadata.yaml`` lists it: name, time range and message count."""

    path: str
    start: int = 0
    end: int = 0
    count: int = 0


class BagWriter:
    """A rosbag2 (metadata v9 + MCAP) bag being written. Not thread-safe: one writer thread.

    Parameters
    ----------
    path : path-like
        Bag directory to create (must not exist, or be an empty directory).
    chunk_size : int
        MCAP chunk size in bytes: the most a crash can lose, besides ``chunk_period_s``.
    chunk_period_s : float
        A chunk is written once it is this old even if not full (0 = only when full).
    compression : str
        MCAP chunk compression: ``""`` (none), ``"zstd"`` or ``"lz4"``. Inside the MCAP files, so readers
        (rosbag2's MCAP storage, Foxglove, ours) decompress as they read; ``metadata.yaml`` keeps no file-level
        compression.
    split_size : int
        Start a new ``.mcap`` file once the current one holds this many bytes (0 = never).
    split_duration_ns : int
        Start a new file once the current one spans this much message time (0 = never).
    fsync : bool
        fsync each chunk (survives power loss, not only a killed process).
    metadata_period_s : float
        Rewrite ``metadata.yaml`` at most this often while recording (0 = only at open, splits and close).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        chunk_size: int = 1 << 20,
        chunk_period_s: float = 0.5,
        compression: str = "",
        split_size: int = 0,
        split_duration_ns: int = 0,
        fsync: bool = False,
        metadata_period_s: float = 2.0,
    ) -> None:
        self.path = Path(path)
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise BagError(f"{self.path}: exists already and is not an empty directory; not overwriting")
        if split_size < 0 or split_duration_ns < 0:
            raise BagError(f"{self.path}: split size and duration must be >= 0")
        compressor(compression)  # an unknown name raises ValueError listing the valid ones, before anything exists
        self.path.mkdir(parents=True, exist_ok=True)
        self.chunk_size = chunk_size
        self.chunk_period_s = chunk_period_s
        self.compression = compression
        self.split_size = split_size
        self.split_duration_ns = split_duration_ns
        self.fsync = fsync
        self.metadata_period_s = metadata_period_s
        self.custom_data: dict[str, str] = {}
        self.topics: list[TopicSpec] = []
        self._done: list[FileStats] = []  # finished files
        self._done_counts: list[int] = []  # per topic, in finished files
        self._mcap: McapWriter | None = None
        self._schema_ids: dict[str, int] = {}
        self._last_metadata = 0.0
        self.closed = False
        self._open_file()
        self._write_metadata(final=False)

    def _file_name(self, index: int) -> str:
        return f"{self.path.name}_{index}.mcap"

    def _open_file(self) -> None:
        name = self._file_name(len(self._done))
        self._mcap = McapWriter(
            self.path / name,
            library="bhr_learning (rosbag2 metadata v9)",
            chunk_size=self.chunk_size,
            chunk_period_s=self.chunk_period_s,
            compression=self.compression,
            fsync=self.fsync,
        )
        self._schema_ids = {}
        for index, spec in enumerate(self.topics):
            self._add_channel(index + 1, spec)
        self._mcap.add_metadata(RECORD_NAME, record_items(self._metadata(final=False)))

    def _add_channel(self, topic_id: int, spec: TopicSpec) -> None:
        assert self._mcap is not None
        if spec.msgtype not in self._schema_ids:
            self._schema_ids[spec.msgtype] = self._mcap.add_schema(spec.msgtype, "ros2msg", spec.msgdef.encode())
        metadata = {"offered_qos_profiles": qos_text(spec.qos), "topic_type_hash": spec.type_hash}
        self._mcap.add_channel(spec.name, self._schema_ids[spec.msgtype], "cdr", metadata, channel_id=topic_id)

    def add_topic(self, spec: TopicSpec) -> int:
        """Register a topic; returns its id for :meth:`write` (ids are 1, 2, ... in order)."""
        if any(t.name == spec.name for t in self.topics):
            raise BagError(f"{self.path}: topic {spec.name} added twice")
        self.topics.append(spec)
        self._done_counts.append(0)
        self._add_channel(len(self.topics), spec)
        return len(self.topics)

    def write(self, topic_id: int, timestamp_ns: int, data: bytes | bytearray | memoryview) -> None:
        """Write one serialized (CDR) message with its bag timestamp."""
        mcap = self._mcap
        assert mcap is not None, "bag is closed"
        if self.split_duration_ns and mcap.message_count and timestamp_ns - mcap.start_time >= self.split_duration_ns:
            self._split()
            mcap = self._mcap
            assert mcap is not None
        before = mcap.bytes_written
        mcap.add_message(topic_id, timestamp_ns, data)
        if mcap.bytes_written != before:
            self._after_chunk()

    def tick(self, now: float | None = None) -> None:
        """Write the open chunk if it is older than ``chunk_period_s`` (call this regularly)."""
        if self._mcap is not None and self._mcap.chunk_due(now) and self._mcap.close_chunk():
            self._after_chunk()

    def _after_chunk(self) -> None:
        assert self._mcap is not None
        if self.split_size and self._mcap.bytes_written >= self.split_size:
            self._split()
        elif self.metadata_period_s and time.monotonic() - self._last_metadata >= self.metadata_period_s:
            self._write_metadata(final=False)

    def _split(self) -> None:
        self._finish_file()
        self._open_file()
        self._write_metadata(final=False)

    def _finish_file(self) -> None:
        mcap = self._mcap
        assert mcap is not None
        # The closing record: the bag as it stands now (this file's messages all counted; finish() writes them).
        mcap.add_metadata(RECORD_NAME, record_items(self._metadata(final=True)))
        mcap.finish()
        self._done.append(FileStats(mcap.path.name, mcap.start_time, mcap.end_time, mcap.message_count))
        for cid, n in mcap.channel_counts.items():
            self._done_counts[cid - 1] += n
        self._mcap = None

    def _current(self, final: bool) -> tuple[FileStats | None, list[int]]:
        counts = list(self._done_counts)
        mcap = self._mcap
        if mcap is None:
            return None, counts
        per_channel = mcap.channel_counts if final else mcap.flushed_counts
        for cid, n in per_channel.items():
            counts[cid - 1] += n
        total = sum(per_channel.values())
        start, end = (mcap.start_time, mcap.end_time) if final else (mcap.flushed_start, mcap.flushed_end)
        return FileStats(mcap.path.name, start if total else 0, end if total else 0, total), counts

    def _metadata(self, final: bool) -> dict[str, Any]:
        current, counts = self._current(final)
        files = self._done + ([current] if current is not None else [])
        return bag_metadata(self.topics, counts, files, self.custom_data)

    def _write_metadata(self, final: bool) -> None:
        text = _dump(self._metadata(final))
        tmp = self.path / "metadata.yaml.tmp"
        tmp.write_text(text)
        tmp.replace(self.path / "metadata.yaml")
        self._last_metadata = time.monotonic()

    def close(self) -> BagSummary:
        """Write the last chunk, finish the file (summary, index) and write the final metadata.yaml."""
        if not self.closed:
            self._finish_file()
            self._write_metadata(final=True)
            self.closed = True
        files = list(self._done)
        used = [f for f in files if f.count]
        return BagSummary(
            self.path,
            [f.path for f in files],
            {t.name: n for t, n in zip(self.topics, self._done_counts, strict=True)},
            min((f.start for f in used), default=0),
            max((f.end for f in used), default=0),
        )

    def abort(self) -> None:
        """Close the file without a summary (as a crash would leave it); for tests and error paths."""
        if self._mcap is not None:
            self._mcap.abort()
            self._mcap = None
        self.closed = True


def metadata_yaml(
    topics: Sequence[TopicSpec], counts: Sequence[int], files: Sequence[FileStats], custom: dict[str, str]
) -> str:
    """The text of a rosbag2 ``metadata.yaml`` (version 9, storage ``mcap``); arguments as :func:`bag_metadata`."""
    return _dump(bag_metadata(topics, counts, files, custom))


def _dump(info: dict[str, Any]) -> str:
    return yaml.safe_dump({"rosbag2_bagfile_information": info}, default_flow_style=False, sort_keys=False)


def bag_metadata(
    topics: Sequence[TopicSpec], counts: Sequence[int], files: Sequence[FileStats], custom: dict[str, str]
) -> dict[str, Any]:
    """What ``metadata.yaml`` (version 9) holds under ``rosbag2_bagfile_information``, and a ``rosbag2`` record.

    Parameters
    ----------
    topics, counts : sequences of equal length
        The bag's topics and the messages on each.
    files : sequence of FileStats
        The storage files in order.
    custom : dict
        ``custom_data`` (free-form strings: what the recorder dropped, what recovery did).
    """
    used = [f for f in files if f.count]
    start = min((f.start for f in used), default=0)
    end = max((f.end for f in used), default=0)
    info = {
        "version": METADATA_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": end - start},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": sum(counts),
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": t.name,
                    "type": t.msgtype,
                    "serialization_format": "cdr",
                    "offered_qos_profiles": qos_dicts(t.qos),
                    "type_description_hash": t.type_hash,
                },
                "message_count": n,
            }
            for t, n in zip(topics, counts, strict=True)
        ],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [f.path for f in files],
        "files": [
            {
                "path": f.path,
                "starting_time": {"nanoseconds_since_epoch": f.start},
                "duration": {"nanoseconds": f.end - f.start},
                "message_count": f.count,
            }
            for f in files
        ],
        "custom_data": dict(custom),
        "ros_distro": ROS_DISTRO,
    }
    return info


class ThreadedBagWriter:
    """A :class:`BagWriter` fed through a bounded queue and written by its own thread.

    :meth:`put` never blocks (it is called from subscription callbacks): when the queued bytes would
    exceed ``max_queue_bytes`` the message is dropped and counted per topic, never silently.

    Parameters
    ----------
    writer : BagWriter
        The bag (owned by the thread from now on).
    max_queue_bytes : int
        Bound on the bytes waiting to be written.
    tick_period_s : float
        How often an idle thread checks whether the open chunk is due.
    """

    def __init__(self, writer: BagWriter, max_queue_bytes: int, tick_period_s: float = 0.05) -> None:
        self.writer = writer
        self.max_queue_bytes = int(max_queue_bytes)
        self.tick_period_s = tick_period_s
        self._queue: collections.deque[tuple[int, int, Any]] = collections.deque()
        self._cond = threading.Condition()
        self._queued_bytes = 0
        self._topic_count = len(writer.topics)
        self._closing = False
        self.received: collections.Counter[int] = collections.Counter()
        self.dropped: collections.Counter[int] = collections.Counter()
        self.max_queued_bytes = 0
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="bag-writer", daemon=True)
        self._thread.start()

    @property
    def queued_bytes(self) -> int:
        return self._queued_bytes

    def add_topic(self, spec: TopicSpec) -> int:
        """Register a topic (in order with the messages); returns its id."""
        with self._cond:
            self._topic_count += 1
            self._queue.append((0, 0, spec))  # id 0 marks a registration; it is never dropped
            self._cond.notify()
            return self._topic_count

    def put(self, topic_id: int, timestamp_ns: int, data: bytes) -> bool:
        """Queue one message; False (and counted in :attr:`dropped`) if the queue is full or closed."""
        size = len(data)
        with self._cond:
            self.received[topic_id] += 1
            if self._closing or self.error is not None or self._queued_bytes + size > self.max_queue_bytes:
                self.dropped[topic_id] += 1
                return False
            self._queue.append((topic_id, timestamp_ns, data))
            self._queued_bytes += size
            self.max_queued_bytes = max(self.max_queued_bytes, self._queued_bytes)
            self._cond.notify()
            return True

    def _run(self) -> None:
        writer = self.writer
        batch: collections.deque[tuple[int, int, Any]] = collections.deque()
        try:
            while True:
                with self._cond:
                    if not self._queue:
                        if self._closing:
                            return
                        self._cond.wait(self.tick_period_s)
                    batch.extend(self._queue)
                    self._queue.clear()
                while batch:
                    topic_id, stamp, item = batch[0]
                    if topic_id == 0:
                        writer.add_topic(item)
                    else:
                        writer.write(topic_id, stamp, item)
                        with self._cond:
                            self._queued_bytes -= len(item)
                    batch.popleft()
                writer.tick()
        except BaseException as exc:  # disk full, permissions: reported by close() and .error
            with self._cond:
                self.error = exc
                for topic_id, _, _item in (*batch, *self._queue):
                    if topic_id:
                        self.dropped[topic_id] += 1
                self._queue.clear()
                self._queued_bytes = 0

    def close(self, timeout: float | None = None) -> BagSummary:
        """Write everything queued, finish the bag and return its summary (raises BagError on a write error)."""
        with self._cond:
            self._closing = True
            self._cond.notify()
        self._thread.join(timeout)
        if self.error is not None:
            with contextlib.suppress(Exception):
                self.writer.abort()
            raise BagError(f"{self.writer.path}: writing failed: {self.error}") from self.error
        return self.writer.close()
