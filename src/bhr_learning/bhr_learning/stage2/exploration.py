"""Stage 2 self-exploration, ROS-free: pose sequences, limit discovery from servo load, the robot's limit points.

The ``explorer`` node (:mod:`bhr_learning.explorer_node`) drives the arms with an :class:`Exploration`; the
stage 2 learner (:mod:`bhr_learning.stage2`) turns what the camera saw into the robot's 8 limit points. Nothing
here knows the simulation: the mechanical stops are discovered the way the real robot would, from the load.

Pose sequences (:class:`PoseSequence`)
    Random target poses, uniform within the current limits (seeded), joined by minimum-jerk
    (``10 s^3 - 15 s^4 + 6 s^5``) or cosine (``(1 - cos(pi s)) / 2``) interpolation and sampled at the control
    period: smooth, pre-planned, never white noise. Each segment lasts long enough that its peak joint speed
    (1.875 ``|dq| / T`` for minimum jerk, ``pi / 2 |dq| / T`` for cosine) stays at or below ``max_speed``. With
    ``probe_limits`` the first ``2 x joints`` poses (in a seeded random order) each take one joint to one side of
    its limits, the other joints random, so that every side of every joint is tried however short the run.
    The sequence ends where it started.

Limit discovery (:class:`StopDetector`, one per joint)
    The driver reports ``effort`` as the signed load fraction (-1..1, positive pushing toward increasing
    angle). A joint is *at a stop* when ``|effort| >= load_threshold`` while the command lies more than
    ``follow_tolerance`` beyond the measured position in the direction of the load and the joint is not
    following (it stays within ``still_tolerance`` of where the push began), continuously for ``debounce_s``.
    Meanwhile the joint's command is held: a push is never increased while it is being confirmed.
    The angle is recorded as that side's limit (upper when the load is positive), the joint is commanded at
    once to a back-off point ``backoff_margin`` inside, and the rest of the sequence is re-planned inside the
    learned limits (:meth:`Exploration.observe`). Whatever the cause, a load at or above the threshold for
    ``max_push_s`` makes the joint back off to where it is (an *overpush*: no limit is learned then), so no
    joint pushes for longer than ``max_push_s`` (default 0.2 s, shorter than an AX-12A's overload trip) plus one
    joint_states period and the command's way back to the driver: the driver's own overload recovery is not
    needed as long as joint_states keep coming (through the simulated chain: no servo ever reaches its
    saturation, see test_exploration_chain).

Limits (:class:`LearnedLimits`, ``limits.yaml``)
    Per joint the learned ``[min, max]`` (rad and deg), which side was found by a stop and which is still the
    software limit, the evidence of each stop (angle, effort, time, push duration) and the narrower range that
    later exploration keeps inside (``explore_min/max``: ``backoff_margin`` inside a found stop).

Limit points (:func:`robot_limit_points`)
    The study's 8 limit points of the robot: for each hand's marker (red = right, green = left) the observed
    sample that is leftmost, rightmost, top (smallest image y) and bottom, as
    :func:`bhr_imitation.retarget.limit_points` defines them; stage 3 maps the human's onto them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

__all__ = [
    "INTERPOLATIONS",
    "LIMIT_POINT_NAMES",
    "DetectorConfig",
    "Exploration",
    "ExplorationConfig",
    "JointLimit",
    "LearnedLimits",
    "LimitsError",
    "PoseSequence",
    "Progress",
    "StopDetector",
    "StopEvent",
    "random_poses",
    "read_limit_points",
    "read_limits",
    "robot_limit_points",
    "segment_durations",
    "write_limit_points",
    "write_limits",
]

#: Interpolation profiles and the ratio of their peak speed to the mean speed of a segment.
INTERPOLATIONS = {"minimum_jerk": 1.875, "cosine": math.pi / 2.0}

#: AX-12A no-load speed at 12 V (59 rpm) in rad/s: no plan may ask for more.
SERVO_SPEED_LIMIT = 59.0 * 2.0 * math.pi / 60.0

#: Names of the 8 limit points, in the order of :func:`bhr_imitation.retarget.limit_points`.
LIMIT_POINT_NAMES = tuple(
    f"{hand}_{extreme}" for hand in ("right", "left") for extreme in ("leftmost", "rightmost", "top", "bottom")
)

SIDES = ("min", "max")
SOURCES = ("software", "stop")


class LimitsError(ValueError):
    """A limits or limit-points file, or a set of limits, is malformed; the message names the key."""


def _profile(interpolation: str, s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    if interpolation == "minimum_jerk":
        return s**3 * (10.0 + s * (-15.0 + 6.0 * s))
    return 0.5 * (1.0 - np.cos(np.pi * s))


def _check_interpolation(interpolation: str) -> str:
    if interpolation not in INTERPOLATIONS:
        raise ValueError(f"unknown interpolation {interpolation!r}; expected one of {', '.join(INTERPOLATIONS)}")
    return interpolation


# -- limits -----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class StopEvidence:
    """What showed a stop: the joint's angle there, the load, when, and how long it was pushed."""

    angle: float
    effort: float
    time_s: float
    push_s: float

    def as_dict(self) -> dict[str, float]:
        return {
            "angle_rad": round(self.angle, 6),
            "angle_deg": round(math.degrees(self.angle), 3),
            "effort": round(self.effort, 4),
            "time_s": round(self.time_s, 4),
            "push_s": round(self.push_s, 4),
        }


