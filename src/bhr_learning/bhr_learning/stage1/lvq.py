"""Learning vector quantisation (LVQ1) for stage 1: joint-angle prototypes labelled by fixation classes.

The study trains LVQ on the babbling data's joint columns with the k-means classes of the fixation points
as targets (LVQ: k random in 5..15; LVQS: the best silhouette's k) and reads the arms from the prototypes'
joint columns as for the SOM (:mod:`bhr_learning.stage1.body_schema`). A "grid" ``rows x cols`` is only the
number of prototypes. LVQ1: the nearest prototype moves towards a sample of its class and away otherwise,
``w_c += +/- rate (x - w_c)``, constant rate, a fresh sample order each epoch; prototypes are shared among the
classes in proportion to their sizes (at least one each, largest remainders, as MATLAB ``lvqnet``) and start
at random samples of their class.

LVQ1 diverges when the classes overlap in joint space, as fixation classes do: a network that grows past
:data:`DIVERGED_FACTOR` times the data's radius or overflows is flagged (:attr:`LVQResult.diverged`), never
repaired. :func:`train_lvq1` trains a set of restarts at once (``(restarts, prototypes, d)``);
:func:`lvq1_reference` is the plain per-sample loop the fast path is tested against.
See docs/design.md, "Stage 1: babbling to a body schema".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["DIVERGED_FACTOR", "LVQResult", "allocate_prototypes", "lvq1_reference", "predict", "train_lvq1"]


#: A prototype farther than this many data radii from the data's mean has run away.
DIVERGED_FACTOR = 1e3


@dataclass
class LVQResult:
    """Trained LVQ networks.

    Attributes
    ----------
    weights : numpy.ndarray
        ``(restarts, P, d)`` prototypes.
    labels : numpy.ndarray
        ``(restarts, P)`` class of each prototype (the class ids of the targets).
    accuracy : numpy.ndarray
        ``(restarts,)`` fraction of training samples whose nearest prototype has their class.
    diverged : numpy.ndarray
        ``(restarts,)`` True where a prototype ran away (non-finite, or farther than
        :data:`DIVERGED_FACTOR` times the data's radius from the data's mean): see the module docstring.
    """

    weights: np.ndarray
    labels: np.ndarray
    accuracy: np.ndarray
    diverged: np.ndarray


def allocate_prototypes(targets: np.ndarray, n_prototypes: int) -> np.ndarray:
    """Share ``n_prototypes`` among the classes of ``targets`` in proportion to their sizes.

    Each class gets the floor of its proportional share, at least one; the prototypes left go by largest
    remainder (ties: the smaller class id).

    Returns
    -------
    numpy.ndarray
        ``(n_prototypes,)`` class id of each prototype, sorted.

    Raises
    ------
    ValueError
        If there are fewer prototypes than classes.
    """
    classes, counts = np.unique(np.asarray(targets).reshape(-1), return_counts=True)
    k = len(classes)
    if n_prototypes < k:
        raise ValueError(f"{n_prototypes} prototypes cannot represent {k} classes")
    ideal = counts / counts.sum() * n_prototypes
    share = np.maximum(np.floor(ideal).astype(int), 1)
    while share.sum() > n_prototypes:
        # The minimum of one overshot: take back from the class most above its ideal share.
        excess = np.where(share > 1, share - ideal, -np.inf)
        share[int(np.argmax(excess))] -= 1
    left = n_prototypes - share.sum()
    if left:
        order = np.lexsort((classes, -(ideal - share)))
        share[order[:left]] += 1
    return np.repeat(classes, share)


def _initial(x: np.ndarray, y: np.ndarray, labels: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    w = np.empty((len(labels), x.shape[1]))
    for c in np.unique(labels):
        slots = np.flatnonzero(labels == c)
        members = np.flatnonzero(y == c)
        w[slots] = x[rng.choice(members, size=len(slots), replace=len(slots) > len(members))]
    return w


def _check(x: np.ndarray, y: np.ndarray, n_prototypes: int, epochs: int, rate: float) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(x, dtype=float)
    y = np.asarray(y).reshape(-1)
    if x.ndim != 2 or len(x) < 2 or not np.all(np.isfinite(x)):
        raise ValueError(f"samples: expected an (N >= 2, d) array of finite numbers, got shape {np.shape(x)}")
    if y.shape != (len(x),):
        raise ValueError(f"targets: expected {len(x)} class ids, got shape {y.shape}")
    if int(epochs) < 1:
        raise ValueError(f"epochs must be >= 1, got {epochs}")
    if not 0 < rate <= 1:
        raise ValueError(f"rate must be in (0, 1], got {rate!r}")
    if int(n_prototypes) < 1:
        raise ValueError(f"n_prototypes must be >= 1, got {n_prototypes}")
    return x, y


def predict(weights: np.ndarray, labels: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Class of the nearest prototype for each sample: ``(N,)`` for one network, ``(R, N)`` for several."""
    w = np.asarray(weights, dtype=float)
    lab = np.asarray(labels)
    single = w.ndim == 2
    w, lab = (w[None], lab[None]) if single else (w, lab)
    x = np.asarray(x, dtype=float)
    score = (w * w).sum(-1)[:, None, :] - 2.0 * np.matmul(x[None], np.swapaxes(w, 1, 2))
    out = np.take_along_axis(lab, score.argmin(-1), 1)
    return out[0] if single else out


