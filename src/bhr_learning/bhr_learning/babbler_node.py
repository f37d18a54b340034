"""The ``babbler`` node: stage 1 motor babbling on ``joint_commands``, with trial boundaries on ``babble/trial``.

Stage 1 of the pipeline starts here. The node waits until ``joint_states`` has carried every babbling joint
(partial messages are normal: a servo whose read failed is left out of a cycle), ``joint_commands`` has a
subscriber (the driver) and ``babble/trial`` has ``wait_subscribers`` (the recorder), takes the latest angles
as the initial pose, and plans the whole session with :func:`bhr_learning.babbling.babbling_references` (smooth
sinusoids around the initial pose, inside the software limits of the robot description, no faster than a
margin below the AX-12A no-load speed). After ``start_delay_s`` it plays the plan on a timer of the node
clock (sim time under ``use_sim_time``), one reference every ``period_s``, then ramps back to the initial
pose at the same speed limit.

Topics
    ``joint_commands`` (sensor_msgs/JointState, out): position targets by joint name; with
    ``command_velocity`` also a velocity per joint, the step size divided by the period, so that each servo
    arrives at a reference just as the next one is sent (smooth motion rather than a staircase at full
    speed).
    ``babble/trial`` (std_msgs/Int32, out, reliable, transient local): the trial id (0, 1, ...) published just before
    the first command of that trial -- its receive time in the recorder is the trial's start, the boundary
    :func:`bhr_learning.datasets.babbling_dataset` expects. **-1 ends a trial without starting another**: it
    is published when the last trial's steps are over, just before the ramp back to rest (and before a
    ramp between two trials, when a design needs one), so every trial ends exactly after its steps; the
    learner drops rows of negative trial ids.
    ``babble/done`` (std_msgs/Bool, out, reliable, transient local): ``true`` once the robot is back at rest
    (a late subscriber still gets it).
    ``joint_states`` (in): the initial pose.

Timing: step k is due at ``t0 + k * period_s`` from the first babbling tick ``t0``. The timer ticks four
times per period and a tick sends the newest due step, so each step goes out within a quarter period (or
the ``/clock`` granularity under sim time) of its time and a late tick (a loaded machine) never stretches
the schedule. A step that was overtaken by the next one before any tick came is skipped, counted and
logged (the plan's steps are at most ``max_speed * period_s`` apart, so the jump stays bounded).

At the end the node waits (at most a few seconds) until every reliable subscriber acknowledged the last
messages and exits with status 0, unless ``exit_when_done`` is false.

Single-threaded executor (``run_node``'s default): rclpy's MultiThreadedExecutor busy-spins under sim time
(docs/design.md), and no callback here blocks.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Int32

from bhr_driver.node_utils import StartupError, descriptor, run_node
from bhr_driver.robot_model import RobotDescription
from bhr_learning import babbling

__all__ = ["AX12_NO_LOAD_SPEED_RAD_S", "END_OF_BABBLING", "BabblingPlan", "main", "plan_babbling", "ramp"]

# AX-12A no-load speed at 12 V: about 59 rpm (e-Manual).
AX12_NO_LOAD_SPEED_RAD_S = 59.0 * 2.0 * math.pi / 60.0
# Timer ticks per babbling step: a step goes out at most a quarter period late (plus scheduling latency).
TICKS_PER_STEP = 4
# Trial id published on babble/trial when the babbling is over (the robot then returns to rest).
END_OF_BABBLING = -1
# Transient local with room for every marker of a session: discovery is not symmetric, so the babbler can
# see the recorder's subscription before the recorder has matched the babbler; a late-matching recorder
# still receives every trial boundary instead of losing trial 0.
TRIAL_QOS = QoSProfile(
    depth=1000,
    history=HistoryPolicy.KEEP_LAST,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

DONE_QOS = QoSProfile(
    depth=1,
    history=HistoryPolicy.KEEP_LAST,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)


class BabblerError(StartupError):
    """The babbler cannot start: a parameter is invalid (the message names it)."""


# -- the plan (ROS-free) ----------------------------------------------------------------------------
def ramp(start: np.ndarray, end: np.ndarray, max_step: float) -> np.ndarray:
    """Straight-line steps from ``start`` to ``end``, no joint moving more than ``max_step`` per step.

    Parameters
    ----------
    start, end : (n,) array
        Joint angles, rad.
    max_step : float
        Largest change of any joint per step, rad (> 0).

    Returns
    -------
    (m, n) array
        The steps after ``start``, the last one exactly ``end``; ``m = 0`` when they are equal.
    """
    if not max_step > 0:
        raise ValueError(f"max_step must be > 0, got {max_step}")
    start, end = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    distance = float(np.max(np.abs(end - start))) if start.size else 0.0
    count = math.ceil(distance / max_step - 1e-9) if distance > 0 else 0
    fractions = np.arange(1, count + 1, dtype=float)[:, None] / max(count, 1)
    return start + fractions * (end - start)


@dataclass(frozen=True)
class BabblingPlan:
    """Every command of a babbling session, one row per step.

    Attributes
    ----------
    joint_names : tuple of str
    positions : (m, n) array
        Position targets, rad: a ramp from the initial pose to the first reference (usually empty), the
        trials, then the ramp back to the initial pose.
    trial : (m,) int array
        Trial id of each row; -1 outside the babbling (the ramps).
    period_s : float
        Time between rows.
    initial : (n,) array
        The pose babbled around (and returned to).
    """

    joint_names: tuple[str, ...]
    positions: np.ndarray
    trial: np.ndarray
    period_s: float
    initial: np.ndarray

    def __len__(self) -> int:
        return len(self.positions)

    @property
    def trials(self) -> int:
        return int(self.trial.max()) + 1 if len(self.trial) and self.trial.max() >= 0 else 0

    def velocity(self, k: int) -> np.ndarray:
        """Joint speeds (rad/s, >= 0) that reach row ``k`` one period after row ``k - 1`` was sent."""
        previous = self.positions[k - 1] if k > 0 else self.initial
        return np.abs(self.positions[k] - previous) / self.period_s

    def max_step(self) -> float:
        """Largest change of any joint between consecutive rows (from the initial pose), rad."""
        path = np.vstack([self.initial[None, :], self.positions])
        return float(np.max(np.abs(np.diff(path, axis=0)))) if len(self.positions) else 0.0


def plan_babbling(
    joint_names: Sequence[str],
    initial: np.ndarray,
    limits: np.ndarray,
    *,
    design: str,
    amplitude: float,
    trials: int,
    steps: int,
    period_s: float,
    seed: int,
    max_speed_rad_s: float,
) -> BabblingPlan:
    """Plan a babbling session: the references of :func:`babbling.babbling_references` plus ramps in and out.

    Parameters
    ----------
    joint_names : sequence of str
        Joints babbled, in the order of ``initial`` and ``limits``.
    initial : (n,) array
        Initial joint angles, rad (clipped into the limits first: a joint resting a hair outside its software
        limit must not make the first command jump).
    limits : (n, 2) array
        Software limits [min, max] per joint, rad.
    design, amplitude, trials, steps, period_s, seed
        As :func:`babbling.babbling_references`.
    max_speed_rad_s : float
        Speed limit of every joint, rad/s; also the speed of the ramps.

    Returns
    -------
    BabblingPlan

    Raises
    ------
    ValueError
        If the references leave the limits or move a joint faster than ``max_speed_rad_s`` within a trial.
    """
    limits = np.asarray(limits, dtype=float)
    initial = np.clip(np.asarray(initial, dtype=float), limits[:, 0], limits[:, 1])
    references = np.asarray(
        babbling.babbling_references(
            initial,
            design=design,
            amplitude=amplitude,
            trials=trials,
            steps=steps,
            period=period_s,
            seed=seed,
            limits=(limits[:, 0], limits[:, 1]),
            max_speed_rad_s=max_speed_rad_s,
        ),
        dtype=float,
    )
    n = len(joint_names)
    if references.shape != (trials, steps, n):
        raise ValueError(f"babbling_references returned shape {references.shape}; expected {(trials, steps, n)}")
    tol = 1e-9
    if np.any(references < limits[:, 0] - tol) or np.any(references > limits[:, 1] + tol):
        raise ValueError("babbling references leave the joint limits")
    max_step = max_speed_rad_s * period_s
    flat = references.reshape(trials * steps, n)
    rows, labels = [], []
    previous = initial
    for k in range(trials):
        # Between trials the references may restart elsewhere (a new sign): ramp there within the speed limit,
        # outside any trial, so every trial keeps exactly its planned steps.
        lead_in = ramp(previous, references[k, 0], max_step)
        if len(lead_in) > 1:
            rows.append(lead_in[:-1])
            labels.append(np.full(len(lead_in) - 1, END_OF_BABBLING))
        rows.append(references[k])
        labels.append(np.full(steps, k))
        previous = references[k, -1]
    within = np.abs(np.diff(references, axis=1)).max() if steps > 1 else 0.0
    if within > max_step + tol:
        raise ValueError(
            f"babbling references move a joint {within:.3f} rad in one step; the speed limit allows {max_step:.3f}"
        )
    back = ramp(flat[-1], initial, max_step)
    rows.append(back)
    labels.append(np.full(len(back), END_OF_BABBLING))
    return BabblingPlan(
        tuple(joint_names),
        np.vstack(rows),
        np.concatenate(labels).astype(np.int64),
        float(period_s),
        initial,
    )


def joint_positions(msg: JointState) -> dict[str, float]:
    """The finite positions of a ``joint_states`` message by joint name (mismatched lengths: nothing)."""
    if len(msg.position) != len(msg.name):
        return {}
    return {name: float(p) for name, p in zip(msg.name, msg.position, strict=True) if math.isfinite(p)}


def command_message(names: Sequence[str], position: np.ndarray, velocity: np.ndarray | None) -> JointState:
    """A ``joint_commands`` message (the stamp is set by the caller)."""
    msg = JointState()
    msg.name = list(names)
    msg.position = [float(v) for v in position]
    if velocity is not None:
        msg.velocity = [float(v) for v in velocity]
    return msg


# -- the node -------------------------------------------------------------------------------------
class Babbler(Node):
    """Waits for the initial pose, then plays the babbling plan on ``joint_commands``."""

    def __init__(self) -> None:
        super().__init__("babbler")
        p = self.declare_parameter
        designs = ", ".join(babbling.DESIGNS)
        design = p("design", "study", descriptor(f"Babbling design: one of {designs}")).value
        amplitude = p(
            "amplitude",
            0.3,
            descriptor("Sinusoid amplitude d around the initial angles (rad)", float_range=(0.001, 1.5)),
        ).value
        trials = p("trials", 20, descriptor("Number of trials (the study: 20)", int_range=(1, 10000))).value
        steps = p("steps", 100, descriptor("Steps per trial (the study: 100)", int_range=(3, 100000))).value
        period_s = p(
            "period_s", 0.125, descriptor("Time between references, T (s; node clock)", float_range=(0.001, 10.0))
        ).value
        seed = p("seed", 0, descriptor("Seed of the random signs and choices", int_range=(0, 2**31 - 1))).value
        start_delay_s = p(
            "start_delay_s",
            1.0,
            descriptor(
                "Settle time between taking the initial pose and the first trial (s; node clock)",
                float_range=(0.0, 3600.0),
            ),
        ).value
        joints = p(
            "joints",
            [""],
            descriptor("Joints to babble, by name; [''] = every joint of the robot description, by servo id"),
        ).value
        robot_file = p(
            "robot_description", "", descriptor("Robot description YAML (limits, joints); '' = config/robot.yaml")
        ).value
        speed_fraction = p(
            "max_speed_fraction",
            0.5,
            descriptor(
                "Speed limit of every joint as a fraction of the AX-12A no-load speed (59 rpm)",
                float_range=(0.01, 1.0),
            ),
        ).value
        self._send_velocity = p(
            "command_velocity",
            True,
            descriptor("Send velocity = step / period with each command (smooth); false = servo maximum speed"),
        ).value
        self._wait_subscribers = p(
            "wait_subscribers",
            0,
            descriptor(
                "Start only once babble/trial has this many subscribers (1 = wait for the recorder)",
                int_range=(0, 100),
            ),
        ).value
        self._exit_when_done = p(
            "exit_when_done", True, descriptor("Exit with status 0 after the return to rest; false = stay up")
        ).value

        if design not in babbling.DESIGNS:
            raise BabblerError(f"parameter design: unknown design {design!r}; expected one of {designs}")
        try:
            robot = RobotDescription.load(robot_file or None)
        except (OSError, ValueError) as exc:
            raise BabblerError(f"parameter robot_description: {exc}") from exc
        by_name = {j.name: j for j in robot.joints}
        names = [n for n in joints if n]
        if not names:
            names = [j.name for j in sorted(robot.joints, key=lambda j: j.servo_id)]
        unknown = [n for n in names if n not in by_name]
        if unknown:
            raise BabblerError(
                f"parameter joints: unknown joint(s) {', '.join(unknown)}; the robot has {', '.join(by_name)}"
            )
        if len(set(names)) != len(names):
            raise BabblerError(f"parameter joints: a joint is listed twice in {names}")
        self._names = tuple(names)
        self._limits = np.array([[by_name[n].min, by_name[n].max] for n in names])
        self._settings = {
            "design": design,
            "amplitude": amplitude,
            "trials": trials,
            "steps": steps,
            "period_s": period_s,
            "seed": seed,
            "max_speed_rad_s": speed_fraction * AX12_NO_LOAD_SPEED_RAD_S,
        }
        self._start_delay_ns = round(start_delay_s * 1e9)
        self._period_ns = round(period_s * 1e9)
        # Check the design and its parameters now, on a pose at mid-range, so a bad combination fails at start
        # naming the parameters instead of after the wait for joint_states.
        try:
            plan_babbling(self._names, self._limits.mean(axis=1), self._limits, **self._settings)
        except ValueError as exc:
            raise BabblerError(f"parameters design/amplitude/trials/steps/period_s: {exc}") from exc

        self._latest: dict[str, float] = {}
        self._plan: BabblingPlan | None = None
        self._begin_ns: int | None = None  # when the settle time ends
        self._t0_ns: int | None = None  # first babbling tick
        self._last_row = -1
        self._trial = END_OF_BABBLING
        self._skipped = 0
        self._wall_start = 0.0
        self._done_at: float | None = None
        self._finished = False

        self._command_pub = self.create_publisher(JointState, "joint_commands", 10)
        self._trial_pub = self.create_publisher(Int32, "babble/trial", TRIAL_QOS)
        self._done_pub = self.create_publisher(Bool, "babble/done", DONE_QOS)
        self.create_subscription(JointState, "joint_states", self._on_joint_states, 10)
        self.create_timer(period_s / TICKS_PER_STEP, self._on_tick)
        self._wait_log = self.create_timer(5.0, self._log_waiting, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(
            f"babbling {', '.join(names)}: design {design}, amplitude {amplitude:g} rad, {trials} trials x {steps} "
            f"steps every {period_s:g} s, seed {seed}; waiting for joint_states"
        )

    # -- waiting for the initial pose -------------------------------------------------------------
    def _on_joint_states(self, msg: JointState) -> None:
        if self._plan is None:
            self._latest.update(joint_positions(msg))

    def _missing(self) -> list[str]:
        return [n for n in self._names if n not in self._latest]

    def _log_waiting(self) -> None:
        if self._plan is not None:
            self._wait_log.cancel()
            return
        missing = self._missing()
        if missing:
            self.get_logger().info(f"waiting for joint_states to carry {', '.join(missing)}")
        elif self._command_pub.get_subscription_count() == 0:
            self.get_logger().info("waiting for a subscriber of joint_commands (the driver)")
        elif self._trial_pub.get_subscription_count() < self._wait_subscribers:
            self.get_logger().info(
                f"waiting for {self._wait_subscribers} subscriber(s) of babble/trial "
                f"(have {self._trial_pub.get_subscription_count()})"
            )
        else:
            self.get_logger().info("waiting for the node clock (/clock under use_sim_time)")

    def _ready(self) -> bool:
        return (
            not self._missing()
            and self._command_pub.get_subscription_count() > 0
            and self._trial_pub.get_subscription_count() >= self._wait_subscribers
        )

    def _take_initial_pose(self, now_ns: int) -> None:
        initial = np.array([self._latest[n] for n in self._names])
        self._plan = plan_babbling(self._names, initial, self._limits, **self._settings)
        self._begin_ns = now_ns + self._start_delay_ns
        pose = ", ".join(f"{n} {v:+.3f}" for n, v in zip(self._names, initial, strict=True))
        self.get_logger().info(
            f"initial pose {pose} rad; {len(self._plan)} steps planned ({self._plan.trials} trials, "
            f"{len(self._plan) * self._settings['period_s']:.1f} s), largest step {self._plan.max_step():.4f} rad; "
            f"starting in {self._start_delay_ns / 1e9:g} s"
        )

    # -- playing the plan -------------------------------------------------------------------------
    def _on_tick(self) -> None:
        now_ns = self.get_clock().now().nanoseconds
        if self._finished:
            self._drain()
            return
        if self._plan is None:
            if now_ns > 0 and self._ready():
                self._take_initial_pose(now_ns)
            return
        assert self._begin_ns is not None
        if self._t0_ns is None:
            if now_ns < self._begin_ns:
                return
            self._t0_ns = now_ns
            self._wall_start = time.monotonic()
        row = (now_ns - self._t0_ns) // self._period_ns
        if row <= self._last_row:
            return
        if row >= len(self._plan):
            self._finish()
            return
        self._skipped += row - self._last_row - 1
        self._last_row = row
        self._play(row, now_ns)

    def _play(self, row: int, now_ns: int) -> None:
        plan = self._plan
        assert plan is not None
        trial = int(plan.trial[row])
        # A trial starts at its first row and ends at the next trial or at the first row outside any trial.
        if trial != self._trial and (trial >= 0 or self._trial >= 0):
            self._trial_pub.publish(Int32(data=trial))
            self._log_trial(trial)
        self._trial = trial
        velocity = plan.velocity(row) if self._send_velocity else None
        msg = command_message(plan.joint_names, plan.positions[row], velocity)
        msg.header.stamp = Time(nanoseconds=now_ns).to_msg()
        self._command_pub.publish(msg)

    def _log_trial(self, trial: int) -> None:
        plan = self._plan
        assert plan is not None
        if trial < 0:
            if self._trial == plan.trials - 1:
                rest = len(plan) - self._last_row
                self.get_logger().info(f"babbling done; returning to the initial pose ({rest} steps)")
            return
        elapsed = time.monotonic() - self._wall_start
        done_rows = self._last_row
        eta = elapsed / done_rows * (len(plan) - done_rows) if done_rows > 0 else math.nan
        eta_text = f", ETA {eta:.0f} s wall" if math.isfinite(eta) else ""
        self.get_logger().info(f"trial {trial + 1}/{plan.trials}{eta_text}")

    def _finish(self) -> None:
        if self._trial >= 0:
            # The plan ended inside a trial (no ramp back was needed): that trial ends now.
            self._trial_pub.publish(Int32(data=END_OF_BABBLING))
            self._trial = END_OF_BABBLING
        self._finished = True
        self._done_at = time.monotonic()
        wall = time.monotonic() - self._wall_start
        skipped = f", {self._skipped} step(s) skipped (ticks came late)" if self._skipped else ""
        self._done_pub.publish(Bool(data=True))
        self.get_logger().info(f"back at the initial pose after {wall:.1f} s wall{skipped}")
        if self._skipped:
            self.get_logger().warning(f"{self._skipped} babbling step(s) were skipped: the node clock ran ahead")
        self._drain()

    def _drain(self) -> None:
        """Exit once the last messages are acknowledged (at most 5 s wall), unless told to stay up."""
        if not self._exit_when_done or self._done_at is None:
            return
        zero = Duration(seconds=0)
        pubs = (self._trial_pub, self._done_pub, self._command_pub)
        acked = all(pub.wait_for_all_acked(zero) for pub in pubs)
        if acked or time.monotonic() - self._done_at > 5.0:
            if not acked:
                self.get_logger().warning("babble/trial or joint_commands not acknowledged by every subscriber")
            self._done_at = None
            rclpy.try_shutdown(context=self.context)


def main(args: list[str] | None = None) -> None:
    """Run the babbler until the session is over (or SIGINT/SIGTERM)."""
    run_node(Babbler, args=args)


if __name__ == "__main__":
    main()
