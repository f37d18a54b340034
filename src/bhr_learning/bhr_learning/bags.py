"""rosbag2 bags on disk, ROS-free: writing (for the recorder), reading, info and recovery.

Every stage hands its experience on as bags: the recorder node writes them, the datasets module and the
learner read them, ``bhr bag play`` replays them. A bag is a rosbag2 directory (``metadata.yaml``,
version 9, plus one or more ``<name>_<n>.mcap`` files) that a real ``ros2 bag play`` accepts; a bare
``.mcap`` file reads as well.

- Reading goes through ``rosbags`` (its rosbag2 Reader and its ROS 2 Jazzy type store for CDR decoding);
  types the store lacks are registered from the definitions stored in the bag.
- Writing uses :mod:`bhr_learning.mcap_file` (chunks of at most ``chunk_size`` bytes or
  ``chunk_period_s`` seconds, each written whole with its CRC as soon as it closes) with message
  definitions, type hashes and QoS in the form rosbags and rosbag2 write them. ``metadata.yaml`` is written
  when the bag opens and again every ``metadata_period_s`` while recording, counting only messages already
  on disk, so even a bag cut off by SIGKILL or a power loss lists its files and topics.
- :func:`recover_bag` rebuilds a cut-off bag: each file is scanned from the start, every intact chunk
  (CRC checked) is kept, the file is rewritten with a summary and index (the original is kept beside it as
  ``<file>.damaged``), and ``metadata.yaml`` is rebuilt from what was recovered. What a crash loses is at
  most the chunk that was still in memory, plus a chunk that was being written at that instant.

Every problem with an input (missing, empty, truncated, not a bag, unknown message type) is one
:class:`BagError` whose message names the file and says what is wrong.
"""

from __future__ import annotations

import collections
import contextlib
import os
import re
import threading
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from functools import cache
from pathlib import Path
from typing import Any

import yaml

from bhr_learning.mcap_file import MAGIC, McapError, McapWriter, scan_mcap

__all__ = [
    "BagError",
    "BagInfo",
    "BagMessage",
    "BagReader",
    "BagSummary",
    "BagWriter",
    "RecoveryReport",
    "ThreadedBagWriter",
    "TopicInfo",
    "TopicSpec",
    "bag_info",
    "open_bag",
    "qos_profile",
    "recover_bag",
    "topic_spec",
]

METADATA_VERSION = 9
_SQLITE_MAGIC = b"SQLite format 3\x00"


class BagError(RuntimeError):
    """A bag cannot be read or written; the message names the file and the problem."""


# -- types and QoS ----------------------------------------------------------------------------------
@cache
def _base_typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def qos_profile(
    reliability: str = "reliable",
    durability: str = "volatile",
    history: str = "keep_last",
    depth: int = 10,
) -> Any:
    """A rosbags ``Qos`` (what a bag stores as ``offered_qos_profiles``), from policy names.

    Parameters
    ----------
    reliability, durability, history : str
        Policy names as rosbag2 writes them (``reliable``/``best_effort``, ``volatile``/``transient_local``,
        ``keep_last``/``keep_all``; also ``system_default`` and ``unknown``).
    depth : int
        History depth.
    """
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    def member(enum: Any, name: str) -> Any:
        try:
            return enum[name.upper()]
        except KeyError:
            valid = ", ".join(m.name.lower() for m in enum)
            raise ValueError(f"unknown {enum.__name__} {name!r}; expected one of {valid}") from None

    zero = QosTime(0, 0)
    return Qos(
        member(QosHistory, history),
        int(depth),
        member(QosReliability, reliability),
        member(QosDurability, durability),
        zero,
        zero,
        QosLiveliness.AUTOMATIC,
        zero,
        False,
    )


def _qos_dicts(profiles: Sequence[Any]) -> list[dict[str, Any]]:
    from rosbags.rosbag2.metadata import dump_qos_v9

    return [dict(d) for d in dump_qos_v9(list(profiles))]


