"""What the bag writer, reader and recovery share: the one error type, message types and QoS as a bag stores them.

A bag names each topic's type (``sensor_msgs/msg/Image``), carries its message definition and RIHS01 hash
(so it decodes without ROS) and its publishers' offered QoS as rosbags ``Qos`` tuples, stored as YAML text
in each MCAP channel and as dicts in ``metadata.yaml``. See docs/design.md, "Experience on disk".
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache
from typing import Any

import yaml

__all__ = [
    "BagError",
    "TopicSpec",
    "base_typestore",
    "parse_qos",
    "qos_dicts",
    "qos_profile",
    "qos_text",
    "topic_spec",
]


class BagError(RuntimeError):
    """A bag cannot be read or written; the message names the file and the problem."""


# -- types and QoS ----------------------------------------------------------------------------------
@cache
def base_typestore() -> Any:
    """rosbags' ROS 2 Jazzy type store (one per process; bags with other types get their own copy)."""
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


def qos_dicts(profiles: Sequence[Any]) -> list[dict[str, Any]]:
    """QoS profiles as the dicts ``metadata.yaml`` (version 9) lists under ``offered_qos_profiles``."""
    from rosbags.rosbag2.metadata import dump_qos_v9

    return [dict(d) for d in dump_qos_v9(list(profiles))]


def qos_text(profiles: Sequence[Any]) -> str:
    """QoS profiles as the YAML text stored in an MCAP channel's ``offered_qos_profiles``."""
    dicts = qos_dicts(profiles)
    return yaml.safe_dump(dicts, default_flow_style=False, sort_keys=False).strip() if dicts else ""


def parse_qos(text: str | list[Any]) -> tuple[Any, ...]:
    """Offered QoS profiles back from a channel's YAML text or metadata.yaml's list (empty: none)."""
    from rosbags.rosbag2.metadata import parse_qos as rosbags_parse_qos

    return tuple(rosbags_parse_qos(text)) if text else ()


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
    store = base_typestore()
    if msgtype not in store.fielddefs:
        return TopicSpec(name, msgtype, tuple(qos))
    msgdef, _ = store.generate_msgdef(msgtype, ros_version=2)
    return TopicSpec(name, msgtype, tuple(qos), msgdef, store.hash_rihs01(msgtype))
