"""The ``recorder`` node: the robot's experience, topic by topic, into a rosbag2 MCAP bag.

Every stage learns from bags this node writes. It subscribes RAW (serialized) to the topics it is told
(or every topic it discovers), so recording never deserializes a message; each message is written with
its receive time on the node clock (sim time under ``use_sim_time``) as the bag timestamp, and header
stamps stay untouched inside the serialized bytes. Subscriptions use the QoS every publisher on the topic
can serve (reliable only if all publishers are; transient-local only if all are), like rosbag2.

Writing happens in a writer thread behind a bounded queue (:class:`~bhr_learning.bags.ThreadedBagWriter`),
so a 30 Hz image stream never blocks the executor; a message that would overflow the queue is dropped
and counted, and the counts are logged at the end and stored in the bag's ``custom_data``. The bag file
layout (chunks of ``chunk_size_kb`` or ``chunk_period_s``, whichever comes first, each written whole with
its CRC; ``metadata.yaml`` from the start) means a recorder killed by SIGKILL or a power loss loses at most
the last chunk; ``bhr bag recover`` rebuilds the index. On SIGINT/SIGTERM the bag is finalised.

The output path is checked at start (a bad one fails naming ``output``); the bag directory itself is
created when the first topic to record appears, so a recorder that never sees one leaves nothing behind.

Single-threaded executor (run_node's default): callbacks only copy bytes into the queue, and rclpy's
MultiThreadedExecutor busy-spins under sim time (docs/design.md).
"""

from __future__ import annotations

import os
from datetime import datetime
from pathlib import Path

import rclpy.logging
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.topic_or_service_is_hidden import topic_or_service_is_hidden

from bhr_driver.node_utils import StartupError, descriptor, run_node
from bhr_learning.bags import BagError, BagWriter, ThreadedBagWriter, topic_spec
from bhr_learning.ros_types import MessageTypeError, message_class, qos_to_bag, recording_qos


class RecorderError(StartupError):
    """The recorder cannot start or cannot go on writing (the message says why)."""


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


def _check_output(path: Path) -> None:
    """Fail at start, naming the parameter, if the bag could not be created at ``path``."""
    if path.exists() and (not path.is_dir() or any(path.iterdir())):
        raise RecorderError(f"parameter output: {path} exists already and is not an empty directory")
    parent = path
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise RecorderError(f"parameter output: cannot create {path} ({parent} is not a writable directory)")


