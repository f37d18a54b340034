"""The ``babbler`` node: stage 1 motor babbling on ``joint_commands``, with trial boundaries on ``babble/trial``.

Waits until ``joint_states`` has carried every babbling joint, ``joint_commands`` has a subscriber (the
driver) and ``babble/trial`` has ``wait_subscribers`` (the recorder), plans the session around the latest
angles (:func:`~bhr_learning.stage1.babbling.plan_babbling`) and plays it on the node clock through
:class:`~bhr_learning.stage1.babbling.BabblingRun`. ``babble/trial`` (Int32, reliable, transient local)
carries each trial id just before its first command and -1 when a trial ends without another starting;
``babble/done`` (Bool, latched) is true once back at rest; milestones go to ``~/progress``. Then it exits
0 once the reliable subscribers acknowledged, unless ``exit_when_done`` is false. Single-threaded (sim time
busy-spins a MultiThreadedExecutor). See docs/design.md, "Stage 1".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Int32

from bhr_driver.node_utils import ProgressReporter, StartupError, declare_parameters, finish, run_node, steady_timer
from bhr_driver.params import param
from bhr_driver.robot_model import RobotDescription
from bhr_learning.stage1.babbling import AX12_NO_LOAD_SPEED_RAD_S, DESIGNS, BabblingRun, babbling_joints, plan_babbling

# Timer ticks per babbling step: a step goes out at most a quarter period late (plus scheduling latency).
TICKS_PER_STEP = 4


# Room for every marker of a session: a late-matching recorder still gets trial 0.
TRIAL_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
DONE_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


@dataclass(frozen=True)
class BabblerParams:
    """The babbler's parameters (config/babbler.yaml)."""

    design: str = param("study", f"Babbling design: one of {', '.join(DESIGNS)}", choices=DESIGNS)
    amplitude: float = param(0.3, "Sinusoid amplitude d around the initial angles (rad)", value_range=(0.001, 1.5))
    trials: int = param(20, "Number of trials (the study: 20)", value_range=(1, 10000))
    steps: int = param(100, "Steps per trial (the study: 100)", value_range=(3, 100000))
    period_s: float = param(0.125, "Time between references, T (s; node clock)", value_range=(0.001, 10.0))
    seed: int = param(0, "Seed of the random signs and choices", value_range=(0, 2**31 - 1))
    start_delay_s: float = param(
        1.0,
        "Settle time between taking the initial pose and the first trial (s; node clock)",
        value_range=(0.0, 3600.0),
    )
    joints: list[str] = param([""], "Joints to babble, by name; [''] = every joint of the robot description, by id")
    robot_description: str = param("", "Robot description YAML (limits, joints); '' = config/robot.yaml")
    max_speed_fraction: float = param(
        0.5, "Speed limit of every joint as a fraction of the AX-12A no-load speed (59 rpm)", value_range=(0.01, 1.0)
    )
    command_velocity: bool = param(
        True, "Send velocity = step / period with each command (smooth); false = servo maximum speed"
    )
    wait_subscribers: int = param(
        0, "Start only once babble/trial has this many subscribers (1 = wait for the recorder)", value_range=(0, 100)
    )
    exit_when_done: bool = param(True, "Exit with status 0 after the return to rest; false = stay up")

    def plan_settings(self) -> dict:
        """The keyword arguments of :func:`~bhr_learning.stage1.babbling.plan_babbling` these parameters give."""
        keys = ("design", "amplitude", "trials", "steps", "period_s", "seed")
        speed = self.max_speed_fraction * AX12_NO_LOAD_SPEED_RAD_S
        return {**{k: getattr(self, k) for k in keys}, "max_speed_rad_s": speed}


