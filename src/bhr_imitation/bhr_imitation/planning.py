"""From BVH demonstrations to planned motions: the hands in the actor's view, one retargeting, joint angles per step.

:func:`read_demonstrations` parses the BVH files and takes both hands at the control period;
:func:`prepare_imitation` fits the retargeting once over all demonstrations (8 points of the human's hands onto
the robot's: the limit points or the workspace boxes' corners, ``fit``), maps the sizes (``size_map``) and plans
every motion through the inverse model;
:func:`command_velocities` gives each joint command its speed. See docs/design.md, "Stage 3: imitation".
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.ndimage import maximum_filter1d, minimum_filter1d

from bhr_imitation.bvh import UNIT_SCALES, BvhError, read_bvh
from bhr_imitation.features import ImitationError
from bhr_imitation.hands import DEFAULT_PERIOD_S, HandError, HandTrajectories, hand_trajectories
from bhr_imitation.retarget import (
    RETARGET_FITS,
    SMOOTHING_METHODS,
    HandWorkspace,
    ImitationPlan,
    RetargetError,
    Retargeting,
    box_points,
    fit_affine_2d,
    fit_linear_1d,
    fit_retargeting,
    plan_imitation,
    smooth,
)
from bhr_imitation.stage2_inputs import Stage2Model
from bhr_learning.stage2.limit_points import limit_points

__all__ = [
    "LOCAL_SIZE_NEIGHBOURS",
    "RETARGET_FIT",
    "SIZE_MAPS",
    "SIZE_PERCENTILES",
    "SMOOTHING",
    "SMOOTHING_WINDOW",
    "VIEW_TILT_DEG",
    "Demonstration",
    "Preparation",
    "command_velocities",
    "motion_labels",
    "prepare_imitation",
    "read_demonstrations",
]


SIZE_MAPS = ("local", "range", "limit_points")


#: Percentiles of the robot's observed sizes that the human's size range maps onto (``size_map="range"``).
SIZE_PERCENTILES = (5.0, 95.0)
#: How far the actor's view looks down (degrees; docs/design.md, "Stage 3: imitation").
VIEW_TILT_DEG = 60.0
#: The retargeting's 8 points and the smoothing of the human's trajectories before the map (docs/design.md,
#: "Stage 3: imitation"; the study's: ``limit_points``, and a smoothing it does not name).
RETARGET_FIT = "workspace"
SMOOTHING = "savgol"
SMOOTHING_WINDOW = 5


# -- demonstrations ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Demonstration:
    """One human demonstration: its label (file stem), file, BVH frame count and hands at the control period."""

    label: str
    path: Path
    hands: HandTrajectories
    frames: int


def motion_labels(paths: Sequence[Path]) -> list[str]:
    """Labels by file stem; two files with one stem keep their paths so they stay tellable apart."""
    stems = [Path(p).stem for p in paths]
    return [str(p) if stems.count(Path(p).stem) > 1 else Path(p).stem for p in paths]


def _scale(scale: float | str) -> float | str:
    if isinstance(scale, str):
        if scale in UNIT_SCALES:
            return scale
        try:
            value = float(scale)
        except ValueError:
            raise ImitationError(
                f"scale {scale!r}: expected metres per file unit or one of {', '.join(UNIT_SCALES)}"
            ) from None
    else:
        value = float(scale)
    if not (math.isfinite(value) and value > 0):
        raise ImitationError(f"scale must be a positive number of metres per file unit, got {scale!r}")
    return value


def read_demonstrations(
    paths: Sequence[str | os.PathLike[str]],
    *,
    scale: float | str = 1.0,
    period: float = DEFAULT_PERIOD_S,
    view_tilt_deg: float = VIEW_TILT_DEG,
) -> list[Demonstration]:
    """Parse BVH files and take both hands in the actor's view every ``period`` seconds.

    ``view_tilt_deg``: how far the actor's view looks down (:func:`bhr_imitation.hands.hand_trajectories`;
    docs/design.md, "Stage 3: imitation", says why the default).

    Raises
    ------
    ImitationError
        No files, a missing or malformed file (truncated, NaN values, zero frames, ...) or one without hand
        joints: one message naming the file and what was wrong.
    """
    files = [Path(p) for p in paths]
    if not files:
        raise ImitationError("no BVH files to imitate")
    unit = _scale(scale)
    demos = []
    for path, label in zip(files, motion_labels(files), strict=True):
        try:
            if not path.is_file():
                raise ImitationError(f"{path}: no such BVH file")
            motion = read_bvh(path, scale=unit)
            hands = hand_trajectories(motion, period=period, view_tilt_deg=view_tilt_deg)
        except (BvhError, HandError, OSError, ValueError) as exc:
            text = str(exc)
            raise ImitationError(text if str(path) in text else f"{path}: {text}") from None
        demos.append(Demonstration(label, path, hands, motion.frame_count))
    return demos


@dataclass(frozen=True)
class Preparation:
    """The plans of all motions and the one retargeting they share; see :func:`prepare_imitation`.

    Attributes
    ----------
    demonstrations, plans
        One per motion, in order.
    retargeting
        The fitted map (``residual_px``: RMS of the 8 mapped human points against the robot's).
    human_points, robot_points
        (8, 3) the points the map was fitted on: the limit points over all demonstrations and stage 2's, or the
        workspace boxes' corners (``fit``).
    size_map
        ``"local"``, ``"range"`` or ``"limit_points"``; ``size_fit`` holds the 8 points' linear fit (gain, offset,
        rms) either way.
    joint_clamped
        Joint values clamped to the limits per motion (before refinement).
    fit
        :data:`~bhr_imitation.retarget.RETARGET_FITS`: which 8 points.
    human_limit_points, limit_points_residual_px
        The human's 8 limit points and the study's 8-point fit's residual, whichever ``fit`` was used (to compare).
    smoothing
        ``(method, window)`` the human's trajectories were smoothed with before the map.
    """

    demonstrations: list[Demonstration]
    plans: list[ImitationPlan]
    retargeting: Retargeting
    human_points: np.ndarray
    size_map: str
    size_fit: tuple[float, float, float]
    joint_clamped: list[int] = field(default_factory=list)
    fit: str = RETARGET_FIT
    robot_points: np.ndarray | None = None
    human_limit_points: np.ndarray | None = None
    limit_points_residual_px: float = math.nan
    smoothing: tuple[str, int] = (SMOOTHING, SMOOTHING_WINDOW)

    @property
    def labels(self) -> list[str]:
        return [d.label for d in self.demonstrations]


def _range_size_map(
    demos: Sequence[Demonstration], robot_sizes: np.ndarray, robot_points: np.ndarray
) -> tuple[float, float]:
    human = np.concatenate([np.concatenate([d.hands.right[:, 2], d.hands.left[:, 2]]) for d in demos])
    robot = robot_sizes if robot_sizes.size >= 4 else robot_points[:, 2]
    low, high = np.percentile(robot, SIZE_PERCENTILES)
    if np.ptp(human) <= 1e-9 or high - low <= 1e-9:
        raise ImitationError("the hands' sizes do not vary (human or robot): the size map is not determined")
    gain = (high - low) / np.ptp(human)
    return float(gain), float(low - gain * human.min())


def prepare_imitation(
    demonstrations: Sequence[Demonstration],
    stage2: Stage2Model,
    *,
    size_map: str = "local",
    fit: str = RETARGET_FIT,
    smoothing: str = SMOOTHING,
    window: int = SMOOTHING_WINDOW,
) -> Preparation:
    """Fit the retargeting once over all demonstrations and plan each motion (docs/design.md, "Stage 3: imitation").

    ``fit`` ``"limit_points"`` (the study's) maps the human's 8 limit points onto stage 2's; ``"workspace"`` maps
    the corners of each hand's percentile box over the demonstrations onto those of stage 2's observed samples
    (:func:`~bhr_imitation.retarget.box_points`), or falls back to the limit points when stage 2 left too few
    (``ponnet_validation.csv``; :attr:`Preparation.fit` says which was used). ``smoothing`` and ``window``
    smooth the human's trajectories before the map (:func:`~bhr_imitation.retarget.smooth`).

    Raises
    ------
    ImitationError
        The points cannot define the map (e.g. every demonstration keeps both hands still).
    """
    if size_map not in SIZE_MAPS:
        raise ValueError(f"unknown size map {size_map!r}; expected one of {', '.join(SIZE_MAPS)}")
    if fit not in RETARGET_FITS:
        raise ValueError(f"unknown retargeting fit {fit!r}; expected one of {', '.join(RETARGET_FITS)}")
    if smoothing not in SMOOTHING_METHODS:
        raise ValueError(f"unknown smoothing {smoothing!r}; expected one of {', '.join(SMOOTHING_METHODS)}")
    demos = list(demonstrations)
    right = np.vstack([d.hands.right for d in demos])
    left = np.vstack([d.hands.left for d in demos])
    samples = stage2.workspace_samples
    limits = limit_points(right, left, y_up=True)
    if fit == "workspace" and samples is None:
        fit = "limit_points"  # no observed samples to bound the robot's boxes: the study's fit (dtw.json says so)
    try:
        if fit == "workspace":
            human_points, robot_points = box_points(right, left, y_up=True), box_points(*samples, y_up=False)
        else:
            human_points, robot_points = limits, stage2.robot_points
        retargeting = fit_retargeting(human_points, robot_points, workspace_samples=samples)
        size_fit = fit_linear_1d(human_points[:, 2], robot_points[:, 2])
        _, limit_residual = fit_affine_2d(limits[:, :2], stage2.robot_points[:, :2])
    except RetargetError as exc:
        raise ImitationError(f"cannot fit the retargeting from the human's {fit.replace('_', ' ')}: {exc}") from None
    if size_map == "local" and samples is None:
        size_map = "range"  # no observed samples to condition on: the global range map
    if size_map in ("range", "local"):
        robot_sizes = np.concatenate(samples)[:, 2] if samples is not None else np.zeros(0)
        gain, offset = _range_size_map(demos, robot_sizes, stage2.robot_points)
        retargeting = dataclasses.replace(retargeting, size_gain=gain, size_offset=offset)
        if samples is None:
            # The limit points' boxes bound the size to their own (narrow) range: take the mapped range.
            retargeting = dataclasses.replace(
                retargeting,
                right_workspace=_with_size_range(retargeting.right_workspace, gain, offset, demos),
                left_workspace=_with_size_range(retargeting.left_workspace, gain, offset, demos),
            )
    plans, clamped = [], []
    for demo in demos:
        if size_map == "local":
            plans.append(_plan_local_sizes(demo, demos, retargeting, stage2, samples, smoothing, window))
        else:
            plans.append(plan_imitation(demo.hands, retargeting, stage2.inverse, smoothing=smoothing, window=window))
        clamped.append(getattr(stage2.inverse, "last_clamped", 0))
    return Preparation(
        demos,
        plans,
        retargeting,
        human_points,
        size_map,
        size_fit,
        clamped,
        fit=fit,
        robot_points=np.asarray(robot_points, dtype=np.float64),
        human_limit_points=limits,
        limit_points_residual_px=float(limit_residual),
        smoothing=(smoothing, window),
    )


#: Observed samples around a target's (x, y) whose sizes bound the size asked for there (``size_map="local"``).
LOCAL_SIZE_NEIGHBOURS = 8


def _plan_local_sizes(
    demo: Demonstration,
    demos: Sequence[Demonstration],
    retargeting: Retargeting,
    stage2: Stage2Model,
    samples: tuple[np.ndarray, np.ndarray],
    smoothing: str,
    window: int,
) -> ImitationPlan:
    """Plan one motion with each size target inside the sizes the robot showed near that target's (x, y).

    A hand's apparent size and its image position are not independent for an arm: at a given (x, y) only a band
    of depths is reachable. The size asked for is the human's size, as a fraction of that hand's range over all
    demonstrations, placed in the band of sizes the robot's hand showed at its :data:`LOCAL_SIZE_NEIGHBOURS`
    nearest observed positions (stage 2's held-out frames), so a push still shrinks and grows, but never asks
    for a depth the arm cannot take where it is asked to be (after smoothing, each size stays within the bands
    of the steps its window covers).
    """
    result = retargeting.apply(demo.hands.features(), smoothing=smoothing, window=window)
    targets = result.targets.copy()
    human = smooth(demo.hands.features(), smoothing, window)
    for c, (cloud, column) in enumerate(zip(samples, (2, 5), strict=True)):
        everything = np.concatenate([d.hands.features()[:, column] for d in demos])
        low, span = everything.min(), max(np.ptp(everything), 1e-9)
        fraction = np.clip((human[:, column] - low) / span, 0.0, 1.0)
        distance = np.linalg.norm(targets[:, None, 3 * c : 3 * c + 2] - cloud[None, :, :2], axis=2)
        nearest = np.argsort(distance, axis=1)[:, : min(LOCAL_SIZE_NEIGHBOURS, len(cloud))]
        sizes = cloud[nearest, 2]
        lo, hi = sizes.min(axis=1), sizes.max(axis=1)
        smoothed = smooth((lo + fraction * (hi - lo))[:, None], smoothing, window)[:, 0]
        # A polynomial smoothing can overshoot: keep each size within the bands of the steps it was smoothed over.
        span = min(window, len(lo))
        low, high = minimum_filter1d(lo, span, mode="nearest"), maximum_filter1d(hi, span, mode="nearest")
        targets[:, column] = np.clip(smoothed, low, high)
    names = tuple(stage2.inverse.joint_names)
    angles = np.asarray(stage2.inverse.joint_angles(targets), dtype=np.float64)
    if not np.isfinite(angles).all():
        raise ImitationError(f"{demo.label}: the inverse model returned non-finite joint angles")
    return ImitationPlan(demo.hands.times.copy(), targets, angles, names, result.clamped_counts)


def _with_size_range(workspace: HandWorkspace, gain: float, offset: float, demos: Sequence[Demonstration]):
    sizes = np.concatenate([np.concatenate([d.hands.right[:, 2], d.hands.left[:, 2]]) for d in demos])
    lower, upper = workspace.lower.copy(), workspace.upper.copy()
    mapped = gain * np.array([sizes.min(), sizes.max()]) + offset
    lower[2], upper[2] = mapped.min(), mapped.max()
    return dataclasses.replace(workspace, lower=lower, upper=upper)


# -- commands ------------------------------------------------------------------------------------------------
def command_velocities(
    target: np.ndarray, measured: np.ndarray, period: float, *, floor: float = 0.1, ceiling: float = 6.0
) -> np.ndarray:
    """Joint speeds (rad/s) that bring each joint from where it is to its target in one control period.

    An AX-12A takes a goal position and a moving speed; 0 means its maximum speed, so the result is at least
    ``floor`` (a joint already there creeps, it does not jump). Joints whose measured position is unknown
    (NaN) get ``ceiling``.
    """
    if not period > 0:
        raise ValueError(f"period must be > 0, got {period}")
    distance = np.abs(np.asarray(target, dtype=np.float64) - np.asarray(measured, dtype=np.float64))
    speed = np.where(np.isfinite(distance), distance / period, ceiling)
    return np.clip(speed, floor, ceiling)