def _qos_text(profiles: Sequence[Any]) -> str:
    """QoS profiles as the YAML text stored in an MCAP channel's ``offered_qos_profiles``."""
    dicts = _qos_dicts(profiles)
    return yaml.safe_dump(dicts, default_flow_style=False, sort_keys=False).strip() if dicts else ""


def _parse_qos(text: str | list[Any]) -> tuple[Any, ...]:
    from rosbags.rosbag2.metadata import parse_qos

    return tuple(parse_qos(text)) if text else ()


@dataclass(frozen=True)
class TopicSpec:
    """A topic to write: name, type, offered QoS and the message definition the bag stores for it."""

    name: str
    msgtype: str
    qos: tuple[Any, ...] = ()
    msgdef: str = ""
    type_hash: str = ""

    @property
    def defined(self) -> bool:
        """Whether the bag will carry a message definition (needed to decode it without ROS)."""
        return bool(self.msgdef)


def topic_spec(name: str, msgtype: str, qos: Sequence[Any] = ()) -> TopicSpec:
    """A :class:`TopicSpec` with the definition and RIHS01 hash from the ROS 2 Jazzy type store.

    A type the store does not know gets an empty definition: the bag still replays (``ros2 bag play``
    needs only the type name) but cannot be decoded without ROS; check :attr:`TopicSpec.defined`.
    """
    if "/msg/" not in msgtype:
        raise BagError(f"topic {name}: message type {msgtype!r} is not of the form package/msg/Name")
    store = _base_typestore()
    if msgtype not in store.fielddefs:
        return TopicSpec(name, msgtype, tuple(qos))
    msgdef, _ = store.generate_msgdef(msgtype, ros_version=2)
    return TopicSpec(name, msgtype, tuple(qos), msgdef, store.hash_rihs01(msgtype))


# -- writing ----------------------------------------------------------------------------------------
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
class _FileStats:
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
        self.path.mkdir(parents=True, exist_ok=True)
        self.chunk_size = chunk_size
        self.chunk_period_s = chunk_period_s
        self.split_size = split_size
        self.split_duration_ns = split_duration_ns
        self.fsync = fsync
        self.metadata_period_s = metadata_period_s
        self.custom_data: dict[str, str] = {}
        self.topics: list[TopicSpec] = []
        self._done: list[_FileStats] = []  # finished files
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
            fsync=self.fsync,
        )
        self._schema_ids = {}
        for index, spec in enumerate(self.topics):
            self._add_channel(index + 1, spec)

    def _add_channel(self, topic_id: int, spec: TopicSpec) -> None:
        assert self._mcap is not None
        if spec.msgtype not in self._schema_ids:
            self._schema_ids[spec.msgtype] = self._mcap.add_schema(spec.msgtype, "ros2msg", spec.msgdef.encode())
        metadata = {"offered_qos_profiles": _qos_text(spec.qos), "topic_type_hash": spec.type_hash}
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
        mcap.finish()
        self._done.append(_FileStats(mcap.path.name, mcap.start_time, mcap.end_time, mcap.message_count))
        for cid, n in mcap.channel_counts.items():
            self._done_counts[cid - 1] += n
        self._mcap = None

    def _current(self, final: bool) -> tuple[_FileStats | None, list[int]]:
        counts = list(self._done_counts)
        mcap = self._mcap
        if mcap is None:
            return None, counts
        per_channel = mcap.channel_counts if final else mcap.flushed_counts
        for cid, n in per_channel.items():
            counts[cid - 1] += n
        total = sum(per_channel.values())
        start, end = (mcap.start_time, mcap.end_time) if final else (mcap.flushed_start, mcap.flushed_end)
        return _FileStats(mcap.path.name, start if total else 0, end if total else 0, total), counts

    def _write_metadata(self, final: bool) -> None:
        current, counts = self._current(final)
        files = self._done + ([current] if current is not None else [])
        text = _metadata_yaml(self.topics, counts, files, self.custom_data)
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


