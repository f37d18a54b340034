"""The ``rosbag2`` metadata record each MCAP file carries, so a bare ``.mcap`` still says what bag it belongs to.

rosbag2's MCAP storage plugin (Jazzy, since rosbag2 0.25) writes into every file an MCAP Metadata record named
``rosbag2`` whose map holds ``ROS_DISTRO`` and ``serialized_metadata``: the YAML of what ``metadata.yaml``
holds under ``rosbag2_bagfile_information``. It writes one when the file opens and one just before it closes;
a reader takes the last. In a split bag each file's closing record describes the bag as it stood when that
file closed (the files so far, their counts). :class:`~bhr_learning.bags.writer.BagWriter` writes the same;
:func:`read_bag_record` reads it back (from the summary's metadata index, or by a scan when a file has no
summary). Before 0.25 (Humble, Iron) rosbag2 wrote the record with ``ROS_DISTRO`` alone; such a record gives
the distro and nothing else. See docs/design.md, "Experience on disk".
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from bhr_learning.bags.common import BagError
from bhr_learning.bags.mcap_records import MAGIC, RECORD_HEAD, McapError, Op, read_map, read_string

__all__ = [
    "RECORD_NAME",
    "ROS_DISTRO",
    "BagRecord",
    "BagRecordError",
    "parse_record",
    "read_bag_record",
    "record_items",
]

RECORD_NAME = "rosbag2"
ROS_DISTRO = "jazzy"
_FOOTER = struct.Struct("<BQQQI")  # opcode, length (20), summary start, summary offset start, summary CRC


class BagRecordError(BagError):
    """A ``rosbag2`` metadata record is there but cannot be read; the message names the file and the problem."""


@dataclass(frozen=True)
class BagRecord:
    """A parsed ``rosbag2`` record: the distro and the bag metadata (``rosbag2_bagfile_information``).

    ``info`` is empty for a record of rosbag2 before 0.25 (Humble, Iron), which holds only ``ROS_DISTRO``.
    """

    ros_distro: str
    info: dict[str, Any]

    @property
    def custom_data(self) -> dict[str, str]:
        return {str(k): str(v) for k, v in (self.info.get("custom_data") or {}).items()}

    @property
    def files(self) -> list[str]:
        return [Path(str(n)).name for n in self.info.get("relative_file_paths") or []]

    @property
    def topics(self) -> dict[str, dict[str, Any]]:
        """Topic name to its ``topic_metadata`` (type, QoS, type hash) with ``message_count`` added."""
        return {
            t["topic_metadata"]["name"]: {**t["topic_metadata"], "message_count": t.get("message_count", 0)}
            for t in self.info.get("topics_with_message_count") or []
        }

    @property
    def message_count(self) -> int:
        return int(self.info.get("message_count", 0))


def record_items(info: dict[str, Any], ros_distro: str = ROS_DISTRO) -> dict[str, str]:
    """The map of a ``rosbag2`` record for ``info`` (the bag metadata under ``rosbag2_bagfile_information``)."""
    text = yaml.safe_dump(info, default_flow_style=False, sort_keys=False)
    return {"ROS_DISTRO": ros_distro, "serialized_metadata": text}


def parse_record(items: dict[str, str], where: str) -> BagRecord:
    """A :class:`BagRecord` from a record's map; BagRecordError naming ``where`` if it is not rosbag2 metadata."""
    text = items.get("serialized_metadata")
    if text is None:
        if items.get("ROS_DISTRO"):  # what rosbag2 before 0.25 (Humble, Iron) writes: the distro alone
            return BagRecord(items["ROS_DISTRO"], {})
        raise BagRecordError(f"{where}: the rosbag2 metadata record has neither serialized_metadata nor ROS_DISTRO")
    try:
        info = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise BagRecordError(f"{where}: the rosbag2 record's serialized_metadata is not YAML: {exc}") from None
    if isinstance(info, dict) and "rosbag2_bagfile_information" in info:  # tolerate the metadata.yaml wrapping
        info = info["rosbag2_bagfile_information"]
    topics = info.get("topics_with_message_count") if isinstance(info, dict) else None
    if not isinstance(topics, list) or not all(
        isinstance(t, dict) and isinstance(t.get("topic_metadata"), dict) and "name" in t["topic_metadata"]
        for t in topics
    ):
        raise BagRecordError(
            f"{where}: the rosbag2 record's serialized_metadata is not bag metadata "
            "(expected a mapping with a topics_with_message_count list)"
        )
    if not isinstance(info.get("custom_data") or {}, dict):
        raise BagRecordError(f"{where}: the rosbag2 record's custom_data is not a mapping")
    distro = items.get("ROS_DISTRO") or str(info.get("ros_distro") or "")
    return BagRecord(distro, info)


