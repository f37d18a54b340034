"""The ``learner`` command line: ``learner stage1|stage2 --bag BAG --out DIR [...]``, ROS-free.

``learner stage1 --bag BAG [--more-bag BAG ...] --out DIR [--seed N] [--readout NAME] [...]`` runs
:func:`bhr_learning.learner.train_stage1` on one or more babbling sessions (writes ``DIR/body_schema.yaml`` and
``DIR/babbling_data.csv``);
``learner stage2 --bag BAG --out DIR [--seed N] [--epochs N] [--hidden N] [--namespace NS]`` runs
:func:`bhr_learning.learner.train_stage2`. Prints progress lines (``[learner] ...``, unless ``--quiet``) and
a one-paragraph result. Exit status 0 on success, 1 on an error (a missing or unreadable bag, a missing
topic: one line naming it), 2 on a usage error. Without a subcommand the ``learner`` executable runs the
node instead (:mod:`bhr_learning.learner_node`).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from bhr_learning.datasets import ALIGNMENT_RULES, TIME_SOURCES
from bhr_learning.learner import LearnerError, Progress, TrainingOptions, train

__all__ = ["cli", "options_from", "parser"]


def parser() -> argparse.ArgumentParser:
    """The ``learner`` argument parser (defaults = :class:`~bhr_learning.learner.TrainingOptions`)."""
    d = TrainingOptions()
    result = argparse.ArgumentParser(
        prog="learner",
        description="Train a learning stage from a recorded bag. Without a subcommand (learner --ros-args ...) it "
        "runs as the ROS node 'learner' with the services ~/train and ~/status.",
    )
    sub = result.add_subparsers(dest="stage", required=True, metavar="{stage1,stage2}")
    s1 = sub.add_parser("stage1", help="body schema from a babbling bag (writes body_schema.yaml)")
    s2 = sub.add_parser("stage2", help="limits and PONNET from an exploration bag")
    for p in (s1, s2):
        p.add_argument("--bag", required=True, help="bag directory (or .mcap file)")
        p.add_argument("--out", required=True, help="output folder (created)")
        p.add_argument("--seed", type=int, default=d.seed, help=f"seed of every stochastic step (default {d.seed})")
        p.add_argument("--quiet", action="store_true", help="print only the result")
    s1.add_argument(
        "--more-bag",
        action="append",
        default=[],
        metavar="BAG",
        help="a further babbling session of the same robot, learned together with --bag (repeatable)",
    )
    s1.add_argument(
        "--readout", default=d.readout, help="stage 1 readout (default auto: the one the evidence supports)"
    )
    s1.add_argument("--period", type=float, default=d.period_s, help=f"babbling period T in s (default {d.period_s})")
    s1.add_argument("--steps-per-trial", type=int, default=None, help="at most this many steps per trial")
    s1.add_argument("--joints", default="", help="comma-separated joint columns (default: robot description order)")
    s1.add_argument("--alignment", choices=ALIGNMENT_RULES, default=d.alignment, help="how streams meet the steps")
    s1.add_argument(
        "--tolerance", type=float, default=d.tolerance_s, help=f"alignment tolerance in s (default {d.tolerance_s})"
    )
    s1.add_argument("--time-source", choices=TIME_SOURCES, default=d.time_source, help="header stamps or bag times")
    s1.add_argument("--namespace", default=d.namespace, help="namespace of the robot's topics (default /)")
    s1.add_argument("--trial-topic", default=d.trial_topic, help=f"trial boundary topic (default {d.trial_topic})")
    s1.add_argument("--robot-description", default="", help="robot description YAML (default config/robot.yaml)")
    s2.add_argument("--epochs", type=int, default=d.epochs, help="PONNET training epochs (the study: 1000)")
    s2.add_argument("--hidden", type=int, default=d.hidden, help="PONNET hidden neurons (the study: 100)")
    s2.add_argument("--namespace", default=d.namespace, help="namespace of the robot's topics (default /)")
    return result


def options_from(args: argparse.Namespace) -> TrainingOptions:
    """The training options parsed ``args`` ask for (stage 1 or stage 2 options, the rest at their defaults)."""
    if args.stage == "stage1":
        return TrainingOptions(
            seed=args.seed,
            readout=args.readout,
            period_s=args.period,
            steps_per_trial=args.steps_per_trial,
            joint_names=[n.strip() for n in args.joints.split(",") if n.strip()] or None,
            alignment=args.alignment,
            tolerance_s=args.tolerance,
            time_source=args.time_source,
            namespace=args.namespace,
            trial_topic=args.trial_topic,
            robot_description=args.robot_description,
            more_bags=list(args.more_bag),
        )
    return TrainingOptions(seed=args.seed, epochs=args.epochs, hidden=args.hidden, namespace=args.namespace)


def cli(argv: Sequence[str]) -> int:
    """``learner stage1|stage2 ...``; returns the exit status (argparse exits with 2 on a usage error)."""
    args = parser().parse_args(list(argv))

    def emit(line: str) -> None:
        if not args.quiet:
            print(f"[learner] {line}", flush=True)

    try:
        result = train(int(args.stage[-1]), args.bag, args.out, options=options_from(args), progress=Progress(emit))
    except LearnerError as exc:
        print(f"learner: error: {exc}", file=sys.stderr, flush=True)
        return 1
    print(result["summary"], flush=True)
    return 0