@dataclass
class JointLimit:
    """One joint's limits: software limits, learned sides and their evidence.

    Attributes
    ----------
    name : str
    software : (float, float)
        The robot description's software limits (rad).
    min, max : float
        Learned limits (rad): a found stop, or the software limit while none was found.
    min_evidence, max_evidence : StopEvidence or None
        The stop that set the side (None: the side is the software limit).
    margin : float
        How far inside a found stop later exploration stays (rad).
    """

    name: str
    software: tuple[float, float]
    min: float
    max: float
    min_evidence: StopEvidence | None = None
    max_evidence: StopEvidence | None = None
    margin: float = 0.07

    def source(self, side: str) -> str:
        """``"stop"`` when ``side`` (``"min"``/``"max"``) was found by a stop, else ``"software"``."""
        return "stop" if getattr(self, f"{side}_evidence") is not None else "software"

    @property
    def explore_min(self) -> float:
        """Lower bound for later exploration: ``margin`` inside a found stop, else the software limit."""
        return self.min + self.margin if self.min_evidence is not None else self.min

    @property
    def explore_max(self) -> float:
        """Upper bound for later exploration."""
        return self.max - self.margin if self.max_evidence is not None else self.max


@dataclass
class LearnedLimits:
    """The joint limits as known so far, in joint order (what ``limits.yaml`` holds)."""

    joints: list[JointLimit]
    load_threshold: float = 0.8
    robot: str = ""

    @classmethod
    def from_software(
        cls,
        names: Sequence[str],
        lower: Sequence[float],
        upper: Sequence[float],
        *,
        margin: float = 0.07,
        load_threshold: float = 0.8,
        robot: str = "",
    ) -> LearnedLimits:
        """Start from the software limits (nothing learned yet)."""
        if not (len(names) == len(lower) == len(upper)) or not names:
            raise LimitsError(f"need one lower and one upper limit per joint, got {len(names)} names")
        joints = []
        for n, lo, hi in zip(names, lower, upper, strict=True):
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise LimitsError(f"joint {n}: need finite software limits min < max, got {lo}, {hi}")
            if not 0 <= margin < (hi - lo) / 2:
                raise LimitsError(f"joint {n}: margin {margin} must be >= 0 and less than half the range")
            joints.append(JointLimit(str(n), (float(lo), float(hi)), float(lo), float(hi), margin=float(margin)))
        return cls(joints, float(load_threshold), robot)

    @property
    def names(self) -> list[str]:
        return [j.name for j in self.joints]

    def joint(self, name: str) -> JointLimit:
        for j in self.joints:
            if j.name == name:
                return j
        raise KeyError(f"no joint {name!r} in the limits; joints: {', '.join(self.names)}")

    def explore_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(lower, upper)`` arrays that exploration keeps inside."""
        return (np.array([j.explore_min for j in self.joints]), np.array([j.explore_max for j in self.joints]))

    def explore_bounds_of(self, index: int) -> tuple[float, float]:
        """``(lower, upper)`` exploration bounds of the joint at ``index``."""
        joint = self.joints[index]
        return joint.explore_min, joint.explore_max

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(min, max)`` arrays of the learned limits."""
        return np.array([j.min for j in self.joints]), np.array([j.max for j in self.joints])

    def record_stop(self, name: str, side: str, evidence: StopEvidence) -> bool:
        """Take a stop as the ``side`` limit of joint ``name``; returns False if it changes nothing.

        A stop found again further out than the known one is ignored (the inner one stays); a stop outside the
        software limits cannot be reached and is refused; a stop that would leave no range to explore (the
        explore range between the two sides empty) is refused with :class:`LimitsError`.
        """
        if side not in SIDES:
            raise ValueError(f"unknown side {side!r}; expected min or max")
        j = self.joint(name)
        angle = float(evidence.angle)
        lo, hi = j.software
        if not lo - 1e-9 <= angle <= hi + 1e-9:
            return False
        if side == "min":
            if j.min_evidence is not None and angle <= j.min:
                return False
            if angle + j.margin >= j.explore_max:
                raise LimitsError(f"joint {name}: a lower stop at {angle:.3f} rad leaves nothing to explore")
            j.min, j.min_evidence = angle, evidence
        else:
            if j.max_evidence is not None and angle >= j.max:
                return False
            if angle - j.margin <= j.explore_min:
                raise LimitsError(f"joint {name}: an upper stop at {angle:.3f} rad leaves nothing to explore")
            j.max, j.max_evidence = angle, evidence
        return True

    # -- YAML ---------------------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        joints: dict[str, Any] = {}
        for j in self.joints:
            joints[j.name] = {
                "min_rad": round(j.min, 6),
                "max_rad": round(j.max, 6),
                "min_deg": round(math.degrees(j.min), 3),
                "max_deg": round(math.degrees(j.max), 3),
                "min_source": j.source("min"),
                "max_source": j.source("max"),
                "explore_min_rad": round(j.explore_min, 6),
                "explore_max_rad": round(j.explore_max, 6),
                "software_rad": [round(j.software[0], 6), round(j.software[1], 6)],
                "margin_rad": round(j.margin, 6),
                "min_evidence": j.min_evidence.as_dict() if j.min_evidence else None,
                "max_evidence": j.max_evidence.as_dict() if j.max_evidence else None,
            }
        return {
            "limits": {
                "version": 1,
                "robot": self.robot,
                "load_threshold": self.load_threshold,
                "joints": joints,
            }
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "<dict>") -> LearnedLimits:
        """Parse what :meth:`to_dict` wrote.

        Raises
        ------
        LimitsError
            Naming the file and the key that is missing or malformed.
        """
        where = f"{source}: "
        top = data.get("limits") if isinstance(data, Mapping) else None
        if not isinstance(top, Mapping) or not isinstance(top.get("joints"), Mapping) or not top["joints"]:
            raise LimitsError(f"{where}expected a mapping 'limits' with a non-empty mapping 'joints'")

        def number(value: Any, key: str) -> float:
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise LimitsError(f"{where}{key}: expected a finite number, got {value!r}")
            return float(value)

        def evidence(raw: Any, key: str) -> StopEvidence | None:
            if raw is None:
                return None
            if not isinstance(raw, Mapping):
                raise LimitsError(f"{where}{key}: expected a mapping or null, got {raw!r}")
            try:
                return StopEvidence(
                    *(number(raw[k], f"{key}.{k}") for k in ("angle_rad", "effort", "time_s", "push_s"))
                )
            except KeyError as exc:
                raise LimitsError(f"{where}missing key {key}.{exc.args[0]}") from None

        joints = []
        for name, raw in top["joints"].items():
            key = f"limits.joints.{name}"
            if not isinstance(raw, Mapping):
                raise LimitsError(f"{where}{key}: expected a mapping")
            try:
                software = raw["software_rad"]
                if not isinstance(software, list | tuple) or len(software) != 2:
                    raise LimitsError(f"{where}{key}.software_rad: expected [min, max], got {software!r}")
                joint = JointLimit(
                    str(name),
                    (number(software[0], f"{key}.software_rad[0]"), number(software[1], f"{key}.software_rad[1]")),
                    number(raw["min_rad"], f"{key}.min_rad"),
                    number(raw["max_rad"], f"{key}.max_rad"),
                    evidence(raw["min_evidence"], f"{key}.min_evidence"),
                    evidence(raw["max_evidence"], f"{key}.max_evidence"),
                    number(raw["margin_rad"], f"{key}.margin_rad"),
                )
            except KeyError as exc:
                raise LimitsError(f"{where}missing key {key}.{exc.args[0]}") from None
            if not joint.min < joint.max:
                raise LimitsError(f"{where}{key}: min_rad {joint.min} is not below max_rad {joint.max}")
            joints.append(joint)
        return cls(joints, number(top.get("load_threshold", 0.8), "limits.load_threshold"), str(top.get("robot", "")))


