"""The robot's 8 limit points (stage 2 -> stage 3) and ``limit_points.yaml``, their one typed reader/writer.

For each hand's marker (red = right, green = left) the observed sample that is leftmost, rightmost, top and
bottom; stage 3 fits the human's limit points onto them (:mod:`bhr_imitation.retarget`).

Design: docs/design.md, "Stage 2: exploration, learned limits, PONNET".
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import yaml

from bhr_learning.stage2.limits import LimitsError, load_yaml

__all__ = [
    "LIMIT_POINTS_VERSION",
    "LIMIT_POINT_NAMES",
    "limit_points",
    "read_limit_points",
    "robot_limit_points",
    "write_limit_points",
]

#: Names of the 8 limit points, in the order of :func:`limit_points` (right hand first, as in PONNET's features).
LIMIT_POINT_NAMES = tuple(
    f"{hand}_{extreme}" for hand in ("right", "left") for extreme in ("leftmost", "rightmost", "top", "bottom")
)

#: Version of the ``limit_points.yaml`` layout (``limit_points.version``).
LIMIT_POINTS_VERSION = 1


def limit_points(right: np.ndarray, left: np.ndarray, *, y_up: bool = True) -> np.ndarray:
    """The 8 extreme samples of the two hands' trajectories, rows in :data:`LIMIT_POINT_NAMES` order.

    "Top" is the highest point in the scene: the largest y when y points up (the human's view), the smallest
    y in image pixels (the robot's camera). Each row keeps all the sample's columns (x, y, size).

    Parameters
    ----------
    right, left : (T, D) arrays
        Samples of each hand, D >= 2 (columns x, y, then e.g. size).
    y_up : bool
        True when y grows upward (the human's view), False for image pixels (y grows downward).

    Returns
    -------
    (8, D) array

    Raises
    ------
    LimitsError
        A hand's samples are empty, not 2-D with x and y, not finite, or the hands have different columns.
    """
    rows = []
    for name, given in (("right", right), ("left", left)):
        samples = np.asarray(given, dtype=np.float64)
        if samples.ndim != 2 or samples.shape[0] == 0 or samples.shape[1] < 2:
            raise LimitsError(f"{name} hand samples must be a non-empty array of shape (N, 2), got {samples.shape}")
        if not np.isfinite(samples).all():
            raise LimitsError(f"{name} hand samples contains non-finite values")
        top = np.argmax(samples[:, 1]) if y_up else np.argmin(samples[:, 1])
        bottom = np.argmin(samples[:, 1]) if y_up else np.argmax(samples[:, 1])
        rows += [samples[np.argmin(samples[:, 0])], samples[np.argmax(samples[:, 0])], samples[top], samples[bottom]]
    if rows[0].shape != rows[4].shape:
        raise LimitsError(f"the hands have different columns: {rows[0].shape[0]} and {rows[4].shape[0]}")
    return np.stack(rows)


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
        (smallest y) and bottom sample, as :func:`limit_points` with ``y_up=False``.
    """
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
            "version": LIMIT_POINTS_VERSION,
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
        The file is missing, not YAML, of another version, or lacks a point or coordinate (named).
    """
    path = Path(path)
    data = load_yaml(path, "the limit points")
    top = data.get("limit_points") if isinstance(data, Mapping) else None
    points = top.get("points") if isinstance(top, Mapping) else None
    if not isinstance(points, Mapping):
        raise LimitsError(f"{path}: expected a mapping limit_points.points")
    version = top.get("version", LIMIT_POINTS_VERSION)  # files written before the field was added are version 1
    if version != LIMIT_POINTS_VERSION:
        raise LimitsError(f"{path}: limit_points.version {version!r} is not supported (this reader reads 1)")
    rows = []
    for name in LIMIT_POINT_NAMES:
        point = points.get(name)
        if not isinstance(point, Mapping) or any(k not in point for k in ("x", "y", "s")):
            raise LimitsError(f"{path}: limit_points.points.{name} needs x, y and s")
        rows.append([float(point[k]) for k in ("x", "y", "s")])
    return np.array(rows)