def _metadata_body(body: bytes) -> tuple[str, dict[str, str]]:
    name, pos = read_string(body, 0)
    items, _ = read_map(body, pos)
    return name, items


def _indexed_records(f: Any, size: int) -> list[tuple[int, int]] | None:
    """(offset, length) of every ``rosbag2`` metadata record the summary indexes; None if there is no summary."""
    if size < 8 + _FOOTER.size + 8:
        return None
    f.seek(size - 8 - _FOOTER.size)
    footer = f.read(_FOOTER.size + 8)
    if footer[-8:] != MAGIC or footer[0] != Op.FOOTER:
        return None
    _op, _length, summary_start, _offsets_start, _crc = _FOOTER.unpack(footer[:-8])
    end = size - 8 - _FOOTER.size
    if not summary_start or not 8 <= summary_start <= end:
        return None
    f.seek(summary_start)
    summary = f.read(end - summary_start)
    found = []
    pos = 0
    while pos + RECORD_HEAD.size <= len(summary):
        op, length = RECORD_HEAD.unpack_from(summary, pos)
        body = summary[pos + RECORD_HEAD.size : pos + RECORD_HEAD.size + length]
        if op == Op.METADATA_INDEX:
            offset, rec_length = struct.unpack_from("<QQ", body, 0)
            name, _ = read_string(body, 16)
            if name == RECORD_NAME:
                found.append((offset, rec_length))
        pos += RECORD_HEAD.size + length
    return found


def read_bag_record(path: str | os.PathLike[str]) -> BagRecord | None:
    """The last ``rosbag2`` record of an MCAP file, or None if it has none (older rosbag2, other writers).

    A file with a summary is read through its metadata index (as rosbag2 does); one without (cut off) is
    scanned from the start.

    Raises
    ------
    BagRecordError
        If the file has such a record but it does not parse.
    """
    path = Path(path)
    size = path.stat().st_size
    try:
        with open(path, "rb") as f:
            indexed = _indexed_records(f, size)
            if indexed is not None:
                if not indexed:
                    return None
                offset, length = indexed[-1]
                f.seek(offset)
                raw = f.read(length)
                op, body_length = RECORD_HEAD.unpack_from(raw, 0)
                if op != Op.METADATA or RECORD_HEAD.size + body_length > len(raw):
                    raise McapError(f"the metadata index points at byte {offset}, which holds no metadata record")
                _name, items = _metadata_body(raw[RECORD_HEAD.size : RECORD_HEAD.size + body_length])
                return parse_record(items, str(path))
    except (McapError, struct.error, UnicodeDecodeError) as exc:
        raise BagRecordError(f"{path}: the rosbag2 metadata record is unreadable: {exc}") from None
    from bhr_learning.bags.mcap_scan import scan_mcap

    try:
        records = [items for name, items in scan_mcap(path).metadata if name == RECORD_NAME]
    except McapError as exc:
        raise BagRecordError(f"{path}: {exc}") from None
    return parse_record(records[-1], str(path)) if records else None