def write_limits(limits: LearnedLimits, path: str | Path) -> Path:
    """Write ``limits.yaml`` (human-readable; see :class:`LearnedLimits`); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    header = (
        "# Learned joint limits (BHR stage 2): per joint [min, max] in rad and deg. *_source: 'stop' = found by\n"
        "# the servo load at a mechanical stop (evidence: angle, load fraction, time in s of the node clock,\n"
        "# how long it was pushed), 'software' = no stop found inside the software limit. explore_*: the range\n"
        "# later exploration keeps inside (margin_rad inside a found stop).\n"
    )
    path.write_text(header + yaml.safe_dump(limits.to_dict(), sort_keys=False), encoding="utf-8")
    return path


def read_limits(path: str | Path) -> LearnedLimits:
    """Read a ``limits.yaml`` written by :func:`write_limits`.

    Raises
    ------
    LimitsError
        The file is missing, not YAML, or malformed (naming the key).
    """
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise LimitsError(f"{path}: cannot read the limits file ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise LimitsError(f"{path}: not valid YAML ({exc})") from None
    return LearnedLimits.from_dict(data, str(path))


# -- pose sequences -----------------------------------------------------------------------------------------
def random_poses(
    lower: np.ndarray, upper: np.ndarray, count: int, rng: np.random.Generator, *, probe_limits: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Random target poses, uniform within ``[lower, upper]`` per joint.

    Parameters
    ----------
    lower, upper : (J,) arrays
        Current limits (rad).
    count : int
        Number of poses.
    rng : numpy.random.Generator
        The seeded generator the draws come from.
    probe_limits : bool
        Make the first ``2 J`` poses (in a random order) each take one joint to one of its limits, the other
        joints random; needs ``count >= 2 J``.

    Returns
    -------
    poses : (count, J) array
    probe : (count, J) bool array
        True where a pose holds a joint at a limit on purpose.
    """
    lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    n_joints = len(lower)
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    if probe_limits and count < 2 * n_joints:
        raise ValueError(f"probe_limits needs at least {2 * n_joints} poses (2 per joint), got {count}")
    poses = rng.uniform(lower, upper, size=(count, n_joints))
    probe = np.zeros((count, n_joints), dtype=bool)
    if probe_limits:
        order = rng.permutation(2 * n_joints)
        for k, code in enumerate(order):
            joint, side = divmod(int(code), 2)
            poses[k, joint] = upper[joint] if side else lower[joint]
            probe[k, joint] = True
    return poses, probe


