"""What the robot did: the marker observations, sampled at the control steps into executed trajectories.

:class:`MarkerLog` keeps every marker observation (stamp, colour, value or lost); :func:`executed_trajectory`
samples it per step (the nearest frame within a tolerance; lost steps counted and interpolated, never dropped).
See docs/design.md, "Stage 3: imitation".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from bhr_imitation.features import COLOURS, ImitationError

__all__ = ["ExecutedTrajectory", "MarkerLog", "executed_trajectory"]


# -- the executed trajectory ---------------------------------------------------------------------------------
class MarkerLog:
    """Timestamped marker observations per colour, as the marker tracker publishes them.

    :meth:`add` takes one observation: the frame's stamp (s), the colour, and ``[x, y, size]`` or None when
    the tracker reported the marker lost (ImageMarker REMOVE).
    """

    def __init__(self, colours: Sequence[str] = COLOURS) -> None:
        self.colours = tuple(colours)
        self._times: dict[str, list[float]] = {c: [] for c in self.colours}
        self._values: dict[str, list[tuple[float, float, float]]] = {c: [] for c in self.colours}

    def add(self, stamp: float, colour: str, value: Sequence[float] | None) -> None:
        if colour not in self._times:
            return  # a colour stage 3 does not use
        self._times[colour].append(float(stamp))
        self._values[colour].append((math.nan,) * 3 if value is None else tuple(float(v) for v in value[:3]))

    def latest(self) -> float:
        """The latest stamp of any colour (-inf when empty)."""
        return max((max(t) for t in self._times.values() if t), default=-math.inf)

    def count(self, colour: str) -> int:
        return len(self._times[colour])

    def track(self, colour: str) -> tuple[np.ndarray, np.ndarray]:
        """(times (N,), values (N, 3) with NaN rows where lost), sorted by time."""
        times = np.array(self._times[colour], dtype=np.float64)
        values = np.array(self._values[colour], dtype=np.float64).reshape(-1, 3)
        order = np.argsort(times, kind="stable")
        return times[order], values[order]


@dataclass(frozen=True)
class ExecutedTrajectory:
    """The robot's marker trajectory at the control steps of one motion.

    Attributes
    ----------
    times
        (T,) the sample times (s).
    features
        (T, 6) in :data:`FEATURES` order; lost steps interpolated.
    lost
        (T, 2) True where the red / green marker was lost (or no frame lay within the tolerance).
    """

    times: np.ndarray
    features: np.ndarray
    lost: np.ndarray

    @property
    def lost_counts(self) -> dict[str, int]:
        return {colour: int(self.lost[:, k].sum()) for k, colour in enumerate(COLOURS)}


def executed_trajectory(
    log: MarkerLog, times: np.ndarray, *, tolerance_s: float, label: str = "the motion"
) -> ExecutedTrajectory:
    """Sample each marker at ``times``: the nearest frame within ``tolerance_s``; lost steps interpolated.

    A step is lost for a colour when no frame of it lies within ``tolerance_s`` or the nearest one reported
    it lost. Lost steps are filled by linear interpolation over the step index between the nearest seen
    steps (held at the ends) and flagged in :attr:`ExecutedTrajectory.lost`. A marker hidden for the whole
    motion is held where it was last seen before it (else first seen after it), every step flagged lost.

    Raises
    ------
    ImitationError
        A marker was never seen at all (no camera, or the hand never in view).
    """
    times = np.asarray(times, dtype=np.float64)
    if not tolerance_s > 0:
        raise ValueError(f"tolerance_s must be > 0, got {tolerance_s}")
    columns, lost = [], []
    for colour in COLOURS:
        stamps, values = log.track(colour)
        sampled = np.full((len(times), 3), np.nan)
        if len(stamps):
            after = np.searchsorted(stamps, times)
            left = np.clip(after - 1, 0, len(stamps) - 1)
            right = np.clip(after, 0, len(stamps) - 1)
            # Ties go to the earlier frame.
            nearest = np.where(np.abs(stamps[right] - times) < np.abs(stamps[left] - times), right, left)
            near = np.abs(stamps[nearest] - times) <= tolerance_s
            sampled[near] = values[nearest[near]]
        missing = ~np.isfinite(sampled).all(axis=1)
        seen = np.isfinite(values).all(axis=1) if len(stamps) else np.zeros(0, dtype=bool)
        if missing.all() and seen.any():
            # Hidden for the whole motion (the arm itself occludes the hand when the forearm points away from
            # the camera): every step is counted lost and the hand held where the camera last saw it (or,
            # if only later, first saw it again).
            earlier = np.flatnonzero(seen & (stamps <= times[0]))
            index = earlier[-1] if len(earlier) else np.flatnonzero(seen)[0]
            sampled[:] = values[index]
        elif missing.all():
            raise ImitationError(
                f"the {colour} marker was never seen during {label} ({log.count(colour)} observations in all, "
                f"none within {tolerance_s} s of its {len(times)} steps): is the camera running and the hand in view?"
            )
        steps = np.arange(len(times))
        if not missing.all():
            for k in range(3):
                sampled[missing, k] = np.interp(steps[missing], steps[~missing], sampled[~missing, k])
        columns.append(sampled)
        lost.append(missing)
    return ExecutedTrajectory(times.copy(), np.hstack(columns), np.column_stack(lost))
