"""Stage 1 learning: from one babbling session to a body schema, and ``body_schema.yaml`` (ROS-free).

:func:`learn_body_schema` is what the robot does with its own babbling data (the ``learner`` node and CLI
call it): cluster the fixation points, train the study's networks (SOM, LVQ, LVQS), compute every readout of
:mod:`bhr_learning.stage1.body_schema` and keep the limbs of the readout the evidence supports.
:class:`BodySchema` is the file stage 1 hands on (:func:`write_body_schema`, :func:`read_body_schema`).
See docs/design.md, "Stage 1"; measurements: docs/findings.md, "Stage 1".
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from bhr_learning.stage1.body_schema import (
    best_partners,
    cosine_similarity,
    group_limbs,
    limbs_from_best_partners,
    network_effects,
    quadratic_effects,
    regression_effects,
    weight_correlation,
)
from bhr_learning.stage1.clustering import choose_k, kmeans, silhouette_curve, singular_value_estimate
from bhr_learning.stage1.limb_model import DEFAULT_MIN_Z, limb_model_readout
from bhr_learning.stage1.lvq import train_lvq1
from bhr_learning.stage1.som import train_som

__all__ = [
    "AUTO_READOUTS",
    "BODY_SCHEMA_VERSION",
    "METHODS",
    "BodySchema",
    "Stage1Result",
    "learn_body_schema",
    "read_body_schema",
    "write_body_schema",
]

#: The study's networks, in the order the sweep reports them.
METHODS = ("SOM", "LVQ", "LVQS")
#: Readouts ``learn_body_schema`` accepts.
AUTO_READOUTS = ("auto", "limb_model", "curvature", "effects", "study")
#: Layout version of ``body_schema.yaml`` (files written before the field existed have this layout too).
BODY_SCHEMA_VERSION = 2

Progress = Callable[[str], None]


def say(progress: Progress | None, message: str) -> None:
    """Pass ``message`` to ``progress`` when there is one."""
    if progress is not None:
        progress(message)


def standardise(x: np.ndarray) -> np.ndarray:
    """Columns to zero mean and unit variance (constant columns only centred)."""
    sd = x.std(0)
    return (x - x.mean(0)) / np.where(sd > 0, sd, 1.0)


def plain_numbers(a: Any, digits: int = 4) -> Any:
    """Plain, rounded Python numbers (for YAML / JSON)."""
    if isinstance(a, np.ndarray):
        return plain_numbers(a.tolist(), digits)
    if isinstance(a, list | tuple):
        return [plain_numbers(v, digits) for v in a]
    if isinstance(a, dict):
        return {str(k): plain_numbers(v, digits) for k, v in a.items()}
    if isinstance(a, np.integer | int) and not isinstance(a, bool):
        return int(a)
    if isinstance(a, np.floating | float):
        v = float(a)
        return round(v, digits) if math.isfinite(v) else None
    if isinstance(a, np.bool_):
        return bool(a)
    return a


def read_document(path: Path, what: str, parse: Callable[[str], Any], language: str, errors: type[Exception]) -> Any:
    """The parsed text of a file; a ValueError names the file and what went wrong (unreadable, malformed)."""
    try:
        return parse(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ValueError(f"{path}: cannot read the {what} ({exc.strerror})") from None
    except errors as exc:
        raise ValueError(f"{path}: not valid {language} ({exc})") from None


@dataclass
class Stage1Result:
    """What stage 1 learned from one babbling session.

    Attributes
    ----------
    limbs : list of list of int or None
        Motor ids of each limb found (each sorted; limbs ordered by their smallest id); None when the readout
        is undecided (``evidence['readout']['why']`` says why).
    readout : str
        The readout the limbs come from (``limb_model``, ``curvature``, ``effects`` or ``study``).
    motor_ids : list of int
        The joint columns' motor ids.
    evidence : dict
        Everything the decision rests on: the silhouette curve and chosen k, the singular values, each
        readout's matrix, limbs and separation, the study's correlation matrices per method, why this
        readout was chosen, and warnings.
    """

    limbs: list[list[int]] | None
    readout: str
    motor_ids: list[int]
    evidence: dict[str, Any] = field(default_factory=dict)

    @property
    def decided(self) -> bool:
        """True when the limbs were found; False when the readout could not tell."""
        return self.limbs is not None

    def body_schema(self) -> BodySchema:
        """What ``body_schema.yaml`` holds of this result (the evidence as plain, rounded numbers)."""
        return BodySchema(
            limbs=None if self.limbs is None else [[int(m) for m in limb] for limb in self.limbs],
            readout=self.readout,
            motor_ids=[int(m) for m in self.motor_ids],
            evidence=plain_numbers(self.evidence),
        )


@dataclass
class BodySchema:
    """``body_schema.yaml``, the file stage 1 hands on: which motors form which limb, with the evidence.

    Attributes
    ----------
    limbs : list of list of int or None
        Motor ids of each limb (in the file: ``limb_1``, ``limb_2``, ... in this order), or None when stage 1
        was undecided (in the file: ``limbs: undecided``, with ``why``).
    readout : str or None
        The readout the limbs come from (``limb_model``, ``curvature``, ``effects`` or ``study``; None if the
        file has none).
    motor_ids : list of int
        The joint columns' motor ids: the row and column order of the evidence's matrices.
    evidence : dict
        What the decision rests on (see :class:`Stage1Result`), as plain numbers.
    version : int
        The file's layout version (:data:`BODY_SCHEMA_VERSION`).
    """

    limbs: list[list[int]] | None
    readout: str | None
    motor_ids: list[int]
    evidence: dict[str, Any] = field(default_factory=dict)
    version: int = BODY_SCHEMA_VERSION

    @property
    def decided(self) -> bool:
        """True when the file holds limbs; False when stage 1 could not tell."""
        return self.limbs is not None

    @property
    def why(self) -> str:
        """Why the readout decided as it did (``evidence['readout']['why']``; '' in files without it)."""
        readout = self.evidence.get("readout") if isinstance(self.evidence, dict) else None
        return str(readout.get("why", "")) if isinstance(readout, dict) else ""

    @property
    def confidence(self) -> float | None:
        """The limb model's confidence (None for files from another readout)."""
        model = self.evidence.get("limb_model") if isinstance(self.evidence, dict) else None
        value = model.get("confidence") if isinstance(model, dict) else None
        return float(value) if isinstance(value, int | float) else None

    def to_yaml_dict(self) -> dict[str, Any]:
        """The file's content: the version, the limbs, then the evidence."""
        if self.limbs is None:
            limbs: Any = "undecided"
        else:
            limbs = [{"name": f"limb_{i + 1}", "motors": [int(m) for m in limb]} for i, limb in enumerate(self.limbs)]
        schema: dict[str, Any] = {"limbs": limbs, "decided": self.decided}
        if self.confidence is not None:
            schema["confidence"] = round(self.confidence, 3)
        if not self.decided:
            schema["why"] = self.why
        return {
            "version": int(self.version),
            "body_schema": {
                **schema,
                "readout": self.readout,
                "motor_ids": [int(m) for m in self.motor_ids],
            },
            "evidence": plain_numbers(self.evidence),
        }

    def write(self, path: str | Path) -> None:
        """Write the file (human-readable YAML with a comment header); creates the folder."""
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        header = (
            "# Body schema learned in stage 1 (motor babbling): which motors form which limb.\n"
            "# body_schema.limbs come from the readout named in body_schema.readout; evidence holds the numbers\n"
            "# the decision rests on (matrices are rows/columns in motor_ids order).\n"
        )
        text = yaml.safe_dump(self.to_yaml_dict(), sort_keys=False, default_flow_style=None, width=120)
        p.write_text(header + text, encoding="utf-8")

    @classmethod
    def read(cls, path: str | Path) -> BodySchema:
        """Read the file back.

        Raises
        ------
        ValueError
            If the file is not a body schema (naming what is missing) or has a newer layout version.
        """
        p = Path(path)
        data = read_document(p, "body schema", yaml.safe_load, "YAML", yaml.YAMLError)
        if not isinstance(data, dict) or not isinstance(data.get("body_schema"), dict):
            raise ValueError(f"{p}: expected a mapping with key 'body_schema'")
        version = data.get("version", BODY_SCHEMA_VERSION)
        if not isinstance(version, int) or isinstance(version, bool) or not 1 <= version <= BODY_SCHEMA_VERSION:
            raise ValueError(f"{p}: body schema version {version!r}; this code reads versions 1..{BODY_SCHEMA_VERSION}")
        schema = data["body_schema"]
        limbs_raw = schema.get("limbs")
        if limbs_raw == "undecided":
            limbs = None
        elif isinstance(limbs_raw, list) and all(isinstance(li, dict) and "motors" in li for li in limbs_raw):
            limbs = [[int(m) for m in li["motors"]] for li in limbs_raw]
        else:
            raise ValueError(f"{p}: body_schema.limbs must be 'undecided' or a list of {{name, motors}} mappings")
        return cls(
            limbs=limbs,
            readout=schema.get("readout"),
            motor_ids=[int(m) for m in schema.get("motor_ids", [])],
            evidence=data.get("evidence", {}),
            version=version,
        )