def _metadata_yaml(
    topics: Sequence[TopicSpec], counts: Sequence[int], files: Sequence[_FileStats], custom: dict[str, str]
) -> str:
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
                    "offered_qos_profiles": _qos_dicts(t.qos),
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
        "ros_distro": "jazzy",
    }
    return yaml.safe_dump({"rosbag2_bagfile_information": info}, default_flow_style=False, sort_keys=False)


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


# -- reading ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag."""

    name: str
    msgtype: str
    count: int
    qos: tuple[Any, ...] = ()
    type_hash: str = ""


@dataclass(frozen=True)
class BagMessage:
    """One serialized message with its bag timestamp (receive time when recorded)."""

    topic: str
    msgtype: str
    timestamp: int
    data: bytes


def _resolve(path: str | os.PathLike[str]) -> Path:
    """Check that ``path`` is something rosbags can open; raise one clear BagError otherwise."""
    path = Path(path)
    if not path.exists():
        raise BagError(f"{path}: no such file or directory")
    if path.is_file() and path.name == "metadata.yaml":
        path = path.parent
    if path.is_dir():
        meta = path / "metadata.yaml"
        if not meta.exists():
            mcaps = sorted(path.glob("*.mcap"))
            if mcaps:
                raise BagError(
                    f"{path}: no metadata.yaml next to {', '.join(m.name for m in mcaps)} (the recording was cut "
                    f"off?); run `bhr bag recover {path}`"
                )
            raise BagError(f"{path}: not a bag (no metadata.yaml and no .mcap file in the directory)")
        for name in _metadata_files(path):
            _check_file(path / name, bag_dir=path)
        return path
    _check_file(path, bag_dir=None)
    return path


def _read_metadata(path: Path) -> dict[str, Any]:
    try:
        meta = yaml.safe_load((path / "metadata.yaml").read_text())
        info = meta["rosbag2_bagfile_information"]
        if not isinstance(info, dict) or not isinstance(info["relative_file_paths"], list):
            raise TypeError("rosbag2_bagfile_information.relative_file_paths is not a list")
        return info
    except (OSError, yaml.YAMLError, KeyError, TypeError) as exc:
        raise BagError(f"{path / 'metadata.yaml'}: not rosbag2 metadata ({type(exc).__name__}: {exc})") from None


def _metadata_files(path: Path) -> list[str]:
    names = [Path(n).name for n in _read_metadata(path)["relative_file_paths"]]
    if not names:
        raise BagError(f"{path / 'metadata.yaml'}: lists no storage files")
    return names


def _check_file(path: Path, bag_dir: Path | None) -> None:
    fix = f"run `bhr bag recover {bag_dir or path}`"
    if not path.exists():
        raise BagError(f"{path}: listed in {bag_dir}/metadata.yaml but missing")
    size = path.stat().st_size
    if size == 0:
        raise BagError(f"{path}: the file is empty (a recording that never wrote anything?)")
    with open(path, "rb") as f:
        head = f.read(16)
        if head.startswith(MAGIC):
            if size < 8 + 9 + 37:
                raise BagError(f"{path}: truncated MCAP ({size} bytes); {fix}")
            f.seek(-8, os.SEEK_END)
            if f.read(8) != MAGIC:
                raise BagError(f"{path}: truncated MCAP (no footer: the recording was cut off); {fix}")
            if path.suffix != ".mcap":
                raise BagError(f"{path}: an MCAP file must be named *.mcap to be read as a bag")
            return
        if head == _SQLITE_MAGIC and path.suffix == ".db3":
            return
    raise BagError(f"{path}: not a bag (neither an MCAP nor a rosbag2 SQLite file; it starts with {head[:8]!r})")


