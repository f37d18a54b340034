"""The ``recorder`` node: the robot's experience, topic by topic, into a rosbag2 MCAP bag.

It subscribes RAW to the topics it is told (or every topic it discovers), with the QoS every publisher can
serve, and writes each message with its receive time on the node clock (sim time under ``use_sim_time``) as
the bag timestamp; header stamps stay inside the serialized bytes. Under sim time a message that arrives before
the first /clock (a transient-local sample handed over at matching, while the clock subscription has not matched
yet) is held and written with the first clock time, in the order received; one that never gets a clock is counted
(``bhr.recorder.before_first_clock``). The first /clock is logged (``sim clock running at T s``), so a caller
that must not lose the start of a session can wait for that line. A writer thread behind a bounded queue
(:class:`~bhr_learning.bags.writer.ThreadedBagWriter`) writes; a message that would overflow it is dropped
and counted (logged at the end, stored in the bag's ``custom_data``). A killed recorder loses at most the
last chunk (``bhr bag recover`` rebuilds the index); SIGINT/SIGTERM finalise the bag. A bad output path
fails at start naming ``output``; the bag directory appears with the first topic to record.
Parameters: :class:`~bhr_learning.bags.recording.RecorderParams`. See docs/design.md, "Experience on disk".
"""

from __future__ import annotations

from pathlib import Path

import rclpy.logging
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.topic_or_service_is_hidden import topic_or_service_is_hidden

from bhr_driver.node_utils import StartupError, declare_parameters, run_node
from bhr_learning.bags.common import BagError, topic_spec
from bhr_learning.bags.recording import (
    CLOCK_RUNNING,
    RecorderParams,
    closing_lines,
    default_output,
    output_problem,
)
from bhr_learning.bags.ros_types import MessageTypeError, message_class, qos_to_bag, recording_qos
from bhr_learning.bags.writer import BagWriter, ThreadedBagWriter


class RecorderError(StartupError):
    """The recorder cannot start or cannot go on writing (the message says why)."""


class Recorder(Node):
    """Subscribes raw to the selected topics and hands the bytes to the bag's writer thread."""

    def __init__(self) -> None:
        super().__init__("recorder")
        params = declare_parameters(self, RecorderParams)
        self._depth = params.qos_depth
        try:
            names = params.topic_names
            self._wanted = {self.resolve_topic_name(t) for t in names} if names else None
        except Exception as exc:  # rclpy raises its own InvalidTopicNameException
            raise RecorderError(f"parameter topics: {exc}") from None
        path = Path(params.output) if params.output else default_output()
        problem = output_problem(path)
        if problem is not None:
            raise RecorderError(f"parameter output: {problem}")
        self.bag_path = path
        self._bag_settings = params.bag_settings()
        self._queue_bytes = params.queue_bytes
        # The bag is created when the first topic is subscribed, so a recorder that never sees one leaves
        # no empty bag behind; the output path was checked above, so a bad one still fails at start.
        self._writer: ThreadedBagWriter | None = None
        self._topics: dict[int, str] = {}
        self._subscribed: set[str] = set()
        self._refused: set[str] = set()
        self._before_clock = 0  # messages that never got a bag time (sim time, no /clock until the end)
        self._held: list[tuple[int, bytes]] = []  # received before the first /clock, written once it comes
        self._held_bytes = 0
        self._sim_time = self.get_parameter("use_sim_time").value
        self._clock_logged = False
        self.summary = None
        what = "every topic" if self._wanted is None else ", ".join(sorted(self._wanted))
        self.get_logger().info(f"recording {what} into {path}")
        self._discover()
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(params.discovery_period_s, self._discover, clock=steady)

    # -- discovery --------------------------------------------------------------------------------
    def _discover(self) -> None:
        if self._writer is not None and self._writer.error is not None:
            raise RecorderError(f"writing {self.bag_path} failed: {self._writer.error}")
        now = self.get_clock().now().nanoseconds
        if self._held:
            self._release_held(now)
        if self._sim_time and now and not self._clock_logged:
            self._clock_logged = True
            self.get_logger().info(f"{CLOCK_RUNNING} at {now / 1e9:.3f} s")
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
                self._hold(topic_id, data)
                return
            if self._held:
                self._release_held(stamp)
            put(topic_id, stamp, data)

        return on_message

    def _hold(self, topic_id: int, data: bytes) -> None:
        """Keep a message that came before the first /clock (up to the writer queue's size; beyond, counted)."""
        if self._held_bytes + len(data) > self._queue_bytes:
            self._before_clock += 1
            return
        self._held.append((topic_id, data))
        self._held_bytes += len(data)

    def _release_held(self, stamp: int) -> None:
        """Write the held messages with the first clock time ``stamp`` (nothing while the clock is still 0)."""
        if stamp == 0:
            return
        assert self._writer is not None  # a message is held only on a subscription, made with the writer
        for topic_id, data in self._held:
            self._writer.put(topic_id, stamp, data)
        self._held.clear()
        self._held_bytes = 0

    # -- end --------------------------------------------------------------------------------------
    def finish(self) -> None:
        """Drain the queue, finalise the bag and log what was recorded and dropped per topic."""
        # The closing lines go to stderr and the log file only: the context may already be shut down, and a node
        # logger would then try (and fail) to publish to /rosout.
        logger = rclpy.logging.get_logger(f"{self.get_name()}.bag")
        writer = self._writer
        if writer is None:
            logger.info(f"no topic to record appeared; no bag written at {self.bag_path}")
            return
        if self._held:  # run_node calls finish before the node is destroyed: its clock is still readable
            self._release_held(self.get_clock().now().nanoseconds)
            self._before_clock += len(self._held)  # still held: /clock never came
            self._held.clear()
        dropped = {self._topics[t]: n for t, n in writer.dropped.items() if n}
        if dropped or self._before_clock:
            writer.writer.custom_data["bhr.recorder.dropped"] = ", ".join(f"{t}={n}" for t, n in dropped.items())
            writer.writer.custom_data["bhr.recorder.before_first_clock"] = str(self._before_clock)
        try:
            self.summary = writer.close()
        except BagError as exc:
            logger.error(f"{exc}; run `bhr bag recover {self.bag_path}`")
            return
        for line in closing_lines(self.summary, dropped, self._before_clock):
            logger.info(line)


def main(args: list[str] | None = None) -> None:
    run_node(Recorder, args=args, cleanup=lambda node: node.finish(), params=RecorderParams)


if __name__ == "__main__":
    main()