def segment_durations(
    waypoints: np.ndarray,
    max_speed: float,
    *,
    interpolation: str = "minimum_jerk",
    min_segment_s: float = 0.5,
    dwell_s: float = 0.0,
) -> np.ndarray:
    """Duration of each segment between consecutive waypoints: peak joint speed <= ``max_speed``.

    A segment moving its farthest joint by ``d`` rad lasts ``max(min_segment_s, peak * d / max_speed)`` plus
    ``dwell_s`` of rest at its end (``peak`` = :data:`INTERPOLATIONS` ratio).

    Returns
    -------
    (N - 1,) array of seconds.
    """
    peak = INTERPOLATIONS[_check_interpolation(interpolation)]
    if not 0 < max_speed <= SERVO_SPEED_LIMIT:
        raise ValueError(f"max_speed must be in (0, {SERVO_SPEED_LIMIT:.2f}] rad/s (AX-12A no-load), got {max_speed}")
    waypoints = np.asarray(waypoints, dtype=float)
    distance = np.abs(np.diff(waypoints, axis=0)).max(axis=1) if len(waypoints) > 1 else np.zeros(0)
    return np.maximum(min_segment_s, peak * distance / max_speed) + dwell_s


class PoseSequence:
    """Waypoints joined by smooth interpolation: the planned command at any time.

    Parameters
    ----------
    waypoints : (N, J) array
        Poses in order (the first is where the sequence starts).
    durations : (N - 1,) array
        Segment durations in seconds (see :func:`segment_durations`), each ending with its dwell.
    t0 : float
        Start time (s).
    interpolation : str
        ``"minimum_jerk"`` or ``"cosine"``.
    dwell_s : float
        Rest at the end of every segment, included in ``durations``.
    """

    def __init__(
        self,
        waypoints: np.ndarray,
        durations: np.ndarray,
        t0: float = 0.0,
        interpolation: str = "minimum_jerk",
        dwell_s: float = 0.0,
    ) -> None:
        self.waypoints = np.array(waypoints, dtype=float)
        self.interpolation = _check_interpolation(interpolation)
        self.dwell_s = float(dwell_s)
        self.t0 = float(t0)
        self.set_durations(np.asarray(durations, dtype=float))

    def set_durations(self, durations: np.ndarray) -> None:
        if self.waypoints.ndim != 2 or len(self.waypoints) < 2 or len(durations) != len(self.waypoints) - 1:
            raise ValueError(
                f"need N >= 2 waypoints and N - 1 durations, got {self.waypoints.shape} and {len(durations)}"
            )
        if np.any(durations <= self.dwell_s):
            raise ValueError("every segment must last longer than its dwell")
        self.durations = np.asarray(durations, dtype=float)
        self.starts = self.t0 + np.concatenate([[0.0], np.cumsum(self.durations)])

    @property
    def end(self) -> float:
        """Time the last segment ends."""
        return float(self.starts[-1])

    def segment(self, t: float) -> int:
        """Index of the segment running at ``t`` (clipped to the first and last)."""
        return int(np.clip(np.searchsorted(self.starts, t, side="right") - 1, 0, len(self.durations) - 1))

    def sample(self, t: float) -> np.ndarray:
        """The planned pose at time ``t`` (the first waypoint before the start, the last after the end)."""
        k = self.segment(t)
        move = self.durations[k] - self.dwell_s
        s = (t - self.starts[k]) / move
        a, b = self.waypoints[k], self.waypoints[k + 1]
        return a + (b - a) * _profile(self.interpolation, np.asarray(s))

    def sample_grid(self, period_s: float) -> tuple[np.ndarray, np.ndarray]:
        """The sequence sampled every ``period_s`` from its start to its end: ``(times, poses)``."""
        if not period_s > 0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        times = self.t0 + period_s * np.arange(math.floor((self.end - self.t0) / period_s + 1e-9) + 1)
        return times, np.stack([self.sample(t) for t in times])


