"""The study's Figure-34 sweep: SOM, LVQ and LVQS x grids x restarts on babbling data sets, with its files.

:func:`run_sweep` scores every network with the study's readout against the truth each data set carries
(the caller builds the data sets, e.g. with ``bhr_ws.sim_world``), beside the other readouts, and writes the
study's figures and tables (Figures 14, 28, 29, 32, 33, 34; Tables 1-2) and ``summary.json``
(:class:`SweepSummary`). See docs/design.md, "Stage 1"; measurements: docs/findings.md, "Stage 1".
"""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from bhr_learning.stage1.babbling import BabblingData
from bhr_learning.stage1.body_schema import (
    cosine_similarity,
    group_limbs,
    network_effects,
    quadratic_effects,
    regression_effects,
    score_against_truth,
    study_score,
    weight_correlation,
)
from bhr_learning.stage1.learn import (
    METHODS,
    Progress,
    class_fixation,
    fixation_classes,
    learn_body_schema,
    plain_numbers,
    read_document,
    say,
    standardise,
    study_networks,
)
from bhr_learning.stage1.lvq import train_lvq1

__all__ = [
    "CHANCE",
    "STUDY",
    "SUMMARY_FILE",
    "SWEEP_SUMMARY_VERSION",
    "SweepDataset",
    "SweepSummary",
    "read_sweep_summary",
    "run_sweep",
]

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
#: The sweep's numbers, in its output folder.
SUMMARY_FILE = "summary.json"
#: Layout version of ``summary.json`` (files written before the field existed have this layout too).
SWEEP_SUMMARY_VERSION = 1


@dataclass
class SweepDataset:
    """One data set's entry of ``summary.json`` (plain numbers; grids named ``"7x7"``)."""

    #: How the session was made (:attr:`BabblingData.info`).
    info: dict[str, Any]
    #: Motor ids of each arm in the world the data came from, and the mirrored ones.
    truth_limbs: list[list[int]]
    mirrored: list[int]
    #: Silhouette curve (keys k), chosen k and score, singular values and their k (Figures 29, 32).
    clustering: dict[str, Any]
    #: Per method and grid: mean, std and per-restart study scores, diverged networks (Figure 34).
    figure34: dict[str, dict[str, Any]]
    #: The same test on ``|corr|``, and the network-effects readout, per method and grid (mean, std; for the
    #: readout also the map's rank and ``unable``: why it cannot separate two arms, or None).
    abs_correlation: dict[str, dict[str, Any]]
    network_effects: dict[str, dict[str, Any]]
    #: Data-level ``effects[...]`` and ``curvature[...]`` readouts: limbs, score, row score, margin, matrix.
    readouts: dict[str, dict[str, Any]]
    #: The body schema ``learn_body_schema`` finds on this data set: limbs, readout, score, why.
    body_schema: dict[str, Any]
    #: The study's LVQS example (Figure 33, Table 2): grid, epochs, rate, score, correlation.
    lvqs_example: dict[str, Any]


