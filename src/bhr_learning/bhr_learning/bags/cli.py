"""``bhr bag``: look into, replay and repair the bags the recorder writes.

``bhr bag info PATH``
    Topics, types, offered QoS, message counts, duration, start and end, custom data (a bag directory, or a bare
    ``.mcap``, which describes its bag through its ``rosbag2`` metadata record).
``bhr bag play PATH``
    Publish the messages again with their original timing (``--rate``, ``--topics``, ``--remap OLD:=NEW``,
    ``--clock [HZ]``, ``--wait-subscribers N`` with ``--wait-timeout S``), on the ROS domain of the
    environment (``ROS_DOMAIN_ID``).
``bhr bag recover PATH``
    Rebuild a bag cut off by SIGKILL or a power loss from its intact chunks (custom data and QoS from
    metadata.yaml or, without it, from the files' ``rosbag2`` records); reports what was recovered and what was lost.

Registered into the ``bhr`` command by :func:`add_bag_parser`.
"""

from __future__ import annotations

import argparse
import sys

from bhr_learning.bags.common import BagError
from bhr_learning.bags.info import bag_info
from bhr_learning.bags.player import PlayError, PlayOptions, parse_remaps, play_bag
from bhr_learning.bags.recover import recover_bag

__all__ = ["add_bag_parser"]


def _fail(command: str, exc: Exception) -> int:
    print(f"bhr bag {command}: {exc}", file=sys.stderr, flush=True)
    return 1


def cmd_info(args: argparse.Namespace) -> int:
    try:
        print(bag_info(args.path).format())
    except BagError as exc:
        return _fail("info", exc)
    return 0


def cmd_play(args: argparse.Namespace) -> int:
    try:
        options = PlayOptions(
            rate=args.rate,
            topics=args.topics,
            remap=parse_remaps(args.remap or []),
            clock_hz=args.clock or 0.0,
            wait_subscribers=args.wait_subscribers,
            wait_timeout_s=args.wait_timeout,
        )
        report = play_bag(args.path, options)
    except (BagError, PlayError) as exc:
        return _fail("play", exc)
    except KeyboardInterrupt:
        print("bhr bag play: interrupted", file=sys.stderr)
        return 130
    print(report.format(), flush=True)
    return 0


def cmd_recover(args: argparse.Namespace) -> int:
    try:
        print(recover_bag(args.path).format())
    except BagError as exc:
        return _fail("recover", exc)
    return 0


def add_bag_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add ``bag`` with its ``info``/``play``/``recover`` subcommands to a ``bhr`` subparsers object."""
    bag = subparsers.add_parser("bag", help="inspect, replay and recover rosbag2 MCAP bags")
    sub = bag.add_subparsers(dest="bag_command", required=True)

    info = sub.add_parser("info", help="topics, types, counts, duration, start and end of a bag")
    info.add_argument("path", help="bag directory or .mcap file")
    info.set_defaults(func=cmd_info)

    play = sub.add_parser("play", help="publish a bag's messages with their original timing")
    play.add_argument("path", help="bag directory or .mcap file")
    play.add_argument("--rate", type=float, default=1.0, help="speed factor (2 = twice as fast)")
    play.add_argument("--topics", nargs="+", metavar="TOPIC", help="play only these topics")
    play.add_argument("--remap", nargs="+", action="extend", metavar="OLD:=NEW", help="publish bag topic OLD on NEW")
    play.add_argument(
        "--clock",
        type=float,
        nargs="?",
        const=40.0,
        metavar="HZ",
        help="publish /clock from the bag time (default 40 Hz when given without a rate)",
    )
    play.add_argument(
        "--wait-subscribers",
        type=int,
        default=0,
        metavar="N",
        help="start once N subscriptions (summed over the played topics) have matched",
    )
    play.add_argument("--wait-timeout", type=float, default=30.0, metavar="S", help="deadline for --wait-subscribers")
    play.set_defaults(func=cmd_play)

    recover = sub.add_parser("recover", help="rebuild a cut-off bag's index and metadata.yaml")
    recover.add_argument("path", help="bag directory or .mcap file")
    recover.set_defaults(func=cmd_recover)
    return bag
