"""``bhr bag play``: publish a bag's messages again with their original timing.

Replay is how a recorded session is fed back into perception or learning nodes (say, the recorded
``camera/image_raw`` into a fresh ``egomotion`` node). Messages are published serialized, exactly the
bytes that were recorded (rclpy's ``Publisher.publish`` accepts ``bytes`` and hands them to
``publish_raw``), from publishers created with the Python message class named by the bag's type
(``sensor_msgs/msg/Image`` -> ``sensor_msgs.msg.Image``) and the QoS the recorded publishers offered.

Timing: message k goes out at ``start + (t_k - t_0) / rate`` on the wall clock (monotonic); sleeping is
only ever until the next message or the next /clock tick. ``clock_hz > 0`` publishes ``/clock`` from the
bag time (starting at the bag's first timestamp, before any message), so nodes started with
``use_sim_time:=true`` run on the bag's time; a recorded ``/clock`` topic is then not replayed.
``wait_subscribers`` makes the player wait, with a deadline, until that many subscriptions have matched
its publishers (summed over the played topics) instead of sleeping and hoping discovery is done.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from bhr_learning.bags.reader import BagReader

__all__ = ["PlayError", "PlayOptions", "PlayReport", "parse_remaps", "play_bag"]


class PlayError(RuntimeError):
    """Replay cannot start or was cut short; the message says why."""


# Plausibility limits of the options: beyond them a replay would never end, never start, or spin (a /clock
# at 1e9 Hz is a busy loop; a rate of 1e-300 overflows the wall-clock schedule).
#: Accepted playback speed factors.
RATE_RANGE = (1e-3, 1e3)
#: Accepted /clock publishing rates, Hz (0 = off).
CLOCK_HZ_RANGE = (0.1, 1000.0)
#: Longest accepted --wait-timeout, s.
MAX_WAIT_TIMEOUT_S = 3600.0


@dataclass(frozen=True)
class PlayOptions:
    """How to replay a bag.

    Attributes
    ----------
    rate : float
        Playback speed factor (2 = twice as fast).
    topics : sequence of str, optional
        Topics to play (absolute or relative to /); None = all.
    remap : dict
        Bag topic -> topic to publish on.
    clock_hz : float
        Publish /clock from the bag time at this wall-clock rate; 0 = no /clock.
    wait_subscribers : int
        Wait until this many subscriptions have matched (summed over played topics) before playing.
    wait_timeout_s : float
        Deadline for that wait.
    qos_depth : int
        History depth of the player's publishers.
    """

    rate: float = 1.0
    topics: Sequence[str] | None = None
    remap: dict[str, str] = field(default_factory=dict)
    clock_hz: float = 0.0
    wait_subscribers: int = 0
    wait_timeout_s: float = 30.0
    qos_depth: int = 100

    def __post_init__(self) -> None:
        low, high = RATE_RANGE
        if not low <= self.rate <= high:
            raise PlayError(f"--rate must be within {low:g}-{high:g} (a speed factor), got {self.rate}")
        if not (self.clock_hz == 0 or CLOCK_HZ_RANGE[0] <= self.clock_hz <= CLOCK_HZ_RANGE[1]):
            low, high = CLOCK_HZ_RANGE
            raise PlayError(f"--clock must be 0 (off) or within {low:g}-{high:g} Hz, got {self.clock_hz}")
        if self.wait_subscribers < 0:
            raise PlayError(f"--wait-subscribers must be >= 0, got {self.wait_subscribers}")
        if not 0 <= self.wait_timeout_s <= MAX_WAIT_TIMEOUT_S:
            raise PlayError(f"--wait-timeout must be within 0-{MAX_WAIT_TIMEOUT_S:g} s, got {self.wait_timeout_s}")


@dataclass
class PlayReport:
    """What a replay published."""

    published: dict[str, int]
    wall_s: float
    bag_s: float
    clock_ticks: int = 0

    def format(self) -> str:
        total = sum(self.published.values())
        lines = [f"played {total} messages in {self.wall_s:.2f} s (bag span {self.bag_s:.2f} s)"]
        lines += [f"  {topic}: {n}" for topic, n in sorted(self.published.items())]
        if self.clock_ticks:
            lines.append(f"  /clock: {self.clock_ticks} ticks")
        return "\n".join(lines)


def _absolute(name: str) -> str:
    return name if name.startswith("/") else "/" + name


def parse_remaps(items: Sequence[str]) -> dict[str, str]:
    """``["old:=new", ...]`` -> ``{"/old": "new"}``; raises PlayError on a malformed item."""
    remap = {}
    for item in items:
        old, sep, new = item.partition(":=")
        if not sep or not old or not new:
            raise PlayError(f"--remap {item!r}: expected OLD:=NEW")
        remap[_absolute(old)] = new
    return remap


def play_bag(path: str | Path, options: PlayOptions, *, args: list[str] | None = None) -> PlayReport:
    """Replay a bag on the ROS graph of this process's environment (ROS_DOMAIN_ID etc.).

    Raises
    ------
    bhr_learning.bags.common.BagError
        The bag cannot be read.
    PlayError
        A topic is unknown or its type cannot be imported, or subscribers did not match in time.
    """
    import rclpy
    from rosgraph_msgs.msg import Clock

    from bhr_learning.bags.ros_types import MessageTypeError, message_class, playback_qos

    bag = BagReader(path)
    try:
        selected = list(bag.topics) if options.topics is None else [_absolute(t) for t in options.topics]
        unknown = [t for t in selected if t not in bag.topics]
        if unknown:
            raise PlayError(f"{bag.path}: no topic {', '.join(unknown)} in the bag; it has {', '.join(bag.topics)}")
        bad_remap = [t for t in options.remap if t not in bag.topics]
        if bad_remap:
            raise PlayError(f"--remap: {', '.join(bad_remap)} is not a topic of {bag.path}")
        if options.clock_hz and "/clock" in selected:
            selected.remove("/clock")  # the player's own /clock replaces the recorded one
        classes = {}
        for topic in selected:
            try:
                classes[topic] = message_class(bag.topics[topic].msgtype)
            except MessageTypeError as exc:
                raise PlayError(f"cannot replay {topic} from {bag.path}: {exc}") from None

        rclpy.init(args=args)
        node = rclpy.create_node("bag_player")
        try:
            publishers = {
                topic: node.create_publisher(
                    classes[topic],
                    options.remap.get(topic, topic),
                    playback_qos(bag.topics[topic].qos, options.qos_depth),
                )
                for topic in selected
            }
            clock_pub = None
            if options.clock_hz:
                from rclpy.qos import QoSProfile, ReliabilityPolicy

                # Reliable, depth 1 (as the simulation publishes it): serves reliable and best-effort readers.
                clock_qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
                clock_pub = node.create_publisher(Clock, "/clock", clock_qos)
            _wait_for_subscribers(publishers, options)
            return _play(bag, selected, publishers, clock_pub, Clock, options)
        finally:
            node.destroy_node()
            rclpy.try_shutdown()
    finally:
        bag.close()


def _wait_for_subscribers(publishers: dict, options: PlayOptions) -> None:
    if not options.wait_subscribers:
        return
    deadline = time.monotonic() + options.wait_timeout_s
    while True:
        counts = {t: p.get_subscription_count() for t, p in publishers.items()}
        if sum(counts.values()) >= options.wait_subscribers:
            return
        if time.monotonic() > deadline:
            seen = ", ".join(f"{p.topic_name}: {counts[t]}" for t, p in publishers.items())
            raise PlayError(
                f"only {sum(counts.values())} of {options.wait_subscribers} subscriptions matched within "
                f"{options.wait_timeout_s} s ({seen})"
            )
        time.sleep(0.02)


def _play(bag: BagReader, selected: list[str], publishers: dict, clock_pub, clock_type, options: PlayOptions):
    published: Counter[str] = Counter()
    bag_start = bag.start_ns
    rate = options.rate
    period = 1.0 / options.clock_hz if options.clock_hz else None
    ticks = 0
    wall_start = time.monotonic()
    next_tick = wall_start

    def tick(now: float, stamp: int | None = None) -> None:
        nonlocal ticks, next_tick
        if stamp is None:
            stamp = bag_start + int((now - wall_start) * rate * 1e9)
        msg = clock_type()
        msg.clock.sec, msg.clock.nanosec = divmod(stamp, 1_000_000_000)
        clock_pub.publish(msg)
        ticks += 1
        next_tick += period
        if next_tick < now:  # fell behind (a loaded machine): no burst of stale ticks
            next_tick = now + period

    if clock_pub is not None:
        tick(wall_start)
    last = bag_start
    for msg in bag.messages(selected):
        target = wall_start + (msg.timestamp - bag_start) / 1e9 / rate
        while True:
            now = time.monotonic()
            if clock_pub is not None and now >= next_tick:
                tick(now, min(msg.timestamp, bag_start + int((now - wall_start) * rate * 1e9)))
                continue
            if now >= target:
                break
            wake = target if clock_pub is None else min(target, next_tick)
            time.sleep(max(0.0, wake - now))
        publishers[msg.topic].publish(msg.data)
        published[msg.topic] += 1
        last = msg.timestamp
    wall = time.monotonic() - wall_start
    if clock_pub is not None:
        tick(time.monotonic(), last)  # the clock ends at the last message, not short of it
    # A reliable publisher destroyed right after publishing can discard what is still in flight.
    from rclpy.duration import Duration

    for pub in publishers.values():
        pub.wait_for_all_acked(Duration(seconds=5.0))
    return PlayReport(dict(published), wall, (last - bag_start) / 1e9, ticks)