class Recorder(Node):
    """Subscribes raw to the selected topics and hands the bytes to the bag's writer thread."""

    def __init__(self) -> None:
        super().__init__("recorder")
        p = self.declare_parameter
        output = p(
            "output",
            "",
            descriptor("Bag directory to create; '' = $BHR_RUN_DIR/bags/recording_<time>, else ./rosbag2_<time>"),
        ).value
        topics = p(
            "topics",
            [""],
            descriptor("Topics to record (relative names resolve in the node's namespace); [''] = every topic seen"),
        ).value
        split_size_mb = p(
            "split_size_mb",
            0.0,
            descriptor("Start a new .mcap file in the bag after this many MB (0 = no split)", float_range=(0.0, 1e6)),
        ).value
        split_duration_s = p(
            "split_duration_s",
            0.0,
            descriptor("Start a new .mcap file after this much bag time (0 = no split)", float_range=(0.0, 1e6)),
        ).value
        storage = p("storage", "mcap", descriptor("Storage format; only 'mcap'")).value
        chunk_size_kb = p(
            "chunk_size_kb",
            1024,
            descriptor("MCAP chunk size: a crash loses at most one chunk", int_range=(4, 65536)),
        ).value
        chunk_period_s = p(
            "chunk_period_s",
            0.5,
            descriptor("Write a chunk once it is this old even if not full (0 = when full)", float_range=(0.0, 60.0)),
        ).value
        fsync = p("fsync", True, descriptor("fsync every chunk, so a power loss keeps every written chunk")).value
        queue_help = "Bound on the bytes waiting for the writer thread; beyond it messages are dropped (counted)"
        queue_size_mb = p("queue_size_mb", 256, descriptor(queue_help, int_range=(1, 65536))).value
        qos_depth = p(
            "qos_depth", 100, descriptor("History depth of each recording subscription", int_range=(1, 100000))
        ).value
        self._discovery_period = p(
            "discovery_period_s",
            0.5,
            descriptor("How often the graph is checked for new topics", float_range=(0.05, 60.0)),
        ).value
        metadata_help = "Rewrite metadata.yaml at most this often while recording (0 = at start, splits, end)"
        metadata_period_s = p("metadata_period_s", 2.0, descriptor(metadata_help, float_range=(0.0, 3600.0))).value
        if storage != "mcap":
            raise RecorderError(f"parameter storage: {storage!r} is not supported; expected 'mcap'")
        self._depth = qos_depth
        names = [t for t in topics if t]
        try:
            self._wanted = {self.resolve_topic_name(t) for t in names} if names else None
        except Exception as exc:  # rclpy raises its own InvalidTopicNameException
            raise RecorderError(f"parameter topics: {exc}") from None
        path = Path(output) if output else default_output()
        _check_output(path)
        self.bag_path = path
        self._bag_settings = {
            "chunk_size": chunk_size_kb * 1024,
            "chunk_period_s": chunk_period_s,
            "split_size": int(split_size_mb * 1e6),
            "split_duration_ns": int(split_duration_s * 1e9),
            "fsync": fsync,
            "metadata_period_s": metadata_period_s,
        }
        self._queue_bytes = queue_size_mb * 1024 * 1024
        # The bag is created when the first topic is subscribed, so a recorder that never sees one leaves
        # no empty bag behind; the output path was checked above, so a bad one still fails at start.
        self._writer: ThreadedBagWriter | None = None
        self._topics: dict[int, str] = {}
        self._subscribed: set[str] = set()
        self._refused: set[str] = set()
        self._before_clock = 0
        self._sim_time = self.get_parameter("use_sim_time").value
        self.summary = None
        what = "every topic" if self._wanted is None else ", ".join(sorted(self._wanted))
        self.get_logger().info(f"recording {what} into {path}")
        self._discover()
        self.create_timer(self._discovery_period, self._discover, clock=Clock(clock_type=ClockType.STEADY_TIME))

    # -- discovery --------------------------------------------------------------------------------
    def _discover(self) -> None:
        if self._writer is not None and self._writer.error is not None:
            raise RecorderError(f"writing {self.bag_path} failed: {self._writer.error}")
        for name, types in self.get_topic_names_and_types():
            if name in self._subscribed or name in self._refused:
                continue
            if self._wanted is not None and name not in self._wanted:
                continue
            if self._wanted is None and topic_or_service_is_hidden(name):
                continue
            if len(types) != 1:
                self._refuse(name, f"it carries {len(types)} types ({', '.join(types)}); a bag topic has one")
                continue
            publishers = self.get_publishers_info_by_topic(name)
            if not publishers:
                continue  # only subscribers so far: the QoS to match is not known yet
            self._subscribe(name, types[0], publishers)

    def _refuse(self, name: str, why: str) -> None:
        self._refused.add(name)
        self.get_logger().warning(f"not recording {name}: {why}")

    def _subscribe(self, name: str, type_name: str, publishers: list) -> None:
        try:
            cls = message_class(type_name)
        except MessageTypeError as exc:
            self._refuse(name, str(exc))
            return
        offered = [p.qos_profile for p in publishers]
        qos = recording_qos(offered, self._depth)
        spec = topic_spec(name, type_name, [qos_to_bag(q) for q in offered])
        if not spec.defined:
            self.get_logger().warning(
                f"{name}: {type_name} is not in the ROS 2 Jazzy type store; the bag replays but cannot be decoded "
                "without ROS"
            )
        if self._writer is None:
            try:
                bag = BagWriter(self.bag_path, **self._bag_settings)
            except (BagError, OSError) as exc:
                raise RecorderError(f"parameter output: {exc}") from None
            self._writer = ThreadedBagWriter(bag, max_queue_bytes=self._queue_bytes)
        topic_id = self._writer.add_topic(spec)
        self._topics[topic_id] = name
        self._subscribed.add(name)
        self.create_subscription(cls, name, self._callback(topic_id), qos, raw=True)
        self.get_logger().info(
            f"recording {name} [{type_name}] {qos.reliability.name.lower()}, {qos.durability.name.lower()}, "
            f"{len(publishers)} publisher(s)"
        )

    def _callback(self, topic_id: int):
        clock = self.get_clock()
        assert self._writer is not None
        put = self._writer.put

        def on_message(data: bytes) -> None:
            stamp = clock.now().nanoseconds
            if stamp == 0 and self._sim_time:
                # Sim time before the first /clock: no meaningful bag time to give this message.
                self._before_clock += 1
                return
            put(topic_id, stamp, data)

        return on_message

    # -- end --------------------------------------------------------------------------------------
    def finish(self) -> None:
        """Drain the queue, finalise the bag and log what was recorded and dropped per topic."""
        # By now the context is shut down: a node logger would try (and fail) to publish to /rosout.
        logger = rclpy.logging.get_logger(f"{self.get_name()}.bag")
        writer = self._writer
        if writer is None:
            logger.info(f"no topic to record appeared; no bag written at {self.bag_path}")
            return
        dropped = {self._topics[t]: n for t, n in writer.dropped.items() if n}
        if dropped or self._before_clock:
            writer.writer.custom_data["bhr.recorder.dropped"] = ", ".join(f"{t}={n}" for t, n in dropped.items())
            writer.writer.custom_data["bhr.recorder.before_first_clock"] = str(self._before_clock)
        try:
            self.summary = writer.close()
        except BagError as exc:
            logger.error(f"{exc}; run `bhr bag recover {self.bag_path}`")
            return
        total_dropped = sum(dropped.values())
        logger.info(
            f"bag {self.summary.path} closed: {self.summary.message_count} messages in "
            f"{len(self.summary.files)} file(s), {total_dropped} dropped (writer queue full)"
            + (f", {self._before_clock} received before the first /clock" if self._before_clock else "")
        )
        for topic, count in sorted(self.summary.counts.items()):
            extra = f" (dropped {dropped[topic]})" if topic in dropped else ""
            logger.info(f"  {topic}: {count} messages{extra}")


def main(args: list[str] | None = None) -> None:
    run_node(Recorder, args=args, cleanup=lambda node: node.finish())


if __name__ == "__main__":
    main()