# -- limit detector -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class DetectorConfig:
    """Thresholds of the stop detector (see the module docstring).

    Attributes
    ----------
    load_threshold : float
        ``|effort|`` (load fraction) at or above which the joint is pushing hard.
    debounce_s : float
        How long the stop condition must hold before the stop is taken (shorter load spikes are ignored).
    max_push_s : float
        Longest time the load may stay at or above the threshold for any reason before the joint backs off.
    follow_tolerance : float
        The command must lie this far (rad) beyond the measured position in the direction of the load.
    still_tolerance : float
        While pushing the joint must stay within this distance (rad) of where the push began.
    """

    load_threshold: float = 0.8
    debounce_s: float = 0.06
    max_push_s: float = 0.2
    follow_tolerance: float = math.radians(2.0)
    still_tolerance: float = math.radians(1.0)

    def __post_init__(self) -> None:
        if not 0 < self.load_threshold <= 1:
            raise ValueError(f"load_threshold must be in (0, 1], got {self.load_threshold}")
        if not 0 < self.debounce_s < self.max_push_s:
            raise ValueError(f"need 0 < debounce_s < max_push_s, got {self.debounce_s} and {self.max_push_s}")
        if not (self.follow_tolerance > 0 and self.still_tolerance > 0):
            raise ValueError("follow_tolerance and still_tolerance must be > 0")