def train_lvq1(
    x: np.ndarray,
    y: np.ndarray,
    n_prototypes: int,
    *,
    epochs: int = 100,
    rate: float = 0.01,
    restarts: int = 1,
    seed: int = 0,
    dtype: type = np.float64,
) -> LVQResult:
    """Train ``restarts`` independent LVQ1 networks (see the module docstring).

    Parameters
    ----------
    x : numpy.ndarray
        ``(N, d)`` samples shared by every restart (stage 1: standardised joint readings), or ``(R, N, d)``
        one sample set per restart (the sweep trains several data sets in one batch).
    y : numpy.ndarray
        ``(N,)`` class of each sample (stage 1: the k-means class of its fixation point), or ``(R, N)`` one
        target vector per restart (the LVQ's k differs per restart).
    n_prototypes : int
        Prototypes per network (the study's grid ``rows x cols``).
    epochs : int
        Passes over the data (the study: 100).
    rate : float
        Constant learning rate (the study: 0.01).
    restarts : int
        Independent networks (ignored when ``x`` or ``y`` is given per restart: then ``R``). Restart ``r``
        draws its initial prototypes and sample orders from ``numpy.random.default_rng([seed, r])``,
        exactly as :func:`lvq1_reference` does with that generator.
    seed : int
        Base seed.
    dtype : numpy dtype
        Arithmetic of the training loop: ``float64`` (default; equals :func:`lvq1_reference`) or
        ``float32`` (half the memory traffic per step, about twice as fast on large networks; the
        prototypes differ from float64 by rounding only).

    Returns
    -------
    LVQResult
        Weights in float64 whatever ``dtype``.
    """
    x_arr = np.asarray(x, dtype=float)
    y_arr = np.asarray(y)
    n_r = x_arr.shape[0] if x_arr.ndim == 3 else y_arr.shape[0] if y_arr.ndim == 2 else int(restarts)
    xs_all = x_arr if x_arr.ndim == 3 else np.broadcast_to(x_arr, (n_r, *x_arr.shape))
    ys_all = y_arr if y_arr.ndim == 2 else np.broadcast_to(y_arr, (n_r, *y_arr.shape))
    if len(xs_all) != n_r or len(ys_all) != n_r:
        raise ValueError(f"per-restart samples and targets disagree: {xs_all.shape[0]} vs {ys_all.shape[0]} restarts")
    for r in range(n_r):
        _check(xs_all[r], ys_all[r], n_prototypes, epochs, rate)
    n = xs_all.shape[1]
    rngs = [np.random.default_rng([seed, r]) for r in range(n_r)]
    labels = np.stack([allocate_prototypes(ys_all[r], int(n_prototypes)) for r in range(n_r)])  # (R, P)
    w0 = np.stack([_initial(xs_all[r], ys_all[r], labels[r], rngs[r]) for r in range(n_r)])  # (R, P, d)
    # Prototypes stored as (R, d, P): the nearest-prototype scores of all restarts are then one stacked
    # BLAS product x (1, d) @ w (d, P) per restart, the fastest layout measured for this step.
    wt = np.ascontiguousarray(w0.transpose(0, 2, 1), dtype=dtype)
    rows = np.arange(n_r)
    norms = (wt * wt).sum(1)  # (R, P), kept up to date: one prototype per restart changes per step
    rate_up, rate_down = np.asarray(rate, dtype=dtype), np.asarray(-rate, dtype=dtype)
    two = np.asarray(2.0, dtype=dtype)
    # A diverging codebook overflows (float32 first); it is flagged afterwards, not an error here.
    with np.errstate(over="ignore", invalid="ignore"):
        for _ in range(int(epochs)):
            orders = np.stack([rng.permutation(n) for rng in rngs])  # (R, N)
            xs_epoch = np.ascontiguousarray(
                np.take_along_axis(xs_all, orders[:, :, None], 1).transpose(1, 0, 2), dtype=dtype
            )
            ys_epoch = np.ascontiguousarray(np.take_along_axis(ys_all, orders, 1).T)  # (N, R)
            for s in range(n):
                xs = xs_epoch[s]  # (R, d): each restart's own next sample
                # Nearest prototype: argmin |w|^2 - 2 w.x (|x|^2 is common to all prototypes).
                score = norms - two * np.matmul(xs[:, None, :], wt)[:, 0, :]
                c = score.argmin(1)
                wc = wt[rows, :, c]  # (R, d)
                sign = np.where(labels[rows, c] == ys_epoch[s], rate_up, rate_down)
                wc = wc + sign[:, None] * (xs - wc)
                wt[rows, :, c] = wc
                norms[rows, c] = (wc * wc).sum(1)
    w = np.ascontiguousarray(wt.transpose(0, 2, 1), dtype=np.float64)
    centre = xs_all.mean(1, keepdims=True)
    radius = np.sqrt(((xs_all - centre) ** 2).sum(-1)).max(1)  # (R,)
    with np.errstate(over="ignore", invalid="ignore"):
        spread = np.sqrt(((w - centre) ** 2).sum(-1)).max(1)
        diverged = ~np.isfinite(spread) | (spread > DIVERGED_FACTOR * np.maximum(radius, 1e-300))
        accuracy = np.array([(predict(w[r], labels[r], xs_all[r]) == ys_all[r]).mean() for r in range(n_r)])
    return LVQResult(w, labels, accuracy, diverged)


