"""The study's Table 3 and its files: the DTW matrices of robot against human motions, their checks, dtw.json, figures.

Two tables, both with the robot's observed hand trajectories as rows:

- the **study's Table 3** (:func:`human_table`): columns the human demonstrations mapped into the robot's view by
  the retargeting fit alone (:func:`human_in_robot_view`: the 8-point affine for x, y and the 8 points' linear
  fit for the size; not smoothed, not clamped, no size bands), with each axis's share of the cost
  (:func:`axis_shares`);
- the **tracking table** (:func:`score_imitation` of the robot against its own retargeted targets, which were
  smoothed, clamped to its workspace and sized from what it saw): how well the robot followed its commands.

:func:`score_imitation` builds a matrix with :func:`bhr_imitation.dtw.dtw_matrix`; :func:`table3_checks` and
:func:`table3_margins` say whether each motion is nearest its own column; :func:`write_results` writes ``dtw.csv``
(the tracking table), the trajectory CSVs, Figures 35-37 and ``dtw.json`` (both tables), whose one reader and
writer is :class:`Table3File`.
See docs/design.md, "Stage 3: imitation".
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bhr_imitation.dtw import NORMALISATIONS, SCOPES, dtw, dtw_matrix, normalise
from bhr_imitation.execution import ExecutedTrajectory
from bhr_imitation.features import COLOURS, FEATURES
from bhr_imitation.planning import Demonstration, Preparation
from bhr_imitation.retarget import BOX_POINT_NAMES, ImitationPlan
from bhr_learning.stage2.limit_points import LIMIT_POINT_NAMES

__all__ = [
    "FIGURES",
    "HUMAN_COLUMNS",
    "STUDY_TABLE3",
    "TABLE3_VERSION",
    "ImitationScores",
    "Table3File",
    "Table3FileError",
    "axis_shares",
    "figure_groups",
    "human_columns",
    "human_in_robot_view",
    "human_table",
    "plot_figures",
    "score_imitation",
    "table3_checks",
    "table3_margins",
    "write_results",
]


#: The study's Figures 35-37 (push, pull, lift) for the four standard motions.
FIGURES = {"figure35": ("push",), "figure36": ("pull",), "figure37": ("lift-left", "lift-right")}
#: The study's Table 3: DTW of the robot's motions (rows) against the human's (columns).
STUDY_TABLE3: dict[str, Any] = {
    "labels": ["push", "pull", "lift-left", "lift-right"],
    "diagonal": {"push": 1.22, "pull": 1.60, "lift-left": 1.62, "lift-right": 2.69},
    "off_diagonal_range": [3.28, 9.12],
}


# -- scores ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ImitationScores:
    """The Table-3 matrix and what the figures need.

    Attributes
    ----------
    labels
        Motion labels (rows = robot, columns = human, same order).
    matrix
        (M, M) DTW distances with the chosen ``normalisation`` and ``scope``; ``matrix_other`` the other
        scope's (for the report).
    robot_normalised, human_normalised
        The normalised series (as the matrix compared them).
    paths
        Warping path of each robot motion against its own demonstration (the diagonal).
    """

    labels: list[str]
    matrix: np.ndarray
    scope: str
    matrix_other: np.ndarray
    robot_normalised: list[np.ndarray]
    human_normalised: list[np.ndarray]
    paths: list[np.ndarray]
    normalisation: str = "common"


def score_imitation(
    robot: Sequence[np.ndarray],
    human: Sequence[np.ndarray],
    labels: Sequence[str],
    *,
    scope: str = "pooled",
    normalisation: str = "common",
) -> ImitationScores:
    """DTW of every robot trajectory (rows) against every human one (columns), normalised per ``scope``.

    ``normalisation`` is :func:`bhr_imitation.dtw.normalise`'s method: ``"common"`` (default; one scale for
    every axis, the features all being image pixels; docs/design.md, "Stage 3: imitation") or ``"zscore"`` (per axis).
    """
    if normalisation not in NORMALISATIONS:
        raise ValueError(f"unknown normalisation {normalisation!r}; expected one of {', '.join(NORMALISATIONS)}")
    if scope not in SCOPES:
        raise ValueError(f"unknown normalisation scope {scope!r}; expected one of {', '.join(SCOPES)}")
    if not (len(robot) == len(human) == len(labels)) or not labels:
        raise ValueError(
            f"need one robot and one human series per label, got {len(robot)}, {len(human)}, {len(labels)}"
        )
    matrix = dtw_matrix(list(robot), list(human), normalisation=normalisation, scope=scope)
    other = "pooled" if scope == "series" else "series"
    matrix_other = dtw_matrix(list(robot), list(human), normalisation=normalisation, scope=other)
    normalised = normalise(list(robot) + list(human), normalisation, scope)
    robot_n, human_n = normalised[: len(robot)], normalised[len(robot) :]
    paths = [dtw(r, h).path for r, h in zip(robot_n, human_n, strict=True)]
    return ImitationScores(list(labels), matrix, scope, matrix_other, robot_n, human_n, paths, normalisation)


#: What the columns of the study's Table 3 (:func:`human_table`) are, per retargeting fit.
HUMAN_COLUMNS = {
    "limit_points": "human demonstrations mapped into the robot's view by the retargeting fit (x, y: the affine fit "
    "of the 8 limit points; size: their linear fit), not smoothed, not clamped",
    "workspace": "human demonstrations mapped into the robot's view by the retargeting fit (x, y: the affine fit "
    "of the corners of each hand's 5-95 % box; size: the linear fit of each hand's 5th and 95th size percentiles), "
    "not smoothed, not clamped",
}


def human_columns(fit: str) -> str:
    """:data:`HUMAN_COLUMNS` of a retargeting fit (its name for one this table does not describe)."""
    return HUMAN_COLUMNS.get(fit, f"human demonstrations mapped into the robot's view by the {fit} fit")


def human_in_robot_view(preparation: Preparation) -> list[np.ndarray]:
    """Each demonstration's (T, 6) hand features mapped into the robot's view by the retargeting fit alone.

    x, y by the affine fit of the 8 points (``preparation.retargeting.affine``: the limit points or the workspace
    boxes' corners), the size by their linear fit (``preparation.size_fit``); nothing else: no smoothing, no
    workspace clamping, no size map from what the robot saw. These are the columns of the study's Table 3.
    """
    gain, offset, _ = preparation.size_fit
    fit = dataclasses.replace(preparation.retargeting, size_gain=gain, size_offset=offset)
    features = [demo.hands.features() for demo in preparation.demonstrations]
    return [np.hstack([fit.map_hand(f[:, :3]), fit.map_hand(f[:, 3:])]) for f in features]


def axis_shares(robot: np.ndarray, human: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Each axis's share of the squared local distances summed along a warping path (the shares sum to 1).

    The Euclidean local cost of a path step is the root of the sum over axes of the squared differences, so
    this says how much of what the DTW compared each axis carried. All NaN when the path costs nothing.
    """
    path = np.asarray(path, dtype=np.int64)
    squared = ((np.asarray(robot)[path[:, 0]] - np.asarray(human)[path[:, 1]]) ** 2).sum(axis=0)
    total = squared.sum()
    return squared / total if total > 0 else np.full(squared.shape, np.nan)


def human_table(
    preparation: Preparation,
    executed: Sequence[ExecutedTrajectory],
    *,
    scope: str = "pooled",
    normalisation: str = "common",
    columns: Sequence[np.ndarray] | None = None,
) -> dict[str, Any]:
    """The study's Table 3: the robot's observed trajectories (rows) against :func:`human_in_robot_view` (columns;
    ``columns`` when the caller has them already).

    Returns dtw.json's ``human`` object: ``columns`` (:func:`human_columns`), ``scope``, ``normalisation``, the
    ``matrix``, its :func:`table3_checks` and ``axis_shares`` (per motion, each feature's share of the cost of the
    motion against its own demonstration; ``mean`` over the motions).
    """
    labels = [d.label for d in preparation.demonstrations]
    robot = [e.features for e in executed]
    human = human_in_robot_view(preparation) if columns is None else columns
    scores = score_imitation(robot, human, labels, scope=scope, normalisation=normalisation)
    shares = [
        axis_shares(r, h, p)
        for r, h, p in zip(scores.robot_normalised, scores.human_normalised, scores.paths, strict=True)
    ]
    per_motion = {
        label: dict(zip(FEATURES, map(float, share), strict=True)) for label, share in zip(labels, shares, strict=True)
    }
    costed = [share for share in shares if np.isfinite(share).all()]  # a motion matched at no cost has no shares
    mean = np.mean(costed, axis=0) if costed else np.full(len(FEATURES), np.nan)
    return {
        "columns": human_columns(preparation.fit),
        "scope": scope,
        "normalisation": normalisation,
        "matrix": np.asarray(scores.matrix, dtype=np.float64).tolist(),
        **table3_checks(scores.matrix, labels),
        "axis_shares": {**per_motion, "mean": dict(zip(FEATURES, map(float, mean), strict=True))},
    }


def _listed(points: np.ndarray | None) -> list | None:
    return None if points is None else np.asarray(points, dtype=np.float64).tolist()


def table3_checks(matrix: np.ndarray, labels: Sequence[str]) -> dict[str, Any]:
    """Per row the nearest human motion, and whether every diagonal entry is its row's and column's minimum."""
    matrix = np.asarray(matrix, dtype=np.float64)
    nearest = {label: labels[int(np.argmin(row))] for label, row in zip(labels, matrix, strict=True)}
    n = len(labels)
    row_min = [bool(all(matrix[i, i] < matrix[i, j] for j in range(n) if j != i)) for i in range(n)]
    column_min = [bool(all(matrix[i, i] < matrix[j, i] for j in range(n) if j != i)) for i in range(n)]
    off = matrix[~np.eye(n, dtype=bool)] if n > 1 else np.zeros(0)
    margins = table3_margins(matrix)
    return {
        "nearest": nearest,
        "diagonal_is_row_minimum": dict(zip(labels, row_min, strict=True)),
        "diagonal_is_column_minimum": dict(zip(labels, column_min, strict=True)),
        "every_diagonal_is_minimum": bool(all(row_min) and all(column_min)),
        "diagonal": dict(zip(labels, (float(v) for v in np.diag(matrix)), strict=True)),
        "off_diagonal_range": [float(off.min()), float(off.max())] if off.size else None,
        "margins": dict(zip(labels, (float(v) for v in margins), strict=True)),
    }


def table3_margins(matrix: np.ndarray) -> np.ndarray:
    """Per motion, how clearly its diagonal entry wins: the smallest other entry of its row or column over it, - 1.

    Positive everywhere exactly when every diagonal entry is the minimum of its row and column; NaN for a
    1 x 1 matrix (nothing to beat) and infinite for a zero diagonal entry.
    """
    matrix = np.asarray(matrix, dtype=np.float64)
    n = len(matrix)
    out = np.full(n, np.nan)
    for i in range(n):
        others = [matrix[i, j] for j in range(n) if j != i] + [matrix[j, i] for j in range(n) if j != i]
        if others:
            with np.errstate(divide="ignore"):
                out[i] = min(others) / matrix[i, i] - 1.0
    return out


# -- files ---------------------------------------------------------------------------------------------------
def figure_groups(labels: Sequence[str]) -> dict[str, list[int]]:
    """Which motions each of Figures 35-37 shows (indices into ``labels``).

    The four standard motions: 35 = push, 36 = pull, 37 = lift-left + lift-right (as the study's push, pull,
    lift). Any other set: the motions in order, split into three consecutive groups as equal as possible
    (the first groups one larger); a figure with no motion is not written (one motion -> figure35 only).
    """
    if sorted(labels) == sorted(STUDY_TABLE3["labels"]):
        return {name: [list(labels).index(k) for k in kinds] for name, kinds in FIGURES.items()}
    groups = np.array_split(np.arange(len(labels)), 3)
    return {name: [int(i) for i in group] for name, group in zip(FIGURES, groups, strict=True) if len(group)}


def _moving_hand(human: np.ndarray) -> int:
    """0 (right, red) or 1 (left, green): the hand whose normalised path moves more in the demonstration."""
    travel = [float(np.abs(np.diff(human[:, 3 * h : 3 * h + 3], axis=0)).sum()) for h in (0, 1)]
    return int(np.argmax(travel))


def plot_figures(out: Path, scores: ImitationScores) -> list[Path]:
    """The study's Figures 35-37: per motion, human vs robot normalised x, y, size with the DTW links.

    Each column is a motion, each row one feature of the hand that moves more in the demonstration; the
    robot's curve is drawn 3 units below the human's and every DTW index pair is a grey line between them.
    """
    from matplotlib.figure import Figure

    written = []
    for name, members in figure_groups(scores.labels).items():
        fig = Figure(figsize=(5.2 * len(members), 7.0), layout="constrained")
        axes = fig.subplots(3, len(members), squeeze=False, sharex="col")
        for column, index in enumerate(members):
            human, robot, path = scores.human_normalised[index], scores.robot_normalised[index], scores.paths[index]
            hand = _moving_hand(human)
            colour = COLOURS[hand]
            for row, axis_name in enumerate(("x", "y", "size")):
                ax = axes[row, column]
                k = 3 * hand + row
                offset = 3.0
                for i, j in path:
                    ax.plot([j, i], [human[j, k], robot[i, k] - offset], color="0.75", lw=0.5, zorder=1)
                ax.plot(human[:, k], color="black", lw=1.5, label="human (retargeted)", zorder=2)
                ax.plot(robot[:, k] - offset, color=colour, lw=1.5, label=f"robot ({colour} marker) - 3", zorder=2)
                ax.set_ylabel(f"{axis_name}, normalised")
                ax.grid(True, alpha=0.3)
                if row == 0:
                    ax.set_title(f"{scores.labels[index]}: DTW {scores.matrix[index, index]:.2f}")
                    ax.legend(fontsize=7, loc="upper right")
                if row == 2:
                    ax.set_xlabel("control step")
        fig.suptitle(f"{name}: human vs robot ({scores.scope} {scores.normalisation} scale), DTW alignment links")
        path = out / f"{name}.png"
        fig.savefig(path, dpi=100)
        written.append(path)
    return written


def _fmt(value: float) -> str:
    return f"{value:.6f}"


#: dtw.json's format version (files written before the field existed read as version 0).
TABLE3_VERSION = 2
#: What dtw.json's ``rows`` and ``columns`` say its top-level matrix (the tracking table) compares.
ROWS, COLUMNS = "robot", "the robot's own retargeted targets (tracking table)"
#: Files written before dtw.json had ``normalisation`` used per-axis z-scores.
OLD_NORMALISATION = "zscore"


class Table3FileError(ValueError):
    """dtw.json cannot be read (not JSON, or without labels and a matrix that fit them); the message names it."""


@dataclass
class Table3File:
    """``dtw.json``: the Table-3 matrix, its checks and what produced it; the one reader and writer of the file.

    Every key of the file is a field (``matrix_pooled`` / ``matrix_series`` are :attr:`matrices`); keys this
    class does not know (a caller's ``extra``) are kept in :attr:`extra` and written back at the top level.

    Attributes
    ----------
    labels
        Motion labels: the rows (robot) and the columns (human), same order.
    matrix
        (M, M) DTW distances with :attr:`scope` and :attr:`normalisation`.
    scope, normalisation
        How the trajectories were normalised (:func:`bhr_imitation.dtw.normalise`); files written before
        ``normalisation`` existed read as :data:`OLD_NORMALISATION`.
    matrices
        Scope -> matrix, for every scope the file carries (``matrix_pooled``, ``matrix_series``).
    nearest, diagonal_is_row_minimum, diagonal_is_column_minimum, every_diagonal_is_minimum, diagonal,
    off_diagonal_range, margins
        :func:`table3_checks` of :attr:`matrix` (None when the file lacks one).
    study_table3
        The study's Table 3 (:data:`STUDY_TABLE3`).
    human
        The study's Table 3 measured on this run (:func:`human_table`; version 2 on).
    retargeting
        ``fit``, ``residual_px`` (of that fit's 8 points), ``limit_points_residual_px`` (the study's fit, always),
        ``size_residual``, ``size_map``, ``size_gain``, ``size_offset``, ``size_fit_8_points``, ``affine``,
        ``point_names``, ``human_points``, ``robot_points``, ``smoothing`` (method, window) and
        ``human_limit_points`` (older files: only the last, and no ``fit``: the limit points).
    clamped, joint_clamped, lost_markers, samples
        Per motion: targets clamped per hand, joint values clamped, steps with each marker lost (``red``,
        ``green``), planned ``steps`` and ``bvh_frames``.
    files, sources
        The files written (``csv``, ``json``, ``trajectories``, ``figures``) and each motion's BVH file.
    run_dir, period_s, marker_tolerance_s, limits_source, arms, rehearsal, settings
        What the imitator ran with: the run folder, control period, marker tolerance, where the joint limits came
        from, the arm assignment (:meth:`bhr_imitation.arms.ArmAssignment.to_dict`, or ``"coupled"``),
        :meth:`bhr_imitation.rehearsal.Rehearsal.to_dict` and the parameters that planned and scored the run.
    rows, columns
        :data:`ROWS`, :data:`COLUMNS`.
    version
        :data:`TABLE3_VERSION` when written; 0 for files without the field.
    """

    labels: list[str]
    matrix: np.ndarray
    scope: str | None = None
    normalisation: str = "common"
    matrices: dict[str, np.ndarray] = field(default_factory=dict)
    nearest: dict[str, str] | None = None
    diagonal_is_row_minimum: dict[str, bool] | None = None
    diagonal_is_column_minimum: dict[str, bool] | None = None
    every_diagonal_is_minimum: bool | None = None
    diagonal: dict[str, float] | None = None
    off_diagonal_range: list[float] | None = None
    margins: dict[str, float] | None = None
    study_table3: dict[str, Any] | None = None
    human: dict[str, Any] | None = None
    retargeting: dict[str, Any] | None = None
    clamped: dict[str, dict[str, int]] | None = None
    joint_clamped: dict[str, int] | None = None
    lost_markers: dict[str, dict[str, int]] | None = None
    samples: dict[str, dict[str, int]] | None = None
    files: dict[str, Any] | None = None
    sources: dict[str, str] | None = None
    run_dir: str | None = None
    period_s: float | None = None
    marker_tolerance_s: float | None = None
    limits_source: str | None = None
    arms: dict[str, Any] | str | None = None
    rehearsal: dict[str, Any] | None = None
    settings: dict[str, Any] | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    rows: str = ROWS
    columns: str = COLUMNS
    version: int = TABLE3_VERSION

    #: Fields written in this order after the matrices (the checks, then what made the matrix).
    _TAIL = (
        "nearest",
        "diagonal_is_row_minimum",
        "diagonal_is_column_minimum",
        "every_diagonal_is_minimum",
        "diagonal",
        "off_diagonal_range",
        "margins",
        "study_table3",
        "human",
        "retargeting",
        "clamped",
        "joint_clamped",
        "lost_markers",
        "samples",
        "files",
        "sources",
        "run_dir",
        "period_s",
        "marker_tolerance_s",
        "limits_source",
        "arms",
        "rehearsal",
        "settings",
    )

    @classmethod
    def build(
        cls,
        preparation: Preparation,
        executed: Sequence[ExecutedTrajectory],
        scores: ImitationScores,
        *,
        files: dict[str, Any] | None = None,
        extra: Mapping[str, Any] | None = None,
        **run: Any,
    ) -> Table3File:
        """The record of one imitation: the matrix and its checks, the retargeting, the per-motion counts.

        ``run`` sets the imitator's fields (``run_dir``, ``period_s``, ``marker_tolerance_s``, ``limits_source``,
        ``arms``, ``rehearsal``, ``settings``); ``extra`` adds other keys.
        """
        labels = list(scores.labels)
        other = "pooled" if scores.scope == "series" else "series"
        rt = preparation.retargeting
        plans = preparation.plans
        return cls(
            labels=labels,
            matrix=np.asarray(scores.matrix, dtype=np.float64),
            scope=scores.scope,
            normalisation=scores.normalisation,
            matrices={scores.scope: scores.matrix, other: scores.matrix_other},
            **table3_checks(scores.matrix, labels),
            study_table3=STUDY_TABLE3,
            retargeting={
                "fit": preparation.fit,
                "residual_px": float(rt.residual_px),
                "limit_points_residual_px": float(preparation.limit_points_residual_px),
                "size_residual": float(rt.size_residual),
                "size_map": preparation.size_map,
                "size_gain": float(rt.size_gain),
                "size_offset": float(rt.size_offset),
                "size_fit_8_points": dict(zip(("gain", "offset", "rms"), preparation.size_fit, strict=True)),
                "affine": rt.affine.tolist(),
                "point_names": list(BOX_POINT_NAMES if preparation.fit == "workspace" else LIMIT_POINT_NAMES),
                "human_points": _listed(preparation.human_points),
                "robot_points": _listed(preparation.robot_points),
                "human_limit_points": _listed(preparation.human_limit_points),
                "smoothing": {"method": preparation.smoothing[0], "window": int(preparation.smoothing[1])},
            },
            clamped={label: plan.clamped for label, plan in zip(labels, plans, strict=True)},
            joint_clamped=dict(zip(labels, preparation.joint_clamped, strict=True)),
            lost_markers={label: run_.lost_counts for label, run_ in zip(labels, executed, strict=True)},
            samples={
                d.label: {"steps": len(plan.times), "bvh_frames": d.frames}
                for d, plan in zip(preparation.demonstrations, plans, strict=True)
            },
            files=files,
            sources={d.label: str(d.path) for d in preparation.demonstrations},
            extra=dict(extra or {}),
            **run,
        )

    def checks(self) -> dict[str, Any]:
        """The :func:`table3_checks` keys, as the file holds them."""
        return {k: getattr(self, k) for k in self._TAIL[:7]}

    def to_dict(self) -> dict[str, Any]:
        """The file's JSON object (keys in the order they are written; fields that are None left out)."""
        out: dict[str, Any] = {
            "version": self.version,
            "labels": list(self.labels),
            "rows": self.rows,
            "columns": self.columns,
            "matrix": np.asarray(self.matrix, dtype=np.float64).tolist(),
        }
        if self.scope is not None:
            out["scope"] = self.scope
        out["normalisation"] = self.normalisation
        out.update({f"matrix_{k}": np.asarray(v, dtype=np.float64).tolist() for k, v in self.matrices.items()})
        out.update({k: getattr(self, k) for k in self._TAIL if getattr(self, k) is not None})
        out.update(self.extra)
        return out

    def write(self, path: str | os.PathLike[str]) -> Path:
        """Write the file (``dtw.json``, or a folder to write ``dtw.json`` into); returns its path."""
        path = Path(path)
        if path.is_dir():
            path = path / "dtw.json"
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n", encoding="utf-8")
        return path

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str = "dtw.json") -> Table3File:
        """Parse a dtw.json object; raises :class:`Table3FileError` naming ``where`` when it does not fit."""
        if not isinstance(data, Mapping):
            raise Table3FileError(f"{where}: expected a JSON object, got {type(data).__name__}")
        labels = data.get("labels")
        if not (isinstance(labels, list) and labels and all(isinstance(v, str) for v in labels)):
            raise Table3FileError(f"{where}: 'labels' must be a non-empty list of motion labels, got {labels!r}")
        if "matrix" not in data:
            raise Table3FileError(f"{where}: no 'matrix'")
        matrices = {}
        for key in [k for k in data if k.startswith("matrix_")] + ["matrix"]:
            try:
                values = np.array(data[key], dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise Table3FileError(f"{where}: {key!r} is not a numeric matrix ({exc})") from None
            if values.shape != (len(labels), len(labels)):
                raise Table3FileError(
                    f"{where}: {key!r} has shape {values.shape}, expected {len(labels)} x {len(labels)} for {labels}"
                )
            matrices[key] = values
        known = {f.name for f in dataclasses.fields(cls)} - {"labels", "matrix", "matrices", "extra"}
        fields = {k: v for k, v in data.items() if k in known}
        fields.setdefault("normalisation", OLD_NORMALISATION)
        fields.setdefault("version", 0)
        extra = {k: v for k, v in data.items() if k not in known and k not in ("labels", "matrix", *matrices)}
        return cls(
            labels=list(labels),
            matrix=matrices.pop("matrix"),
            matrices={k.removeprefix("matrix_"): v for k, v in matrices.items()},
            extra=extra,
            **fields,
        )

    @classmethod
    def read(cls, path: str | os.PathLike[str]) -> Table3File:
        """Read ``dtw.json`` (or the ``dtw.json`` in a folder); raises :class:`Table3FileError` when it is malformed."""
        path = Path(path)
        if path.is_dir():
            path = path / "dtw.json"
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise Table3FileError(f"{path}: cannot read the Table-3 file ({exc})") from None
        return cls.from_dict(data, str(path))


def write_results(
    out: str | os.PathLike[str],
    preparation: Preparation,
    executed: Sequence[ExecutedTrajectory],
    scores: ImitationScores,
    *,
    extra: Mapping[str, Any] | None = None,
    **run: Any,
) -> Table3File:
    """Write ``dtw.csv``, ``trajectory_<label>.csv`` per motion, Figures 35-37 and ``dtw.json`` into ``out``.

    ``scores`` is the tracking table; the study's (:func:`human_table`) is made here, with the same scope and
    normalisation. ``run`` and ``extra``: see :meth:`Table3File.build`. Returns what ``dtw.json`` holds.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    labels = scores.labels
    files: dict[str, Any] = {"csv": str(out / "dtw.csv"), "json": str(out / "dtw.json"), "trajectories": {}}
    with open(out / "dtw.csv", "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(["robot \\ human", *labels])
        for label, row in zip(labels, scores.matrix, strict=True):
            writer.writerow([label, *(_fmt(v) for v in row)])
    mapped = human_in_robot_view(preparation)
    for label, demo, plan, run_, human in zip(
        labels, preparation.demonstrations, preparation.plans, executed, mapped, strict=True
    ):
        path = out / f"trajectory_{_safe(label)}.csv"
        files["trajectories"][label] = str(_write_trajectory(path, demo, plan, run_, human))
    files["figures"] = [str(p) for p in plot_figures(out, scores)]
    human = human_table(preparation, executed, scope=scores.scope, normalisation=scores.normalisation, columns=mapped)
    record = Table3File.build(preparation, executed, scores, files=files, extra=extra, human=human, **run)
    record.write(out / "dtw.json")
    return record


def _write_trajectory(
    path: Path, demo: Demonstration, plan: ImitationPlan, run: ExecutedTrajectory, mapped: np.ndarray
) -> Path:
    """One motion's ``trajectory_<label>.csv``: per step the human, the human mapped into the robot's view (the
    study's Table-3 column), the target, the robot, lost flags, the command."""
    header = (
        ["step", "t_s"]
        + [f"human_{a}_{h}" for h in ("right", "left") for a in ("x", "y", "s")]
        + [f"mapped_{f}" for f in FEATURES]
        + [f"target_{f}" for f in FEATURES]
        + [f"robot_{f}" for f in FEATURES]
        + ["lost_red", "lost_green"]
        + [f"command_{n}" for n in plan.joint_names]
    )
    human = demo.hands.features()
    with open(path, "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(header)
        for k in range(len(plan.times)):
            writer.writerow(
                [k, _fmt(plan.times[k])]
                + [_fmt(v) for v in human[k]]
                + [_fmt(v) for v in mapped[k]]
                + [_fmt(v) for v in plan.targets[k]]
                + [_fmt(v) for v in run.features[k]]
                + [int(run.lost[k, 0]), int(run.lost[k, 1])]
                + [_fmt(v) for v in plan.joint_angles[k]]
            )
    return path


def _safe(label: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in label)