class Babbler(Node):
    """Waits for the initial pose, then plays the babbling plan on ``joint_commands``."""

    def __init__(self) -> None:
        super().__init__("babbler")
        self.params = p = declare_parameters(self, BabblerParams)
        try:
            robot = RobotDescription.load(p.robot_description or None)
        except (OSError, ValueError) as exc:
            raise StartupError(f"parameter robot_description: {exc}") from exc
        try:
            self._names, self._limits = babbling_joints(p.joints, robot)
        except ValueError as exc:
            raise StartupError(f"parameter joints: {exc}") from exc
        self._settings = p.plan_settings()
        # Check the design and its parameters now, on a pose at mid-range, so a bad combination fails at start
        # naming the parameters instead of after the wait for joint_states.
        try:
            plan_babbling(self._names, self._limits.mean(axis=1), self._limits, **self._settings)
        except ValueError as exc:
            raise StartupError(f"parameters design/amplitude/trials/steps/period_s: {exc}") from exc
        self._latest: dict[str, float] = {}
        self._run: BabblingRun | None = None
        self._progress = ProgressReporter(self)
        self._command_pub = self.create_publisher(JointState, "joint_commands", 10)
        self._trial_pub = self.create_publisher(Int32, "babble/trial", TRIAL_QOS)
        self._done_pub = self.create_publisher(Bool, "babble/done", DONE_QOS)
        self.create_subscription(JointState, "joint_states", self._on_joint_states, 10)
        self.create_timer(p.period_s / TICKS_PER_STEP, self._on_tick)
        self._wait_log = steady_timer(self, 5.0, self._log_waiting)
        self.get_logger().info(
            f"babbling {', '.join(self._names)}: design {p.design}, amplitude {p.amplitude:g} rad, {p.trials} trials "
            f"x {p.steps} steps every {p.period_s:g} s, seed {p.seed}; waiting for joint_states"
        )

    def _on_joint_states(self, msg: JointState) -> None:
        if self._run is None and len(msg.position) == len(msg.name):
            self._latest.update({n: float(q) for n, q in zip(msg.name, msg.position, strict=True) if math.isfinite(q)})

    def _waiting_for(self) -> str | None:
        missing = [n for n in self._names if n not in self._latest]
        if missing:
            return f"joint_states to carry {', '.join(missing)}"
        if self._command_pub.get_subscription_count() == 0:
            return "a subscriber of joint_commands (the driver)"
        have = self._trial_pub.get_subscription_count()
        if have < self.params.wait_subscribers:
            return f"{self.params.wait_subscribers} subscriber(s) of babble/trial (have {have})"
        return None

    def _log_waiting(self) -> None:
        if self._run is not None:
            self._wait_log.cancel()
            return
        self.get_logger().info(f"waiting for {self._waiting_for() or 'the node clock (/clock under use_sim_time)'}")

    def _on_tick(self) -> None:
        now_ns = self.get_clock().now().nanoseconds
        if self._run is None:
            if now_ns > 0 and self._waiting_for() is None:
                self._start(now_ns)
            return
        if self._run.finished:
            return
        tick = self._run.tick(now_ns)
        if tick.marker is not None:
            self._trial_pub.publish(Int32(data=tick.marker))
        if tick.milestone is not None:
            self._progress(tick.milestone)
        if tick.row is not None:
            plan = self._run.plan
            msg = JointState(name=list(plan.joint_names), position=[float(v) for v in plan.positions[tick.row]])
            if self.params.command_velocity:
                msg.velocity = [float(v) for v in plan.velocity(tick.row)]
            msg.header.stamp = Time(nanoseconds=now_ns).to_msg()
            self._command_pub.publish(msg)
        if tick.finished:
            self._done_pub.publish(Bool(data=True))
            if skipped := self._run.skipped:
                self.get_logger().warning(f"{skipped} babbling step(s) were skipped: the node clock ran ahead")
            if self.params.exit_when_done:
                finish(self, (self._trial_pub, self._done_pub, self._command_pub))

    def _start(self, now_ns: int) -> None:
        initial = [self._latest[n] for n in self._names]
        plan = plan_babbling(self._names, initial, self._limits, **self._settings)
        self._run = BabblingRun(plan, now_ns + round(self.params.start_delay_s * 1e9))
        pose = ", ".join(f"{n} {v:+.3f}" for n, v in zip(self._names, initial, strict=True))
        self.get_logger().info(
            f"initial pose {pose} rad; {len(plan)} steps planned ({plan.trials} trials, "
            f"{len(plan) * plan.period_s:.1f} s), largest step {plan.max_step():.4f} rad; "
            f"starting in {self.params.start_delay_s:g} s"
        )


def main(args: list[str] | None = None) -> None:
    """Run the babbler until the session is over (or SIGINT/SIGTERM)."""
    run_node(Babbler, args=args, params=BabblerParams)


if __name__ == "__main__":
    main()