@dataclass(frozen=True)
class StopEvent:
    """What a detector saw.

    Attributes
    ----------
    joint : str
    kind : str
        ``"stop"`` (a mechanical stop: a limit is learned) or ``"overpush"`` (a load too long for another
        reason: the joint just backs off).
    side : str
        ``"max"`` when the load pushed toward increasing angle, else ``"min"``.
    evidence : StopEvidence
        Angle (the measured position), effort, time of the decision, and how long the load had been high.
    """

    joint: str
    kind: str
    side: str
    evidence: StopEvidence


class StopDetector:
    """Stop detection for one joint from a stream of (time, position, effort, command) samples.

    Parameters
    ----------
    joint : str
        Name used in the events.
    config : DetectorConfig
    """

    def __init__(self, joint: str, config: DetectorConfig = DetectorConfig()) -> None:
        self.joint = joint
        self.config = config
        self.reset()

    def reset(self) -> None:
        """Forget any push in progress (after a back-off)."""
        self._push_since: float | None = None  # the stop condition has held since then
        self._anchor = math.nan  # position where that push began
        self._high_since: float | None = None  # |effort| >= threshold since then, whatever the cause

    @property
    def pushing(self) -> bool:
        """True while a push against a possible stop is being confirmed (the debounce is running)."""
        return self._push_since is not None

    def update(self, t: float, position: float, effort: float, command: float) -> StopEvent | None:
        """Feed one sample; returns an event when the joint must back off, else None.

        Parameters
        ----------
        t : float
            Sample time (s), non-decreasing.
        position : float
            Measured joint angle (rad).
        effort : float
            Signed load fraction (-1..1), positive pushing toward increasing angle.
        command : float
            The position target the joint has been given (rad).
        """
        c = self.config
        if not all(math.isfinite(v) for v in (t, position, effort, command)):
            return None
        high = abs(effort) >= c.load_threshold
        if not high:
            self.reset()
            return None
        if self._high_since is None:
            self._high_since = t
        direction = 1.0 if effort > 0 else -1.0
        side = "max" if direction > 0 else "min"
        beyond = direction * (command - position) > c.follow_tolerance
        if beyond:
            if self._push_since is None or abs(position - self._anchor) > c.still_tolerance:
                # A push begins, or the joint moved on (it is following, not blocked): start again from here.
                self._push_since, self._anchor = t, position
            if t - self._push_since >= c.debounce_s - 1e-9:
                evidence = StopEvidence(float(position), float(effort), float(t), float(t - self._high_since))
                self.reset()
                return StopEvent(self.joint, "stop", side, evidence)
        else:
            self._push_since = None
        if t - self._high_since >= c.max_push_s - 1e-9:
            evidence = StopEvidence(float(position), float(effort), float(t), float(t - self._high_since))
            self.reset()
            return StopEvent(self.joint, "overpush", side, evidence)
        return None


