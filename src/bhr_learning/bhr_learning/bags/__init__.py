"""Experience on disk: rosbag2 bags written, read, summarised and recovered, and the nodes that record and replay them.

The ``recorder`` node writes every stage's bags, :mod:`bhr_learning.datasets` and the learner read them,
``bhr bag play`` replays them. A bag is a rosbag2 directory (``metadata.yaml`` version 9 plus
``<name>_<n>.mcap`` files); a bare ``.mcap`` file reads as well. From the bytes up:
:mod:`~bhr_learning.bags.mcap_records`, :mod:`~bhr_learning.bags.mcap_writer`, :mod:`~bhr_learning.bags.mcap_scan`;
:mod:`~bhr_learning.bags.common`, :mod:`~bhr_learning.bags.bag_record` (the ``rosbag2`` record in each file),
:mod:`~bhr_learning.bags.writer`, :mod:`~bhr_learning.bags.reader`,
:mod:`~bhr_learning.bags.info`, :mod:`~bhr_learning.bags.recover`; the ROS edges, imported only where rclpy
runs: :mod:`~bhr_learning.bags.ros_types`, :mod:`~bhr_learning.bags.recorder_node`,
:mod:`~bhr_learning.bags.player`, :mod:`~bhr_learning.bags.cli` (``bhr bag info/play/recover``).

This package namespace is ROS-free: it re-exports the public API of the ROS-free modules.
See docs/design.md, "Experience on disk".
"""

from bhr_learning.bags.common import BagError, TopicSpec, qos_profile, topic_spec
from bhr_learning.bags.info import BagInfo, bag_info
from bhr_learning.bags.reader import BagMessage, BagReader, TopicInfo, open_bag
from bhr_learning.bags.recover import RecoveryReport, recover_bag
from bhr_learning.bags.writer import BagSummary, BagWriter, ThreadedBagWriter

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
