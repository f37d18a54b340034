"""Stage 2 learning from a bag, ROS-free: PONNET both ways, its figures and the robot's 8 limit points.

:func:`learn_stage2` (``learner stage2 --bag BAG --out DIR`` and the learner node's service) reads the
exploration bag through :func:`bhr_learning.datasets.exploration_dataset`, fits PONNET forward and inverse
(:func:`bhr_learning.stage2.ponnet.fit_both`) and writes into the run folder the models and their sidecars,
``ponnet_validation.csv`` (the held-out rows), ``exploration_samples.csv`` (every row learned from),
``visibility.csv`` (which poses lost which hand, :mod:`bhr_learning.stage2.visibility`), the figures,
``limit_points.yaml`` and ``stage2_summary.json`` (:class:`Stage2Summary`, its typed reader/writer).
:func:`reprojection_errors` and :func:`error_stats` score an inverse through the world.

Design: docs/design.md, "Stage 2: exploration, learned limits, PONNET".
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bhr_learning.datasets import Alignment, exploration_dataset
from bhr_learning.stage2.limit_points import LIMIT_POINT_NAMES, robot_limit_points, write_limit_points
from bhr_learning.stage2.limits import LearnedLimits, read_limits
from bhr_learning.stage2.visibility import VISIBILITY_FILE, plot_visibility, visibility_from_bag, write_visibility

__all__ = [
    "MIN_SAMPLES",
    "SUMMARY_VERSION",
    "Stage2Error",
    "Stage2Summary",
    "error_stats",
    "learn_stage2",
    "read_stage2_summary",
    "read_validation",
    "reprojection_errors",
]

#: Joint states sampled at each camera frame: the nearest within 50 ms (the driver publishes at 50 Hz).
DEFAULT_ALIGNMENT = Alignment("nearest", 0.05)

#: Fewer rows than this cannot give both a training and a meaningful validation split.
MIN_SAMPLES = 20


#: Version of the ``stage2_summary.json`` layout (its ``version`` field).
SUMMARY_VERSION = 1


class Stage2Error(RuntimeError):
    """The bag cannot teach stage 2 (too few frames with both markers, ...), or a stage-2 file is malformed."""


@dataclass(frozen=True)
class Stage2Summary:
    """What ``stage2_summary.json`` holds: what :func:`learn_stage2` learned and wrote.

    Attributes
    ----------
    bag, out_dir : str
    joint_names, features : list of str
        PONNET's joint columns and marker features.
    samples : dict
        ``frames``, ``kept``, ``train``, ``validation``, ``dropped`` (reason -> frames) and ``visibility``
        (frames with joint states, and per colour how many saw that marker).
    config : dict
        ``hidden``, ``epochs``, ``seed``, ``val_fraction``, ``inverse``.
    validation : dict
        ``forward_rmse_px`` (per feature), ``inverse_rmse_rad`` (per joint), ``cycle_error_px``
        (:func:`error_stats`), on the held-out rows.
    training : dict
        Per direction (``forward``, ``inverse``) :meth:`~bhr_learning.stage2.ponnet_training.TrainHistory.summary`.
    limit_points : dict
        Name -> ``{"x", "y", "s"}`` in :data:`~bhr_learning.stage2.limit_points.LIMIT_POINT_NAMES` order.
    limits : dict or None
        Per joint ``min_deg``, ``max_deg``, ``min_source``, ``max_source`` (None without a ``limits.yaml``).
    limits_file : str or None
    files : dict
        Every file written, by role.
    version : int
    """

    bag: str
    out_dir: str
    joint_names: list[str]
    features: list[str]
    samples: dict[str, Any]
    config: dict[str, Any]
    validation: dict[str, Any]
    training: dict[str, Any]
    limit_points: dict[str, dict[str, float]]
    limits: dict[str, dict[str, Any]] | None
    limits_file: str | None
    files: dict[str, Any]
    version: int = SUMMARY_VERSION

    def to_dict(self) -> dict[str, Any]:
        """The JSON object, ``version`` first."""
        body = asdict(self)
        return {"version": body.pop("version"), **body}

    def write(self, path: str | Path) -> Path:
        """Write ``stage2_summary.json`` (indented JSON); returns the path."""
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(), indent=2) + "\n", encoding="utf-8")
        return path

    @classmethod
    def from_dict(cls, data: Any, source: str = "<dict>") -> Stage2Summary:
        """Parse what :meth:`to_dict` gives; a file without ``version`` is version 1.

        Raises
        ------
        Stage2Error
            Not a mapping, another version, or a key missing or of the wrong kind (named).
        """
        if not isinstance(data, Mapping):
            raise Stage2Error(f"{source}: expected a JSON object, got {type(data).__name__}")
        version = data.get("version", SUMMARY_VERSION)
        if version != SUMMARY_VERSION:
            raise Stage2Error(f"{source}: version {version!r} is not supported (this reader reads {SUMMARY_VERSION})")
        kinds = {
            "bag": str,
            "out_dir": str,
            "joint_names": list,
            "features": list,
            "samples": dict,
            "config": dict,
            "validation": dict,
            "training": dict,
            "limit_points": dict,
            "limits": (dict, type(None)),
            "limits_file": (str, type(None)),
            "files": dict,
        }
        for key, kind in kinds.items():
            if key not in data:
                raise Stage2Error(f"{source}: missing key {key!r}")
            if not isinstance(data[key], kind):
                raise Stage2Error(f"{source}: {key} has the wrong kind ({type(data[key]).__name__})")
        return cls(**{key: data[key] for key in kinds}, version=SUMMARY_VERSION)

    @classmethod
    def read(cls, path: str | Path) -> Stage2Summary:
        """Read ``stage2_summary.json`` (see :meth:`from_dict`); a missing or non-JSON file is a Stage2Error."""
        path = Path(path)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except OSError as exc:
            raise Stage2Error(f"{path}: cannot read the stage 2 summary ({exc.strerror})") from None
        except json.JSONDecodeError as exc:
            raise Stage2Error(f"{path}: not valid JSON ({exc})") from None
        return cls.from_dict(data, str(path))


def read_stage2_summary(path: str | Path) -> Stage2Summary:
    """Read a run folder's ``stage2_summary.json``: :meth:`Stage2Summary.read`."""
    return Stage2Summary.read(path)


