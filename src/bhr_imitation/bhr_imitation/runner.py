"""The imitation as it runs, ROS-free and clock-injected: approach, settle, one command per period, tail, score.

:class:`ImitationRunner` is the motion state machine of the ``imitator`` node and of the offline replay
(``python -m bhr_ws.replay``). Whoever drives it passes the time in: it calls :meth:`ImitationRunner.command`
every control period and sends what it returns, and feeds what the robot reports through
:meth:`~ImitationRunner.observe_joints` and :meth:`~ImitationRunner.observe_marker`. Per motion: a minimum-jerk
approach from where the arms are to the first pose, ``settle_s`` of rest, the motion's label, one command per
step, ``""`` one period after the last; after the last motion it waits for the camera frames of the last step,
samples the executed trajectories, rehearses the motions that lost a hand (:mod:`bhr_imitation.rehearsal`) and is
:attr:`~ImitationRunner.done`. :class:`ImitatorParams` are the node's parameters (``config/imitator.yaml``) and
:func:`load_imitation` plans a run from them. See docs/design.md, "Stage 3: imitation".
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bhr_driver.params import param
from bhr_imitation.bvh import UNIT_SCALES
from bhr_imitation.demos import write_demos
from bhr_imitation.dtw import NORMALISATIONS, SCOPES
from bhr_imitation.execution import ExecutedTrajectory, MarkerLog, executed_trajectory
from bhr_imitation.features import COLOURS, ImitationError
from bhr_imitation.planning import (
    RETARGET_FIT,
    SIZE_MAPS,
    SMOOTHING,
    SMOOTHING_WINDOW,
    VIEW_TILT_DEG,
    Preparation,
    prepare_imitation,
    read_demonstrations,
)
from bhr_imitation.refine import HIDDEN_WEIGHT, SEEN_WEIGHT, SIZE_WEIGHT
from bhr_imitation.rehearsal import REHEARSAL_ROUNDS, Rehearsal
from bhr_imitation.retarget import RETARGET_FITS, SMOOTHING_METHODS
from bhr_imitation.stage2_inputs import Stage2Model, load_stage2, planned_hidden_steps
from bhr_imitation.table3 import ImitationScores, score_imitation
from bhr_learning.stage2.poses import PoseSequence, segment_durations

__all__ = ["SETTINGS", "TAIL_TIMEOUT_S", "ImitationRunner", "ImitatorParams", "Tick", "load_imitation", "run_folders"]

#: Wall seconds to wait, after the last step, for the camera frames that show it.
TAIL_TIMEOUT_S = 10.0


@dataclass(frozen=True)
class ImitatorParams:
    """The ``imitator`` node's parameters (config/imitator.yaml)."""

    bvh_files: list = param([""], "BVH files to imitate; [''] = generate the four standard demonstrations into <out>")
    run_dir: str = param("", "Run folder with the stage-2 outputs; '' = $BHR_RUN_DIR, else cwd")
    out: str = param("", "Folder for dtw.csv, dtw.json, trajectories, figures; '' = run_dir")
    scale: Any = param("cm", f"Metres per BVH unit, or one of {', '.join(UNIT_SCALES)}", dynamic_typing=True)
    seed: int = param(0, "Seed of the generated demonstrations", value_range=(0, 2**31 - 1))
    period_s: float = param(0.125, "Control period: one joint command per period (s)", value_range=(0.01, 1.0))
    settle_s: float = param(1.0, "Rest at each first pose before the motion (s)", value_range=(0.0, 60.0))
    max_speed: float = param(
        1.5, "Peak joint speed of the approach to each first pose (rad/s)", value_range=(0.05, 6.0)
    )
    marker_tolerance_s: float = param(
        0.1, "Largest distance between a step and the camera frame sampled for it (s)", value_range=(0.001, 1.0)
    )
    size_map: str = param("local", f"Human -> robot size map: {' or '.join(SIZE_MAPS)}", choices=SIZE_MAPS)
    retarget_fit: str = param(
        RETARGET_FIT,
        "Points the human -> robot map is fitted on: limit_points (the study's 8 extreme samples) or workspace "
        "(the corners of each hand's 5-95 % box)",
        choices=RETARGET_FITS,
    )
    smoothing: str = param(
        SMOOTHING,
        f"Smoothing of the human's trajectories before the map: {', '.join(SMOOTHING_METHODS)}",
        choices=SMOOTHING_METHODS,
    )
    smoothing_window: int = param(
        SMOOTHING_WINDOW, "Samples (odd, at the control period) in the smoothing window; 1 = none", value_range=(1, 99)
    )
    dtw_scope: str = param("pooled", f"DTW normalisation statistics: {' or '.join(SCOPES)}", choices=SCOPES)
    dtw_normalisation: str = param(
        "common",
        f"DTW normalisation: {' or '.join(NORMALISATIONS)} (common = one scale for every pixel axis)",
        choices=NORMALISATIONS,
    )
    view_tilt_deg: float = param(
        VIEW_TILT_DEG, "How far the actor's view looks down at the hands (degrees)", value_range=(-90.0, 90.0)
    )
    size_weight: float = param(
        SIZE_WEIGHT, "Weight of the size errors against x and y in the inverse's refinement", value_range=(0.0, 10.0)
    )
    seen_weight: float = param(
        SEEN_WEIGHT,
        "Weight keeping each limb near poses where stage 2 saw the hands (exploration_samples.csv); 0 = off",
        value_range=(0.0, 1000.0),
    )
    hidden_weight: float = param(
        HIDDEN_WEIGHT,
        "Weight keeping each hand away from poses where stage 2's visibility model (visibility.csv) expects it "
        "hidden, from the first pass on; 0 = off",
        value_range=(0.0, 1000.0),
    )
    rehearse_lost_fraction: float = param(
        0.5,
        "A motion whose hand was lost for more than this fraction of its steps is planned again away "
        "from where the hands were lost and repeated (the repeat is scored); 1 = never",
        value_range=(0.0, 1.0),
    )
    rehearsal_rounds: int = param(
        REHEARSAL_ROUNDS,
        "Rehearsals at most: a repeat that still lost a hand that long is rehearsed again, away from "
        "every pose where it was lost so far; 0 = never rehearse",
        value_range=(0, 10),
    )
    refine_steps: int = param(
        200, "Refinement steps of the inverse through PONNET forward; 0 = plain inverse", value_range=(0, 10000)
    )
    decouple_arms: bool = param(
        True,
        "Each hand's target moves only the limb that drives it (stage 1's body_schema.yaml, else the robot "
        "description's arms); false = the coupled inverse",
    )
    robot_description: str = param("", "Robot description YAML; '' = config/robot.yaml")
    start_timeout_s: float = param(
        30.0, "Wall seconds to wait for joint_states, markers and subscribers", value_range=(1.0, 3600.0)
    )
    wait_subscribers: int = param(1, "joint_commands subscribers to wait for before moving", value_range=(0, 100))

    def __post_init__(self) -> None:
        if isinstance(self.scale, bool) or not isinstance(self.scale, int | float | str):
            raise ImitationError(f"parameter scale: expected a number or a unit name, got {self.scale!r}")
        if self.smoothing_window % 2 == 0:
            raise ImitationError(
                f"parameter smoothing_window: expected an odd number of samples, got {self.smoothing_window}"
            )

    @property
    def planning(self) -> dict[str, Any]:
        """:func:`~bhr_imitation.planning.prepare_imitation`'s keywords from these parameters."""
        return {
            "size_map": self.size_map,
            "fit": self.retarget_fit,
            "smoothing": self.smoothing,
            "window": self.smoothing_window,
        }