def fixation_classes(fix: np.ndarray, ks: Sequence[int], seed: int, k_max_sv: int) -> dict[str, Any]:
    """The silhouette curve over ``ks``, its k, the similarity matrix's singular values and their k, and the
    k-means labels of every k (``labels``: the LVQ's targets)."""
    labels = {int(k): kmeans(fix, int(k), seed=seed).labels for k in ks}
    curve = silhouette_curve(fix, list(ks), seed=seed, labels=labels)
    k = choose_k(curve)
    values, k_sv = singular_value_estimate(fix, k_max=k_max_sv)
    return {
        "silhouette_curve": curve,
        "k": k,
        "silhouette": curve[k],
        "singular_values": values,
        "k_sv": k_sv,
        "labels": labels,
    }


def _lvq_targets(
    fix: np.ndarray, ks: Sequence[int], seed: int, known: Mapping[int, np.ndarray] | None = None
) -> tuple[np.ndarray, list[int]]:
    """k-means targets per restart: ``(R, N)`` labels for the listed k (``known`` labels reused, one k-means per
    other k)."""
    cache = dict(known or {})
    for k in set(ks) - set(cache):
        cache[k] = kmeans(fix, k, seed=seed).labels
    return np.stack([cache[k] for k in ks]), list(ks)


def study_networks(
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
    class_labels: Mapping[int, np.ndarray] | None = None,
) -> dict[str, dict[str, Any]]:
    """Train the study's networks on one data set; joint-column weights and what the readouts need.

    ``class_labels`` (k -> k-means labels of ``fix`` with ``seed``, e.g. :func:`fixation_classes`' ``labels``)
    saves the LVQ's clusterings."""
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
        targets, _ = _lvq_targets(fix, all_ks, seed, class_labels)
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


