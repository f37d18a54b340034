"""Retargeting: the human's hand trajectories mapped into the robot's camera view (stage 3).

An affine map between 8 corresponding points of the human's hands (from all demonstrations together) and the
robot's, fitted one of two ways (:data:`RETARGET_FITS`):

- ``limit_points``, the study's: each hand's leftmost, rightmost, top and bottom sample (stage 2's definition,
  :func:`bhr_learning.stage2.limit_points.limit_points`, in the order of :data:`LIMIT_POINT_NAMES`);
- ``workspace``: the corners of each hand's percentile box (:func:`box_points`, :data:`WORKSPACE_PERCENTILES`),
  the human's over the demonstrations, the robot's over stage 2's observed samples. Extreme single samples
  cluster where the hands are raised or hang, so the 8 limit points describe only a few places of a workspace;
  a box's corners bound where most samples of each hand lie;

then

- position: :func:`fit_affine_2d` over the 8 (x, y) pairs, with its RMS residual in robot pixels;
- size: :func:`fit_linear_1d`, ``s_robot = gain * s_human + offset``;
- workspace (:class:`HandWorkspace`): targets clamped per hand to the box or convex hull of the robot's
  points and to its size range, clamped samples counted;
- :func:`smooth` (moving average or Savitzky-Golay) on the human trajectory before mapping.

:func:`plan_imitation` chains these with a pluggable inverse model (PONNET's inverse in the imitator):
targets per control period in, joint angles out. See docs/design.md, "Imitation building blocks".
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from bhr_imitation.hands import HandTrajectories
from bhr_learning.stage2.limit_points import LIMIT_POINT_NAMES

WORKSPACE_KINDS = ("box", "hull")
SMOOTHING_METHODS = ("none", "moving_average", "savgol")
#: The point sets the retargeting can be fitted on (the study's first).
RETARGET_FITS = ("limit_points", "workspace")
#: The percentiles of each hand's x, y and size that bound its box in the ``workspace`` fit.
WORKSPACE_PERCENTILES = (5.0, 95.0)
#: Names of :func:`box_points`' 8 rows (right hand first, as in PONNET's features).
BOX_POINT_NAMES = tuple(
    f"{hand}_{corner}"
    for hand in ("right", "left")
    for corner in ("top_left", "top_right", "bottom_left", "bottom_right")
)


class RetargetError(ValueError):
    """The points given cannot define the map (degenerate, too few, mismatched shapes)."""


def _array(values: np.ndarray, name: str, columns: int | None = None) -> np.ndarray:
    out = np.asarray(values, dtype=np.float64)
    if out.ndim != 2 or (columns is not None and out.shape[1] < columns) or out.shape[0] == 0:
        want = f"(N, {columns})" if columns else "(N, D)"
        raise RetargetError(f"{name} must be a non-empty array of shape {want}, got {out.shape}")
    if not np.isfinite(out).all():
        raise RetargetError(f"{name} contains non-finite values")
    return out


def fit_affine_2d(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares 2-D affine map (6 parameters) taking ``source`` points onto ``target`` points.

    Returns
    -------
    affine : ndarray, shape (2, 3)
        ``target ~= affine[:, :2] @ source + affine[:, 2]``.
    rms : float
        Root mean square distance between the mapped source points and the targets (target units).

    Raises
    ------
    RetargetError
        Fewer than 3 points, or source points on one line (or all equal): the map is not determined.
    """
    src = _array(source, "source points", 2)[:, :2]
    dst = _array(target, "target points", 2)[:, :2]
    if src.shape[0] != dst.shape[0]:
        raise RetargetError(f"source has {src.shape[0]} points but target has {dst.shape[0]}")
    if src.shape[0] < 3:
        raise RetargetError(f"an affine map needs at least 3 point pairs, got {src.shape[0]}")
    spread = np.linalg.svd(src - src.mean(axis=0), compute_uv=False)
    if spread[-1] <= 1e-9 * max(spread[0], 1e-300):
        raise RetargetError(
            "the source points are degenerate (all on one line or all equal): "
            "a 2-D affine map needs points spanning both directions"
        )
    design = np.column_stack([src, np.ones(len(src))])
    solution, *_ = np.linalg.lstsq(design, dst, rcond=None)
    affine = solution.T
    rms = float(np.sqrt(np.mean(np.sum((design @ solution - dst) ** 2, axis=1))))
    return affine, rms