def reprojection_errors(targets: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """Pixel distance, per hand, between asked-for and observed marker positions.

    Parameters
    ----------
    targets, observed : (N, 6) arrays
        Marker features ``[x_red, y_red, s_red, x_green, y_green, s_green]``; NaN in ``observed`` where a marker
        was not seen.

    Returns
    -------
    (N, 2) array
        ``|(x, y)_observed - (x, y)_target|`` for the red (right) and the green (left) marker, px; NaN where the
        marker was not seen. Sizes are not part of it (compare them separately).
    """
    targets = np.asarray(targets, dtype=float)
    observed = np.asarray(observed, dtype=float)
    if targets.shape != observed.shape or targets.ndim != 2 or targets.shape[1] != 6:
        raise ValueError(f"targets and observed must both be (N, 6), got {targets.shape} and {observed.shape}")
    red = np.hypot(observed[:, 0] - targets[:, 0], observed[:, 1] - targets[:, 1])
    green = np.hypot(observed[:, 3] - targets[:, 3], observed[:, 4] - targets[:, 4])
    return np.column_stack([red, green])


def error_stats(errors: np.ndarray) -> dict[str, float | int]:
    """Median, 95th percentile, mean and max of the finite values, with how many there were and were missing."""
    values = np.asarray(errors, dtype=float).ravel()
    finite = values[np.isfinite(values)]
    if not len(finite):
        return {
            "n": 0,
            "missing": len(values),
            "median": math.nan,
            "p95": math.nan,
            "mean": math.nan,
            "max": math.nan,
        }
    return {
        "n": len(finite),
        "missing": int(len(values) - len(finite)),
        "median": float(np.median(finite)),
        "p95": float(np.percentile(finite, 95)),
        "mean": float(np.mean(finite)),
        "max": float(np.max(finite)),
    }


def read_validation(path: str | Path) -> tuple[list[str], np.ndarray]:
    """Read ``ponnet_validation.csv``: ``(column names, rows)``."""
    path = Path(path)
    with path.open(encoding="utf-8") as f:
        header = f.readline().strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    if data.shape[1] != len(header):
        raise Stage2Error(f"{path}: {len(header)} column names but {data.shape[1]} columns")
    return header, data


def _limits_summary(limits: LearnedLimits) -> dict[str, Any]:
    return {
        j.name: {
            "min_deg": round(math.degrees(j.min), 2),
            "max_deg": round(math.degrees(j.max), 2),
            "min_source": j.source("min"),
            "max_source": j.source("max"),
        }
        for j in limits.joints
    }


def learn_stage2(
    bag: str | Path,
    out_dir: str | Path,
    *,
    seed: int = 0,
    epochs: int = 1000,
    hidden: int = 100,
    progress: bool | Callable[[int, float, float], None] | None = None,
    limits: str | Path | None = None,
    joint_names: Sequence[str] | None = None,
    alignment: Alignment = DEFAULT_ALIGNMENT,
    inverse: str = "direct",
    namespace: str = "/",
) -> dict[str, Any]:
    """Learn stage 2 from an exploration bag; write the models, figures and limit points into ``out_dir``.

    Parameters
    ----------
    bag : path
        Bag with ``joint_states`` and ``markers`` (ImageMarker, ns ``red`` / ``green``).
    out_dir : path
        Run folder (created if needed).
    seed, epochs, hidden : int
        PONNET training: seed (split, weights, shuffles), maximum epochs, hidden units (the study: 100, 1000).
    progress : bool, callable or None
        Passed to :meth:`bhr_learning.stage2.ponnet.Ponnet.fit` (True: tqdm bars; a callable per epoch; None: quiet).
    limits : path, optional
        ``limits.yaml`` to include in the summary; default ``out_dir/limits.yaml`` if it exists.
    joint_names : sequence of str, optional
        Joint columns; default the robot description's joints by servo id.
    alignment : Alignment
        How joint states are sampled at the camera frames.
    inverse : str
        How the inverse is fitted (:func:`bhr_learning.stage2.ponnet.fit_both`): ``"direct"`` (the study) or
        ``"distal"`` (through the forward model).
    namespace : str
        Namespace of the robot's topics in the bag (``/bhr2`` for ``/bhr2/joint_states``, ``/bhr2/markers``).

    Returns
    -------
    dict
        :meth:`Stage2Summary.to_dict` of what was written to ``out_dir/stage2_summary.json``: ``samples``
        (frames, kept, train, validation, dropped by reason), ``validation`` (forward RMSE px per feature,
        inverse RMSE rad per joint, cycle error px median / p95 on the held-out rows), ``training`` (per
        direction), ``limit_points``, ``limits`` (or None), ``files`` (every file written) and ``version``.

    Raises
    ------
    Stage2Error
        Fewer than :data:`MIN_SAMPLES` frames saw both markers.
    bhr_learning.datasets.DatasetError
        The bag lacks a topic or has the wrong types.
    """
    # torch is imported only when stage 2 really trains (not by the explorer node, which shares the package)
    from bhr_learning.stage2 import ponnet, ponnet_plots, ponnet_training

    out = Path(out_dir)
    # The folder is made once the bag has given a usable dataset: a bag that cannot leaves nothing behind.
    dataset = exploration_dataset(bag, joint_names=joint_names, alignment=alignment, namespace=namespace)
    # Columns: the joints, their efforts, then the six marker features.
    names = list(dataset.columns[: (len(dataset.columns) - len(ponnet.FEATURES)) // 2])
    if len(dataset) < MIN_SAMPLES:
        raise Stage2Error(
            f"{bag}: only {len(dataset)} camera frames saw both markers (need at least {MIN_SAMPLES}):\n"
            f"{dataset.report.format()}"
        )
    out.mkdir(parents=True, exist_ok=True)
    joints = dataset.select(names)
    markers = dataset.select(ponnet.FEATURES)
    config = ponnet_training.TrainConfig(hidden=hidden, epochs=epochs, seed=seed)
    forward, backward, histories = ponnet.fit_both(
        joints, markers, names, config, progress=progress or False, inverse=inverse
    )
    train_rows, val_rows = ponnet_training.train_validation_split(len(joints), config.val_fraction, seed)

    files: dict[str, Any] = {}
    files["forward"] = [str(p) for p in forward.save(out / "ponnet_forward")]
    files["inverse"] = [str(p) for p in backward.save(out / "ponnet_inverse")]
    validation_path = out / "ponnet_validation.csv"
    np.savetxt(
        validation_path,
        np.hstack([joints[val_rows], markers[val_rows]]),
        delimiter=",",
        header=",".join([*names, *ponnet.FEATURES]),
        comments="",
        fmt="%.6f",
    )
    files["validation"] = str(validation_path)
    samples_path = out / "exploration_samples.csv"
    np.savetxt(
        samples_path,
        np.hstack([joints, markers]),
        delimiter=",",
        header=",".join([*names, *ponnet.FEATURES]),
        comments="",
        fmt="%.6f",
    )
    files["samples"] = str(samples_path)
    files["figures"] = [
        str(ponnet_plots.plot_learning_curves(histories, out / "ponnet_learning_curves.png")),
        str(
            ponnet_plots.plot_forward_predictions(
                forward, joints[val_rows], markers[val_rows], out / "ponnet_forward_predictions.png"
            )
        ),
        str(ponnet_plots.plot_workspace(markers, out / "ponnet_workspace.png", predicted=forward.predict(joints))),
    ]

    # Which poses lost which hand, every frame with joint states (the visibility model's data, stage 3 fits it).
    visibility = visibility_from_bag(bag, names, alignment=alignment, namespace=namespace)
    files["visibility"] = str(write_visibility(visibility, out / VISIBILITY_FILE))
    files["figures"].append(str(plot_visibility(visibility, forward.predict(visibility.poses), out / "visibility.png")))

    points = robot_limit_points(markers[:, 0:3], markers[:, 3:6])
    files["limit_points"] = str(write_limit_points(points, out / "limit_points.yaml", source=str(bag)))

    forward_rmse = np.sqrt(np.mean((forward.predict(joints[val_rows]) - markers[val_rows]) ** 2, axis=0))
    inverse_rmse = np.sqrt(np.mean((backward.predict(markers[val_rows]) - joints[val_rows]) ** 2, axis=0))
    cycle = ponnet.cycle_error(forward, backward, markers[val_rows])

    limits_path = Path(limits) if limits is not None else out / "limits.yaml"
    learned = read_limits(limits_path) if (limits is not None or limits_path.exists()) else None

    report = dataset.report
    summary_path = out / "stage2_summary.json"
    files["summary"] = str(summary_path)
    summary = Stage2Summary(
        bag=str(bag),
        out_dir=str(out),
        joint_names=names,
        features=list(ponnet.FEATURES),
        samples={
            "frames": report.candidates,
            "kept": len(dataset),
            "train": len(train_rows),
            "validation": len(val_rows),
            "dropped": {reason: n for reason, n in sorted(report.missing.items())},
            "visibility": visibility.counts(),
        },
        config={
            "hidden": hidden,
            "epochs": epochs,
            "seed": seed,
            "val_fraction": config.val_fraction,
            "inverse": inverse,
        },
        validation={
            "forward_rmse_px": {n: float(v) for n, v in zip(ponnet.FEATURES, forward_rmse, strict=True)},
            "inverse_rmse_rad": {n: float(v) for n, v in zip(names, inverse_rmse, strict=True)},
            "cycle_error_px": error_stats(cycle),
        },
        training={direction: h.summary() for direction, h in histories.items()},
        limit_points={n: points[n] for n in LIMIT_POINT_NAMES},
        limits=_limits_summary(learned) if learned is not None else None,
        limits_file=str(limits_path) if learned is not None else None,
        files=files,
    )
    summary.write(summary_path)
    return summary.to_dict()
