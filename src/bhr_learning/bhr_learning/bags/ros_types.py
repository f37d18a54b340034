"""ROS edges shared by the recorder and the player: message classes by type name, and QoS both ways.

A bag stores type names (``sensor_msgs/msg/Image``) and offered QoS as rosbags ``Qos`` tuples; rclpy needs
the Python message class and a ``QoSProfile``. The rules for choosing QoS are the ones rosbag2 uses:
record with the policy every publisher can serve (reliable only if all publishers are reliable,
transient-local only if all are), replay with the policy the recorded publishers offered.
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence
from typing import Any

from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy

__all__ = ["MessageTypeError", "message_class", "playback_qos", "qos_to_bag", "recording_qos"]


class MessageTypeError(LookupError):
    """A message type name cannot be imported as a Python message class."""


def message_class(type_name: str) -> type:
    """The rclpy message class for ``pkg/msg/Name`` (``sensor_msgs/msg/Image`` -> ``sensor_msgs.msg.Image``).

    Raises
    ------
    MessageTypeError
        Naming the type and why it cannot be imported (malformed name, package not installed, no such
        message in the package).
    """
    parts = type_name.split("/")
    if len(parts) != 3 or parts[1] != "msg" or not all(parts):
        raise MessageTypeError(f"message type {type_name!r} is not of the form package/msg/Name")
    package, _, name = parts
    try:
        module = importlib.import_module(f"{package}.msg")
    except ImportError as exc:
        raise MessageTypeError(
            f"message type {type_name}: the Python package {package!r} is not installed ({exc})"
        ) from None
    cls = getattr(module, name, None)
    if cls is None or not hasattr(cls, "_TYPE_SUPPORT"):
        raise MessageTypeError(f"message type {type_name}: {package}.msg has no message {name!r}")
    return cls


def _nanoseconds(duration: Any) -> int:
    return int(getattr(duration, "nanoseconds", 0))


def qos_to_bag(profile: QoSProfile) -> Any:
    """An rclpy QoSProfile as the rosbags ``Qos`` a bag stores in ``offered_qos_profiles``."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    def time(duration: Any) -> Any:
        sec, nsec = divmod(_nanoseconds(duration), 1_000_000_000)
        return QosTime(sec, nsec)

    return Qos(
        QosHistory(int(profile.history)),
        int(profile.depth),
        QosReliability(int(profile.reliability)),
        QosDurability(int(profile.durability)),
        time(profile.deadline),
        time(profile.lifespan),
        QosLiveliness(int(profile.liveliness)),
        time(profile.liveliness_lease_duration),
        bool(profile.avoid_ros_namespace_conventions),
    )


def recording_qos(offered: Sequence[QoSProfile], depth: int) -> QoSProfile:
    """The subscription QoS that matches every publisher in ``offered`` (rosbag2's rule).

    Reliable only if every publisher is reliable (a reliable subscription cannot match a best-effort
    publisher); transient-local only if every publisher is, so late-joining latched data is received.
    """
    reliable = bool(offered) and all(p.reliability == ReliabilityPolicy.RELIABLE for p in offered)
    latched = bool(offered) and all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
        liveliness=LivelinessPolicy.AUTOMATIC,
    )


def playback_qos(offered: Sequence[Any], depth: int) -> QoSProfile:
    """The publisher QoS for replaying a topic recorded with the rosbags ``Qos`` profiles ``offered``.

    Replays as the recorded publishers offered: reliable and transient-local when they all were, so
    subscribers that match the original publishers match the player. No recorded QoS means reliable,
    volatile (the ROS default).
    """
    from rosbags.interfaces import QosDurability, QosReliability

    reliable = not offered or all(q.reliability == QosReliability.RELIABLE for q in offered)
    latched = bool(offered) and all(q.durability == QosDurability.TRANSIENT_LOCAL for q in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )
