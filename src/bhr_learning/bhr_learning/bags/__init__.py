"""Experience on disk: rosbag2 bags written, read, summarised and recovered, and the nodes that record and replay them.

Every stage hands its experience on as bags: the ``recorder`` node writes them, :mod:`bhr_learning.datasets`
and the learner read them, ``bhr bag play`` replays them. A bag is a rosbag2 directory (``metadata.yaml``,
version 9, plus one or more ``<name>_<n>.mcap`` files) that a real ``ros2 bag play`` accepts; a bare
``.mcap`` file reads as well. The rooms, from the bytes up:

- :mod:`~bhr_learning.bags.mcap_records` (the MCAP record codec), :mod:`~bhr_learning.bags.mcap_writer`
  (files written chunk by chunk, so a crash loses at most the last chunk), :mod:`~bhr_learning.bags.mcap_scan`
  (files read back record by record after a crash);
- :mod:`~bhr_learning.bags.common` (BagError, TopicSpec, QoS as a bag stores it),
  :mod:`~bhr_learning.bags.writer` (BagWriter, ThreadedBagWriter, metadata.yaml),
  :mod:`~bhr_learning.bags.reader` (BagReader, open_bag), :mod:`~bhr_learning.bags.info` (bag_info),
  :mod:`~bhr_learning.bags.recover` (recover_bag);
- ROS edges, imported only where rclpy runs: :mod:`~bhr_learning.bags.ros_types`,
  :mod:`~bhr_learning.bags.recorder_node`, :mod:`~bhr_learning.bags.player` and :mod:`~bhr_learning.bags.cli`
  (``bhr bag info/play/recover``).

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
