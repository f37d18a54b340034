"""The ``explorer`` node: the ROS edge of stage 2's :class:`~bhr_learning.stage2.exploration.Exploration`.

From the first ``joint_states`` with every joint it publishes the planned pose on ``joint_commands`` every
``control_period_s`` (a back-off at once), writes ``limits.yaml`` into ``out`` after every stop and at the end,
and exits 0 (``stay_up``: holds the last pose). Milestones go to ``~/progress``. Node clock and joint_states
stamps; single-threaded on purpose (rclpy's MultiThreadedExecutor busy-spins under sim time).

Design: docs/design.md, "Stage 2: exploration, learned limits, PONNET".
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState

from bhr_driver.node_utils import ProgressReporter, StartupError, declare_parameters, finish, run_node
from bhr_driver.robot_model import RobotDescription, RobotDescriptionError
from bhr_learning.stage2.exploration import Exploration
from bhr_learning.stage2.explorer_params import ExplorerParams
from bhr_learning.stage2.limits import LearnedLimits, LimitsError, read_limits, write_limits
from bhr_learning.stage2.stops import StopEvent


class ExplorerError(StartupError):
    """The explorer cannot start (the message names the parameter)."""


def state_arrays(msg: JointState, names: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Positions and efforts of ``names`` from a JointState (NaN for joints it does not carry)."""
    position = np.full(len(names), np.nan)
    effort = np.full(len(names), np.nan)
    index = {n: i for i, n in enumerate(names)}
    efforts = list(msg.effort) if len(msg.effort) == len(msg.name) else [math.nan] * len(msg.name)
    for name, p, e in zip(msg.name, msg.position, efforts, strict=False):
        i = index.get(name)
        if i is not None:
            position[i], effort[i] = p, e
    return position, effort


def writable_out(out: str) -> Path:
    """The run folder (``''``: ``$BHR_RUN_DIR``, else the current directory), created; else an ExplorerError."""
    path = Path(out) if out else Path(os.environ.get("BHR_RUN_DIR") or Path.cwd())
    if not path.is_dir() and path.exists():
        raise ExplorerError(f"parameter out: {path} exists and is not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ExplorerError(f"parameter out: cannot create {path} ({exc.strerror})") from exc
    if not os.access(path, os.W_OK):
        raise ExplorerError(f"parameter out: {path} is not writable")
    return path


class Explorer(Node):
    """ROS edge of :class:`~bhr_learning.stage2.exploration.Exploration`."""

    def __init__(self) -> None:
        super().__init__("explorer")
        params = declare_parameters(self, ExplorerParams)
        try:
            self._config = params.exploration_config()
        except ValueError as exc:
            raise ExplorerError(f"parameters: {exc}") from exc
        try:
            robot = RobotDescription.load(params.robot_description or None)
        except (OSError, RobotDescriptionError) as exc:
            raise ExplorerError(f"parameter robot_description: {exc}") from exc
        self._names = robot.joint_names
        if params.probe_limits and params.poses < 2 * len(self._names):
            raise ExplorerError(
                f"parameter poses: probe_limits needs at least {2 * len(self._names)}, got {params.poses}"
            )
        self._out = writable_out(params.out)
        self._limits = LearnedLimits.for_robot(
            robot, margin=params.backoff_margin, load_threshold=params.load_threshold
        )
        if params.limits_in:
            try:
                self._limits.adopt(read_limits(params.limits_in), params.limits_in)
            except LimitsError as exc:
                raise ExplorerError(f"parameter limits_in: {exc}") from exc
        self._stay_up = params.stay_up
        self._exploration: Exploration | None = None
        self._finished = False
        self._last_pose = -1
        self._progress = ProgressReporter(self)
        self._commands = self.create_publisher(JointState, "joint_commands", 10)
        self.create_subscription(JointState, "joint_states", self._on_states, 50)
        self.create_timer(params.control_period_s, self._on_control)
        self._start_deadline = params.start_timeout_s
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._created = self._steady.now()
        self._wait_timer = self.create_timer(1.0, self._check_start, clock=self._steady)
        self.get_logger().info(
            f"waiting for joint_states with {', '.join(self._names)}; then {params.poses} poses, seed {params.seed}, "
            f"limits.yaml into {self._out}"
        )

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _check_start(self) -> None:
        if self._exploration is not None:
            self._wait_timer.cancel()
            return
        waited = (self._steady.now() - self._created).nanoseconds * 1e-9
        if waited > self._start_deadline:
            self.get_logger().error(
                f"no joint_states with every joint ({', '.join(self._names)}) within {self._start_deadline:g} s; "
                "is the driver running?"
            )
            self._wait_timer.cancel()
            raise SystemExit(1)

    def _on_states(self, msg: JointState) -> None:
        if self._finished:
            return
        position, effort = state_arrays(msg, self._names)
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        t = stamp if stamp > 0 else self._now()
        if self._exploration is None:
            if np.isnan(position).any() or self._now() <= 0:
                return  # a partial message, or the clock not running yet under use_sim_time
            self._start(position)
            return
        events = self._exploration.observe(t, position, effort)
        if events:
            self._publish(self._exploration.command(self._now()))
            for event in events:
                self._report(event)
            write_limits(self._limits, self._out / "limits.yaml")

    def _start(self, position: np.ndarray) -> None:
        try:
            self._exploration = Exploration(self._limits, position, self._now(), self._config)
        except ValueError as exc:
            self.get_logger().error(f"cannot plan the exploration: {exc}")
            raise SystemExit(1) from exc
        duration = self._exploration.end - self._now()
        start = ", ".join(f"{math.degrees(q):.1f}" for q in position)
        self._progress(f"exploring from [{start}] deg: {self._config.poses} poses, about {duration:.0f} s (node clock)")

    def _report(self, event: StopEvent) -> None:
        text = self._exploration.describe(event)
        if event.kind == "stop":
            self._progress(text)
        else:
            self._progress.warning(text)

    def _publish(self, q: np.ndarray) -> None:
        msg = JointState(name=self._names, position=[float(v) for v in q])
        msg.header.stamp = self.get_clock().now().to_msg()  # when it was planned for (node clock)
        self._commands.publish(msg)

    def _on_control(self) -> None:
        run = self._exploration
        if run is None or self._finished:
            return
        t = self._now()
        if run.finished(t):
            self._finish()
            return
        self._publish(run.command(t))
        progress = run.progress(t)
        if progress.pose != self._last_pose:
            self._last_pose = progress.pose
            self._progress(f"pose {progress.pose}/{progress.poses}, ETA {progress.eta_s:.0f} s")

    def _finish(self) -> None:
        self._finished = True
        path = write_limits(self._limits, self._out / "limits.yaml")
        self._progress(f"exploration finished; limits (deg) written to {path}: {self._limits.describe()}")
        if not self._stay_up:
            finish(self)


def main(args: list[str] | None = None) -> None:
    """Run the explorer until its sequence ends (exit 0), or SIGINT/SIGTERM."""
    run_node(Explorer, args=args, params=ExplorerParams)


if __name__ == "__main__":
    main()
