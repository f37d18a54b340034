"""The ``learner`` executable: the ROS node that trains a stage from a bag on request, or the command line.

``learner stage1|stage2 ...`` (a subcommand first) is the command line, :mod:`bhr_learning.learner_cli`;
without one (``learner --ros-args ...``) it runs the node ``learner``:

- ``~/train`` (std_srvs/Trigger) starts a job (:class:`bhr_learning.learner.TrainingJob`, a worker thread) on
  parameter ``bag`` for stage ``stage`` (1 or 2) into ``out`` and answers at once: success = started (false,
  with the reason, when a job runs or the bag is missing). Every parameter is live: a ``ros2 param set`` is
  checked at once (range, choices) and the next ``~/train`` uses it; a running job keeps the values it started with.
- ``~/status`` (std_srvs/Trigger): success = the last job succeeded; the message starts with ``idle``,
  ``running``, ``succeeded`` or ``failed``, then the latest progress line, the result or the error.
- ``~/progress`` (std_msgs/String, latched): the job's milestones, each also logged.

See docs/design.md, "Nodes".
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path

from rclpy.node import Node
from std_srvs.srv import Trigger

from bhr_driver.node_utils import LiveParameters, ProgressReporter, declare_parameters, run_node
from bhr_driver.params import param
from bhr_learning.datasets import ALIGNMENT_RULES, TIME_SOURCES
from bhr_learning.learner import LearnerError, TrainingJob, TrainingOptions
from bhr_learning.learner_cli import cli
from bhr_learning.stage1 import AUTO_READOUTS


@dataclass(frozen=True)
class LearnerParams:
    """The learner node's parameters (config/learner.yaml)."""

    bag: str = param("", "Bag to train from (directory or .mcap)", live=True)
    more_bags: list[str] = param(
        [""], "Stage 1: further babbling bags learned together with bag; [''] = none", live=True
    )
    stage: int = param(1, "Stage to train: 1 (body schema) or 2 (limits, PONNET)", value_range=(1, 2), live=True)
    out: str = param("", "Output folder; '' = $BHR_RUN_DIR/stage<N>", live=True)
    seed: int = param(0, "Seed of every stochastic step", value_range=(0, 2**31 - 1), live=True)
    readout: str = param(
        "auto",
        "Stage 1 readout: auto (the one the evidence supports), curvature, effects, study",
        choices=AUTO_READOUTS,
        live=True,
    )
    period_s: float = param(0.125, "Stage 1 babbling period T (s)", value_range=(0.001, 10.0), live=True)
    steps_per_trial: int = param(
        0, "Stage 1: at most this many steps per trial; 0 = until the trial ends", value_range=(0, 100000), live=True
    )
    alignment: str = param(
        "nearest", f"Stage 1 alignment rule: {', '.join(ALIGNMENT_RULES)}", choices=ALIGNMENT_RULES, live=True
    )
    tolerance_s: float = param(0.05, "Stage 1 alignment tolerance (s)", value_range=(0.0, 10.0), live=True)
    time_source: str = param("header", f"Stage 1 row times: {', '.join(TIME_SOURCES)}", choices=TIME_SOURCES, live=True)
    epochs: int = param(1000, "Stage 2 PONNET epochs", value_range=(1, 1_000_000), live=True)
    hidden: int = param(100, "Stage 2 PONNET hidden neurons", value_range=(1, 100000), live=True)

    def job(self, namespace: str) -> tuple[int, str, Path, TrainingOptions]:
        """``(stage, bag, out, options)`` of the job these parameters ask for (LearnerError if out is unknown)."""
        out = self.out
        if not out:
            run_dir = os.environ.get("BHR_RUN_DIR")
            if not run_dir:
                raise LearnerError("parameter out is empty and BHR_RUN_DIR is not set; name an output folder")
            out = str(Path(run_dir) / f"stage{self.stage}")
        options = TrainingOptions(
            seed=self.seed,
            readout=self.readout,
            period_s=self.period_s,
            steps_per_trial=self.steps_per_trial or None,
            alignment=self.alignment,
            tolerance_s=self.tolerance_s,
            time_source=self.time_source,
            namespace=namespace,
            more_bags=[b for b in self.more_bags if b],
            epochs=self.epochs,
            hidden=self.hidden,
        )
        return self.stage, self.bag, Path(out), options


class Learner(Node):
    """``~/train`` starts a job in a worker thread; ``~/status`` reports it; ``~/progress`` follows it."""

    def __init__(self) -> None:
        super().__init__("learner")
        self.params = LiveParameters(self, declare_parameters(self, LearnerParams))
        self._job = TrainingJob(ProgressReporter(self), self._on_end)
        self.create_service(Trigger, "~/train", self._on_train)
        self.create_service(Trigger, "~/status", self._on_status)
        self.get_logger().info("learner ready: call ~/train to start a job, ~/status to follow it")

    def _on_train(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success = False
        if self._job.running:
            response.message = f"a job is already running: {self._job.status()[1]}"
            return response
        try:
            response.message = self._job.start(*self.params.values.job(self.get_namespace()))
            response.success = True
        except LearnerError as exc:
            response.message = f"not started: parameter bag/out: {exc}"
            self.get_logger().error(response.message)
        return response

    def _on_end(self, state: str, text: str, trace: str | None) -> None:
        if trace is not None:
            self.get_logger().error(trace)
        log = self.get_logger().info if state == "succeeded" else self.get_logger().error
        log(f"training {state}: {text}")

    def _on_status(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success, response.message = self._job.status()
        return response


CLI_NOTES = ("", "or, without ROS: learner stage1|stage2 --bag BAG --out DIR ... (learner stage1 --help)")


def main(args: list[str] | None = None) -> None:
    """``learner stage1|stage2 ...`` (CLI), or the ``learner`` node when no subcommand comes first."""
    argv = sys.argv[1:] if args is None else list(args)
    if argv and argv[0] not in ("--ros-args", "-h", "--help"):
        sys.exit(cli(argv))
    run_node(Learner, args=args, params=LearnerParams, notes=CLI_NOTES)


if __name__ == "__main__":
    main()