#: The parameters that plan and score a run, recorded in dtw.json ``settings``.
SETTINGS = (
    "scale",
    "seed",
    "settle_s",
    "max_speed",
    "size_map",
    "retarget_fit",
    "smoothing",
    "smoothing_window",
    "view_tilt_deg",
    "refine_steps",
    "size_weight",
    "seen_weight",
    "hidden_weight",
    "decouple_arms",
    "rehearse_lost_fraction",
    "rehearsal_rounds",
    "dtw_normalisation",
    "dtw_scope",
)


def load_imitation(params: ImitatorParams, run_dir: Path, out: Path) -> tuple[Preparation, Stage2Model]:
    """Read the demonstrations (or generate the four standard ones into ``out/demonstrations``), load stage 2, plan.

    The BVH files are read first, so a bad file is reported before the (slower) models load.

    Raises
    ------
    ImitationError
        A BVH file or a stage-2 file is missing or bad (one message naming it).
    OSError
        The generated demonstrations cannot be written into ``out``.
    """
    paths = [Path(f) for f in params.bvh_files if f]
    read = dict(period=params.period_s, view_tilt_deg=params.view_tilt_deg)
    demos = read_demonstrations(paths, scale=params.scale, **read) if paths else None
    stage2 = load_stage2(
        run_dir,
        robot_description=params.robot_description or None,
        refine_steps=params.refine_steps,
        seed=params.seed,
        decouple_arms=params.decouple_arms,
        size_weight=params.size_weight,
        seen_weight=params.seen_weight,
        hidden_weight=params.hidden_weight,
    )
    if demos is None:
        demos = read_demonstrations(write_demos(out / "demonstrations", params.seed), scale="cm", **read)
    return prepare_imitation(demos, stage2, **params.planning), stage2


