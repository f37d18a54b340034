"""Dynamic time warping scores of imitation (stage 3, the study's Table 3).

Euclidean local cost, accumulated cost normalised by the warping path length K (steps (1, 0), (0, 1),
(1, 1) from (0, 0) to (n-1, m-1)): ``score = min_P sum_{(i, j) in P} ||a_i - b_j||_2 / K(P*)``.
``method="fast"`` uses dtaidistance's C ``dtw_ndim.warping_paths_fast(..., inner_dist="euclidean")`` then
``dtw.best_path`` (not ``dtw_ndim.warping_path``, which ignores ``inner_dist`` and returns the
squared-Euclidean path); ``method="reference"`` is plain numpy with the same recurrence and tie-break
(diagonal, then up, then left), so both give the same K.

:func:`normalise` works per axis: ``"zscore"`` (centre, divide by the standard deviation; an axis with no
spread is only centred), ``"common"`` (centre each axis, divide all by one scale, the RMS of the axes'
standard deviations: for axes of one unit), ``"minmax"`` (to [0, 1]) or ``"none"``; with statistics from each
series alone (``scope="series"``) or from all series compared (``scope="pooled"``, the default).
See docs/design.md, "Imitation building blocks".
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

METHODS = ("fast", "reference")
NORMALISATIONS = ("zscore", "common", "minmax", "none")
SCOPES = ("pooled", "series")


@dataclass(frozen=True)
class DtwResult:
    """One DTW alignment.

    Attributes
    ----------
    distance
        Accumulated Euclidean cost divided by the path length K (the study's score).
    cost
        Accumulated Euclidean cost along the optimal path.
    path
        (K, 2) integer index pairs (i into a, j into b), from (0, 0) to (n-1, m-1).
    """

    distance: float
    cost: float
    path: np.ndarray

    @property
    def path_length(self) -> int:
        """K, the number of index pairs on the warping path."""
        return len(self.path)


def _series(values: np.ndarray, name: str) -> np.ndarray:
    data = np.asarray(values, dtype=np.float64)
    if data.ndim == 1:
        data = data[:, None]
    if data.ndim != 2 or data.shape[0] == 0 or data.shape[1] == 0:
        raise ValueError(f"{name} must be a non-empty (T,) or (T, D) array, got shape {np.shape(values)}")
    if not np.isfinite(data).all():
        raise ValueError(f"{name} contains non-finite values")
    return np.ascontiguousarray(data)


def local_costs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distance between every sample of ``a`` (n, D) and of ``b`` (m, D), shape (n, m)."""
    a, b = _series(a, "a"), _series(b, "b")
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"a has {a.shape[1]} dimensions but b has {b.shape[1]}")
    return np.sqrt(np.sum((a[:, None, :] - b[None, :, :]) ** 2, axis=2))


def accumulated_costs_reference(costs: np.ndarray) -> np.ndarray:
    """The DTW recurrence over a local cost matrix, (n+1, m+1) with row/column 0 as the +inf border."""
    n, m = costs.shape
    acc = np.full((n + 1, m + 1), np.inf)
    acc[0, 0] = 0.0
    for i in range(n):
        for j in range(m):
            acc[i + 1, j + 1] = costs[i, j] + min(acc[i, j], acc[i, j + 1], acc[i + 1, j])
    return acc


def best_path_reference(acc: np.ndarray) -> np.ndarray:
    """Back-track the optimal path through an (n+1, m+1) accumulated cost matrix.

    Ties go to the diagonal, then up (i-1), then left (j-1), as dtaidistance's ``best_path`` does.
    """
    i, j = acc.shape[0] - 1, acc.shape[1] - 1
    path = [(i - 1, j - 1)]
    while i > 1 or j > 1:
        steps = (acc[i - 1, j - 1], acc[i - 1, j], acc[i, j - 1])
        choice = int(np.argmin(steps))
        if choice == 0:
            i, j = i - 1, j - 1
        elif choice == 1:
            i -= 1
        else:
            j -= 1
        path.append((i - 1, j - 1))
    return np.array(path[::-1], dtype=np.int64)


def dtw_reference(a: np.ndarray, b: np.ndarray) -> DtwResult:
    """Plain numpy DTW (O(n m) Python loop): the check for :func:`dtw_fast`."""
    costs = local_costs(a, b)
    acc = accumulated_costs_reference(costs)
    path = best_path_reference(acc)
    cost = float(acc[-1, -1])
    return DtwResult(cost / len(path), cost, path)


