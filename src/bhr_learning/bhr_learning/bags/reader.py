"""rosbag2 bags read back, ROS-free: topics, serialized messages in time order, and decoded messages.

Opens a rosbag2 directory (``metadata.yaml`` plus MCAP or SQLite files) or a bare ``.mcap`` through
``rosbags`` (its storage readers and its ROS 2 Jazzy type store for CDR decoding); types the store lacks are
registered from the definitions stored in the bag. A bare ``.mcap`` takes its bag metadata (QoS, custom data,
distro) from its ``rosbag2`` record when it has one (:mod:`~bhr_learning.bags.bag_record`), else from its
MCAP summary alone; a record that does not parse is a warning (:attr:`BagReader.warnings`), not an error,
since the messages are still readable. Every problem with an input (missing, empty, truncated,
not a bag, unknown message type) is one :class:`~bhr_learning.bags.common.BagError` whose message names the
file and says what is wrong, and for a cut-off recording names ``bhr bag recover``.
See docs/design.md, "Experience on disk".
"""

from __future__ import annotations

import collections
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from bhr_learning.bags.bag_record import BagRecordError, read_bag_record
from bhr_learning.bags.common import BagError, base_typestore, parse_qos
from bhr_learning.bags.mcap_records import MAGIC

__all__ = ["BagMessage", "BagReader", "TopicInfo", "open_bag"]

_SQLITE_MAGIC = b"SQLite format 3\x00"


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
        meta = yaml.safe_load((path / "metadata.yaml").read_text(encoding="utf-8"))
        info = meta["rosbag2_bagfile_information"]
        if not isinstance(info, dict) or not isinstance(info["relative_file_paths"], list):
            raise TypeError("rosbag2_bagfile_information.relative_file_paths is not a list")
        return info
    except UnicodeDecodeError as exc:
        raise BagError(
            f"{path / 'metadata.yaml'}: not rosbag2 metadata (not UTF-8 text: {exc.reason} at byte {exc.start})"
        ) from None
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

    Attributes
    ----------
    metadata : dict
        The bag metadata (``rosbag2_bagfile_information``) from ``metadata.yaml``, or for a bare ``.mcap``
        from its ``rosbag2`` record; empty when there is neither.
    metadata_source : str
        Where :attr:`metadata` came from: ``"metadata.yaml"``, ``"rosbag2 record"`` or ``"MCAP summary"``.
    warnings : list of str
        Problems that did not stop reading (a malformed ``rosbag2`` record).
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        from rosbags.rosbag2 import Reader

        self.path = _resolve(path)
        self.skipped: collections.Counter[str] = collections.Counter()
        self._readers: list[Any] = []
        self.warnings: list[str] = []
        self.ros_distro = ""
        if self.path.is_dir():
            meta = _read_metadata(self.path)
            self.metadata_source = "metadata.yaml"
        else:
            meta = self._record_metadata()
        self.metadata = meta
        self.ros_distro = self.ros_distro or str(meta.get("ros_distro") or "")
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
                qos = parse_qos(listed["offered_qos_profiles"]) if listed.get("offered_qos_profiles") else None
                qos = qos if qos is not None else tuple(getattr(conn.ext, "offered_qos_profiles", ()))
                digest = listed.get("type_description_hash") or conn.digest
                self.topics[conn.topic] = TopicInfo(conn.topic, conn.msgtype, count, qos, digest)
        self._typestore: Any = None

    def _record_metadata(self) -> dict[str, Any]:
        self.metadata_source = "MCAP summary"
        if self.path.suffix != ".mcap":
            return {}
        try:
            record = read_bag_record(self.path)
        except BagRecordError as exc:
            self.warnings.append(f"{exc}; using the MCAP summary alone")
            return {}
        if record is None:
            return {}
        self.ros_distro = record.ros_distro
        if record.info:
            self.metadata_source = "rosbag2 record"
        return record.info

    @property
    def custom_data(self) -> dict[str, str]:
        """The bag's ``custom_data`` (what the recorder dropped, what recovery did); empty if none is known."""
        custom = self.metadata.get("custom_data") or {}
        return {str(k): str(v) for k, v in custom.items()} if isinstance(custom, dict) else {}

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
        base = base_typestore()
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
