"""The ``imitator`` node: stage 3 on the robot, BVH demonstrations in, joint commands out, Table 3 written.

At start it reads the BVH files (or generates the four standard demonstrations into ``<out>/demonstrations``),
loads the run folder's stage-2 outputs and plans every motion (:mod:`bhr_imitation.imitation`); any bad input
is one clear line and exit 1, before anything is written. Then, once ``joint_states`` carry every joint, the
markers flow and ``joint_commands`` has its subscriber(s), per motion:

1. approach: a minimum-jerk move (peak joint speed ``max_speed``) from where the arms are to the motion's first
   pose, then ``settle_s`` of rest;
2. ``imitation/motion`` gets the motion's label, one ``joint_commands`` message goes out every ``period_s``
   (node clock: sim time under ``use_sim_time``), each with the speed that reaches it in one period, and
   ``imitation/motion`` gets ``""`` one period after the last (what
   :func:`bhr_learning.datasets.marker_trajectories` segments a recorded bag by).

Every ``markers`` message is kept (stamp, colour, ADD or REMOVE). When all motions are done, the node waits
for the frames of the last step, samples the executed trajectory per step, scores it by DTW against the
targets, writes ``dtw.csv``, ``dtw.json``, the trajectory CSVs and Figures 35-37 into ``out``, prints the
matrix and exits 0. A single-threaded executor on purpose: rclpy's MultiThreadedExecutor busy-spins under
sim time.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from visualization_msgs.msg import ImageMarker

from bhr_driver.node_utils import StartupError, descriptor, run_node
from bhr_imitation.bvh import UNIT_SCALES
from bhr_imitation.dtw import NORMALISATIONS, SCOPES
from bhr_imitation.imitation import (
    COLOURS,
    REHEARSAL_ROUNDS,
    SEEN_WEIGHT,
    SIZE_MAPS,
    SIZE_WEIGHT,
    VIEW_TILT_DEG,
    ImitationError,
    MarkerLog,
    Rehearsal,
    command_velocities,
    executed_trajectory,
    load_stage2,
    prepare_imitation,
    read_demonstrations,
    score_imitation,
    write_results,
)

#: The motion label topic: reliable and latched, so a late recorder or test still gets the current motion.
MOTION_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
#: AX-12A no-load speed (rad/s): the fastest a command may ask for.
SERVO_SPEED = 59.0 * 2.0 * math.pi / 60.0
#: Wall seconds to wait, after the last step, for the camera frames that show it.
TAIL_TIMEOUT_S = 10.0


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


def _dynamic(description: str) -> ParameterDescriptor:
    result = descriptor(description)
    result.dynamic_typing = True  # a number or a unit name
    return result


#: The parameters that plan and score a run, recorded in dtw.json ``settings``.
SETTINGS = (
    "scale",
    "seed",
    "settle_s",
    "max_speed",
    "size_map",
    "view_tilt_deg",
    "refine_steps",
    "size_weight",
    "seen_weight",
    "decouple_arms",
    "rehearse_lost_fraction",
    "rehearsal_rounds",
    "dtw_normalisation",
    "dtw_scope",
)


class Imitator(Node):
    """ROS edge of :mod:`bhr_imitation.imitation`."""

    def __init__(self) -> None:
        super().__init__("imitator")
        p = self.declare_parameter
        files = p(
            "bvh_files",
            [""],
            descriptor("BVH files to imitate; [''] = generate the four standard demonstrations into <out>"),
        ).value
        run_dir = p("run_dir", "", descriptor("Run folder with the stage-2 outputs; '' = $BHR_RUN_DIR, else cwd")).value
        out = p("out", "", descriptor("Folder for dtw.csv, dtw.json, trajectories, figures; '' = run_dir")).value
        scale = p("scale", "cm", _dynamic(f"Metres per BVH unit, or one of {', '.join(UNIT_SCALES)}")).value
        seed = p("seed", 0, descriptor("Seed of the generated demonstrations", int_range=(0, 2**31 - 1))).value
        period = p(
            "period_s", 0.125, descriptor("Control period: one joint command per period (s)", float_range=(0.01, 1.0))
        ).value
        settle = p(
            "settle_s",
            1.0,
            descriptor("Rest at each first pose before the motion (s)", float_range=(0.0, 60.0)),
        ).value
        self._max_speed = p(
            "max_speed",
            1.5,
            descriptor("Peak joint speed of the approach to each first pose (rad/s)", float_range=(0.05, 6.0)),
        ).value
        self._tolerance = p(
            "marker_tolerance_s",
            0.1,
            descriptor(
                "Largest distance between a step and the camera frame sampled for it (s)", float_range=(0.001, 1.0)
            ),
        ).value
        size_map = p("size_map", "local", descriptor(f"Human -> robot size map: {' or '.join(SIZE_MAPS)}")).value
        scope = p("dtw_scope", "pooled", descriptor(f"DTW normalisation statistics: {' or '.join(SCOPES)}")).value
        normalisation = p(
            "dtw_normalisation",
            "common",
            descriptor(f"DTW normalisation: {' or '.join(NORMALISATIONS)} (common = one scale for every pixel axis)"),
        ).value
        view_tilt = p(
            "view_tilt_deg",
            VIEW_TILT_DEG,
            descriptor("How far the actor's view looks down at the hands (degrees)", float_range=(-90.0, 90.0)),
        ).value
        size_weight = p(
            "size_weight",
            SIZE_WEIGHT,
            descriptor(
                "Weight of the size errors against x and y in the inverse's refinement", float_range=(0.0, 10.0)
            ),
        ).value
        seen_weight = p(
            "seen_weight",
            SEEN_WEIGHT,
            descriptor(
                "Weight keeping each limb near poses where stage 2 saw the hands (exploration_samples.csv); 0 = off",
                float_range=(0.0, 1000.0),
            ),
        ).value
        self._rehearse_fraction = p(
            "rehearse_lost_fraction",
            0.5,
            descriptor(
                "A motion whose hand was lost for more than this fraction of its steps is planned again away "
                "from where the hands were lost and repeated (the repeat is scored); 1 = never",
                float_range=(0.0, 1.0),
            ),
        ).value
        self._rehearsal_rounds = p(
            "rehearsal_rounds",
            REHEARSAL_ROUNDS,
            descriptor(
                "Rehearsals at most: a repeat that still lost a hand that long is rehearsed again, away from "
                "every pose where it was lost so far; 0 = never rehearse",
                int_range=(0, 10),
            ),
        ).value
        refine_steps = p(
            "refine_steps",
            200,
            descriptor(
                "Refinement steps of the inverse through PONNET forward; 0 = plain inverse", int_range=(0, 10000)
            ),
        ).value
        decouple = p(
            "decouple_arms",
            True,
            descriptor(
                "Each hand's target moves only the limb that drives it (stage 1's body_schema.yaml, else the robot "
                "description's arms); false = the coupled inverse"
            ),
        ).value
        robot_file = p("robot_description", "", descriptor("Robot description YAML; '' = config/robot.yaml")).value
        start_timeout = p(
            "start_timeout_s",
            30.0,
            descriptor("Wall seconds to wait for joint_states, markers and subscribers", float_range=(1.0, 3600.0)),
        ).value
        self._wait_subscribers = p(
            "wait_subscribers",
            1,
            descriptor("joint_commands subscribers to wait for before moving", int_range=(0, 100)),
        ).value

        if size_map not in SIZE_MAPS:
            raise ImitatorError(f"parameter size_map: expected one of {', '.join(SIZE_MAPS)}, got {size_map!r}")
        if scope not in SCOPES:
            raise ImitatorError(f"parameter dtw_scope: expected one of {', '.join(SCOPES)}, got {scope!r}")
        if normalisation not in NORMALISATIONS:
            raise ImitatorError(
                f"parameter dtw_normalisation: expected one of {', '.join(NORMALISATIONS)}, got {normalisation!r}"
            )
        if isinstance(scale, bool) or not isinstance(scale, int | float | str):
            raise ImitatorError(f"parameter scale: expected a number or a unit name, got {scale!r}")
        self._run_dir = Path(run_dir) if run_dir else Path(os.environ.get("BHR_RUN_DIR") or Path.cwd())
        self._out = Path(out) if out else self._run_dir
        if self._out.exists() and not self._out.is_dir():
            raise ImitatorError(f"parameter out: {self._out} exists and is not a directory")
        paths = [Path(f) for f in files if f]
        if paths:
            missing = [str(f) for f in paths if not f.is_file()]
            if missing:
                raise ImitatorError(f"parameter bvh_files: no such file {', '.join(missing)}")
        try:
            # BVH first: a bad file is reported before the (slower) models load.
            demos = read_demonstrations(paths, scale=scale, period=period, view_tilt_deg=view_tilt) if paths else None
            stage2 = load_stage2(
                self._run_dir,
                robot_description=robot_file or None,
                refine_steps=refine_steps,
                seed=seed,
                decouple_arms=decouple,
                size_weight=size_weight,
                seen_weight=seen_weight,
            )
            if demos is None:
                from bhr_imitation.demos import write_demos

                generated = write_demos(self._out / "demonstrations", seed)
                demos = read_demonstrations(generated, scale="cm", period=period, view_tilt_deg=view_tilt)
            self._prep = prepare_imitation(demos, stage2, size_map=size_map)
            self._demos, self._size_map = demos, size_map
        except ImitationError as exc:
            raise ImitatorError(str(exc)) from None
        except OSError as exc:
            raise ImitatorError(f"parameter out: cannot write into {self._out} ({exc.strerror})") from None
        # What planned and scored this run, for dtw.json (a reader can tell which settings made the matrix).
        self._settings = {name: self.get_parameter(name).value for name in SETTINGS}
        self._period = period
        self._settle = settle
        self._scope = scope
        self._normalisation = normalisation
        self._names = list(self._prep.plans[0].joint_names)
        self._stage2 = stage2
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
        self._measured = np.full(len(self._names), np.nan)
        self._log = MarkerLog()
        self._state = "waiting"
        self._motion = -1
        self._approach = None
        self._approach_end = 0.0
        self._step = 0
        self._step_times: list[list[float]] = [[] for _ in self._prep.plans]
        self._queue = list(range(1, len(self._prep.plans)))  # motions after the first, in order
        self._rehearsal = Rehearsal(self._rehearse_fraction, self._rehearsal_rounds)
        self._tail_started = None
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._created = self._steady.now()
        self._start_timeout = start_timeout
        self.create_timer(period, self._on_tick)
        self._wait_timer = self.create_timer(1.0, self._check_start, clock=self._steady)
        steps = sum(len(p.times) for p in self._prep.plans)
        labels = ", ".join(f"{d.label} ({len(p.times)} steps)" for d, p in zip(demos, self._prep.plans, strict=True))
        self.get_logger().info(
            f"{len(demos)} motions: {labels}; {steps * period:.1f} s of commands; retargeting residual "
            f"{self._prep.retargeting.residual_px:.1f} px; joint limits from {stage2.limits_source}; "
            f"waiting for joint_states, markers and {self._wait_subscribers} joint_commands subscriber(s)"
        )

    # -- edges ----------------------------------------------------------------------------------------------
    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_states(self, msg: JointState) -> None:
        position = state_positions(msg, self._names)
        known = np.isfinite(position)
        self._measured[known] = position[known]

    def _on_marker(self, msg: ImageMarker) -> None:
        self._log.add(*marker_observation(msg))

    def _publish(self, q: np.ndarray) -> None:
        speed = command_velocities(q, self._measured, self._period, ceiling=SERVO_SPEED)
        msg = JointState(name=self._names, position=[float(v) for v in q], velocity=[float(v) for v in speed])
        msg.header.stamp = self.get_clock().now().to_msg()
        self._commands.publish(msg)

    def _announce(self, label: str) -> None:
        self._motion_pub.publish(String(data=label))

    # -- start ----------------------------------------------------------------------------------------------
    def _ready(self) -> bool:
        return (
            np.isfinite(self._measured).all()
            and self._now() > 0
            and all(self._log.count(c) > 0 for c in COLOURS)
            and self._commands.get_subscription_count() >= self._wait_subscribers
        )

    def _check_start(self) -> None:
        if self._state != "waiting":
            self._wait_timer.cancel()
            return
        waited = (self._steady.now() - self._created).nanoseconds * 1e-9
        if waited > self._start_timeout:
            have = {
                "joint_states with every joint": bool(np.isfinite(self._measured).all()),
                "markers of both colours": all(self._log.count(c) > 0 for c in COLOURS),
                "joint_commands subscribers": self._commands.get_subscription_count() >= self._wait_subscribers,
                "a running clock": self._now() > 0,
            }
            lacking = ", ".join(k for k, ok in have.items() if not ok)
            self.get_logger().error(f"no {lacking} within {self._start_timeout:g} s; are the driver and camera up?")
            self._wait_timer.cancel()
            raise SystemExit(1)

    # -- the run ----------------------------------------------------------------------------------------------
    def _begin_motion(self, index: int, now: float) -> None:
        from bhr_learning.stage2.poses import PoseSequence, segment_durations

        self._motion, self._step, self._state = index, 0, "approach"
        plan = self._prep.plans[index]
        start = np.where(np.isfinite(self._measured), self._measured, plan.joint_angles[0])
        waypoints = np.stack([start, plan.joint_angles[0]])
        durations = segment_durations(waypoints, self._max_speed)
        self._approach = PoseSequence(waypoints, durations, t0=now)
        self._approach_end = self._approach.end + self._settle
        remaining = sum(len(p.times) * self._period + self._settle + 1.0 for p in self._prep.plans[index:])
        self.get_logger().info(
            f"motion {index + 1}/{len(self._prep.plans)} {self._prep.labels[index]}: {len(plan.times)} steps, "
            f"approach {self._approach.end - now:.1f} s + settle {self._settle:g} s; ETA {remaining:.0f} s"
        )

    def _on_tick(self) -> None:
        now = self._now()
        if self._state == "waiting":
            if self._ready():
                self._begin_motion(0, now)
            return
        if self._state == "approach":
            self._publish(self._approach.sample(now))
            if now >= self._approach_end:
                self._state = "moving"
                self._announce(self._prep.labels[self._motion])
            return
        if self._state == "moving":
            plan = self._prep.plans[self._motion]
            if self._step < len(plan.times):
                self._publish(plan.joint_angles[self._step])
                self._step_times[self._motion].append(now)
                self._step += 1
                return
            self._announce("")
            if self._queue:
                self._begin_motion(self._queue.pop(0), now)
            else:
                self._state, self._tail_started = "tail", self._steady.now()
                self.get_logger().info("all motions done; waiting for the last camera frames")
            return
        if self._state == "tail":
            last = max(t[-1] for t in self._step_times if t) + self._period + self._tolerance
            waited = (self._steady.now() - self._tail_started).nanoseconds * 1e-9
            if self._log.latest() >= last or waited > TAIL_TIMEOUT_S:
                executed = self._executed()
                if self._rehearse(executed, now):
                    return
                self._state = "done"
                self._finish(executed)

    def _executed(self) -> list:
        executed = []
        try:
            for label, times in zip(self._prep.labels, self._step_times, strict=True):
                # Step k's marker sample: one period after its command, when the servo has had time to get there.
                executed.append(
                    executed_trajectory(
                        self._log, np.array(times) + self._period, tolerance_s=self._tolerance, label=label
                    )
                )
        except ImitationError as exc:
            self.get_logger().error(str(exc))
            raise SystemExit(1) from None
        return executed

    def _rehearse(self, executed: list, now: float) -> bool:
        """Plan the motions that lost a hand again, away from where the hands were lost; True if any repeat."""
        try:
            replanned = self._rehearsal.next_round(
                self._demos, self._stage2, self._prep.plans, executed, self._prep.labels, size_map=self._size_map
            )
        except ImitationError as exc:
            self.get_logger().error(str(exc))
            raise SystemExit(1) from None
        if not replanned:
            return False
        again = sorted(replanned)
        for i in again:
            self._prep.plans[i] = replanned[i]
            self._step_times[i] = []
        self.get_logger().info(
            f"rehearsal {self._rehearsal.rounds_done}/{self._rehearsal.rounds}: a hand was lost for most of "
            + ", ".join(f"{self._prep.labels[i]} ({executed[i].lost_counts})" for i in again)
            + "; planned again away from every pose where it was lost, and repeated"
        )
        self._queue = list(again[1:])
        self._begin_motion(again[0], now)
        return True

    def _finish(self, executed: list) -> None:
        from bhr_imitation.cli import format_matrix

        scores = score_imitation(
            [e.features for e in executed],
            [p.targets for p in self._prep.plans],
            self._prep.labels,
            scope=self._scope,
            normalisation=self._normalisation,
        )
        report = write_results(
            self._out,
            self._prep,
            executed,
            scores,
            extra={
                "run_dir": str(self._run_dir),
                "period_s": self._period,
                "marker_tolerance_s": self._tolerance,
                "limits_source": self._stage2.limits_source,
                "arms": self._stage2.arms.to_dict() if self._stage2.arms is not None else "coupled",
                "rehearsal": self._rehearsal.to_dict(),
                "settings": self._settings,
            },
        )
        lost = ", ".join(f"{k} {v['red']}/{v['green']}" for k, v in report["lost_markers"].items())
        clamped = ", ".join(f"{k} {v['right']}/{v['left']}" for k, v in report["clamped"].items())
        self.get_logger().info(
            f"imitation finished; lost marker steps red/green: {lost}; targets clamped right/left: {clamped}; "
            f"every diagonal the minimum of its row and column: {report['every_diagonal_is_minimum']}; "
            f"written to {self._out / 'dtw.json'}"
        )
        print(f"DTW, robot (rows) vs human (columns), {self._scope} {self._normalisation} scale:", flush=True)
        print(format_matrix(self._prep.labels, scores.matrix), flush=True)
        rclpy.try_shutdown(context=self.context)


def main(args: list[str] | None = None) -> None:
    """Run the imitation (exit 0 when the results are written), or stop on SIGINT/SIGTERM."""
    run_node(Imitator, args=args)


if __name__ == "__main__":
    main()