def lvq1_reference(
    x: np.ndarray, y: np.ndarray, n_prototypes: int, *, epochs: int = 100, rate: float = 0.01, rng=None
) -> tuple[np.ndarray, np.ndarray]:
    """Plain LVQ1, one network, one sample at a time (the reference for :func:`train_lvq1`).

    Parameters
    ----------
    x, y, n_prototypes, epochs, rate
        As in :func:`train_lvq1`.
    rng : numpy.random.Generator, optional
        Source of the initial prototypes and sample orders (default ``default_rng([0, 0])``, restart 0
        of :func:`train_lvq1` with seed 0).

    Returns
    -------
    weights : numpy.ndarray
        ``(P, d)`` prototypes.
    labels : numpy.ndarray
        ``(P,)`` their classes.
    """
    x, y = _check(x, y, n_prototypes, epochs, rate)
    rng = rng if rng is not None else np.random.default_rng([0, 0])
    labels = allocate_prototypes(y, int(n_prototypes))
    w = _initial(x, y, labels, rng)
    for _ in range(int(epochs)):
        for n in rng.permutation(len(x)):
            c = int(np.argmin(((w - x[n]) ** 2).sum(1)))
            if labels[c] == y[n]:
                w[c] += rate * (x[n] - w[c])
            else:
                w[c] -= rate * (x[n] - w[c])
    return w, labels
