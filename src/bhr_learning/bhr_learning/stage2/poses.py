"""Stage 2 pose sequences, ROS-free: random target poses joined by smooth, speed-limited interpolation.

Random poses uniform within the current limits (seeded), joined by minimum-jerk or cosine interpolation and
sampled at the control period: smooth, pre-planned, never white noise.

Design: docs/design.md, "Stage 2: exploration, learned limits, PONNET".
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "INTERPOLATIONS",
    "SERVO_SPEED_LIMIT",
    "PoseSequence",
    "check_interpolation",
    "random_poses",
    "segment_durations",
]

#: Interpolation profiles and the ratio of their peak speed to the mean speed of a segment.
INTERPOLATIONS = {"minimum_jerk": 1.875, "cosine": math.pi / 2.0}

#: AX-12A no-load speed at 12 V (59 rpm) in rad/s: no plan may ask for more.
SERVO_SPEED_LIMIT = 59.0 * 2.0 * math.pi / 60.0


def _profile(interpolation: str, s: np.ndarray) -> np.ndarray:
    # minimum jerk: 10 s^3 - 15 s^4 + 6 s^5; cosine: (1 - cos(pi s)) / 2
    s = np.clip(s, 0.0, 1.0)
    if interpolation == "minimum_jerk":
        return s**3 * (10.0 + s * (-15.0 + 6.0 * s))
    return 0.5 * (1.0 - np.cos(np.pi * s))


def check_interpolation(interpolation: str) -> str:
    """``interpolation`` if it names a profile of :data:`INTERPOLATIONS`; else a ValueError listing them."""
    if interpolation not in INTERPOLATIONS:
        raise ValueError(f"unknown interpolation {interpolation!r}; expected one of {', '.join(INTERPOLATIONS)}")
    return interpolation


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
    peak = INTERPOLATIONS[check_interpolation(interpolation)]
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
        self.interpolation = check_interpolation(interpolation)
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
