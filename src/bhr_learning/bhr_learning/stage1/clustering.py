"""Stage 1 clustering of the fixation points: k-means, the silhouette, and the similarity-matrix estimate of k.

The study clusters the babbling session's fixation points with k-means, chooses k by the mean silhouette
score over a range (it found k = 10, score 0.386), and cross-checks the count with the singular values of the
similarity matrix ``s(i, j) = exp(-d(i, j)^2 / 2)``. The k-means classes are the LVQ's targets
(:mod:`bhr_learning.stage1.lvq`). Plain numpy, seeded; the silhouette matches scikit-learn's (tested).

Distance scaling of the similarity matrix: the points are standardised first (each coordinate to zero mean
and unit variance), so ``d`` is in standard deviations of the fixation cloud and the kernel's width is one
standard deviation. On raw pixels the kernel would be the identity matrix (neighbours are several px apart),
and its singular values would count the points, not the clusters.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

__all__ = [
    "KMeansResult",
    "choose_k",
    "kmeans",
    "silhouette_curve",
    "silhouette_samples",
    "silhouette_score",
    "similarity_matrix",
    "singular_value_estimate",
]


class KMeansResult:
    """A k-means clustering.

    Attributes
    ----------
    labels : numpy.ndarray
        ``(N,)`` int class of each point, ``0..k-1``.
    centres : numpy.ndarray
        ``(k, d)`` class centres.
    inertia : float
        Sum of squared distances of the points to their centres.
    """

    def __init__(self, labels: np.ndarray, centres: np.ndarray, inertia: float) -> None:
        self.labels = labels
        self.centres = centres
        self.inertia = float(inertia)

    def __repr__(self) -> str:
        return f"KMeansResult(k={len(self.centres)}, inertia={self.inertia:.6g})"


def _points(points: np.ndarray) -> np.ndarray:
    x = np.asarray(points, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2 or len(x) == 0 or not np.all(np.isfinite(x)):
        raise ValueError(f"expected an (N, d) array of finite points, got shape {np.shape(points)}")
    return x


def _sq_dist(x: np.ndarray, c: np.ndarray) -> np.ndarray:
    d = (x * x).sum(1)[:, None] - 2.0 * x @ c.T + (c * c).sum(1)[None, :]
    return np.maximum(d, 0.0)


def _kmeans_pp(x: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """k-means++ seeding: each new centre drawn with probability proportional to the squared distance."""
    centres = [x[rng.integers(len(x))]]
    d2 = _sq_dist(x, centres[0][None])[:, 0]
    for _ in range(1, k):
        total = d2.sum()
        idx = rng.integers(len(x)) if total <= 0 else rng.choice(len(x), p=d2 / total)
        centres.append(x[idx])
        d2 = np.minimum(d2, _sq_dist(x, x[idx][None])[:, 0])
    return np.array(centres)


def kmeans(points: np.ndarray, k: int, *, seed: int = 0, n_init: int = 10, max_iter: int = 300) -> KMeansResult:
    """Lloyd's k-means with k-means++ seeding; the best of ``n_init`` runs (lowest inertia).

    Parameters
    ----------
    points : numpy.ndarray
        ``(N, d)`` points (stage 1: fixation points in px).
    k : int
        Number of classes, ``1 <= k <= N``.
    seed : int
        Seeds the initialisations.
    n_init : int
        Independent initialisations.
    max_iter : int
        Lloyd iterations per run at most (stops earlier when the labels no longer change).

    Returns
    -------
    KMeansResult
        Labels are renumbered by first appearance in ``points``, so equal clusterings give equal labels.

    Raises
    ------
    ValueError
        If ``k`` is out of range or the points are not a finite 2-D array.
    """
    x = _points(points)
    if not 1 <= int(k) <= len(x):
        raise ValueError(f"k must be in 1..{len(x)} (the number of points), got {k}")
    k = int(k)
    rng = np.random.default_rng(seed)
    best: KMeansResult | None = None
    for _ in range(max(1, int(n_init))):
        centres = _kmeans_pp(x, k, rng)
        labels = np.full(len(x), -1)
        for _ in range(int(max_iter)):
            new = _sq_dist(x, centres).argmin(1)
            if np.array_equal(new, labels):
                break
            labels = new
            counts = np.bincount(labels, minlength=k)
            for j in np.flatnonzero(counts == 0):
                # An emptied class takes the point farthest from its centre (it stays k classes).
                far = int(_sq_dist(x, centres)[np.arange(len(x)), labels].argmax())
                counts[labels[far]] -= 1
                labels[far] = j
                counts[j] = 1
            sums = np.stack([np.bincount(labels, weights=x[:, c], minlength=k) for c in range(x.shape[1])], 1)
            centres = sums / counts[:, None]
        inertia = float(_sq_dist(x, centres)[np.arange(len(x)), labels].sum())
        if best is None or inertia < best.inertia - 1e-9:
            best = KMeansResult(labels.copy(), centres.copy(), inertia)
    assert best is not None
    # Canonical numbering: class ids in order of first appearance (every class is non-empty).
    classes, first = np.unique(best.labels, return_index=True)
    order = classes[np.argsort(first)]
    remap = np.empty(k, dtype=np.int64)
    remap[order] = np.arange(k)
    return KMeansResult(remap[best.labels], best.centres[order], best.inertia)


def silhouette_samples(points: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Silhouette of each point: ``(b - a) / max(a, b)`` (Rousseeuw 1987), Euclidean distances.

    ``a`` is the mean distance to the other members of the point's class, ``b`` the smallest mean distance
    to another class. A point alone in its class scores 0 (scikit-learn's convention).

    Raises
    ------
    ValueError
        If there are fewer than 2 or more than N - 1 classes.
    """
    x = _points(points)
    labels = np.asarray(labels).reshape(-1)
    if labels.shape != (len(x),):
        raise ValueError(f"labels: expected {len(x)} labels, got shape {labels.shape}")
    classes, inverse, counts = np.unique(labels, return_inverse=True, return_counts=True)
    if not 2 <= len(classes) <= len(x) - 1:
        raise ValueError(f"the silhouette needs 2..{len(x) - 1} classes, got {len(classes)}")
    onehot = np.zeros((len(x), len(classes)))
    onehot[np.arange(len(x)), inverse] = 1.0
    sums = np.zeros((len(x), len(classes)))
    # Row blocks keep the distance matrix small for long sessions.
    for start in range(0, len(x), 2048):
        block = np.sqrt(_sq_dist(x[start : start + 2048], x))
        sums[start : start + 2048] = block @ onehot
    own = counts[inverse]
    a = sums[np.arange(len(x)), inverse] / np.maximum(own - 1, 1)
    means = sums / counts[None, :]
    means[np.arange(len(x)), inverse] = np.inf
    b = means.min(1)
    s = (b - a) / np.maximum(np.maximum(a, b), 1e-300)
    s[own == 1] = 0.0
    return s