def apply_affine_2d(affine: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Map (N, 2) points with a (2, 3) affine."""
    affine = np.asarray(affine, dtype=np.float64)
    if affine.shape != (2, 3):
        raise ValueError(f"affine must have shape (2, 3), got {affine.shape}")
    points = np.asarray(points, dtype=np.float64)
    return points[:, :2] @ affine[:, :2].T + affine[:, 2]


def fit_linear_1d(source: np.ndarray, target: np.ndarray) -> tuple[float, float, float]:
    """Least-squares ``target ~= gain * source + offset``; returns (gain, offset, rms residual).

    Raises
    ------
    RetargetError
        Fewer than 2 values, or all source values equal.
    """
    src = np.asarray(source, dtype=np.float64).ravel()
    dst = np.asarray(target, dtype=np.float64).ravel()
    if src.shape != dst.shape:
        raise RetargetError(f"source has {src.size} values but target has {dst.size}")
    if src.size < 2 or not (np.isfinite(src).all() and np.isfinite(dst).all()):
        raise RetargetError("a 1-D linear map needs at least 2 finite value pairs")
    if np.ptp(src) <= 1e-12 * max(np.abs(src).max(), 1e-300):
        raise RetargetError("the source values are all equal: a 1-D linear map is not determined")
    gain, offset = np.polyfit(src, dst, 1)
    rms = float(np.sqrt(np.mean((gain * src + offset - dst) ** 2)))
    return float(gain), float(offset), rms


def convex_hull(points: np.ndarray) -> np.ndarray:
    """Vertices of the 2-D convex hull, counter-clockwise, shape (V, 2) (Andrew's monotone chain)."""
    pts = np.unique(_array(points, "hull points", 2)[:, :2], axis=0)  # sorted by x, then y
    if len(pts) < 3:
        raise RetargetError(f"a convex hull needs 3 distinct points, got {len(pts)}")

    def cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
        return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))

    def chain(sequence: np.ndarray) -> list[np.ndarray]:
        out: list[np.ndarray] = []
        for p in sequence:
            while len(out) >= 2 and cross(out[-2], out[-1], p) <= 0:
                out.pop()
            out.append(p)
        return out

    lower, upper = chain(pts), chain(pts[::-1])
    hull = np.array(lower[:-1] + upper[:-1])
    if len(hull) < 3:
        raise RetargetError("the hull points are all on one line: the workspace has no area")
    return hull


