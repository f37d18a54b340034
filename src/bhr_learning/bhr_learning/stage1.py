"""Stage 1 end to end: from one babbling session to a body schema, and the study's Figure-34 sweep (ROS-free).

:func:`learn_body_schema` is what the robot does with its own babbling data (the ``learner`` node and CLI
call it): cluster the fixation points (k-means, the silhouette curve, the similarity-matrix singular
values), train the study's networks (SOM on ``[q, x, y]``, LVQ with k random in 5..15, LVQS with the
silhouette's k), compute every readout of :mod:`bhr_learning.body_schema`, and write the limbs of the
readout the evidence supports. :func:`run_sweep` is the study's experiment: SOM, LVQ and LVQS x 5 grids x 50
restarts on each babbling data set, scored against the simulated world's truth, with the study's figures.

Which readout writes the body schema (``readout="auto"``), and why
------------------------------------------------------------------
- ``curvature`` when the babbling separates the joints' squares (``curvature_identifiable >= 0.5``, the
  ``independent`` design): it is sign-free, so it holds for any wiring *and* mounting.
- otherwise ``effects`` (the study's ``study`` babbling): each joint's linear effect on the view (fixation
  x, y and, when given, the image rotation), grouped by signed cosine. It needs the arms' servos to share a
  sign convention; with a mirrored arm no linear readout can separate the shoulder rolls (each roll acts
  on the view through the torso's yaw alone, so the two rolls' effects are parallel), and the evidence
  says so (``evidence['warnings']``).
- never the study's correlation readout: with the study's babbling every trial moves all joints with the
  same waveform, so the weight vectors' joint correlations copy the random sign products of the babbling
  schedule (``evidence['study']['agreement_with_schedule']`` measures this on the robot's own data), and
  the sweep scores it at chance. It is computed and reported every time, exactly as the study describes.

Measured (``benchmarks/stage1_sweep.py``: simulated robot, rendered crawl camera, RANSAC egomotion, 20 x 100
sessions, 50 restarts, 100 epochs; chance = 0.40)
----------------------------------------------------------------------------------------------------------
- The study's readout, study's babbling, grids 5x5 .. 30x30: SOM 0.49 / 0.43 / 0.33 / 0.32 / 0.32, LVQ
  0.41 / 0.43 / 0.42 / 0.43 / 0.41, LVQS 0.29 / 0.29 / 0.41 / 0.42 / 0.41: chance, not "LVQ and LVQS find
  the arms". On the independent design: SOM 0.72 .. 0.46, LVQ 0.48 .. 0.37, LVQS 0.44 .. 0.35.
- LVQ1 with the study's targets runs away (see :mod:`bhr_learning.lvq`): 34 (study) and 40 (independent)
  of 50 LVQ networks at 5x5, 10 and 24 at 7x7, none from 15x15 up; LVQS (silhouette k = 2) none.
- The silhouette peaks at k = 2 (0.52 study design, 0.50 independent), not at the study's k = 10; at k = 10
  the study design scores 0.394 (the study: 0.386), on a flat curve (0.38-0.41 for every k from 5 to 25).
  The singular values suggest k = 20 and 3: no clear count.
- Body schema = the simulated wiring (all six motors right): independent design + curvature readout 100 %
  of 10 seeds for the default, the permuted (left arm = ids 1, 2, 5) and the mirrored wiring (geometric
  fixation + 0.5 px/frame drift), and on the rendered-image egomotion; study design + effects readout 80 %
  (default) and 90 % (permuted) of 10 seeds with the geometric fixation, 0 % mirrored, and 0 % on the
  rendered-image egomotion: what tells the arms' pitch and elbow apart linearly is a few px of sideways
  shift (torso roll seen through the camera tilt), and the affine egomotion loses it (right shoulder pitch:
  x effect 14 px/rad in the geometry, 1 px/rad tracked; the fixation drifts 50-90 px per session). With the
  ``homography`` egomotion (1 px drift per session, x effect 13.7 px/rad) the study design's effects readout
  finds the arms again on seed 0 with the image rotation as a view feature, and not without it.
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from bhr_learning.babbling import BabblingData
from bhr_learning.body_schema import (
    best_partners,
    cosine_similarity,
    group_limbs,
    limbs_from_best_partners,
    network_effects,
    quadratic_effects,
    regression_effects,
    score_against_truth,
    study_score,
    weight_correlation,
)
from bhr_learning.clustering import choose_k, kmeans, silhouette_curve, singular_value_estimate
from bhr_learning.lvq import train_lvq1
from bhr_learning.som import train_som

__all__ = [
    "AUTO_READOUTS",
    "METHODS",
    "STUDY",
    "Stage1Result",
    "learn_body_schema",
    "read_body_schema",
    "run_sweep",
    "score_against_truth",
    "study_score",
    "write_body_schema",
]

METHODS = ("SOM", "LVQ", "LVQS")
#: Readouts ``learn_body_schema`` accepts.
AUTO_READOUTS = ("auto", "curvature", "effects", "study")
#: What the study reports (for the side-by-side in the sweep's summary).
STUDY: dict[str, Any] = {
    "silhouette_k": 10,
    "silhouette_score": 0.386,
    "limbs": {"right": [1, 3, 5], "left": [2, 4, 6]},
    "figure34_claim": "LVQ and LVQS find the arms (M1 = {1,3,5}, M2 = {2,4,6}); SOM does not",
    "grids": [[5, 5], [7, 7], [15, 15], [20, 20], [30, 30]],
    "epochs": 100,
    "restarts": 50,
    "lvqs_example": {"grid": [7, 7], "epochs": 2000, "rate": 0.01},
    "lvq_k_range": [5, 15],
}
#: Chance level of the study's row score for two arms of three (2 of the 5 other motors share the arm).
CHANCE = 0.4
_CURVATURE_MIN_IDENTIFIABLE = 0.5

Progress = Callable[[str], None]


def _say(progress: Progress | None, message: str) -> None:
    if progress is not None:
        progress(message)


def _standardise(x: np.ndarray) -> np.ndarray:
    sd = x.std(0)
    return (x - x.mean(0)) / np.where(sd > 0, sd, 1.0)


def _round(a: Any, digits: int = 4) -> Any:
    """Plain, rounded Python numbers (for YAML / JSON)."""
    if isinstance(a, np.ndarray):
        return _round(a.tolist(), digits)
    if isinstance(a, list | tuple):
        return [_round(v, digits) for v in a]
    if isinstance(a, dict):
        return {str(k): _round(v, digits) for k, v in a.items()}
    if isinstance(a, np.integer | int) and not isinstance(a, bool):
        return int(a)
    if isinstance(a, np.floating | float):
        v = float(a)
        return round(v, digits) if math.isfinite(v) else None
    if isinstance(a, np.bool_):
        return bool(a)
    return a


@dataclass
class Stage1Result:
    """What stage 1 learned from one babbling session.

    Attributes
    ----------
    limbs : list of list of int
        Motor ids of each limb found (each sorted; limbs ordered by their smallest id).
    readout : str
        The readout the limbs come from (``curvature``, ``effects`` or ``study``).
    motor_ids : list of int
        The joint columns' motor ids.
    evidence : dict
        Everything the decision rests on: the silhouette curve and chosen k, the singular values, each
        readout's matrix, limbs and separation, the study's correlation matrices per method, why this
        readout was chosen, and warnings.
    """

    limbs: list[list[int]]
    readout: str
    motor_ids: list[int]
    evidence: dict[str, Any] = field(default_factory=dict)

    def to_yaml_dict(self) -> dict[str, Any]:
        """The ``body_schema.yaml`` content: limbs first, then the evidence (plain, rounded numbers)."""
        return {
            "body_schema": {
                "limbs": [
                    {"name": f"limb_{i + 1}", "motors": [int(m) for m in limb]} for i, limb in enumerate(self.limbs)
                ],
                "readout": self.readout,
                "motor_ids": [int(m) for m in self.motor_ids],
            },
            "evidence": _round(self.evidence),
        }


def _fixation_classes(fix: np.ndarray, ks: Sequence[int], seed: int, k_max_sv: int) -> dict[str, Any]:
    curve = silhouette_curve(fix, list(ks), seed=seed)
    k = choose_k(curve)
    values, k_sv = singular_value_estimate(fix, k_max=k_max_sv)
    return {"silhouette_curve": curve, "k": k, "silhouette": curve[k], "singular_values": values, "k_sv": k_sv}


def _lvq_targets(fix: np.ndarray, ks: Sequence[int], seed: int) -> tuple[np.ndarray, list[int]]:
    """k-means targets per restart: ``(R, N)`` labels for the listed k (cached per k)."""
    cache: dict[int, np.ndarray] = {}
    for k in set(ks):
        cache[k] = kmeans(fix, k, seed=seed).labels
    return np.stack([cache[k] for k in ks]), list(ks)


def _study_networks(
    x_std: np.ndarray,
    fix: np.ndarray,
    n_joints: int,
    *,
    grid: tuple[int, int],
    epochs: int,
    restarts: int,
    k_silhouette: int,
    seed: int,
    rate: float,
    methods: Sequence[str] = METHODS,
    lvq_dtype: type = np.float64,
) -> dict[str, dict[str, Any]]:
    """Train the study's networks on one data set; joint-column weights and what the readouts need."""
    out: dict[str, dict[str, Any]] = {}
    units = grid[0] * grid[1]
    if "SOM" in methods:
        som = train_som(x_std, grid, epochs=epochs, restarts=restarts, seed=seed)
        out["SOM"] = {"weights": som.weights, "joints": som.weights[:, :, :n_joints], "qe": som.quantisation_error}
    k_rng = np.random.default_rng([seed, 1234])
    lvq_ks = [int(k) for k in k_rng.integers(5, 16, size=restarts)]
    jobs = []
    if "LVQ" in methods:
        jobs.append(("LVQ", lvq_ks))
    if "LVQS" in methods:
        jobs.append(("LVQS", [k_silhouette] * restarts))
    if jobs:
        all_ks = [k for _, ks in jobs for k in ks]
        targets, _ = _lvq_targets(fix, all_ks, seed)
        # Both LVQ variants in one batch: the per-step cost is shared.
        lvq = train_lvq1(
            x_std[:, :n_joints],
            targets,
            max(units, max(all_ks)),
            epochs=epochs,
            rate=rate,
            seed=seed + 1,
            dtype=lvq_dtype,
        )
        start = 0
        for name, ks in jobs:
            sl = slice(start, start + len(ks))
            start += len(ks)
            out[name] = {
                "joints": lvq.weights[sl],
                "labels": lvq.labels[sl],
                "targets": targets[sl],
                "ks": ks,
                "accuracy": lvq.accuracy[sl],
                "diverged": lvq.diverged[sl],
            }
    return out


