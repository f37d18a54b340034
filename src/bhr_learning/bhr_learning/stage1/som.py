"""Self-organising maps for stage 1: a rectangular Kohonen map trained on the babbling rows ``[q, x, y]``.

The study reads the arms from the correlation of a trained SOM's joint columns
(:mod:`bhr_learning.stage1.body_schema`) over 50 restarts per grid, so :func:`train_som` trains a set of
restarts in one call (arrays ``(restarts, units, d)``), each an independent map (own initialisation and
sample order), the same maps as trained one by one (tested). Training rules (``ALGORITHMS``):

``batch`` (default)
    Kohonen's batch map: per epoch every sample goes to its best-matching unit, then every unit becomes the
    neighbourhood-weighted mean ``w_u = sum_n h(u, c_n) x_n / sum_n h(u, c_n)``, Gaussian width decaying from
    ``sigma_start`` to ``sigma_end``; no learning rate.
``online``
    MiniSom's incremental rule, ``w_u += lr(t) h(u, c; sigma(t)) (x - w_u)``, a fresh sample order each epoch,
    rate and width decaying exponentially; kept as the reference rule.

Both use a rectangular grid with unit spacing and Euclidean grid distances.
See docs/design.md, "Stage 1: babbling to a body schema".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ALGORITHMS", "SOMResult", "grid_coordinates", "quantisation_error", "train_som"]

ALGORITHMS = ("batch", "online")


@dataclass
class SOMResult:
    """Trained maps.

    Attributes
    ----------
    weights : numpy.ndarray
        ``(restarts, rows * cols, d)`` weight vectors, unit ``u`` at grid position ``coordinates[u]``.
    coordinates : numpy.ndarray
        ``(rows * cols, 2)`` grid position ``(row, col)`` of each unit (row-major).
    grid : tuple of int
        ``(rows, cols)``.
    quantisation_error : numpy.ndarray
        ``(restarts,)`` mean distance of the training samples to their best-matching unit.
    """

    weights: np.ndarray
    coordinates: np.ndarray
    grid: tuple[int, int]
    quantisation_error: np.ndarray


def grid_coordinates(rows: int, cols: int) -> np.ndarray:
    """``(rows * cols, 2)`` float positions ``(row, col)`` of a rectangular grid, row-major."""
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    return np.stack([r.ravel(), c.ravel()], 1).astype(float)


def _sq_dist_batched(x: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``(R, N, U)`` squared distances between samples ``x`` (N, d) or (R, N, d) and weights (R, U, d)."""
    xw = np.matmul(x, np.swapaxes(w, 1, 2)) if x.ndim == 3 else np.matmul(x[None], np.swapaxes(w, 1, 2))
    xx = (x * x).sum(-1)
    xx = xx[..., :, None] if x.ndim == 3 else xx[None, :, None]
    return np.maximum(xx - 2.0 * xw + (w * w).sum(-1)[:, None, :], 0.0)


