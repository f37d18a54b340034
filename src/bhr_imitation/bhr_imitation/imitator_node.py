"""The ``imitator`` node: stage 3 on the robot, BVH demonstrations in, joint commands out, Table 3 written.

At start it reads the BVH files (or generates the four standard demonstrations into ``<out>/demonstrations``),
loads the run folder's stage-2 outputs and plans every motion (:func:`bhr_imitation.runner.load_imitation`);
any bad input is one clear line and exit 1, before anything is written. Once ``joint_states`` carry every
joint, the markers flow and ``joint_commands`` has its subscriber(s), a timer of ``period_s`` (node clock: sim
time under ``use_sim_time``) asks :class:`bhr_imitation.runner.ImitationRunner` what to send: the approach and
settle, then one ``joint_commands`` message per step (each with the speed that reaches it in one period), the
motion's label on ``imitation/motion`` before its first step and ``""`` after its last (what
:func:`bhr_learning.datasets.marker_trajectories` segments a recorded bag by). Every ``markers`` message goes
to the runner. When it is done, the node writes ``dtw.csv``, ``dtw.json``, the trajectory CSVs and Figures
35-37 into ``out``, prints the matrix and exits 0. Milestones go to ``~/progress``. A single-threaded executor
on purpose: rclpy's MultiThreadedExecutor busy-spins under sim time.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from visualization_msgs.msg import ImageMarker

from bhr_driver.node_utils import ProgressReporter, StartupError, declare_parameters, finish, run_node
from bhr_imitation.cli import format_matrix
from bhr_imitation.features import ImitationError
from bhr_imitation.planning import command_velocities
from bhr_imitation.runner import SETTINGS, ImitationRunner, ImitatorParams, load_imitation, run_folders
from bhr_imitation.table3 import write_results

#: The motion label topic: reliable and latched, so a late recorder or test still gets the current motion.
MOTION_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
#: AX-12A no-load speed (rad/s): the fastest a command may ask for.
SERVO_SPEED = 59.0 * 2.0 * math.pi / 60.0


class ImitatorError(StartupError):
    """The imitator cannot start (the message names the parameter or the file)."""


def state_positions(msg: JointState, names: list[str]) -> np.ndarray:
    """Positions of ``names`` from a JointState (NaN for joints it does not carry)."""
    index = {n: p for n, p in zip(msg.name, msg.position, strict=False)}
    return np.array([index.get(n, math.nan) for n in names], dtype=np.float64)


def marker_observation(msg: ImageMarker) -> tuple[float, str, tuple[float, float, float] | None]:
    """(stamp s, colour, [x, y, size] or None when the tracker reports the marker lost)."""
    stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
    if msg.action == ImageMarker.REMOVE:
        return stamp, msg.ns, None
    return stamp, msg.ns, (msg.position.x, msg.position.y, msg.scale)


class Imitator(Node):
    """ROS edge of :class:`bhr_imitation.runner.ImitationRunner`."""

    def __init__(self) -> None:
        super().__init__("imitator")
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        try:
            p = self._params = declare_parameters(self, ImitatorParams)
            self._run_dir, self._out = run_folders(p)
            if self._out.exists() and not self._out.is_dir():
                raise ImitatorError(f"parameter out: {self._out} exists and is not a directory")
            missing = [f for f in p.bvh_files if f and not Path(f).is_file()]
            if missing:
                raise ImitatorError(f"parameter bvh_files: no such file {', '.join(missing)}")
            prep, stage2 = load_imitation(p, self._run_dir, self._out)
        except ImitationError as exc:
            raise ImitatorError(str(exc)) from None
        except OSError as exc:
            raise ImitatorError(f"parameter out: cannot write into {self._out} ({exc.strerror})") from None
        self._progress = ProgressReporter(self)
        self._runner = ImitationRunner(prep, stage2, p, say=self._progress, wall_clock=self._wall)
        if stage2.arms is not None:
            arms = stage2.arms
            self.get_logger().info(
                f"arms decoupled ({arms.source}): red marker <- {'/'.join(arms.joints_of('red'))}, green marker <- "
                f"{'/'.join(arms.joints_of('green'))} (RMS effect red {np.round(arms.sensitivity[0], 2).tolist()}, "
                f"green {np.round(arms.sensitivity[1], 2).tolist()} per limb)"
            )
        self._commands = self.create_publisher(JointState, "joint_commands", 10)
        self._motion_pub = self.create_publisher(String, "imitation/motion", MOTION_QOS)
        self.create_subscription(JointState, "joint_states", self._on_states, 50)
        self.create_subscription(ImageMarker, "markers", self._on_marker, 100)
        self._started_wall = self._wall()
        self.create_timer(p.period_s, self._on_tick)
        self._wait_timer = self.create_timer(1.0, self._check_start, clock=self._steady)
        steps = sum(len(plan.times) for plan in prep.plans)
        labels = ", ".join(f"{k} ({len(q.times)} steps)" for k, q in zip(prep.labels, prep.plans, strict=True))
        self._progress(
            f"{len(prep.plans)} motions: {labels}; {steps * p.period_s:.1f} s of commands; retargeting ({prep.fit}) "
            f"residual {prep.retargeting.residual_px:.1f} px; joint limits from {stage2.limits_source}; "
            f"waiting for joint_states, markers and {p.wait_subscribers} joint_commands subscriber(s)"
        )

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _wall(self) -> float:
        return self._steady.now().nanoseconds * 1e-9

    def _on_states(self, msg: JointState) -> None:
        self._runner.observe_joints(state_positions(msg, self._runner.joint_names))

    def _on_marker(self, msg: ImageMarker) -> None:
        self._runner.observe_marker(*marker_observation(msg))

    def _inputs(self) -> dict[str, bool]:
        runner = self._runner
        return {
            "joint_states with every joint": runner.has_joints,
            "markers of both colours": runner.has_markers,
            "joint_commands subscribers": self._commands.get_subscription_count() >= self._params.wait_subscribers,
            "a running clock": self._now() > 0,
        }

    def _check_start(self) -> None:
        if self._runner.state != "waiting":
            self._wait_timer.cancel()
            return
        if self._wall() - self._started_wall > self._params.start_timeout_s:
            lacking = ", ".join(k for k, ok in self._inputs().items() if not ok)
            timeout = self._params.start_timeout_s
            self.get_logger().error(f"no {lacking} within {timeout:g} s; are the driver and camera up?")
            self._wait_timer.cancel()
            raise SystemExit(1)

    def _on_tick(self) -> None:
        now, runner = self._now(), self._runner
        if runner.state == "waiting":
            if all(self._inputs().values()):
                runner.start(now)
            return
        if runner.done:
            return
        try:
            tick = runner.command(now)
        except ImitationError as exc:
            self.get_logger().error(str(exc))
            raise SystemExit(1) from None
        if tick.command is not None:
            speed = command_velocities(tick.command, runner.measured, self._params.period_s, ceiling=SERVO_SPEED)
            msg = JointState(name=runner.joint_names, position=[float(v) for v in tick.command])
            msg.velocity = [float(v) for v in speed]
            msg.header.stamp = self.get_clock().now().to_msg()
            self._commands.publish(msg)
        if tick.motion is not None:
            self._motion_pub.publish(String(data=tick.motion))
        if runner.done:
            self._finish()

    def _finish(self) -> None:
        runner, p, stage2 = self._runner, self._params, self._runner.stage2
        scores = runner.scores()
        record = write_results(
            self._out,
            runner.preparation,
            runner.executed,
            scores,
            run_dir=str(self._run_dir),
            period_s=p.period_s,
            marker_tolerance_s=p.marker_tolerance_s,
            limits_source=stage2.limits_source,
            arms=stage2.arms.to_dict() if stage2.arms is not None else "coupled",
            rehearsal=runner.rehearsal.to_dict(),
            settings={name: getattr(p, name) for name in SETTINGS},
            extra={"visibility": runner.visibility_record()},
        )
        lost = ", ".join(f"{k} {v['red']}/{v['green']}" for k, v in record.lost_markers.items())
        clamped = ", ".join(f"{k} {v['right']}/{v['left']}" for k, v in record.clamped.items())
        self._progress(
            f"imitation finished; lost marker steps red/green: {lost}; targets clamped right/left: {clamped}; "
            f"every diagonal the minimum of its row and column: {record.every_diagonal_is_minimum}; "
            f"written to {self._out / 'dtw.json'}"
        )
        print(
            f"Table 3, DTW of the robot (rows) vs the human mapped into its view (columns), {p.dtw_scope} "
            f"{p.dtw_normalisation} scale:",
            flush=True,
        )
        print(format_matrix(runner.labels, np.array(record.human["matrix"])), flush=True)
        print("Tracking table, the robot (rows) vs its own targets (columns), same scale:", flush=True)
        print(format_matrix(runner.labels, scores.matrix), flush=True)
        finish(self)


def main(args: list[str] | None = None) -> None:
    """Run the imitation (exit 0 when the results are written), or stop on SIGINT/SIGTERM."""
    run_node(Imitator, args=args, params=ImitatorParams)


if __name__ == "__main__":
    main()