@dataclass
class SweepSummary:
    """``summary.json`` of the sweep's folder: the settings, the study's numbers and every data set's results."""

    study: dict[str, Any]
    chance: float
    restarts: int
    epochs: int
    seed: int
    grids: list[list[int]]
    datasets: dict[str, SweepDataset]
    #: Seconds each data set took.
    seconds: dict[str, float] = field(default_factory=dict)
    version: int = SWEEP_SUMMARY_VERSION

    @classmethod
    def from_dict(cls, data: Any, source: str = "summary") -> SweepSummary:
        """The summary from its JSON content; a ValueError names what is missing."""
        if not isinstance(data, dict):
            raise ValueError(f"{source}: expected a JSON object, found {type(data).__name__}")
        version = data.get("version", SWEEP_SUMMARY_VERSION)
        if not isinstance(version, int) or isinstance(version, bool) or not 1 <= version <= SWEEP_SUMMARY_VERSION:
            raise ValueError(f"{source}: sweep summary version {version!r}; this code reads 1..{SWEEP_SUMMARY_VERSION}")
        top = [f.name for f in fields(cls) if f.name not in ("datasets", "seconds", "version")]
        missing = [k for k in [*top, "datasets"] if k not in data]
        if missing or not isinstance(data["datasets"], dict):
            raise ValueError(f"{source}: expected keys {', '.join(missing) or 'datasets'} (datasets a mapping)")
        entries = {}
        for name, entry in data["datasets"].items():
            keys = [f.name for f in fields(SweepDataset)]
            absent = [k for k in keys if not isinstance(entry, dict) or k not in entry]
            if absent:
                raise ValueError(f"{source}: datasets.{name} lacks {', '.join(absent)}")
            entries[name] = SweepDataset(**{k: entry[k] for k in keys})
        return cls(**{k: data[k] for k in top}, datasets=entries, seconds=data.get("seconds", {}), version=version)

    def to_dict(self) -> dict[str, Any]:
        """The JSON content (plain, rounded numbers)."""
        out = {"version": self.version}
        out.update({f.name: getattr(self, f.name) for f in fields(self) if f.name != "version"})
        out["datasets"] = {n: {f.name: getattr(e, f.name) for f in fields(e)} for n, e in self.datasets.items()}
        return plain_numbers(out)

    def write(self, path: str | Path) -> None:
        """Write ``summary.json``."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=1), encoding="utf-8")

    @classmethod
    def read(cls, path: str | Path) -> SweepSummary:
        """Read ``summary.json``; a ValueError names the file and what is wrong."""
        p = Path(path)
        return cls.from_dict(read_document(p, "sweep summary", json.loads, "JSON", json.JSONDecodeError), str(p))


def read_sweep_summary(path: str | Path) -> SweepSummary:
    """Read the sweep's ``summary.json`` (see :meth:`SweepSummary.read`)."""
    return SweepSummary.read(path)


def _grid_name(grid: Sequence[int]) -> str:
    return f"{int(grid[0])}x{int(grid[1])}"


def _rank(matrix: np.ndarray) -> int:
    """Numerical rank of a map (singular values above 1e-9 of the largest)."""
    sv = np.linalg.svd(np.asarray(matrix, dtype=float), compute_uv=False)
    return int((sv > 1e-9 * sv.max()).sum()) if sv.size and np.isfinite(sv).all() and sv.max() > 0 else 0