class BagReader:
    """An open bag (a rosbag2 directory or a bare ``.mcap`` file), read through rosbags.

    A directory's files are opened one by one as bare storage files, with ``metadata.yaml`` used for the
    file list and the offered QoS. (rosbags' directory reader matches each file's channels to the
    metadata's topics by their QoS, and real rosbag2 bags do not always store the same QoS in both places:
    on the talker bag in the shared data it yields no messages at all.) Counts, start and end come from
    the files themselves.

    Use as a context manager. ``skipped`` counts messages :meth:`decoded` skipped per topic (only with
    ``skip_errors=True``).
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        from rosbags.rosbag2 import Reader

        self.path = _resolve(path)
        self.skipped: collections.Counter[str] = collections.Counter()
        self._readers: list[Any] = []
        meta = _read_metadata(self.path) if self.path.is_dir() else {}
        if meta.get("compression_mode"):
            raise BagError(
                f"{self.path}: rosbag2 {meta['compression_mode']}-level compression is not supported; "
                "MCAP chunk compression is"
            )
        self.files = [self.path / n for n in _metadata_files(self.path)] if self.path.is_dir() else [self.path]
        offered = {
            t["topic_metadata"]["name"]: t["topic_metadata"] for t in meta.get("topics_with_message_count") or []
        }
        try:
            for file in self.files:
                reader = Reader(file)
                reader.open()
                self._readers.append(reader)
        except Exception as exc:  # rosbags raises ReaderError, KeyError, struct.error... on a bad file
            self.close()
            raise BagError(f"{file}: cannot read the bag file: {exc}") from None
        self.topics: dict[str, TopicInfo] = {}
        for reader in self._readers:
            for conn in reader.connections:
                old = self.topics.get(conn.topic)
                if old is not None and old.msgtype != conn.msgtype:
                    raise BagError(f"{self.path}: topic {conn.topic} has two types, {old.msgtype} and {conn.msgtype}")
                count = conn.msgcount + (old.count if old else 0)
                listed = offered.get(conn.topic, {})
                qos = _parse_qos(listed["offered_qos_profiles"]) if listed.get("offered_qos_profiles") else None
                qos = qos if qos is not None else tuple(getattr(conn.ext, "offered_qos_profiles", ()))
                digest = listed.get("type_description_hash") or conn.digest
                self.topics[conn.topic] = TopicInfo(conn.topic, conn.msgtype, count, qos, digest)
        self._typestore: Any = None

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        for reader in self._readers:
            if reader.is_open:
                reader.close()

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.topics.values())

    @property
    def start_ns(self) -> int:
        """Timestamp of the first message (0 for an empty bag)."""
        return min((r.start_time for r in self._readers if r.message_count), default=0)

    @property
    def end_ns(self) -> int:
        """Timestamp of the last message (0 for an empty bag)."""
        return max((r.end_time - 1 for r in self._readers if r.message_count), default=0)

    def require(self, topics: Iterable[str]) -> None:
        """Raise BagError naming any of ``topics`` the bag does not have (or has no messages on)."""
        for topic in topics:
            info = self.topics.get(topic)
            if info is None or info.count == 0:
                have = ", ".join(f"{t.name} ({t.count})" for t in self.topics.values()) or "nothing"
                why = "no messages on" if info is not None else "no topic"
                raise BagError(f"{self.path}: {why} {topic}; the bag has {have}")

    def messages(
        self, topics: Iterable[str] | None = None, start_ns: int | None = None, stop_ns: int | None = None
    ) -> Iterator[BagMessage]:
        """Serialized messages in timestamp order (per file), optionally only on ``topics``."""
        wanted = None if topics is None else set(topics)
        if wanted is not None:
            unknown = wanted - set(self.topics)
            if unknown:
                raise BagError(f"{self.path}: no topic {', '.join(sorted(unknown))}; it has {', '.join(self.topics)}")
        try:
            for reader in self._readers:
                conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
                if not conns:
                    continue
                for conn, stamp, data in reader.messages(conns, start_ns, stop_ns):
                    yield BagMessage(conn.topic, conn.msgtype, stamp, data)
        except Exception as exc:
            raise BagError(f"{self.path}: reading messages failed: {exc}") from None

    def typestore(self, msgtypes: Iterable[str]) -> Any:
        """A type store that can decode ``msgtypes`` (from Jazzy's store or the bag's own definitions)."""
        base = _base_typestore()
        missing = {t for t in msgtypes if t not in base.fielddefs}
        if self._typestore is not None and all(t in self._typestore.fielddefs for t in missing):
            return self._typestore
        if not missing:
            return base
        from rosbags.interfaces import MessageDefinitionFormat
        from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

        store = self._typestore or get_typestore(Stores.ROS2_JAZZY)
        for msgtype in sorted(missing):
            conns = (c for r in self._readers for c in r.connections)
            conn = next((c for c in conns if c.msgtype == msgtype and c.msgdef.data), None)
            if conn is None:
                topics = ", ".join(t.name for t in self.topics.values() if t.msgtype == msgtype)
                raise BagError(
                    f"{self.path}: message type {msgtype} (topic {topics}) is unknown: not in the ROS 2 Jazzy "
                    "type store and the bag carries no definition for it"
                )
            try:
                if conn.msgdef.format == MessageDefinitionFormat.IDL:
                    store.register(get_types_from_idl(conn.msgdef.data))
                else:
                    store.register(get_types_from_msg(conn.msgdef.data, msgtype))
            except Exception as exc:
                raise BagError(f"{self.path}: the bag's definition of {msgtype} does not parse: {exc}") from None
        self._typestore = store
        return store

    def decoded(
        self,
        topics: Iterable[str] | None = None,
        *,
        skip_errors: bool = False,
        start_ns: int | None = None,
        stop_ns: int | None = None,
    ) -> Iterator[tuple[BagMessage, Any]]:
        """``(message, decoded)`` pairs; decoded objects are rosbags dataclasses mirroring the ROS messages.

        A message that does not decode raises BagError naming topic and timestamp, or, with
        ``skip_errors``, is skipped and counted in :attr:`skipped`.
        """
        names = list(self.topics) if topics is None else list(topics)
        store = self.typestore({self.topics[t].msgtype for t in names if t in self.topics})
        for msg in self.messages(names, start_ns, stop_ns):
            try:
                value = store.deserialize_cdr(msg.data, msg.msgtype)
            except Exception as exc:
                if not skip_errors:
                    raise BagError(
                        f"{self.path}: message on {msg.topic} at {msg.timestamp} ns does not decode as "
                        f"{msg.msgtype}: {exc}"
                    ) from None
                self.skipped[msg.topic] += 1
                continue
            yield msg, value


def open_bag(path: str | os.PathLike[str]) -> BagReader:
    """Open a bag directory or a bare ``.mcap`` for reading (see :class:`BagReader`)."""
    return BagReader(path)


# -- info -------------------------------------------------------------------------------------------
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


# -- recovery ---------------------------------------------------------------------------------------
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
    stats: _FileStats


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
    stats = _FileStats(path.name, times[0] if counts else 0, times[1] if counts else 0, result.messages)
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
    files: list[_FileStats] = []
    for name in names:
        result, found = _recover_file(path / name)
        report.files.append(result)
        for cid, ch in found.channels.items():
            schema = found.schemas.get(ch.schema_id)
            msgtype = schema.name if schema is not None else ""
            if ch.topic not in topics:
                qos = _parse_qos(ch.metadata.get("offered_qos_profiles", ""))
                msgdef = schema.data.decode(errors="replace") if schema is not None else ""
                topics[ch.topic] = TopicSpec(ch.topic, msgtype, qos, msgdef, ch.metadata.get("topic_type_hash", ""))
            counts[ch.topic] += found.counts.get(cid, 0)
        files.append(found.stats)
    specs = list(topics.values())
    old_custom["bhr.recovered"] = f"{report.messages} messages recovered by bhr bag recover"
    text = _metadata_yaml(specs, [counts[t.name] for t in specs], files, old_custom)
    if meta_path.exists():
        meta_path.replace(path / "metadata.yaml.before-recover")
    meta_path.write_text(text)
    report.metadata_written = True
    return report
