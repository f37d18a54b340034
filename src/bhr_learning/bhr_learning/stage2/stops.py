"""Stage 2 limit discovery from the servo load, ROS-free: one stop detector per joint.

The driver reports ``effort`` as the signed load fraction (-1..1, positive pushing toward increasing angle);
a joint held at a mechanical stop shows a high load while not following its command.

Design: docs/design.md, "Stage 2: exploration, learned limits, PONNET".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["DetectorConfig", "StopDetector", "StopEvent", "StopEvidence"]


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


@dataclass(frozen=True)
class DetectorConfig:
    """Thresholds of the stop detector (see :class:`StopDetector`).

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

    A joint is *at a stop* when ``|effort| >= load_threshold`` while the command lies more than
    ``follow_tolerance`` beyond the measured position in the direction of the load and the joint is not
    following (it stays within ``still_tolerance`` of where the push began), continuously for ``debounce_s``:
    the angle is that side's limit (upper when the load is positive). Whatever the cause, a load at or above
    the threshold for ``max_push_s`` is an *overpush*: the joint backs off to where it is and no limit is
    learned, so no joint pushes for longer than ``max_push_s`` plus one joint_states period and the
    command's way back to the driver (the default 0.2 s is shorter than an AX-12A's overload trip).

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
