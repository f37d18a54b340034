"""Stage 2 self-exploration run, ROS-free and clock-injected: planned commands, stop detectors, learned limits.

The ``explorer`` node (:mod:`bhr_learning.stage2.explorer_node`) only calls :meth:`Exploration.command` and
:meth:`Exploration.observe` with its own clock; nothing here knows the simulation: the mechanical stops are
discovered the way the real robot would, from the load.

Design: docs/design.md, "Stage 2: exploration, learned limits, PONNET".
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from bhr_learning.stage2.limits import LearnedLimits, LimitsError
from bhr_learning.stage2.poses import (
    SERVO_SPEED_LIMIT,
    PoseSequence,
    check_interpolation,
    random_poses,
    segment_durations,
)
from bhr_learning.stage2.stops import DetectorConfig, StopDetector, StopEvent

__all__ = ["Exploration", "ExplorationConfig", "Progress"]


@dataclass(frozen=True)
class ExplorationConfig:
    """How an exploration run plans and reacts (the ``explorer`` node's parameters).

    Attributes
    ----------
    poses : int
        Random target poses (the sequence returns to its start pose after the last).
    max_speed : float
        Peak planned joint speed (rad/s), at most the AX-12A's no-load speed.
    min_segment_s, dwell_s : float
        Shortest segment and the rest at each pose (s).
    interpolation : str
        ``"minimum_jerk"`` or ``"cosine"``.
    probe_limits : bool
        Let the first ``2 x joints`` poses try each side of each joint (see :func:`random_poses`).
    backoff_margin : float
        Back-off distance inside a found stop (rad); also the margin later exploration keeps from it.
    settle_s : float
        Time after the last segment before the run counts as finished (a push at the end is still caught).
    detector : DetectorConfig
    seed : int
    """

    poses: int = 30
    max_speed: float = 1.5
    min_segment_s: float = 0.5
    dwell_s: float = 0.0
    interpolation: str = "minimum_jerk"
    probe_limits: bool = True
    backoff_margin: float = math.radians(4.0)
    settle_s: float = 0.5
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    seed: int = 0

    def __post_init__(self) -> None:
        check_interpolation(self.interpolation)
        if self.poses < 1:
            raise ValueError(f"poses must be >= 1, got {self.poses}")
        if not 0 < self.max_speed <= SERVO_SPEED_LIMIT:
            raise ValueError(f"max_speed must be in (0, {SERVO_SPEED_LIMIT:.2f}] rad/s, got {self.max_speed}")
        if not self.min_segment_s > self.dwell_s >= 0:
            raise ValueError(f"need min_segment_s > dwell_s >= 0, got {self.min_segment_s}, {self.dwell_s}")
        if not self.backoff_margin > 0:
            raise ValueError(f"backoff_margin must be > 0, got {self.backoff_margin}")

    @classmethod
    def from_flat(cls, settings: Mapping[str, Any]) -> ExplorationConfig:
        """From one flat mapping with the fields of this class and of :class:`DetectorConfig` (other keys ignored).

        The ``explorer`` node's parameters are such a mapping.
        """
        detector = DetectorConfig(**{f.name: settings[f.name] for f in fields(DetectorConfig)})
        return cls(**{f.name: settings[f.name] for f in fields(cls) if f.name != "detector"}, detector=detector)


@dataclass(frozen=True)
class Progress:
    """Where a run is: ``pose`` of ``poses`` targets reached so far, and the time left (s)."""

    pose: int
    poses: int
    eta_s: float


class Exploration:
    """One exploration run: the planned commands, the stop detectors and the limits they learn.

    Parameters
    ----------
    limits : LearnedLimits
        The limits at the start (software limits, or a previous run's ``limits.yaml``); updated in place.
    start : (J,) array
        The measured pose at the start (rad), in ``limits.names`` order.
    t0 : float
        Start time (s, the caller's clock).
    config : ExplorationConfig
    """

    def __init__(self, limits: LearnedLimits, start: Sequence[float], t0: float, config: ExplorationConfig) -> None:
        self.limits = limits
        self.config = config
        self.names = limits.names
        start = np.asarray(start, dtype=float)
        if start.shape != (len(self.names),) or not np.isfinite(start).all():
            raise ValueError(f"start must be {len(self.names)} finite joint angles, got {start}")
        for j in limits.joints:
            j.margin = config.backoff_margin
        lower, upper = limits.explore_bounds()
        rng = np.random.default_rng(config.seed)
        targets, probe = random_poses(lower, upper, config.poses, rng, probe_limits=config.probe_limits)
        home = np.clip(start, lower, upper)
        self._probe = np.vstack([np.zeros((1, len(start)), bool), probe, np.zeros((1, len(start)), bool)])
        waypoints = np.vstack([start, targets, home])
        self.plan = PoseSequence(waypoints, self._durations(waypoints), t0, config.interpolation, config.dwell_s)
        self.detectors = [StopDetector(n, config.detector) for n in self.names]
        self.events: list[StopEvent] = []
        self._holds: dict[int, tuple[float, float]] = {}  # joint -> (until, value)
        self._frozen: dict[int, float] = {}  # joint -> command held while a push is being confirmed
        self._replans = 0
        self.last_command = start.copy()

    def _durations(self, waypoints: np.ndarray) -> np.ndarray:
        c = self.config
        return segment_durations(
            waypoints, c.max_speed, interpolation=c.interpolation, min_segment_s=c.min_segment_s, dwell_s=c.dwell_s
        )

    @property
    def end(self) -> float:
        """Time the run finishes (the last segment's end plus ``settle_s``)."""
        return self.plan.end + self.config.settle_s

    def finished(self, t: float) -> bool:
        return t >= self.end

    def progress(self, t: float) -> Progress:
        """Targets reached so far (the final return to the start pose not counted) and the time left."""
        reached = int(np.searchsorted(self.plan.starts[1:], t, side="right"))
        return Progress(min(reached, self.config.poses), self.config.poses, max(0.0, self.end - t))

    def command(self, t: float) -> np.ndarray:
        """The position targets to send at time ``t`` (rad, ``names`` order); remembered for the detectors."""
        q = self.plan.sample(t)
        for j, (until, value) in list(self._holds.items()):
            if t < until:
                q[j] = value
            else:
                del self._holds[j]
        for j, value in self._frozen.items():
            q[j] = value
        self.last_command = q
        return q.copy()

    def observe(self, t: float, position: Sequence[float], effort: Sequence[float]) -> list[StopEvent]:
        """Feed one joint_states sample (NaN for a joint the message did not carry).

        A stop is learned as a limit, and its joint is sent to its back-off point and re-planned inside the new
        limits; an overpush backs the joint off to where it is. After a non-empty return, call :meth:`command`
        at once and send it: that is the back-off.

        Returns
        -------
        list of StopEvent
            The events of this sample (usually empty).
        """
        position = np.asarray(position, dtype=float)
        effort = np.asarray(effort, dtype=float)
        events = []
        for j, detector in enumerate(self.detectors):
            event = detector.update(t, position[j], effort[j], self.last_command[j])
            # While a push is being confirmed the joint's command is held: a push is never increased, so the load
            # stays near the threshold rather than at the servo's saturation (whose duration trips its alarm).
            if detector.pushing and event is None:
                self._frozen.setdefault(j, float(self.last_command[j]))
            else:
                self._frozen.pop(j, None)
            if event is None:
                continue
            events.append(event)
            if event.kind == "stop":
                try:
                    learned = self.limits.record_stop(event.joint, event.side, event.evidence)
                except LimitsError:
                    learned = False
                if learned:
                    jl = self.limits.joints[j]
                    backoff = jl.explore_max if event.side == "max" else jl.explore_min
                    self._replan(j, t, backoff)
                    continue
            # An overpush, or a stop that taught nothing new: stop pushing, stay where the joint is.
            inside = float(np.clip(position[j], *self.limits.explore_bounds_of(j)))
            self._replan(j, t, inside, redraw=False)
        self.events += events
        return events

    def describe(self, event: StopEvent) -> str:
        """What an event did, in one line (degrees): the limit learned and the range explored now, or the overpush."""
        ev = event.evidence
        if event.kind == "stop":
            joint = self.limits.joint(event.joint)
            lo, hi = math.degrees(joint.explore_min), math.degrees(joint.explore_max)
            return (
                f"{event.joint}: {event.side} stop at {math.degrees(ev.angle):.1f} deg (load {ev.effort:+.2f}, "
                f"high for {ev.push_s:.2f} s); backed off, exploring it in [{lo:.1f}, {hi:.1f}] deg"
            )
        return (
            f"{event.joint}: load {ev.effort:+.2f} for {ev.push_s:.2f} s without a clear stop at "
            f"{math.degrees(ev.angle):.1f} deg; backed off to where it is"
        )

    def _replan(self, j: int, t: float, backoff: float, redraw: bool = True) -> None:
        """Joint ``j`` holds ``backoff`` to the end of the current segment; later targets inside the limits."""
        plan = self.plan
        k = plan.segment(t)
        lower, upper = self.limits.explore_bounds()
        waypoints = plan.waypoints
        waypoints[k + 1, j] = backoff
        later = slice(k + 2, len(waypoints))
        if redraw:
            self._replans += 1
            rng = np.random.default_rng([self.config.seed, self._replans])
            fresh = rng.uniform(lower[j], upper[j], size=len(waypoints))[later]
            keep = self._probe[later, j]
            waypoints[later, j] = np.where(keep, np.clip(waypoints[later, j], lower[j], upper[j]), fresh)
        waypoints[-1, j] = np.clip(waypoints[-1, j], lower[j], upper[j])
        waypoints[later, j] = np.clip(waypoints[later, j], lower[j], upper[j])
        self._holds[j] = (float(plan.starts[k + 1]), backoff)
        # The current segment keeps its timing; later ones are re-timed for the new targets.
        durations = plan.durations.copy()
        durations[k + 1 :] = self._durations(waypoints[k + 1 :])
        plan.set_durations(durations)
        self.last_command = self.last_command.copy()
        self.last_command[j] = backoff
