"""The ROS edges of bags: message classes by type name and the QoS rules for recording and replay.

No rclpy.init: these only import message classes and build QoSProfile objects.
"""

from __future__ import annotations

import pytest
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image

from bhr_learning.bags import qos_profile
from bhr_learning.bags.ros_types import MessageTypeError, message_class, playback_qos, qos_to_bag, recording_qos


def test_message_class_by_type_name():
    assert message_class("sensor_msgs/msg/Image") is Image
    for name, expected in [
        ("sensor_msgs/Image", "not of the form package/msg/Name"),
        ("no_such_pkg/msg/Thing", "'no_such_pkg' is not installed"),
        ("sensor_msgs/msg/Nope", "sensor_msgs.msg has no message 'Nope'"),
    ]:
        with pytest.raises(MessageTypeError, match=expected) as info:
            message_class(name)
        assert name in str(info.value)


def test_recording_qos_matches_every_publisher():
    reliable = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)
    best_effort = QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    assert recording_qos([reliable], 100).reliability == ReliabilityPolicy.RELIABLE
    assert recording_qos([reliable, best_effort], 100).reliability == ReliabilityPolicy.BEST_EFFORT
    assert recording_qos([latched], 100).durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert recording_qos([latched, reliable], 100).durability == DurabilityPolicy.VOLATILE
    assert recording_qos([reliable], 100).depth == 100


def test_qos_round_trips_through_the_bag_form():
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    stored = qos_to_bag(latched)
    assert stored.reliability.name == "RELIABLE" and stored.durability.name == "TRANSIENT_LOCAL"
    replay = playback_qos([stored], 10)
    assert replay.reliability == ReliabilityPolicy.RELIABLE and replay.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert playback_qos([qos_profile("best_effort")], 10).reliability == ReliabilityPolicy.BEST_EFFORT
    assert playback_qos([], 10).reliability == ReliabilityPolicy.RELIABLE
    with pytest.raises(ValueError, match="expected one of"):
        qos_profile("sometimes")