def _effects_unable(rank: int, ks: Sequence[int] | None) -> str | None:
    """Why the network-effects readout cannot separate two arms (None when it can, in principle).

    The readout groups the joints by the signed cosine of their columns of the fitted map ``J``; with a
    rank-1 ``J`` every column is parallel, every cosine is +-1 and the grouping follows the columns' signs
    only. An LVQ prototype's view target is its class's mean fixation point, so ``k`` classes span at most
    ``k - 1`` dimensions: ``k = 2`` (the silhouette's k on these sessions) always gives rank 1.
    """
    if rank > 1:
        return None
    if ks is not None and len(ks) and max(ks) <= 2:
        return (
            f"structurally unable: the view targets are the means of k = {max(ks)} fixation classes, so the "
            f"joints-to-view map has rank k - 1 = 1 (every joint's effect parallel, cosines +-1)"
        )
    return f"structurally unable: the joints-to-view map has rank {rank} (every joint's effect parallel, cosines +-1)"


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
    limb_sizes: Sequence[int] | None,
) -> tuple[dict[str, Any], dict[str, Any], float]:
    """One data set of the sweep: its summary entry, the example networks for the figures, seconds taken."""
    t0 = time.perf_counter()
    ex: dict[str, Any] = {}
    n, ids, truth = len(d.motor_ids), d.motor_ids, d.truth_limbs
    fix = d.fixation
    say(progress, f"{name}: clustering {len(fix)} fixation points")
    classes = fixation_classes(fix, ks, seed, k_max_sv=25)
    x_std = standardise(d.X)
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
        say(progress, f"{name}: grid {g}, {restarts} restarts x {', '.join(METHODS)}")
        nets = study_networks(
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
            class_labels=classes["labels"],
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
                    network_effects(net["joints"][r], class_fixation(fix, net["targets"][r], net["labels"][r]))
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
                # LVQ1 runs away when the classes overlap (see bhr_learning.stage1.lvq): counted, scored as trained.
                "diverged": int(diverged.sum()),
                "mean_converged": float(scores[~diverged].mean()) if (~diverged).any() else float("nan"),
            }
            entry["abs_correlation"][method][g] = {"mean": float(abs_scores.mean()), "std": float(abs_scores.std())}
            rank = max((_rank(e) for e in eff if e is not None), default=0)
            entry["network_effects"][method][g] = {
                "mean": float(np.nanmean(eff_scores)) if np.isfinite(eff_scores).any() else float("nan"),
                "std": float(np.nanstd(eff_scores)) if np.isfinite(eff_scores).any() else float("nan"),
                "rank": rank,
                "unable": _effects_unable(rank, net.get("ks")),
            }
            if g == "7x7" or (method not in ex and grid == tuple(grids[0])):
                ex[method] = {
                    "grid": g,
                    "corr": corr[0],
                    "net": {k: (v[0] if isinstance(v, np.ndarray) else v) for k, v in net.items()},
                }
    say(progress, f"{name}: data-level readouts and the learned body schema")
    entry["readouts"] = _data_readouts(d)
    learned = learn_body_schema(
        d.X, d.trial, ids, seed=seed, view_extra=d.image_rotation, limb_sizes=limb_sizes, study=False
    )
    entry["body_schema"] = {
        "limbs": learned.limbs,
        "readout": learned.readout,
        "decided": learned.decided,
        # An undecided schema finds no limb: it scores 0, never chance.
        "score": score_against_truth(learned.limbs, truth) if learned.decided else 0.0,
        "why": learned.evidence["readout"]["why"],
    }
    # The study's LVQS example (Figure 33, Table 2): one 7 x 7 network, long training.
    say(progress, f"{name}: LVQS example, 7x7, {lvqs_example_epochs} epochs")
    targets = classes["labels"][classes["k"]]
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
    limb_sizes: Sequence[int] | None = None,
) -> dict[str, Any]:
    """The study's Figure-34 experiment: SOM, LVQ, LVQS x grids x restarts on each babbling data set.

    Every network is scored with the study's readout exactly as described (row-wise highest off-diagonal
    correlation of the trained weight vectors' joint columns must be a motor of the same arm; the fraction
    of rows that pass), against the truth of the simulated world each data set came from. Beside it: the
    same test on ``|corr|``, the network-effects readout (SOM: the map from the weight vectors' joint
    columns to their fixation columns; LVQ: from the prototypes to their class's mean fixation point, which
    with k = 2 classes is a rank-1 map and is labelled structurally unable to separate two arms), the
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
        :mod:`bhr_learning.stage1.lvq`) stays finite there, as it would in the study's tool, and is scored as trained;
        float32 is faster on large networks but overflows on those.
    ks : sequence of int
        k range of the silhouette curve (the study's Figure 29: 2..25).
    workers : int
        Processes to spread the data sets over (1: this process). Same results either way.
    limb_sizes : sequence of int, optional
        Joints per limb the robot description believes in, for the body schema each data set is given
        (:func:`~bhr_learning.stage1.learn.learn_body_schema`).

    Returns
    -------
    dict
        The summary also written to ``summary.json`` (read it back with :func:`read_sweep_summary`): per data
        set, method and grid the mean, standard deviation and per-restart scores, the other readouts, the
        clustering, the study's numbers beside them.

    Raises
    ------
    ValueError
        If a data set has no truth to score against.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary: dict[str, Any] = {
        "version": SWEEP_SUMMARY_VERSION,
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
        "limb_sizes": None if limb_sizes is None else list(limb_sizes),
    }
    if workers > 1 and len(datasets) > 1:
        # One process per data set (each single-threaded): the LVQ's sample loop is interpreter-bound,
        # so two cores train two data sets in the time of one. Progress messages come from the parent only.
        say(progress, f"sweeping {len(datasets)} data sets in {workers} processes")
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
                "network_effects_unable",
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
                            e["network_effects"][m][g].get("unable") or "",
                        ]
                    )
    (out / "figure34.json").write_text(
        json.dumps(plain_numbers({n: summary["datasets"][n]["figure34"] for n in names}), indent=1), encoding="utf-8"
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
    SweepSummary.from_dict(summary).write(out / SUMMARY_FILE)


def _write_matrix(path: Path, matrix: np.ndarray, ids: Sequence[int]) -> None:
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["motor", *[f"M{m}" for m in ids]])
        for m, row in zip(ids, np.asarray(matrix), strict=True):
            w.writerow([f"M{m}", *[f"{v:.3f}" for v in row]])