def quantisation_error(data: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Mean Euclidean distance of each sample to its best-matching unit, per map.

    Parameters
    ----------
    data : numpy.ndarray
        ``(N, d)`` samples.
    weights : numpy.ndarray
        ``(U, d)`` one map or ``(R, U, d)`` several.

    Returns
    -------
    float or numpy.ndarray
        ``(R,)`` for several maps, a float for one.
    """
    x = np.asarray(data, dtype=float)
    w = np.asarray(weights, dtype=float)
    single = w.ndim == 2
    w = w[None] if single else w
    qe = np.sqrt(_sq_dist_batched(x, w).min(-1)).mean(-1)
    return float(qe[0]) if single else qe


def _check(data: np.ndarray, grid: tuple[int, int], epochs: int, restarts: int) -> np.ndarray:
    x = np.asarray(data, dtype=float)
    if x.ndim != 2 or len(x) < 2 or not np.all(np.isfinite(x)):
        raise ValueError(f"data: expected an (N >= 2, d) array of finite numbers, got shape {np.shape(data)}")
    if len(grid) != 2 or min(grid) < 1:
        raise ValueError(f"grid: expected (rows, cols) >= 1, got {grid!r}")
    if int(epochs) < 1 or int(restarts) < 1:
        raise ValueError(f"epochs and restarts must be >= 1, got {epochs}, {restarts}")
    return x


def train_som(
    data: np.ndarray,
    grid: tuple[int, int] = (7, 7),
    *,
    epochs: int = 100,
    restarts: int = 1,
    seed: int = 0,
    algorithm: str = "batch",
    sigma_start: float | None = None,
    sigma_end: float = 0.5,
    rate_start: float = 0.5,
    rate_end: float = 0.01,
) -> SOMResult:
    """Train ``restarts`` independent rectangular SOMs on ``data``.

    Parameters
    ----------
    data : numpy.ndarray
        ``(N, d)`` samples (stage 1: standardised ``[q, x, y]`` rows).
    grid : (int, int)
        Map size ``(rows, cols)``.
    epochs : int
        Passes over the data (the study: 100).
    restarts : int
        Independent maps, each with its own initialisation (``N`` distinct samples drawn at random) and,
        ``online``, its own sample order.
    seed : int
        Seeds every restart: restart ``r`` uses ``numpy.random.default_rng([seed, r])``, so the first maps of
        a run with more restarts equal those of a run with fewer.
    algorithm : {'batch', 'online'}
        Training rule (see the module docstring).
    sigma_start : float, optional
        Initial neighbourhood width in grid units; default ``max(rows, cols) / 2``.
    sigma_end : float
        Final width (grid units).
    rate_start, rate_end : float
        ``online`` only: the learning rate's start and end.

    Returns
    -------
    SOMResult

    Raises
    ------
    ValueError
        For an unknown algorithm (listing the valid ones) or malformed arguments.
    """
    if algorithm not in ALGORITHMS:
        raise ValueError(f"unknown SOM algorithm {algorithm!r}; valid: {', '.join(ALGORITHMS)}")
    x = _check(data, grid, epochs, restarts)
    rows, cols = int(grid[0]), int(grid[1])
    units = rows * cols
    coords = grid_coordinates(rows, cols)
    grid_d2 = ((coords[:, None, :] - coords[None, :, :]) ** 2).sum(-1)
    s0 = float(sigma_start) if sigma_start is not None else max(rows, cols) / 2.0
    s1 = min(float(sigma_end), s0)
    if not s1 > 0:
        raise ValueError(f"sigma_end must be > 0, got {sigma_end!r}")
    rngs = [np.random.default_rng([seed, r]) for r in range(int(restarts))]
    init = [rng.choice(len(x), size=units, replace=units > len(x)) for rng in rngs]
    w = np.stack([x[i] for i in init]).copy()  # (R, U, d)
    n_epochs = int(epochs)
    if algorithm == "batch":
        x1 = np.concatenate([x, np.ones((len(x), 1))], 1)
        for e in range(n_epochs):
            frac = e / max(n_epochs - 1, 1)
            sigma = s0 * (s1 / s0) ** frac
            h = np.exp(-grid_d2 / (2.0 * sigma * sigma))  # (U, U), symmetric
            for r in range(len(w)):
                # One restart at a time: its (N, U) score matrix is one BLAS product; all of them at once
                # would need R N U floats (700 MB for 50 restarts of a 30 x 30 map). The best-matching
                # unit minimises |w|^2 - 2 x.w (|x|^2 is the same for every unit): [x, 1] @ [-2 w, |w|^2]^T.
                wr = w[r]
                bmu = (x1 @ np.concatenate([-2.0 * wr, (wr * wr).sum(1, keepdims=True)], 1).T).argmin(-1)
                counts = np.bincount(bmu, minlength=units).astype(float)
                sums = np.stack([np.bincount(bmu, weights=x[:, j], minlength=units) for j in range(x.shape[1])], 1)
                den = h @ counts
                # A unit no sample's neighbourhood reaches keeps its weights (den underflows only far out).
                ok = den > 1e-300
                w[r, ok] = (h @ sums)[ok] / den[ok, None]
    else:
        total = n_epochs * len(x)
        t = 0
        for _ in range(n_epochs):
            orders = np.stack([rng.permutation(len(x)) for rng in rngs])  # (R, N)
            for s in range(len(x)):
                frac = t / max(total - 1, 1)
                sigma = s0 * (s1 / s0) ** frac
                rate = rate_start * (rate_end / rate_start) ** frac
                xs = x[orders[:, s]]  # (R, d): each restart's own next sample
                diff = xs[:, None, :] - w
                bmu = (diff * diff).sum(-1).argmin(-1)
                h = np.exp(-grid_d2[bmu] / (2.0 * sigma * sigma))  # (R, U)
                w += (rate * h)[..., None] * diff
                t += 1
    qe = np.array([quantisation_error(x, w[r]) for r in range(len(w))])
    return SOMResult(w, coords, (rows, cols), qe)