def dtw_fast(a: np.ndarray, b: np.ndarray) -> DtwResult:
    """DTW through dtaidistance's C library (see the module docstring for why not ``warping_path``)."""
    from dtaidistance import dtw as dtai_dtw
    from dtaidistance import dtw_ndim

    a, b = _series(a, "a"), _series(b, "b")
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"a has {a.shape[1]} dimensions but b has {b.shape[1]}")
    if dtai_dtw.dtw_cc is None:  # (try_import_c would print about matplotlib)
        raise ImportError("dtaidistance's C library is not available; use method='reference' or reinstall dtaidistance")
    cost, acc = dtw_ndim.warping_paths_fast(a, b, inner_dist="euclidean")
    path = np.asarray(dtai_dtw.best_path(acc), dtype=np.int64).reshape(-1, 2)
    return DtwResult(float(cost) / len(path), float(cost), path)


def dtw(a: np.ndarray, b: np.ndarray, *, method: str = "fast") -> DtwResult:
    """DTW alignment of two (T, D) series (1-D arrays are one-column series); ``method`` in :data:`METHODS`."""
    if method == "fast":
        return dtw_fast(a, b)
    if method == "reference":
        return dtw_reference(a, b)
    raise ValueError(f"unknown DTW method {method!r}; expected one of {', '.join(METHODS)}")


def dtw_distance(a: np.ndarray, b: np.ndarray, *, method: str = "fast") -> float:
    """The study's score: accumulated Euclidean cost / path length K."""
    return dtw(a, b, method=method).distance


def normalise(series: Sequence[np.ndarray], method: str = "zscore", scope: str = "pooled") -> list[np.ndarray]:
    """Normalise each axis of every series; see the module docstring for ``method`` and ``scope``."""
    if method not in NORMALISATIONS:
        raise ValueError(f"unknown normalisation {method!r}; expected one of {', '.join(NORMALISATIONS)}")
    if scope not in SCOPES:
        raise ValueError(f"unknown normalisation scope {scope!r}; expected one of {', '.join(SCOPES)}")
    data = [_series(s, f"series {k}") for k, s in enumerate(series)]
    if len({d.shape[1] for d in data}) > 1:
        raise ValueError(f"the series have different dimensions: {sorted({d.shape[1] for d in data})}")
    if method == "none":
        return [d.copy() for d in data]

    def stats(block: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if method == "zscore":
            centre, spread = block.mean(axis=0), block.std(axis=0)
        elif method == "common":
            centre = block.mean(axis=0)
            spread = np.full(block.shape[1], np.sqrt(np.mean(block.var(axis=0))))
        else:
            centre, spread = block.min(axis=0), np.ptp(block, axis=0)
        # An axis that never moves carries no shape: centre it and leave its (zero) spread alone.
        return centre, np.where(spread > 1e-12, spread, 1.0)

    if scope == "pooled":
        centre, spread = stats(np.vstack(data))
        return [(d - centre) / spread for d in data]
    out = []
    for d in data:
        centre, spread = stats(d)
        out.append((d - centre) / spread)
    return out


def dtw_matrix(
    series_a: Sequence[np.ndarray],
    series_b: Sequence[np.ndarray] | None = None,
    *,
    normalisation: str = "zscore",
    scope: str = "pooled",
    method: str = "fast",
) -> np.ndarray:
    """Table-3 style matrix: entry (i, j) = :func:`dtw_distance` of series_a[i] and series_b[j].

    With ``series_b`` None the matrix is of ``series_a`` against itself (symmetric, zero diagonal).
    Pooled normalisation uses the statistics of all series of both sets together.
    """
    a_list = list(series_a)
    b_list = a_list if series_b is None else list(series_b)
    if not a_list or not b_list:
        raise ValueError("dtw_matrix needs at least one series on each side")
    normalised = normalise(a_list + ([] if series_b is None else b_list), normalisation, scope)
    norm_a = normalised[: len(a_list)]
    norm_b = norm_a if series_b is None else normalised[len(a_list) :]
    out = np.zeros((len(norm_a), len(norm_b)))
    for i, a in enumerate(norm_a):
        for j, b in enumerate(norm_b):
            if series_b is None and j < i:
                out[i, j] = out[j, i]  # DTW is symmetric in its two arguments
            elif series_b is None and i == j:
                out[i, j] = 0.0
            else:
                out[i, j] = dtw_distance(a, b, method=method)
    return out