def _class_fixation(fix: np.ndarray, targets: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Each prototype's class's mean fixation point (what an LVQ prototype stands for in the view)."""
    k = int(max(targets.max(), labels.max())) + 1
    sums = np.zeros((k, fix.shape[1]))
    np.add.at(sums, targets, fix)
    counts = np.bincount(targets, minlength=k)[:, None]
    means = sums / np.maximum(counts, 1)
    return means[labels]


def _consensus(limb_sets: list[list[list[int]]]) -> tuple[list[list[int]], float]:
    """The most frequent grouping among restarts and its frequency."""
    keys = [json.dumps(sorted(sorted(g) for g in limbs)) for limbs in limb_sets]
    values, counts = np.unique(keys, return_counts=True)
    best = int(np.argmax(counts))
    return json.loads(values[best]), float(counts[best] / len(keys))


def learn_body_schema(
    X: np.ndarray,  # noqa: N803  (the study's name for the data matrix)
    trial: np.ndarray,
    motor_ids: Sequence[int],
    *,
    seed: int = 0,
    readout: str = "auto",
    progress: Progress | None = None,
    view_extra: np.ndarray | None = None,
    grid: tuple[int, int] = (7, 7),
    epochs: int = 100,
    restarts: int = 10,
    ks: Sequence[int] = range(2, 26),
    lvq_rate: float = 0.01,
    n_limbs: int | None = None,
) -> Stage1Result:
    """Learn which motors form which limb from one babbling session (the robot's own stage 1).

    Parameters
    ----------
    X : numpy.ndarray
        ``(N, n + 2)`` rows ``[q1..qn, x, y]``: joint readings (rad) and fixation points (px).
    trial : numpy.ndarray
        ``(N,)`` trial id of each row.
    motor_ids : sequence of int
        Motor id of each joint column (labels only).
    seed : int
        Seeds k-means, the networks and the LVQ's random k.
    readout : str
        ``auto`` (see the module docstring), or force ``curvature``, ``effects`` or ``study`` (the study's
        readout of the LVQS network).
    progress : callable, optional
        Called with a short message at each stage.
    view_extra : numpy.ndarray, optional
        ``(N,)`` or ``(N, m)`` more view features for the ``effects`` and ``curvature`` readouts, e.g. the
        accumulated image rotation of the egomotion (the full egomotion, not only the fixation shift).
    grid, epochs, restarts, lvq_rate
        The study's networks: grid (the study's LVQS example: 7 x 7), epochs (100), restarts per method,
        LVQ rate (0.01).
    ks : sequence of int
        k range of the silhouette curve (the study's Figure 29).
    n_limbs : int, optional
        Force the number of limbs (default: from the data, see :func:`~bhr_learning.body_schema.group_limbs`).

    Returns
    -------
    Stage1Result

    Raises
    ------
    ValueError
        For malformed data or an unknown readout (listing the valid ones).
    """
    if readout not in AUTO_READOUTS:
        raise ValueError(f"unknown readout {readout!r}; valid: {', '.join(AUTO_READOUTS)}")
    x = np.asarray(X, dtype=float)
    ids = [int(m) for m in motor_ids]
    n = len(ids)
    trial = np.asarray(trial).reshape(-1)
    if x.ndim != 2 or x.shape[1] != n + 2:
        raise ValueError(f"X: expected (N, {n + 2}) rows [q1..q{n}, x, y] for motor ids {ids}, got {x.shape}")
    if trial.shape != (len(x),):
        raise ValueError(f"trial: expected {len(x)} trial ids, got {trial.shape}")
    if len(x) < 50 or not np.all(np.isfinite(x)):
        raise ValueError(f"X: expected at least 50 finite rows, got {len(x)} rows (finite: {np.isfinite(x).all()})")
    q, fix = x[:, :n], x[:, n:]
    started = time.perf_counter()
    _say(progress, f"clustering {len(x)} fixation points (k = {min(ks)}..{max(ks)})")
    classes = _fixation_classes(fix, ks, seed, k_max_sv=max(ks))
    _say(progress, f"silhouette k = {classes['k']} ({classes['silhouette']:.3f}); training SOM, LVQ, LVQS {grid}")
    x_std = _standardise(x)
    nets = _study_networks(
        x_std,
        fix,
        n,
        grid=tuple(grid),
        epochs=epochs,
        restarts=restarts,
        k_silhouette=classes["k"],
        seed=seed,
        rate=lvq_rate,
    )
    schedule = weight_correlation(q)
    schedule_partner = best_partners(schedule)
    study: dict[str, Any] = {}
    for name, net in nets.items():
        corr = weight_correlation(net["joints"])
        partners = best_partners(corr)
        limb_sets = [limbs_from_best_partners(c, ids) for c in corr]
        consensus, share = _consensus(limb_sets)
        study[name] = {
            "correlation_mean": corr.mean(0),
            "correlation_first": corr[0],
            "limbs_consensus": consensus,
            "consensus_share": share,
            "agreement_with_schedule": float((partners == schedule_partner[None, :]).mean()),
            "diverged": int(np.sum(net.get("diverged", 0))),
        }
    _say(progress, "effect readouts")
    view = fix if view_extra is None else np.concatenate([fix, np.asarray(view_extra, float).reshape(len(x), -1)], 1)
    view_scaled = view / np.where(view.std(0) > 0, view.std(0), 1.0)
    effects = regression_effects(q, view_scaled, trial)
    eff_sim = cosine_similarity(effects)
    eff_limbs, eff_quality = group_limbs(eff_sim, ids, n_limbs=n_limbs)
    quad = quadratic_effects(q, view, trial)
    curv_sim = cosine_similarity(quad.curvature)
    curv_limbs, curv_quality = group_limbs(curv_sim, ids, n_limbs=n_limbs)
    som = nets["SOM"]["weights"][0]
    som_effects = network_effects(som[:, :n], som[:, n:])
    evidence: dict[str, Any] = {
        "rows": len(x),
        "trials": len(np.unique(trial)),
        "view_features": ["fixation_x", "fixation_y"] + [f"extra_{i}" for i in range(view.shape[1] - 2)],
        "clustering": {
            "distance_scaling": "fixation points standardised per coordinate before s(i,j) = exp(-d^2 / 2)",
            "silhouette_curve": classes["silhouette_curve"],
            "k_silhouette": classes["k"],
            "silhouette_score": classes["silhouette"],
            "singular_values": classes["singular_values"],
            "k_singular_values": classes["k_sv"],
        },
        "schedule_correlation": schedule,
        "study": {
            "networks": {"grid": list(grid), "epochs": epochs, "restarts": restarts, "lvq_rate": lvq_rate},
            **study,
        },
        "effects": {
            "matrix": eff_sim,
            "effect_vectors": effects,
            "limbs": eff_limbs,
            **eff_quality,
            "som_network_effects_cosine": cosine_similarity(som_effects),
        },
        "curvature": {
            "matrix": curv_sim,
            "curvature_vectors": quad.curvature,
            "limbs": curv_limbs,
            "identifiable": quad.curvature_identifiable,
            **curv_quality,
        },
        "warnings": [],
    }
    if readout == "auto":
        if quad.curvature_identifiable >= _CURVATURE_MIN_IDENTIFIABLE:
            chosen = "curvature"
            why = (
                f"the babbling separates the joints' squares (identifiability {quad.curvature_identifiable:.2f} >= "
                f"{_CURVATURE_MIN_IDENTIFIABLE}), so the sign-free curvature readout applies: it holds for any "
                "wiring and mounting"
            )
        else:
            chosen = "effects"
            why = (
                f"the babbling does not separate the joints' squares (identifiability "
                f"{quad.curvature_identifiable:.2f}), so the curvature readout is blind; the linear effect readout "
                "is used. The study's correlation readout is not: its best partners agree with the babbling "
                "schedule's own joint correlations in "
                f"{100 * np.mean([s['agreement_with_schedule'] for s in study.values()]):.0f} % of rows"
            )
            evidence["warnings"].append(
                "effects readout: assumes every arm's servos share one sign convention; with a mirrored mount the "
                "two shoulder rolls look alike (both act through the torso's yaw), so babble with "
                "design='independent' to use the sign-free curvature readout"
            )
    else:
        chosen = readout
        why = f"readout forced to {readout!r}"
    limbs = {"curvature": curv_limbs, "effects": eff_limbs}.get(chosen)
    if chosen == "study":
        limbs = study["LVQS"]["limbs_consensus"]
    assert limbs is not None
    evidence["readout"] = {"chosen": chosen, "why": why}
    evidence["seconds"] = time.perf_counter() - started
    _say(progress, f"limbs {limbs} from the {chosen} readout")
    return Stage1Result(limbs=limbs, readout=chosen, motor_ids=ids, evidence=evidence)


def write_body_schema(result: Stage1Result, path: str | Path) -> None:
    """Write ``body_schema.yaml``: the limbs as lists of motor ids, then the evidence (human-readable)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    header = (
        "# Body schema learned in stage 1 (motor babbling): which motors form which limb.\n"
        "# body_schema.limbs come from the readout named in body_schema.readout; evidence holds the numbers\n"
        "# the decision rests on (matrices are rows/columns in motor_ids order).\n"
    )
    text = yaml.safe_dump(result.to_yaml_dict(), sort_keys=False, default_flow_style=None, width=120)
    p.write_text(header + text, encoding="utf-8")


def read_body_schema(path: str | Path) -> dict[str, Any]:
    """Read ``body_schema.yaml`` back.

    Returns
    -------
    dict
        ``limbs`` (list of list of int), ``readout``, ``motor_ids`` and ``evidence``.

    Raises
    ------
    ValueError
        If the file is not a body schema (naming what is missing).
    """
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ValueError(f"{p}: cannot read the body schema ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise ValueError(f"{p}: not valid YAML ({exc})") from None
    if not isinstance(data, dict) or not isinstance(data.get("body_schema"), dict):
        raise ValueError(f"{p}: expected a mapping with key 'body_schema'")
    schema = data["body_schema"]
    limbs_raw = schema.get("limbs")
    if not isinstance(limbs_raw, list) or not all(isinstance(li, dict) and "motors" in li for li in limbs_raw):
        raise ValueError(f"{p}: body_schema.limbs must be a list of {{name, motors}} mappings")
    return {
        "limbs": [[int(m) for m in li["motors"]] for li in limbs_raw],
        "readout": schema.get("readout"),
        "motor_ids": [int(m) for m in schema.get("motor_ids", [])],
        "evidence": data.get("evidence", {}),
    }


# --- the study's sweep (Figure 34) ------------------------------------------------------------------------------
def _grid_name(grid: Sequence[int]) -> str:
    return f"{int(grid[0])}x{int(grid[1])}"


def _data_readouts(d: BabblingData) -> dict[str, dict[str, Any]]:
    """The data-level readouts of one data set, scored against its truth (reporting only)."""
    q, fix, truth = d.joints, d.fixation, d.truth_limbs
    views = {"fixation": fix}
    if d.image_rotation is not None:
        views["fixation+rotation"] = np.concatenate([fix, d.image_rotation[:, None]], 1)
    out: dict[str, dict[str, Any]] = {}
    for view_name, view in views.items():
        scaled = view / np.where(view.std(0) > 0, view.std(0), 1.0)
        eff = cosine_similarity(regression_effects(q, scaled, d.trial))
        limbs, quality = group_limbs(eff, d.motor_ids)
        out[f"effects[{view_name}]"] = {
            "limbs": limbs,
            "score": score_against_truth(limbs, truth),
            "row_score": study_score(eff, d.motor_ids, truth),
            "margin": quality["margin"],
            "matrix": eff,
        }
        quad = quadratic_effects(q, view, d.trial)
        curv = cosine_similarity(quad.curvature)
        limbs, quality = group_limbs(curv, d.motor_ids)
        out[f"curvature[{view_name}]"] = {
            "limbs": limbs,
            "score": score_against_truth(limbs, truth),
            "row_score": study_score(curv, d.motor_ids, truth),
            "margin": quality["margin"],
            "identifiable": quad.curvature_identifiable,
            "matrix": curv,
        }
    return out


def _sweep_one(
    name: str,
    d: BabblingData,
    *,
    restarts: int,
    grids: Sequence[tuple[int, int]],
    epochs: int,
    seed: int,
    progress: Progress | None,
    lvqs_example_epochs: int,
    lvq_dtype: type,
    ks: Sequence[int],
) -> tuple[dict[str, Any], dict[str, Any], float]:
    """One data set of the sweep: its summary entry, the example networks for the figures, seconds taken."""
    t0 = time.perf_counter()
    ex: dict[str, Any] = {}
    n, ids, truth = len(d.motor_ids), d.motor_ids, d.truth_limbs
    fix = d.fixation
    _say(progress, f"{name}: clustering {len(fix)} fixation points")
    classes = _fixation_classes(fix, ks, seed, k_max_sv=25)
    x_std = _standardise(d.X)
    entry: dict[str, Any] = {
        "info": d.info,
        "truth_limbs": truth,
        "mirrored": d.mirrored_truth,
        "clustering": {
            "silhouette_curve": classes["silhouette_curve"],
            "k_silhouette": classes["k"],
            "silhouette_score": classes["silhouette"],
            "singular_values": classes["singular_values"],
            "k_singular_values": classes["k_sv"],
        },
        "figure34": {m: {} for m in METHODS},
        "abs_correlation": {m: {} for m in METHODS},
        "network_effects": {m: {} for m in METHODS},
    }
    for grid in grids:
        g = _grid_name(grid)
        _say(progress, f"{name}: grid {g}, {restarts} restarts x {', '.join(METHODS)}")
        nets = _study_networks(
            x_std,
            fix,
            n,
            grid=tuple(grid),
            epochs=epochs,
            restarts=restarts,
            k_silhouette=classes["k"],
            seed=seed,
            rate=0.01,
            lvq_dtype=lvq_dtype,
        )
        for method, net in nets.items():
            corr = weight_correlation(net["joints"])
            scores = study_score(corr, ids, truth)
            abs_scores = study_score(np.abs(corr), ids, truth)
            if method == "SOM":
                w = net["weights"]
                eff = [network_effects(w[r, :, :n], w[r, :, n:]) for r in range(len(w))]
            else:
                eff = [
                    network_effects(net["joints"][r], _class_fixation(fix, net["targets"][r], net["labels"][r]))
                    if not net["diverged"][r]
                    else None
                    for r in range(len(net["joints"]))
                ]
            eff_scores = [
                score_against_truth(group_limbs(cosine_similarity(e), ids)[0], truth) if e is not None else np.nan
                for e in eff
            ]
            diverged = net.get("diverged", np.zeros(len(scores), dtype=bool))
            entry["figure34"][method][g] = {
                "mean": float(scores.mean()),
                "std": float(scores.std()),
                "scores": scores,
                # LVQ1 runs away when the classes overlap (see bhr_learning.lvq): counted, scored as trained.
                "diverged": int(diverged.sum()),
                "mean_converged": float(scores[~diverged].mean()) if (~diverged).any() else float("nan"),
            }
            entry["abs_correlation"][method][g] = {"mean": float(abs_scores.mean()), "std": float(abs_scores.std())}
            entry["network_effects"][method][g] = {
                "mean": float(np.nanmean(eff_scores)) if np.isfinite(eff_scores).any() else float("nan"),
                "std": float(np.nanstd(eff_scores)) if np.isfinite(eff_scores).any() else float("nan"),
            }
            if g == "7x7" or (method not in ex and grid == tuple(grids[0])):
                ex[method] = {
                    "grid": g,
                    "corr": corr[0],
                    "net": {k: (v[0] if isinstance(v, np.ndarray) else v) for k, v in net.items()},
                }
    _say(progress, f"{name}: data-level readouts and the learned body schema")
    entry["readouts"] = _data_readouts(d)
    learned = learn_body_schema(
        d.X, d.trial, ids, seed=seed, restarts=2, epochs=min(epochs, 30), view_extra=d.image_rotation, ks=ks
    )
    entry["body_schema"] = {
        "limbs": learned.limbs,
        "readout": learned.readout,
        "score": score_against_truth(learned.limbs, truth),
        "why": learned.evidence["readout"]["why"],
    }
    # The study's LVQS example (Figure 33, Table 2): one 7 x 7 network, long training.
    _say(progress, f"{name}: LVQS example, 7x7, {lvqs_example_epochs} epochs")
    targets = kmeans(fix, classes["k"], seed=seed).labels
    lvqs = train_lvq1(x_std[:, :n], targets, 49, epochs=lvqs_example_epochs, rate=0.01, seed=seed, dtype=lvq_dtype)
    corr = weight_correlation(lvqs.weights[0])
    ex["LVQS_example"] = {
        "corr": corr,
        "weights": lvqs.weights[0],
        "labels": lvqs.labels[0],
    }
    entry["lvqs_example"] = {
        "grid": "7x7",
        "epochs": lvqs_example_epochs,
        "rate": 0.01,
        "score": study_score(corr, ids, truth),
        "correlation": corr,
    }
    return entry, ex, time.perf_counter() - t0


def run_sweep(
    datasets: Mapping[str, BabblingData],
    out_dir: str | Path,
    *,
    restarts: int = 50,
    grids: Sequence[tuple[int, int]] = ((5, 5), (7, 7), (15, 15), (20, 20), (30, 30)),
    epochs: int = 100,
    seed: int = 0,
    progress: Progress | None = None,
    lvqs_example_epochs: int = 2000,
    lvq_dtype: type = np.float64,
    ks: Sequence[int] = range(2, 26),
    workers: int = 1,
) -> dict[str, Any]:
    """The study's Figure-34 experiment: SOM, LVQ, LVQS x grids x restarts on each babbling data set.

    Every network is scored with the study's readout exactly as described (row-wise highest off-diagonal
    correlation of the trained weight vectors' joint columns must be a motor of the same arm; the fraction
    of rows that pass), against the truth of the simulated world each data set came from. Beside it: the
    same test on ``|corr|``, the network-effects readout (SOM: the map from the weight vectors' joint
    columns to their fixation columns; LVQ: from the prototypes to their class's mean fixation point), the
    data-level ``effects`` and ``curvature`` readouts, and the body schema ``learn_body_schema`` writes.

    Parameters
    ----------
    datasets : mapping of str to BabblingData
        Named data sets, each with ``truth_limbs`` (e.g. ``{"study": ..., "independent": ...}``).
    out_dir : path
        Folder for the figures (PNG) and numbers (CSV / JSON); created if missing.
    restarts, grids, epochs
        The study's sweep: 50 restarts, grids 5x5 .. 30x30, 100 epochs.
    seed : int
        Base seed (the same seed gives the same files).
    progress : callable, optional
        Called with a short message per data set and grid.
    lvqs_example_epochs : int
        Epochs of the LVQS example network of Figure 33 and Table 2 (the study: 7 x 7, 2000 epochs, rate 0.01).
    lvq_dtype : numpy dtype
        Arithmetic of the LVQ training loop. float64 by default: a diverging LVQ1 network (see
        :mod:`bhr_learning.lvq`) stays finite there, as it would in the study's tool, and is scored as trained;
        float32 is faster on large networks but overflows on those.
    ks : sequence of int
        k range of the silhouette curve (the study's Figure 29: 2..25).
    workers : int
        Processes to spread the data sets over (1: this process). Same results either way.

    Returns
    -------
    dict
        The summary also written to ``summary.json``: per data set, method and grid the mean, standard
        deviation and per-restart scores, the other readouts, the clustering, the study's numbers beside them.

    Raises
    ------
    ValueError
        If a data set has no truth to score against.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary: dict[str, Any] = {
        "study": STUDY,
        "chance": CHANCE,
        "restarts": restarts,
        "epochs": epochs,
        "seed": seed,
        "grids": [list(g) for g in grids],
        "datasets": {},
    }
    examples: dict[str, dict[str, Any]] = {}
    timings: dict[str, float] = {}
    for name, d in datasets.items():
        if d.truth_limbs is None:
            raise ValueError(f"data set {name!r} has no truth_limbs to score against")
    kwargs = {
        "restarts": restarts,
        "grids": grids,
        "epochs": epochs,
        "seed": seed,
        "lvqs_example_epochs": lvqs_example_epochs,
        "lvq_dtype": lvq_dtype,
        "ks": list(ks),
    }
    if workers > 1 and len(datasets) > 1:
        # One process per data set (each single-threaded): the LVQ's sample loop is interpreter-bound,
        # so two cores train two data sets in the time of one. Progress messages come from the parent only.
        from concurrent.futures import ProcessPoolExecutor

        _say(progress, f"sweeping {len(datasets)} data sets in {workers} processes")
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = {name: pool.submit(_sweep_one, name, d, progress=None, **kwargs) for name, d in datasets.items()}
            results = {name: f.result() for name, f in futures.items()}
    else:
        results = {name: _sweep_one(name, d, progress=progress, **kwargs) for name, d in datasets.items()}
    for name, (entry, ex, seconds) in results.items():
        summary["datasets"][name] = entry
        examples[name] = ex
        timings[name] = seconds
    summary["seconds"] = timings
    _write_sweep_files(out, summary, datasets, examples, grids)
    return summary


def _write_sweep_files(
    out: Path,
    summary: dict[str, Any],
    datasets: Mapping[str, BabblingData],
    examples: dict[str, dict[str, Any]],
    grids: Sequence[tuple[int, int]],
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(summary["datasets"])
    gnames = [_grid_name(g) for g in grids]
    # Figure 34 numbers.
    with (out / "figure34.csv").open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(
            [
                "dataset",
                "method",
                "grid",
                "mean_score",
                "std",
                "restarts",
                "abs_corr_mean",
                "network_effects_mean",
                "diverged",
                "mean_converged",
            ]
        )
        for name in names:
            e = summary["datasets"][name]
            for m in METHODS:
                for g in gnames:
                    s = e["figure34"][m][g]
                    w.writerow(
                        [
                            name,
                            m,
                            g,
                            f"{s['mean']:.4f}",
                            f"{s['std']:.4f}",
                            len(s["scores"]),
                            f"{e['abs_correlation'][m][g]['mean']:.4f}",
                            f"{e['network_effects'][m][g]['mean']:.4f}",
                            s["diverged"],
                            f"{s['mean_converged']:.4f}",
                        ]
                    )
    (out / "figure34.json").write_text(
        json.dumps(_round({n: summary["datasets"][n]["figure34"] for n in names}), indent=1), encoding="utf-8"
    )
    fig, axes = plt.subplots(1, len(names), figsize=(6 * len(names), 4.2), squeeze=False, sharey=True)
    width = 0.8 / len(METHODS)
    for ax, name in zip(axes[0], names, strict=True):
        e = summary["datasets"][name]
        for i, m in enumerate(METHODS):
            means = [e["figure34"][m][g]["mean"] for g in gnames]
            stds = [e["figure34"][m][g]["std"] for g in gnames]
            ax.bar(np.arange(len(gnames)) + (i - 1) * width, means, width, yerr=stds, capsize=2, label=m)
        ax.axhline(CHANCE, color="k", ls="--", lw=1, label="chance (0.4)")
        schema = e["body_schema"]
        ax.axhline(schema["score"], color="tab:red", ls=":", lw=1.5, label=f"body schema ({schema['readout']} readout)")
        ax.set_xticks(np.arange(len(gnames)), gnames)
        ax.set_ylim(0, 1.05)
        ax.set_title(f"babbling: {name}")
        ax.set_xlabel("grid")
    axes[0][0].set_ylabel(f"mean study score ({summary['restarts']} restarts)")
    axes[0][-1].legend(loc="upper right", fontsize=8)
    fig.suptitle("Figure 34 (reproduced): fraction of correlation rows whose best partner is on the same arm")
    fig.tight_layout()
    fig.savefig(out / "figure34.png", dpi=110)
    plt.close(fig)
    # Figure 29: silhouette vs k; Figure 32: singular values.
    fig29, ax29 = plt.subplots(figsize=(6, 4))
    fig32, ax32 = plt.subplots(figsize=(6, 4))
    rows29, rows32 = [], []
    for name in names:
        c = summary["datasets"][name]["clustering"]
        ks = sorted(c["silhouette_curve"])
        ax29.plot(
            ks, [c["silhouette_curve"][k] for k in ks], marker="o", ms=3, label=f"{name} (k = {c['k_silhouette']})"
        )
        rows29 += [[name, k, f"{c['silhouette_curve'][k]:.4f}"] for k in ks]
        sv = np.asarray(c["singular_values"])
        ax32.semilogy(np.arange(1, len(sv) + 1), sv, marker="o", ms=3, label=f"{name} (k = {c['k_singular_values']})")
        rows32 += [[name, i + 1, f"{v:.6g}"] for i, v in enumerate(sv)]
    ax29.axhline(STUDY["silhouette_score"], color="k", ls=":", lw=1)
    ax29.plot([STUDY["silhouette_k"]], [STUDY["silhouette_score"]], "k*", ms=10, label="study (k = 10, 0.386)")
    ax29.set(xlabel="k", ylabel="mean silhouette", title="Figure 29: silhouette of k-means on the fixation points")
    ax29.legend(fontsize=8)
    fig29.tight_layout()
    fig29.savefig(out / "figure29.png", dpi=110)
    ax32.set(
        xlabel="index", ylabel="singular value", title="Figure 32: singular values of exp(-d^2/2) (standardised points)"
    )
    ax32.legend(fontsize=8)
    fig32.tight_layout()
    fig32.savefig(out / "figure32.png", dpi=110)
    plt.close(fig29)
    plt.close(fig32)
    for fname, header, rows in (
        ("figure29.csv", ["dataset", "k", "silhouette"], rows29),
        ("figure32.csv", ["dataset", "index", "singular_value"], rows32),
    ):
        with (out / fname).open("w", newline="", encoding="utf-8") as f:
            csv.writer(f).writerows([header, *rows])
    # Figure 14: fixation path.
    fig, axes = plt.subplots(1, len(names), figsize=(5 * len(names), 4.5), squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        d = datasets[name]
        sc = ax.scatter(d.fixation[:, 0], d.fixation[:, 1], c=d.trial, s=3, cmap="viridis")
        ax.plot(d.fixation[:, 0], d.fixation[:, 1], lw=0.3, color="grey")
        ax.invert_yaxis()
        ax.set(xlabel="x (px)", ylabel="y (px)", title=f"Figure 14: fixation path ({name})")
        fig.colorbar(sc, ax=ax, label="trial")
    fig.tight_layout()
    fig.savefig(out / "figure14.png", dpi=110)
    plt.close(fig)
    # Figures 28 (SOM component planes) and 33 (LVQS prototypes); Tables 1-2 (correlation matrices).
    fig28, axes28 = plt.subplots(len(names), 8, figsize=(16, 2.2 * len(names)), squeeze=False)
    fig33, axes33 = plt.subplots(1, len(names), figsize=(5 * len(names), 4.5), squeeze=False)
    for i, name in enumerate(names):
        d = datasets[name]
        ids = d.motor_ids
        labels = [f"q{m}" for m in ids] + ["x", "y"]
        som = examples[name].get("SOM")
        if som is not None:
            w = som["net"]["weights"]
            rows, cols = (int(v) for v in som["grid"].split("x"))
            for j in range(w.shape[1]):
                axes28[i][j].imshow(w[:, j].reshape(rows, cols), cmap="coolwarm")
                axes28[i][j].set_title(f"{name}: {labels[j]}", fontsize=8)
                axes28[i][j].axis("off")
            _write_matrix(out / f"table1_som_{name}.csv", som["corr"], ids)
        ex = examples[name]["LVQS_example"]
        order = np.argsort(ex["labels"], kind="stable")
        im = axes33[0][i].imshow(ex["weights"][order], aspect="auto", cmap="coolwarm")
        axes33[0][i].set_xticks(range(len(ids)), [f"q{m}" for m in ids])
        axes33[0][i].set(ylabel="prototype (sorted by class)", title=f"Figure 33: LVQS 7x7 prototypes ({name})")
        fig33.colorbar(im, ax=axes33[0][i], label="standardised angle")
        _write_matrix(out / f"table2_lvqs_{name}.csv", ex["corr"], ids)
    fig28.suptitle("Figure 28: SOM component planes (7x7, restart 0, standardised columns)")
    fig28.tight_layout()
    fig28.savefig(out / "figure28.png", dpi=100)
    fig33.tight_layout()
    fig33.savefig(out / "figure33.png", dpi=110)
    plt.close(fig28)
    plt.close(fig33)
    slim = {n: {k: v for k, v in e.items()} for n, e in summary["datasets"].items()}
    (out / "summary.json").write_text(json.dumps(_round({**summary, "datasets": slim}), indent=1), encoding="utf-8")


def _write_matrix(path: Path, matrix: np.ndarray, ids: Sequence[int]) -> None:
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["motor", *[f"M{m}" for m in ids]])
        for m, row in zip(ids, np.asarray(matrix), strict=True):
            w.writerow([f"M{m}", *[f"{v:.3f}" for v in row]])
