"""Stage 1 readouts: from trained networks or babbling data to a body schema (which motors form which limb).

Nothing here knows the wiring: motor ids label the joint columns; only :func:`study_score` and
:func:`score_against_truth` take a truth map, for reporting. Readouts (``READOUTS``):

``study``
    The 6 x 6 correlation of the trained weights' joint columns (:func:`weight_correlation`); a row passes
    when its best partner is a motor of the same arm (:func:`best_partners`, :func:`study_score`); limbs are
    the groups of the best-partner graph (:func:`limbs_from_best_partners`).
``effects``
    Each joint's linear effect on the view (:func:`regression_effects`, or from a network's prototypes,
    :func:`network_effects`), compared by signed cosine and grouped by average linkage (:func:`group_limbs`);
    assumes joints of one arm moving "positive" push the view the same way.
``curvature``
    Each joint's second-order effect (:func:`quadratic_effects`), sign-free under a mirrored servo, grouped
    as above; identifiable only from babbling that separates the joints' squares (``independent``), which
    :attr:`QuadraticEffects.curvature_identifiable` reports.

See docs/design.md, "Stage 1: babbling to a body schema".
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "READOUTS",
    "QuadraticEffects",
    "best_partners",
    "cosine_similarity",
    "group_limbs",
    "limbs_from_best_partners",
    "network_effects",
    "quadratic_effects",
    "regression_effects",
    "row_passes",
    "score_against_truth",
    "study_score",
    "weight_correlation",
]

READOUTS = ("study", "effects", "curvature")


def weight_correlation(weights: np.ndarray) -> np.ndarray:
    """Correlation matrix of the weight vectors' columns (the study's Tables 1-2).

    Parameters
    ----------
    weights : numpy.ndarray
        ``(P, n)`` the joint columns of one network's P weight vectors, or ``(R, P, n)`` for R networks.

    Returns
    -------
    numpy.ndarray
        ``(n, n)`` or ``(R, n, n)`` Pearson correlations; a column that never varies correlates 0 with
        every other (and 1 with itself).
    """
    w = np.asarray(weights, dtype=float)
    single = w.ndim == 2
    w = w[None] if single else w
    c = w - w.mean(1, keepdims=True)
    cov = np.matmul(np.swapaxes(c, 1, 2), c)
    sd = np.sqrt(np.einsum("rii->ri", cov))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / (sd[:, :, None] * sd[:, None, :])
    corr = np.where(np.isfinite(corr), corr, 0.0)
    idx = np.arange(corr.shape[1])
    corr[:, idx, idx] = 1.0
    return corr[0] if single else corr


def best_partners(matrix: np.ndarray) -> np.ndarray:
    """For each row, the column of the highest value besides the diagonal (ties: the lowest column).

    Works on ``(n, n)`` or a stack ``(R, n, n)``; NaN counts as the lowest value.
    """
    m = np.array(matrix, dtype=float)
    n = m.shape[-1]
    m[..., np.arange(n), np.arange(n)] = -np.inf
    m = np.where(np.isnan(m), -np.inf, m)
    return m.argmax(-1)


def _limb_of(truth_limbs: Sequence[Sequence[int]]) -> dict[int, int]:
    limb_of = {}
    for i, limb in enumerate(truth_limbs):
        for motor in limb:
            if motor in limb_of:
                raise ValueError(f"motor {motor} is in more than one limb of {truth_limbs}")
            limb_of[int(motor)] = i
    return limb_of


def row_passes(matrix: np.ndarray, motor_ids: Sequence[int], truth_limbs: Sequence[Sequence[int]]) -> np.ndarray:
    """The study's per-row test: is each row's best partner a motor of the same limb? (truth: scoring only)

    Returns
    -------
    numpy.ndarray
        ``(n,)`` or ``(R, n)`` booleans. A motor on no limb of ``truth_limbs`` fails its row.
    """
    limb_of = _limb_of(truth_limbs)
    ids = [int(i) for i in motor_ids]
    limb = np.array([limb_of.get(i, -1 - k) for k, i in enumerate(ids)])
    partner = best_partners(matrix)
    return (limb[partner] == limb) & (limb >= 0)


def study_score(matrix: np.ndarray, motor_ids: Sequence[int], truth_limbs: Sequence[Sequence[int]]) -> np.ndarray:
    """The study's run score: the fraction of rows that pass :func:`row_passes` (1.0 when all do).

    Returns a float for one matrix, ``(R,)`` for a stack. Random guessing scores 0.4 on two arms of three
    (2 of the 5 other motors share the row's arm).
    """
    passes = row_passes(matrix, motor_ids, truth_limbs)
    score = passes.mean(-1)
    return float(score) if np.ndim(score) == 0 else score


def score_against_truth(limbs: Sequence[Sequence[int]], truth_limbs: Sequence[Sequence[int]]) -> float:
    """Fraction of motors whose found limb is exactly their true limb (same set of motors).

    1.0 when the body schema equals the truth; a motor missing from ``limbs`` counts as wrong. For
    reporting only: the learner never sees ``truth_limbs``.
    """
    truth = {int(m): frozenset(int(x) for x in limb) for limb in truth_limbs for m in limb}
    found = {int(m): frozenset(int(x) for x in limb) for limb in limbs for m in limb}
    if not truth:
        raise ValueError("truth_limbs is empty")
    return float(np.mean([found.get(m) == limb for m, limb in truth.items()]))


def limbs_from_best_partners(matrix: np.ndarray, motor_ids: Sequence[int]) -> list[list[int]]:
    """Limbs as the connected groups of the graph linking every motor to its row's best partner.

    Returns
    -------
    list of list of int
        Groups of motor ids, each sorted, ordered by their smallest id.
    """
    ids = [int(i) for i in motor_ids]
    partner = best_partners(matrix)
    parent = list(range(len(ids)))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for i, j in enumerate(partner):
        parent[find(i)] = find(int(j))
    groups: dict[int, list[int]] = {}
    for i in range(len(ids)):
        groups.setdefault(find(i), []).append(ids[i])
    return sorted((sorted(g) for g in groups.values()), key=lambda g: g[0])


def group_limbs(
    similarity: np.ndarray, motor_ids: Sequence[int], *, n_limbs: int | None = None
) -> tuple[list[list[int]], dict[str, float]]:
    """Group motors into limbs by average-linkage clustering of a similarity matrix.

    Parameters
    ----------
    similarity : numpy.ndarray
        ``(n, n)`` symmetric, larger = more alike (cosines, correlations or interaction strengths).
    motor_ids : sequence of int
        Labels of the rows.
    n_limbs : int, optional
        Number of limbs; default: the count in ``2 .. n // 2`` with the largest gap between the linkage
        similarity at which it forms and the one at which it would merge further (the clearest cut).

    Returns
    -------
    limbs : list of list of int
        Groups of motor ids, each sorted, ordered by their smallest id.
    quality : dict
        ``within`` and ``between``: mean similarity of pairs inside a limb and across limbs; ``margin``
        their difference (how clearly the data separate the limbs).
    """
    s = np.asarray(similarity, dtype=float)
    n = len(s)
    ids = [int(i) for i in motor_ids]
    if s.shape != (n, n) or len(ids) != n:
        raise ValueError(f"similarity: expected ({len(ids)}, {len(ids)}), got {s.shape}")
    s = np.where(np.isfinite(s), (s + s.T) / 2.0, -np.inf)
    clusters = [[i] for i in range(n)]
    history: list[list[list[int]]] = [[list(c) for c in clusters]]
    heights: list[float] = []
    while len(clusters) > 1:
        best = (-np.inf, 0, 1)
        for a in range(len(clusters)):
            for b in range(a + 1, len(clusters)):
                link = float(np.mean(s[np.ix_(clusters[a], clusters[b])]))
                if link > best[0] + 1e-12:
                    best = (link, a, b)
        link, a, b = best
        clusters[a] = clusters[a] + clusters[b]
        del clusters[b]
        heights.append(link)  # heights[m] = similarity of merge m (taking n - m clusters to n - m - 1)
        history.append([list(c) for c in clusters])
    if n_limbs is None:
        candidates = [k for k in range(2, max(2, n // 2) + 1) if k < n]
        if not candidates:
            n_limbs = 1
        else:
            # Going from k clusters to k - 1 merges at heights[n - k]; k forms at heights[n - k - 1].
            def gap(k: int) -> float:
                formed = heights[n - k - 1] if n - k - 1 >= 0 else np.inf
                return formed - heights[n - k]

            n_limbs = max(candidates, key=lambda k: (gap(k), -k))
    if not 1 <= n_limbs <= n:
        raise ValueError(f"n_limbs must be in 1..{n}, got {n_limbs}")
    groups = history[n - n_limbs]
    limbs = sorted((sorted(ids[i] for i in g) for g in groups), key=lambda g: g[0])
    label = np.empty(n, dtype=int)
    for k, g in enumerate(groups):
        label[g] = k
    iu = np.triu_indices(n, 1)
    same = label[iu[0]] == label[iu[1]]
    vals = s[iu]
    within = float(vals[same].mean()) if same.any() else float("nan")
    between = float(vals[~same].mean()) if (~same).any() else float("nan")
    return limbs, {"within": within, "between": between, "margin": within - between}


def _trial_ids(trial: np.ndarray | None, n: int) -> np.ndarray:
    return np.zeros(n, dtype=int) if trial is None else np.asarray(trial).reshape(-1)


def regression_effects(
    joints: np.ndarray, outputs: np.ndarray, trial: np.ndarray | None = None, *, ridge: float = 1e-9
) -> np.ndarray:
    """Least-squares map from joint velocity to view velocity, within trials.

    Fits ``d out = J d q`` over consecutive rows of the same trial (differences remove the fixation
    point's slow drift and any offset between trials).

    Parameters
    ----------
    joints : numpy.ndarray
        ``(N, n)`` joint readings.
    outputs : numpy.ndarray
        ``(N, m)`` view features (fixation x, y; optionally the image rotation).
    trial : numpy.ndarray, optional
        ``(N,)`` trial id of each row (differences never cross a trial boundary).
    ridge : float
        Tikhonov term relative to the mean squared joint step (keeps a joint that never moved finite).

    Returns
    -------
    numpy.ndarray
        ``(m, n)`` J: column j is joint j's effect vector.
    """
    q = np.asarray(joints, dtype=float)
    y = np.asarray(outputs, dtype=float)
    y = y[:, None] if y.ndim == 1 else y
    t = _trial_ids(trial, len(q))
    keep = t[1:] == t[:-1]
    dq = np.diff(q, axis=0)[keep]
    dy = np.diff(y, axis=0)[keep]
    gram = dq.T @ dq
    lam = ridge * max(np.trace(gram) / max(len(gram), 1), 1e-300)
    return np.linalg.solve(gram + lam * np.eye(len(gram)), dq.T @ dy).T


def network_effects(prototype_joints: np.ndarray, prototype_outputs: np.ndarray) -> np.ndarray:
    """The view's linear dependence on the joints as the trained prototypes represent it.

    An affine least-squares fit ``out ~ J q + b`` over the prototypes (SOM: the weight vectors' joint
    and fixation columns; LVQ: each prototype's joints and its class's mean fixation point).

    Returns
    -------
    numpy.ndarray
        ``(m, n)`` J.
    """
    q = np.asarray(prototype_joints, dtype=float)
    y = np.asarray(prototype_outputs, dtype=float)
    y = y[:, None] if y.ndim == 1 else y
    a = np.concatenate([q - q.mean(0), np.ones((len(q), 1))], 1)
    coef, *_ = np.linalg.lstsq(a, y - y.mean(0), rcond=None)
    return coef[:-1].T


def cosine_similarity(effects: np.ndarray, *, signed: bool = True) -> np.ndarray:
    """``(n, n)`` cosine between the effect vectors (columns of ``effects``); absolute value if not signed."""
    e = np.asarray(effects, dtype=float)
    norm = np.linalg.norm(e, axis=0)
    unit = e / np.where(norm > 0, norm, 1.0)
    c = unit.T @ unit
    return c if signed else np.abs(c)


@dataclass
class QuadraticEffects:
    """A quadratic model of the view in the joint angles (see :func:`quadratic_effects`).

    Attributes
    ----------
    linear : numpy.ndarray
        ``(m, n)`` first-order coefficients (joints and outputs standardised).
    curvature : numpy.ndarray
        ``(m, n)`` coefficient of ``q_j^2`` per output: joint j's curvature vector.
    interaction : numpy.ndarray
        ``(n, n)`` size (norm over the outputs) of each pair's ``q_i q_j`` coefficient, zero diagonal.
    curvature_identifiable : float
        How well the data tell the joints' squares apart: ``1 - max |corr(q_i^2, q_j^2)|`` over pairs,
        after removing each trial's mean. 0 for the study's babbling (every ``q_j^2`` is the same waveform
        ``w(t)^2``), about 1 for the independent design.
    """

    linear: np.ndarray
    curvature: np.ndarray
    interaction: np.ndarray
    curvature_identifiable: float


def quadratic_effects(
    joints: np.ndarray, outputs: np.ndarray, trial: np.ndarray | None = None, *, ridge: float = 1e-6
) -> QuadraticEffects:
    """Fit the view as a quadratic function of the joint angles, with an intercept per trial.

    ``out = b_t + sum_i a_i z_i + sum_{i <= j} h_ij z_i z_j`` per output, by ridge regression, with the
    joints ``z`` centred and scaled to unit variance and each output scaled to unit variance (so that the
    fixation's x, y and the image rotation weigh alike). The per-trial intercept absorbs the fixation
    point's slow drift.

    Why the curvature is the mirror-proof readout: a limb moves the view through a few limb variables (the
    shoulder's support height above all), and the crawl pose is close to the one where every joint's
    movement lowers that height, so each joint's second-order effect ``h_jj`` points along its *limb's*
    height direction. Mirroring a servo (``q_j -> -q_j``) flips ``a_j`` and ``h_ij`` but leaves ``h_jj``
    unchanged, so the signed cosine of the curvature vectors groups the limbs whatever the mounting.

    Returns
    -------
    QuadraticEffects
    """
    q = np.asarray(joints, dtype=float)
    y = np.asarray(outputs, dtype=float)
    y = y[:, None] if y.ndim == 1 else y
    t = _trial_ids(trial, len(q))
    sd = q.std(0)
    z = (q - q.mean(0)) / np.where(sd > 0, sd, 1.0)
    ysd = y.std(0)
    yz = (y - y.mean(0)) / np.where(ysd > 0, ysd, 1.0)
    n = q.shape[1]
    pairs = [(i, j) for i in range(n) for j in range(i, n)]
    quad = np.stack([z[:, i] * z[:, j] for i, j in pairs], 1)
    trials, inverse = np.unique(t, return_inverse=True)
    dummies = np.zeros((len(t), len(trials)))
    dummies[np.arange(len(t)), inverse] = 1.0
    a = np.concatenate([dummies, z, quad], 1)
    gram = a.T @ a
    lam = ridge * np.trace(gram) / len(gram)
    coef = np.linalg.solve(gram + lam * np.eye(len(gram)), a.T @ yz)
    lin = coef[len(trials) : len(trials) + n].T
    h = coef[len(trials) + n :]
    curvature = np.stack([h[pairs.index((j, j))] for j in range(n)], 1)
    interaction = np.zeros((n, n))
    for (i, j), row in zip(pairs, h, strict=True):
        if i != j:
            interaction[i, j] = interaction[j, i] = float(np.linalg.norm(row))
    squares = z * z
    counts = np.bincount(inverse).astype(float)
    means = np.stack([np.bincount(inverse, weights=squares[:, j]) for j in range(n)], 1) / counts[:, None]
    centred = squares - means[inverse]
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = np.corrcoef(centred.T)
    off = np.abs(corr[~np.eye(n, dtype=bool)])
    identifiable = float(1.0 - np.nanmax(off)) if np.isfinite(off).any() else 0.0
    return QuadraticEffects(lin, curvature, interaction, max(identifiable, 0.0))