@dataclass(frozen=True)
class HandWorkspace:
    """Where one of the robot's hands can be: an (x, y) region and a size range.

    Attributes
    ----------
    kind
        ``"box"`` (axis-aligned bounds) or ``"hull"`` (convex polygon :attr:`hull`).
    lower, upper
        Bounds of x, y, size, shape (3,).
    hull
        Counter-clockwise vertices (V, 2) for ``kind == "hull"``, else None.
    """

    kind: str
    lower: np.ndarray
    upper: np.ndarray
    hull: np.ndarray | None = None

    @classmethod
    def from_points(cls, points: np.ndarray, kind: str = "box", margin: float = 0.0) -> HandWorkspace:
        """The workspace of a cloud of (x, y, size) samples, grown by ``margin`` (x, y units) on every side."""
        if kind not in WORKSPACE_KINDS:
            raise ValueError(f"unknown workspace kind {kind!r}; expected one of {', '.join(WORKSPACE_KINDS)}")
        pts = _array(points, "workspace points", 3)[:, :3]
        lower, upper = pts.min(axis=0), pts.max(axis=0)
        lower[:2] -= margin
        upper[:2] += margin
        hull = None
        if kind == "hull":
            hull = convex_hull(pts[:, :2])
            if margin:
                centre = hull.mean(axis=0)
                radius = np.linalg.norm(hull - centre, axis=1, keepdims=True)
                hull = centre + (hull - centre) * (1 + margin / np.maximum(radius, 1e-12))
        return cls(kind, lower, upper, hull)

    def clamp(self, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Samples (T, 3) moved into the workspace; returns (clamped, mask of the samples that moved)."""
        samples = _array(samples, "samples", 3)
        out = samples.copy()
        out[:, 2] = np.clip(out[:, 2], self.lower[2], self.upper[2])
        if self.kind == "box":
            out[:, :2] = np.clip(out[:, :2], self.lower[:2], self.upper[:2])
        else:
            out[:, :2] = _clamp_to_polygon(out[:, :2], self.hull)
        # Points on the boundary come out of the affine map a rounding error outside: not a real clamp.
        tolerance = 1e-9 * max(1.0, float(np.max(self.upper - self.lower)))
        return out, np.any(np.abs(out - samples) > tolerance, axis=1)


def _clamp_to_polygon(points: np.ndarray, hull: np.ndarray) -> np.ndarray:
    """Points outside a convex CCW polygon moved to the nearest point of its boundary."""
    start, end = hull, np.roll(hull, -1, axis=0)
    edge = end - start  # (V, 2)
    rel = points[:, None, :] - start[None]  # (T, V, 2)
    inside = np.all(edge[None, :, 0] * rel[..., 1] - edge[None, :, 1] * rel[..., 0] >= 0, axis=1)
    t = np.clip(np.einsum("tvi,vi->tv", rel, edge) / np.einsum("vi,vi->v", edge, edge), 0.0, 1.0)
    nearest = start[None] + t[..., None] * edge[None]  # (T, V, 2)
    best = np.argmin(np.sum((nearest - points[:, None]) ** 2, axis=2), axis=1)
    projected = nearest[np.arange(len(points)), best]
    return np.where(inside[:, None], points, projected)


def box_points(
    right: np.ndarray, left: np.ndarray, *, y_up: bool, percentiles: tuple[float, float] = WORKSPACE_PERCENTILES
) -> np.ndarray:
    """(8, 3) the corners of each hand's percentile box, rows in :data:`BOX_POINT_NAMES` order.

    Per hand the low and high ``percentiles`` of x and of y give the box; "top" is the highest in the scene (the
    larger y when ``y_up``, the human's view; the smaller in image pixels). The size column holds the hand's low
    size percentile at its two top corners and its high one at the bottom corners, so the linear size fit over
    the rows is a fit of the hands' size percentiles (which corner holds which does not change it).

    Raises
    ------
    RetargetError
        A hand has no samples, not 3 columns (x, y, size), or non-finite values.
    """
    low, high = percentiles
    if not 0.0 <= low < high <= 100.0:
        raise ValueError(f"percentiles must satisfy 0 <= low < high <= 100, got {percentiles}")
    rows = []
    for name, given in (("right", right), ("left", left)):
        samples = _array(given, f"{name} hand samples", 3)
        (x0, x1), (y0, y1), (s0, s1) = (np.percentile(samples[:, k], percentiles) for k in range(3))
        top, bottom = (y1, y0) if y_up else (y0, y1)
        rows += [[x0, top, s0], [x1, top, s0], [x0, bottom, s1], [x1, bottom, s1]]
    return np.array(rows, dtype=np.float64)


def smooth(samples: np.ndarray, method: str = "moving_average", window: int = 5, polyorder: int = 2) -> np.ndarray:
    """Smooth each column of a (T, D) trajectory.

    ``"moving_average"``: centred mean over ``window`` samples, edges padded with the end values (so a
    constant stays constant). ``"savgol"``: Savitzky-Golay of ``polyorder`` (scipy). ``"none"``: a copy.
    A window longer than the trajectory is shortened to the longest odd length that fits.
    """
    if method not in SMOOTHING_METHODS:
        raise ValueError(f"unknown smoothing {method!r}; expected one of {', '.join(SMOOTHING_METHODS)}")
    data = np.asarray(samples, dtype=np.float64)
    if data.ndim != 2:
        raise ValueError(f"samples must be (T, D), got {data.shape}")
    if window < 1 or window % 2 == 0:
        raise ValueError(f"window must be a positive odd number of samples, got {window}")
    window = min(window, data.shape[0] if data.shape[0] % 2 else data.shape[0] - 1)
    if method == "none" or window <= 1:
        return data.copy()
    if method == "savgol":
        from scipy.signal import savgol_filter

        if polyorder >= window:
            return data.copy()
        return savgol_filter(data, window, polyorder, axis=0, mode="interp")
    half = window // 2
    padded = np.pad(data, ((half, half), (0, 0)), mode="edge")
    cumulative = np.cumsum(np.vstack([np.zeros((1, data.shape[1])), padded]), axis=0)
    return (cumulative[window:] - cumulative[:-window]) / window


@dataclass(frozen=True)
class RetargetResult:
    """Targets in the robot's view and what clamping did to them.

    Attributes
    ----------
    targets
        (T, 6) PONNET features ``[x_r, y_r, s_r, x_l, y_l, s_l]`` in robot pixels / robot size units.
    clamped_right, clamped_left
        Boolean masks (T,) of the samples clamped into each hand's workspace.
    """

    targets: np.ndarray
    clamped_right: np.ndarray
    clamped_left: np.ndarray

    @property
    def clamped_counts(self) -> dict[str, int]:
        return {"right": int(self.clamped_right.sum()), "left": int(self.clamped_left.sum())}


@dataclass(frozen=True)
class Retargeting:
    """The fitted human-to-robot map; see :func:`fit_retargeting`.

    Attributes
    ----------
    affine
        (2, 3) map of (x, y) from the human's view to robot pixels.
    size_gain, size_offset
        ``s_robot = size_gain * s_human + size_offset``.
    residual_px
        RMS distance (robot pixels) between the mapped human limit points and the robot's.
    size_residual
        RMS residual of the size map (robot size units).
    right_workspace, left_workspace
        Where each robot hand can go.
    """

    affine: np.ndarray
    size_gain: float
    size_offset: float
    residual_px: float
    size_residual: float
    right_workspace: HandWorkspace
    left_workspace: HandWorkspace

    def map_hand(self, samples: np.ndarray) -> np.ndarray:
        """(T, 3) human x, y, size -> robot x, y, size (not clamped)."""
        samples = _array(samples, "hand samples", 3)
        size = self.size_gain * samples[:, 2] + self.size_offset
        return np.column_stack([apply_affine_2d(self.affine, samples[:, :2]), size])

    def apply(
        self, features: np.ndarray, *, smoothing: str = "moving_average", window: int = 5, polyorder: int = 2
    ) -> RetargetResult:
        """Smooth (human units), map, and clamp a (T, 6) feature trajectory; see :class:`RetargetResult`."""
        features = _array(features, "features", 6)
        if features.shape[1] != 6:
            raise RetargetError(f"features must be (T, 6) [x_r, y_r, s_r, x_l, y_l, s_l], got {features.shape}")
        smoothed = smooth(features, smoothing, window, polyorder)
        right, clamped_right = self.right_workspace.clamp(self.map_hand(smoothed[:, :3]))
        left, clamped_left = self.left_workspace.clamp(self.map_hand(smoothed[:, 3:]))
        return RetargetResult(np.hstack([right, left]), clamped_right, clamped_left)


def fit_retargeting(
    human_points: np.ndarray,
    robot_points: np.ndarray,
    *,
    workspace: str = "box",
    workspace_samples: tuple[np.ndarray, np.ndarray] | None = None,
    margin: float = 0.0,
) -> Retargeting:
    """Fit the human-to-robot map from two sets of 8 corresponding points.

    Parameters
    ----------
    human_points, robot_points
        (8, 3) rows x, y, size: the limit points in :data:`LIMIT_POINT_NAMES` order (see
        :func:`bhr_learning.stage2.limit_points.limit_points`) or the boxes' corners (:func:`box_points`).
    workspace
        ``"box"`` or ``"hull"``.
    workspace_samples
        Optional (right, left) clouds of robot samples (T, 3) defining the workspaces; by default each
        hand's 4 robot points do.
    margin
        Grows each workspace by this many pixels.
    """
    human = _array(human_points, "human limit points", 3)
    robot = _array(robot_points, "robot limit points", 3)
    count = len(LIMIT_POINT_NAMES)
    if human.shape[0] != count or robot.shape[0] != count:
        raise RetargetError(f"expected {count} points on each side, got {human.shape[0]} and {robot.shape[0]}")
    affine, residual = fit_affine_2d(human[:, :2], robot[:, :2])
    gain, offset, size_residual = fit_linear_1d(human[:, 2], robot[:, 2])
    clouds = workspace_samples if workspace_samples is not None else (robot[:4], robot[4:])
    return Retargeting(
        affine=affine,
        size_gain=gain,
        size_offset=offset,
        residual_px=residual,
        size_residual=size_residual,
        right_workspace=HandWorkspace.from_points(clouds[0], workspace, margin),
        left_workspace=HandWorkspace.from_points(clouds[1], workspace, margin),
    )


class InverseModel(Protocol):
    """Marker features -> joint angles (PONNET's inverse direction, or any stand-in for tests)."""

    @property
    def joint_names(self) -> Sequence[str]: ...

    def joint_angles(self, targets: np.ndarray) -> np.ndarray:
        """(N, 6) features ``[x_r, y_r, s_r, x_l, y_l, s_l]`` -> (N, len(joint_names)) angles in rad."""
        ...


@dataclass(frozen=True)
class ImitationPlan:
    """What the robot will do, one row per control period.

    Attributes
    ----------
    times
        (T,) seconds from the start.
    targets
        (T, 6) retargeted features the robot should see.
    joint_angles
        (T, J) joint commands in rad, columns in :attr:`joint_names` order.
    joint_names
        Names of the commanded joints.
    clamped
        Clamped sample counts per hand.
    """

    times: np.ndarray
    targets: np.ndarray
    joint_angles: np.ndarray
    joint_names: tuple[str, ...]
    clamped: dict[str, int]

    def command(self, step: int) -> dict[str, float]:
        """The joint command of control period ``step`` as {joint name: angle}."""
        return dict(zip(self.joint_names, (float(a) for a in self.joint_angles[step]), strict=True))


def plan_imitation(
    hands: HandTrajectories,
    retargeting: Retargeting,
    model: InverseModel,
    *,
    smoothing: str = "moving_average",
    window: int = 5,
    polyorder: int = 2,
) -> ImitationPlan:
    """Human hand trajectories -> robot targets -> joint angles, per control period."""
    result = retargeting.apply(hands.features(), smoothing=smoothing, window=window, polyorder=polyorder)
    names = tuple(model.joint_names)
    angles = np.asarray(model.joint_angles(result.targets), dtype=np.float64)
    if angles.shape != (len(result.targets), len(names)):
        raise ValueError(
            f"the inverse model returned shape {angles.shape}; expected ({len(result.targets)}, {len(names)}) "
            f"for joints {', '.join(names)}"
        )
    if not np.isfinite(angles).all():
        raise ValueError("the inverse model returned non-finite joint angles")
    return ImitationPlan(hands.times.copy(), result.targets, angles, names, result.clamped_counts)