def silhouette_score(points: np.ndarray, labels: np.ndarray) -> float:
    """Mean silhouette of all points (see :func:`silhouette_samples`)."""
    return float(silhouette_samples(points, labels).mean())


def silhouette_curve(
    points: np.ndarray,
    ks: range | list[int] = range(2, 26),
    *,
    seed: int = 0,
    n_init: int = 10,
    labels: Mapping[int, np.ndarray] | None = None,
) -> dict[int, float]:
    """Mean silhouette of the k-means clustering for each k (the study's Figure 29).

    ``labels`` may hold the clusterings already made (k -> ``kmeans(points, k, seed=seed, n_init=n_init).labels``).

    Returns
    -------
    dict
        k -> mean silhouette score.
    """
    known = labels or {}
    return {
        int(k): silhouette_score(
            points, known[int(k)] if int(k) in known else kmeans(points, int(k), seed=seed, n_init=n_init).labels
        )
        for k in ks
    }


def choose_k(curve: dict[int, float]) -> int:
    """The k of the highest mean silhouette (ties: the smallest k)."""
    if not curve:
        raise ValueError("empty silhouette curve")
    best = max(curve.values())
    return min(k for k, v in curve.items() if v == best)


def similarity_matrix(points: np.ndarray, *, standardise: bool = True) -> np.ndarray:
    """``s(i, j) = exp(-d(i, j)^2 / 2)`` of the (standardised, see the module docstring) points."""
    x = _points(points)
    if standardise:
        sd = x.std(0)
        x = (x - x.mean(0)) / np.where(sd > 0, sd, 1.0)
    return np.exp(-_sq_dist(x, x) / 2.0)


def singular_value_estimate(points: np.ndarray, *, k_max: int = 25, standardise: bool = True) -> tuple[np.ndarray, int]:
    """Singular values of the similarity matrix and the cluster count they suggest (the study's Figure 32).

    The count is the k in ``2..k_max`` after which the singular values drop most in ratio
    (``argmax sigma_k / sigma_{k+1}``): for well separated clusters the similarity matrix is close to block
    diagonal with one large singular value per block.

    Returns
    -------
    singular_values : numpy.ndarray
        The ``min(N, k_max + 1)`` largest singular values, descending.
    k : int
        The estimated number of clusters.
    """
    s = similarity_matrix(points, standardise=standardise)
    # The Gaussian kernel matrix is symmetric positive semi-definite: singular values = eigenvalues.
    values = np.sort(np.clip(np.linalg.eigvalsh(s), 0.0, None))[::-1]
    top = values[: min(len(values), k_max + 1)]
    if len(top) < 3:
        return top, 1
    ratios = top[1:-1] / np.maximum(top[2:], 1e-300)  # sigma_k / sigma_{k+1} for k = 2..
    return top, int(np.argmax(ratios) + 2)