# -- the exploration run ---------------------------------------------------------------------------------------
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
        _check_interpolation(self.interpolation)
        if self.poses < 1:
            raise ValueError(f"poses must be >= 1, got {self.poses}")
        if not 0 < self.max_speed <= SERVO_SPEED_LIMIT:
            raise ValueError(f"max_speed must be in (0, {SERVO_SPEED_LIMIT:.2f}] rad/s, got {self.max_speed}")
        if not self.min_segment_s > self.dwell_s >= 0:
            raise ValueError(f"need min_segment_s > dwell_s >= 0, got {self.min_segment_s}, {self.dwell_s}")
        if not self.backoff_margin > 0:
            raise ValueError(f"backoff_margin must be > 0, got {self.backoff_margin}")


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


# -- limit points -----------------------------------------------------------------------------------------------
def robot_limit_points(right: np.ndarray, left: np.ndarray) -> dict[str, dict[str, float]]:
    """The robot's 8 limit points from the observed marker samples of each hand (image px, y down).

    Parameters
    ----------
    right, left : (N, 3) arrays
        ``[x, y, s]`` of the red (right hand) and green (left hand) marker per frame.

    Returns
    -------
    dict
        ``name -> {"x", "y", "s"}`` in :data:`LIMIT_POINT_NAMES` order: per hand the leftmost, rightmost, top
        (smallest y) and bottom sample, as :func:`bhr_imitation.retarget.limit_points` with ``y_up=False``.
    """
    from bhr_imitation.retarget import limit_points

    right = np.asarray(right, dtype=float)
    left = np.asarray(left, dtype=float)
    for name, arr in (("right", right), ("left", left)):
        if arr.ndim != 2 or arr.shape[1] != 3 or len(arr) == 0:
            raise ValueError(f"{name} hand samples must be a non-empty (N, 3) array of x, y, s, got {arr.shape}")
    points = limit_points(right, left, y_up=False)
    return {
        name: {"x": float(p[0]), "y": float(p[1]), "s": float(p[2])}
        for name, p in zip(LIMIT_POINT_NAMES, points, strict=True)
    }


def write_limit_points(points: Mapping[str, Mapping[str, float]], path: str | Path, *, source: str = "") -> Path:
    """Write ``limit_points.yaml``: the 8 named points (x, y px, s = marker size px), for stage 3."""
    missing = [n for n in LIMIT_POINT_NAMES if n not in points]
    if missing:
        raise LimitsError(f"limit points missing {missing}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    body = {
        "limit_points": {
            "frame": "head camera image: x right, y down (px); s = marker diameter (px)",
            "hands": {"right": "red", "left": "green"},
            "source": source,
            "points": {n: {k: round(float(points[n][k]), 3) for k in ("x", "y", "s")} for n in LIMIT_POINT_NAMES},
        }
    }
    header = "# The robot's 8 limit points (BHR stage 2): extremes of each hand's marker over the explored workspace.\n"
    path.write_text(header + yaml.safe_dump(body, sort_keys=False), encoding="utf-8")
    return path


def read_limit_points(path: str | Path) -> np.ndarray:
    """Read ``limit_points.yaml``: an (8, 3) array ``[x, y, s]`` in :data:`LIMIT_POINT_NAMES` order.

    Raises
    ------
    LimitsError
        The file is missing, not YAML, or lacks a point or coordinate (named).
    """
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise LimitsError(f"{path}: cannot read the limit points ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise LimitsError(f"{path}: not valid YAML ({exc})") from None
    points = (data or {}).get("limit_points", {}).get("points") if isinstance(data, Mapping) else None
    if not isinstance(points, Mapping):
        raise LimitsError(f"{path}: expected a mapping limit_points.points")
    rows = []
    for name in LIMIT_POINT_NAMES:
        point = points.get(name)
        if not isinstance(point, Mapping) or any(k not in point for k in ("x", "y", "s")):
            raise LimitsError(f"{path}: limit_points.points.{name} needs x, y and s")
        rows.append([float(point[k]) for k in ("x", "y", "s")])
    return np.array(rows)