@dataclass(frozen=True)
class Tick:
    """What to do at one control tick: send ``command`` (if any), then publish ``motion`` (if not None).

    Attributes
    ----------
    command
        Joint position targets (rad, :attr:`ImitationRunner.joint_names` order), or None.
    motion
        For ``imitation/motion``: a motion's label as its first step follows, ``""`` one period after its last.
    step
        Which step of the current motion ``command`` is (None during an approach).
    """

    command: np.ndarray | None = None
    motion: str | None = None
    step: int | None = None


class ImitationRunner:
    """One imitation run: the motions in order, their rehearsals, and the executed trajectories.

    Parameters
    ----------
    preparation, stage2
        The planned motions (:func:`bhr_imitation.planning.prepare_imitation`) and the stage-2 models they used
        (a rehearsal plans again with them).
    params
        ``period_s``, ``settle_s``, ``max_speed``, ``marker_tolerance_s``, ``rehearse_lost_fraction``,
        ``rehearsal_rounds``, ``size_map``, ``dtw_scope`` and ``dtw_normalisation`` are used.
    say
        Receives each milestone ("motion 2/4 pull: ...", "all motions done; ...", "rehearsal 1/1: ...").
    wall_clock
        Seconds of a steady clock, for the tail's :data:`TAIL_TIMEOUT_S` (the commands follow the ``t`` given).
    tail_timeout_s
        Longest wait (wall s) for the last step's camera frames.
    """

    def __init__(
        self,
        preparation: Preparation,
        stage2: Stage2Model,
        params: ImitatorParams,
        *,
        say: Callable[[str], None] = lambda _text: None,
        wall_clock: Callable[[], float] = time.monotonic,
        tail_timeout_s: float = TAIL_TIMEOUT_S,
    ) -> None:
        self.params = params
        self.stage2 = stage2
        self.plans = list(preparation.plans)
        self._prep = preparation
        self._say, self._wall, self._tail_timeout = say, wall_clock, tail_timeout_s
        self.joint_names = list(self.plans[0].joint_names)
        self.measured = np.full(len(self.joint_names), np.nan)
        self.log = MarkerLog()
        self.rehearsal = Rehearsal(params.rehearse_lost_fraction, params.rehearsal_rounds)
        self.executed: list[ExecutedTrajectory] = []
        self.state = "waiting"
        self._motion = -1
        self._step = 0
        self._approach: PoseSequence | None = None
        self._approach_end = 0.0
        self._step_times: list[list[float]] = [[] for _ in self.plans]
        self._queue = list(range(1, len(self.plans)))  # motions after the first, in order
        self._tail_started = 0.0

    # -- what the robot reports -------------------------------------------------------------------------------
    def observe_joints(self, positions: Sequence[float]) -> None:
        """Measured joint positions in :attr:`joint_names` order (NaN for a joint the message did not carry)."""
        positions = np.asarray(positions, dtype=np.float64)
        known = np.isfinite(positions)
        self.measured[known] = positions[known]

    def observe_marker(self, stamp: float, colour: str, value: Sequence[float] | None) -> None:
        """One marker observation: the frame's stamp (s), colour and ``[x, y, size]`` (None: reported lost)."""
        self.log.add(stamp, colour, value)

    @property
    def has_joints(self) -> bool:
        return bool(np.isfinite(self.measured).all())

    @property
    def has_markers(self) -> bool:
        return all(self.log.count(c) > 0 for c in COLOURS)

    @property
    def labels(self) -> list[str]:
        return self._prep.labels

    @property
    def done(self) -> bool:
        return self.state == "done"

    @property
    def first_pass(self) -> Preparation:
        """The preparation as planned before the first pass (before any rehearsal)."""
        return self._prep

    @property
    def preparation(self) -> Preparation:
        """The preparation with the plans performed last (a rehearsal's repeats in place of what they replaced)."""
        return dataclasses.replace(self._prep, plans=list(self.plans))

    # -- the run ----------------------------------------------------------------------------------------------
    def start(self, t: float) -> None:
        """Begin with the first motion's approach at time ``t`` (the robot's inputs are flowing)."""
        if self.state != "waiting":
            raise RuntimeError(f"the imitation has already started ({self.state})")
        self._begin_motion(0, t)

    def command(self, t: float) -> Tick:
        """What to send at time ``t`` (call once per ``period_s``); see :class:`Tick`.

        Raises
        ------
        ImitationError
            A marker was never seen during a motion, or a rehearsal cannot be planned.
        """
        if self.state == "approach":
            q = self._approach.sample(t)
            if t >= self._approach_end:
                self.state = "moving"
                return Tick(q, self.labels[self._motion])
            return Tick(q)
        if self.state == "moving":
            plan = self.plans[self._motion]
            if self._step < len(plan.times):
                self._step_times[self._motion].append(t)
                self._step += 1
                return Tick(plan.joint_angles[self._step - 1], step=self._step - 1)
            if self._queue:
                self._begin_motion(self._queue.pop(0), t)
            else:
                self.state, self._tail_started = "tail", self._wall()
                self._say("all motions done; waiting for the last camera frames")
            return Tick(motion="")
        if self.state == "tail":
            p = self.params
            last = max(s[-1] for s in self._step_times if s) + p.period_s + p.marker_tolerance_s
            if self.log.latest() >= last or self._wall() - self._tail_started > self._tail_timeout:
                self.executed = self._sample_executed()
                if not self._rehearse(t):
                    self.state = "done"
        return Tick()

    def scores(self) -> ImitationScores:
        """Table 3 of the executed trajectories against the targets (once :attr:`done`)."""
        return score_imitation(
            [e.features for e in self.executed],
            [p.targets for p in self.plans],
            self.labels,
            scope=self.params.dtw_scope,
            normalisation=self.params.dtw_normalisation,
        )

    def visibility_record(self) -> dict[str, Any]:
        """dtw.json's ``visibility``: the model (:attr:`Stage2Model.visibility`), the steps of each first-pass plan
        at which it expects a hand hidden, and the steps each first pass really lost (once :attr:`done`)."""
        first = self.first_pass
        record = dict(self.stage2.visibility or {})
        record["planned_hidden_steps"] = planned_hidden_steps(self.stage2, first.plans, first.labels)
        lost = {}
        for label, run in zip(self.labels, self.executed, strict=True):
            rehearsed = self.rehearsal.motions.get(label)
            counts = {c: int(run.lost[:, i].sum()) if len(run.lost) else 0 for i, c in enumerate(COLOURS)}
            lost[label] = dict(rehearsed["lost_steps_first_pass"]) if rehearsed else counts
        record["lost_steps_first_pass"] = lost
        return record

    def _begin_motion(self, index: int, t: float) -> None:
        p = self.params
        self._motion, self._step, self.state = index, 0, "approach"
        plan = self.plans[index]
        start = np.where(np.isfinite(self.measured), self.measured, plan.joint_angles[0])
        waypoints = np.stack([start, plan.joint_angles[0]])
        self._approach = PoseSequence(waypoints, segment_durations(waypoints, p.max_speed), t0=t)
        self._approach_end = self._approach.end + p.settle_s
        remaining = sum(len(q.times) * p.period_s + p.settle_s + 1.0 for q in self.plans[index:])
        self._say(
            f"motion {index + 1}/{len(self.plans)} {self.labels[index]}: {len(plan.times)} steps, "
            f"approach {self._approach.end - t:.1f} s + settle {p.settle_s:g} s; ETA {remaining:.0f} s"
        )

    def _sample_executed(self) -> list[ExecutedTrajectory]:
        # Step k's marker sample: one period after its command, when the servo has had time to get there.
        p = self.params
        return [
            executed_trajectory(self.log, np.array(times) + p.period_s, tolerance_s=p.marker_tolerance_s, label=label)
            for label, times in zip(self.labels, self._step_times, strict=True)
        ]

    def _rehearse(self, t: float) -> bool:
        """Plan the motions that lost a hand again, away from where the hands were lost; True if any repeat."""
        executed = self.executed
        replanned = self.rehearsal.next_round(
            self._prep.demonstrations, self.stage2, self.plans, executed, self.labels, planning=self.params.planning
        )
        if not replanned:
            return False
        again = sorted(replanned)
        for i in again:
            self.plans[i] = replanned[i]
            self._step_times[i] = []
        self._say(
            f"rehearsal {self.rehearsal.rounds_done}/{self.rehearsal.rounds}: a hand was lost for most of "
            + ", ".join(f"{self.labels[i]} ({executed[i].lost_counts})" for i in again)
            + "; planned again away from every pose where it was lost, and repeated"
        )
        self._queue = list(again[1:])
        self._begin_motion(again[0], t)
        return True


def run_folders(params: ImitatorParams) -> tuple[Path, Path]:
    """The run folder (``run_dir``, else ``$BHR_RUN_DIR``, else the working directory) and ``out`` (else it)."""
    run_dir = Path(params.run_dir) if params.run_dir else Path(os.environ.get("BHR_RUN_DIR") or Path.cwd())
    return run_dir, Path(params.out) if params.out else run_dir
