"""The ``explorer`` node: stage 2 self-exploration on ``joint_commands``, with joint limits learned from the load.

It waits for the first ``joint_states`` that carries every joint, plans a smooth random pose sequence from
there inside the current limits (:class:`~bhr_learning.exploration.Exploration`), and publishes the planned
pose every ``control_period_s`` on ``joint_commands``. Every ``joint_states`` sample goes through the stop
detectors: when a joint is held at a mechanical stop (high load, not following its command) the node
records the angle, publishes the back-off at once (not waiting for the next control tick) and the rest of
the sequence is re-planned inside the learned limits. ``limits.yaml`` is written into ``out`` after every
stop found and at the end; then the node exits with status 0 (or stays up, holding the last pose, with
``stay_up:=true``). The camera, marker tracker and recorder record what the exploration shows; the stage 2
learner (``learner stage2``) trains PONNET from that bag.

Times are the node clock (sim time under ``use_sim_time``) and the ``joint_states`` header stamps. The
single-threaded executor is on purpose: rclpy's MultiThreadedExecutor busy-spins under sim time.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState

from bhr_driver.node_utils import StartupError, descriptor, run_node
from bhr_driver.robot_model import RobotDescription, RobotDescriptionError
from bhr_learning.exploration import (
    INTERPOLATIONS,
    DetectorConfig,
    Exploration,
    ExplorationConfig,
    LearnedLimits,
    LimitsError,
    StopEvent,
    read_limits,
    write_limits,
)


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


def default_out() -> Path:
    """Where ``out:=''`` writes: ``$BHR_RUN_DIR`` (the pipeline's run folder), else the current directory."""
    return Path(os.environ.get("BHR_RUN_DIR") or Path.cwd())


class Explorer(Node):
    """ROS edge of :class:`~bhr_learning.exploration.Exploration`."""

    def __init__(self) -> None:
        super().__init__("explorer")
        p = self.declare_parameter
        out = p(
            "out", "", descriptor("Run folder for limits.yaml; '' = $BHR_RUN_DIR, else the current directory")
        ).value
        limits_in = p(
            "limits_in", "", descriptor("limits.yaml of an earlier run to start from; '' = the software limits")
        ).value
        robot_file = p(
            "robot_description",
            "",
            descriptor("Robot description YAML (joints, software limits); '' = config/robot.yaml"),
        ).value
        poses = p("poses", 30, descriptor("Random target poses to visit", int_range=(1, 100_000))).value
        seed = p("seed", 0, descriptor("Seed of the pose sequence", int_range=(0, 2**31 - 1))).value
        period = p(
            "control_period_s",
            0.05,
            descriptor("Period of the commands on joint_commands (s)", float_range=(0.005, 1.0)),
        ).value
        max_speed = p(
            "max_speed",
            1.5,
            descriptor("Peak planned joint speed (rad/s; the AX-12A's no-load speed is 6.18)", float_range=(0.05, 6.0)),
        ).value
        min_segment = p(
            "min_segment_s", 0.5, descriptor("Shortest move between two poses (s)", float_range=(0.05, 60.0))
        ).value
        dwell = p("dwell_s", 0.0, descriptor("Rest at each pose (s)", float_range=(0.0, 60.0))).value
        interpolation = p(
            "interpolation", "minimum_jerk", descriptor(f"Pose-to-pose profile: {' or '.join(INTERPOLATIONS)}")
        ).value
        probe = p(
            "probe_limits",
            True,
            descriptor("The first 2 x joints poses each take one joint to one side of its limits"),
        ).value
        threshold = p(
            "load_threshold",
            0.8,
            descriptor("|effort| (load fraction) that counts as pushing hard", float_range=(0.05, 1.0)),
        ).value
        debounce = p(
            "debounce_s",
            0.06,
            descriptor(
                "How long a push must last to be taken as a stop (s); below max_push_s", float_range=(0.005, 2.0)
            ),
        ).value
        max_push = p(
            "max_push_s",
            0.2,
            descriptor(
                "Longest time any joint may push at load_threshold before it backs off (s); keep it below the "
                "servo's overload trip (0.3 s in the simulation)",
                float_range=(0.01, 5.0),
            ),
        ).value
        follow_tol = p(
            "follow_tolerance",
            0.035,
            descriptor("The command must lie this far (rad) beyond the joint for a stop", float_range=(0.001, 0.5)),
        ).value
        still_tol = p(
            "still_tolerance",
            0.0175,
            descriptor("A joint at a stop stays within this distance (rad) while pushed", float_range=(0.001, 0.5)),
        ).value
        margin = p(
            "backoff_margin",
            0.07,
            descriptor(
                "Back-off distance inside a found stop; later exploration keeps it (rad)", float_range=(0.005, 0.5)
            ),
        ).value
        settle = p(
            "settle_s", 0.5, descriptor("Wait after the last pose before finishing (s)", float_range=(0.0, 60.0))
        ).value
        self._stay_up = p(
            "stay_up", False, descriptor("Stay up after the run (holding the last pose) instead of exiting")
        ).value
        start_timeout = p(
            "start_timeout_s",
            30.0,
            descriptor(
                "Wall seconds to wait for joint_states with every joint before giving up", float_range=(1.0, 3600.0)
            ),
        ).value

        if interpolation not in INTERPOLATIONS:
            raise ExplorerError(
                f"parameter interpolation: expected one of {', '.join(INTERPOLATIONS)}, got {interpolation!r}"
            )
        if not debounce < max_push:
            raise ExplorerError(
                f"parameters debounce_s ({debounce}) and max_push_s ({max_push}): need debounce_s < max_push_s"
            )
        if not dwell < min_segment:
            raise ExplorerError(
                f"parameters dwell_s ({dwell}) and min_segment_s ({min_segment}): need dwell_s < min_segment_s"
            )
        try:
            robot = RobotDescription.load(robot_file or None)
        except (OSError, RobotDescriptionError) as exc:
            raise ExplorerError(f"parameter robot_description: {exc}") from exc
        self._names = robot.joint_names
        if probe and poses < 2 * len(self._names):
            raise ExplorerError(f"parameter poses: probe_limits needs at least {2 * len(self._names)}, got {poses}")
        self._out = Path(out) if out else default_out()
        if not self._out.is_dir() and self._out.exists():
            raise ExplorerError(f"parameter out: {self._out} exists and is not a directory")
        try:
            self._out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ExplorerError(f"parameter out: cannot create {self._out} ({exc.strerror})") from exc
        if not os.access(self._out, os.W_OK):
            raise ExplorerError(f"parameter out: {self._out} is not writable")
        self._limits = self._initial_limits(robot, limits_in, margin, threshold)
        try:
            self._config = ExplorationConfig(
                poses=poses,
                max_speed=max_speed,
                min_segment_s=min_segment,
                dwell_s=dwell,
                interpolation=interpolation,
                probe_limits=probe,
                backoff_margin=margin,
                settle_s=settle,
                detector=DetectorConfig(threshold, debounce, max_push, follow_tol, still_tol),
                seed=seed,
            )
        except ValueError as exc:
            raise ExplorerError(f"parameters: {exc}") from exc
        self._exploration: Exploration | None = None
        self._finished = False
        self._last_pose = -1
        self._commands = self.create_publisher(JointState, "joint_commands", 10)
        self.create_subscription(JointState, "joint_states", self._on_states, 50)
        self.create_timer(period, self._on_control)
        self._start_deadline = start_timeout
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._created = self._steady.now()
        self._wait_timer = self.create_timer(1.0, self._check_start, clock=self._steady)
        self.get_logger().info(
            f"waiting for joint_states with {', '.join(self._names)}; then {poses} poses, seed {seed}, "
            f"limits.yaml into {self._out}"
        )

    def _initial_limits(
        self, robot: RobotDescription, limits_in: str, margin: float, threshold: float
    ) -> LearnedLimits:
        software = LearnedLimits.from_software(
            robot.joint_names,
            [j.min for j in robot.joints],
            [j.max for j in robot.joints],
            margin=margin,
            load_threshold=threshold,
            robot=robot.name,
        )
        if not limits_in:
            return software
        try:
            earlier = read_limits(limits_in)
        except LimitsError as exc:
            raise ExplorerError(f"parameter limits_in: {exc}") from exc
        missing = [n for n in robot.joint_names if n not in earlier.names]
        if missing:
            raise ExplorerError(f"parameter limits_in: {limits_in} has no limits for {missing}")
        # Keep the robot's order and its software limits; take what the earlier run learned.
        for joint in software.joints:
            old = earlier.joint(joint.name)
            for side, evidence in (("min", old.min_evidence), ("max", old.max_evidence)):
                if evidence is not None:
                    try:
                        software.record_stop(joint.name, side, evidence)
                    except LimitsError as exc:
                        raise ExplorerError(f"parameter limits_in: {limits_in}: {exc}") from exc
        return software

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
        self.get_logger().info(
            f"exploring from [{start}] deg: {self._config.poses} poses, about {duration:.0f} s (node clock)"
        )

    def _report(self, event: StopEvent) -> None:
        ev = event.evidence
        joint = self._limits.joint(event.joint)
        lo, hi = math.degrees(joint.explore_min), math.degrees(joint.explore_max)
        if event.kind == "stop":
            self.get_logger().info(
                f"{event.joint}: {event.side} stop at {math.degrees(ev.angle):.1f} deg (load {ev.effort:+.2f}, "
                f"high for {ev.push_s:.2f} s); backed off, exploring it in [{lo:.1f}, {hi:.1f}] deg"
            )
        else:
            self.get_logger().warning(
                f"{event.joint}: load {ev.effort:+.2f} for {ev.push_s:.2f} s without a clear stop at "
                f"{math.degrees(ev.angle):.1f} deg; backed off to where it is"
            )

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
            self.get_logger().info(f"pose {progress.pose}/{progress.poses}, ETA {progress.eta_s:.0f} s")

    def _finish(self) -> None:
        self._finished = True
        path = write_limits(self._limits, self._out / "limits.yaml")
        lines = [
            f"{j.name} [{math.degrees(j.min):.1f} {j.source('min')}, {math.degrees(j.max):.1f} {j.source('max')}]"
            for j in self._limits.joints
        ]
        self.get_logger().info(f"exploration finished; limits (deg) written to {path}: " + "; ".join(lines))
        if not self._stay_up:
            rclpy.try_shutdown(context=self.context)


def main(args: list[str] | None = None) -> None:
    """Run the explorer until its sequence ends (exit 0), or SIGINT/SIGTERM."""
    run_node(Explorer, args=args)


if __name__ == "__main__":
    main()