def class_fixation(fix: np.ndarray, targets: np.ndarray, labels: np.ndarray) -> np.ndarray:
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


def _study_readout(
    x: np.ndarray,
    fix: np.ndarray,
    q: np.ndarray,
    ids: list[int],
    seed: int,
    ks: Sequence[int],
    grid: tuple[int, int],
    epochs: int,
    restarts: int,
    lvq_rate: float,
    progress: Progress | None,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The study's pipeline on one session: the clustering's evidence and each network's correlation readout."""
    n = len(ids)
    say(progress, f"clustering {len(x)} fixation points (k = {min(ks)}..{max(ks)})")
    classes = fixation_classes(fix, ks, seed, k_max_sv=max(ks))
    say(progress, f"silhouette k = {classes['k']} ({classes['silhouette']:.3f}); training SOM, LVQ, LVQS {grid}")
    x_std = standardise(x)
    nets = study_networks(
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
    clustering = {
        "distance_scaling": "fixation points standardised per coordinate before s(i,j) = exp(-d^2 / 2)",
        "silhouette_curve": classes["silhouette_curve"],
        "k_silhouette": classes["k"],
        "silhouette_score": classes["silhouette"],
        "singular_values": classes["singular_values"],
        "k_singular_values": classes["k_sv"],
    }
    networks = {"networks": {"grid": list(grid), "epochs": epochs, "restarts": restarts, "lvq_rate": lvq_rate}}
    return clustering, {**networks, **study, "som_weights": nets["SOM"]["weights"][0]}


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
    limb_sizes: Sequence[int] | None = None,
    study: bool = True,
    min_confidence: float = DEFAULT_MIN_Z,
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
        ``auto`` (the ``limb_model``, see the notes), or force ``curvature``, ``effects`` or ``study`` (the
        study's readout of the LVQS network).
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
        Force the number of limbs of the ``effects`` and ``curvature`` readouts (default: from the data, see
        :func:`~bhr_learning.stage1.body_schema.group_limbs`).
    limb_sizes : sequence of int, optional
        Joints per limb the robot description believes in (e.g. ``[3, 3]``): the limb model then only weighs
        groupings whose smaller limb has such a size. Default: every split into two limbs.
    study : bool
        Also cluster the fixation points and train the study's networks (reported, never deciding); False
        skips them (the offline evaluation over many worlds).
    min_confidence : float
        The limb model's confidence below which the schema is undecided
        (:data:`~bhr_learning.stage1.limb_model.DEFAULT_MIN_Z`).

    Returns
    -------
    Stage1Result

    Raises
    ------
    ValueError
        For malformed data or an unknown readout (listing the valid ones).

    Notes
    -----
    With ``readout="auto"`` the body schema comes from the limb model
    (:func:`~bhr_learning.stage1.limb_model.limb_model_readout`): every grouping of the motors into two limbs
    is fitted as "each limb moves the view through one scalar of its own" and scored on held-out trials; the
    best grouping is kept when it wins clearly (its confidence reaches ``min_confidence`` and the simpler
    one-direction model agrees), else the schema is undecided (``limbs`` None, with why). It assumes no start
    pose, wiring, mounting or proportions. The other readouts are computed and reported every time, never
    deciding: ``curvature`` (second-order effects; right only near the all-zero crawl pose), ``effects``
    (linear effects; needs one sign convention per arm) and the study's correlation readout, whose best
    partners copy the babbling schedule (``evidence['study'][method]['agreement_with_schedule']``).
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
    study_evidence: dict[str, Any] = {}
    clustering: dict[str, Any] = {}
    if study:
        settings = (seed, ks, grid, epochs, restarts, lvq_rate)
        clustering, study_evidence = _study_readout(x, fix, q, ids, *settings, progress)
    say(progress, "effect readouts")
    view = fix if view_extra is None else np.concatenate([fix, np.asarray(view_extra, float).reshape(len(x), -1)], 1)
    if not np.all(np.isfinite(view)):
        raise ValueError("view_extra: expected finite values")
    view_scaled = view / np.where(view.std(0) > 0, view.std(0), 1.0)
    effects = regression_effects(q, view_scaled, trial)
    eff_sim = cosine_similarity(effects)
    eff_limbs, eff_quality = group_limbs(eff_sim, ids, n_limbs=n_limbs)
    quad = quadratic_effects(q, view, trial)
    curv_sim = cosine_similarity(quad.curvature)
    curv_limbs, curv_quality = group_limbs(curv_sim, ids, n_limbs=n_limbs)
    say(progress, "limb model: every grouping into two limbs, scored on held-out trials")
    model = limb_model_readout(q, view, trial, ids, min_confidence=min_confidence, limb_sizes=limb_sizes)
    effects_evidence: dict[str, Any] = {"matrix": eff_sim, "effect_vectors": effects, "limbs": eff_limbs, **eff_quality}
    som = study_evidence.pop("som_weights", None)
    if som is not None:
        effects_evidence["som_network_effects_cosine"] = cosine_similarity(network_effects(som[:, :n], som[:, n:]))
    evidence: dict[str, Any] = {
        "rows": len(x),
        "trials": len(np.unique(trial)),
        "view_features": ["fixation_x", "fixation_y"] + [f"extra_{i}" for i in range(view.shape[1] - 2)],
        "limb_model": {
            "decided": model.decided,
            "confidence": model.confidence,
            "min_confidence": model.min_confidence,
            "best": model.best.limbs,
            "runner_up": model.runner_up.limbs,
            "rank1_best": model.rank1_best,
            "independence": model.independence,
            "folds": model.folds,
            "limb_sizes": None if limb_sizes is None else sorted({int(s) for s in limb_sizes}),
            "why": model.why,
            "groupings": [
                {"limbs": g.limbs, "heldout_error": g.heldout_error, "fit_error": g.fit_error} for g in model.groupings
            ],
        },
        "schedule_correlation": weight_correlation(q),
        "effects": effects_evidence,
        "curvature": {
            "matrix": curv_sim,
            "curvature_vectors": quad.curvature,
            "limbs": curv_limbs,
            "identifiable": quad.curvature_identifiable,
            **curv_quality,
        },
        "warnings": [],
    }
    if study:
        evidence["clustering"] = clustering
        evidence["study"] = study_evidence
    if view.shape[1] < 3:
        evidence["warnings"].append(
            "the view has no image rotation (egomotion/rotation not recorded): the fixation shift alone often "
            "cannot tell the arms apart, so the limb model may stay undecided"
        )
    if readout in ("auto", "limb_model"):
        chosen, limbs, why = "limb_model", model.limbs, model.why
    elif readout == "study":
        if not study:
            raise ValueError("readout='study' needs study=True (the study's networks)")
        chosen, limbs, why = "study", study_evidence["LVQS"]["limbs_consensus"], f"readout forced to {readout!r}"
    else:
        chosen, why = readout, f"readout forced to {readout!r}"
        limbs = {"curvature": curv_limbs, "effects": eff_limbs}[readout]
    evidence["readout"] = {"chosen": chosen, "why": why}
    evidence["seconds"] = time.perf_counter() - started
    if limbs is None:
        say(progress, f"body schema undecided: {why}")
    else:
        say(progress, f"limbs {limbs} from the {chosen} readout")
    return Stage1Result(limbs=limbs, readout=chosen, motor_ids=ids, evidence=evidence)


def write_body_schema(result: Stage1Result | BodySchema, path: str | Path) -> None:
    """Write ``body_schema.yaml``: the limbs as lists of motor ids, then the evidence (human-readable)."""
    schema = result.body_schema() if isinstance(result, Stage1Result) else result
    schema.write(path)


def read_body_schema(path: str | Path) -> BodySchema:
    """Read ``body_schema.yaml`` (see :meth:`BodySchema.read`)."""
    return BodySchema.read(path)
