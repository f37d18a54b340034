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
repaired. :func:`train_lvq1` trains a set of restarts at once (``(restarts, prototypes, d)``) in a compiled
loop (numba: the steps depend on each other, so numpy cannot batch them) that gives the same networks as
:func:`lvq1_reference`, the plain per-sample loop it is tested against; on large networks it skips the
distances that cannot change the winner (see :func:`_lvq1_epoch`).
See docs/design.md, "Stage 1: babbling to a body schema".
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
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


#: How many of a sample's nearest prototypes are remembered for its next visit (see :func:`_lvq1_epoch`).
NEAREST = 8
#: Networks with fewer prototypes than this compute every distance at every step (cheaper than bookkeeping).
REMEMBER_FROM = 300


@numba.njit(cache=True, nogil=True)
def _first_minimum(dist):  # pragma: no cover - compiled
    """``numpy.argmin``: the first minimum, or the first NaN if there is one."""
    c = 0
    best = dist[0]
    if best != best:
        return 0
    for p in range(1, dist.shape[0]):
        v = dist[p]
        if v != v:
            return p
        if v < best:
            best = v
            c = p
    return c


@numba.njit(cache=True, nogil=True)
def _nearest(dist, order, value):  # pragma: no cover - compiled
    """The ``len(order)`` smallest distances sorted (ties in prototype order) into ``order``/``value``; the
    count kept, or -1 - p when distance ``p`` is NaN (the winner then, as for ``numpy.argmin``)."""
    size = order.shape[0]
    kept = 0
    for p in range(dist.shape[0]):
        v = dist[p]
        if v != v:
            return -1 - p
        if kept < size or v < value[size - 1]:
            i = min(kept, size - 1)
            while i > 0 and v < value[i - 1]:
                value[i] = value[i - 1]
                order[i] = order[i - 1]
                i -= 1
            value[i] = v
            order[i] = p
            kept = min(kept + 1, size)
    return kept


@numba.njit(cache=True, nogil=True)
def _lvq1_epoch(columns, rows, labels, x, y, orders, rate, moved, snapshot, near, bound, slack, dist):
    """One LVQ1 epoch of every restart, in place: the per-sample rule of :func:`lvq1_reference`, compiled.

    The prototypes are held twice, ``columns`` (R, d, P) for the distances to all of them and ``rows``
    (R, P, d) for one at a time; samples ``x`` (R, N, d), visited in ``orders`` (R, N). Squared distances
    are summed over the coordinates in order (as numpy sums fewer than 8 terms), so the winners are the
    reference's. Distances are not recomputed where they cannot matter: ``near`` (R, N, K) keeps each
    sample's K nearest prototypes from its last full computation and ``bound`` (R, N) a lower bound on its
    distance to every other prototype (-inf: none); ``moved`` (R, P) is the path length each prototype has
    moved, ``snapshot`` (R, P) the same when the previous epoch began (every sample's last visit came
    after it). When the nearest of the K is nearer, by a relative ``slack``, than the bound less the
    farthest any prototype has moved since, it is the winner; otherwise every distance is computed.
    """
    n_r, d, p_count = columns.shape
    k = near.shape[2]
    order = np.empty(k + 1, dtype=np.int64)
    value = np.empty(k + 1, dtype=np.float64)
    for r in range(n_r):
        start = moved[r].copy()
        drift = 0.0
        for p in range(p_count):
            drift = max(drift, moved[r, p] - snapshot[r, p])
        for s in range(orders.shape[1]):
            n = orders[r, s]
            xn = x[r, n]
            c = -1
            floor = bound[r, n] - drift
            if k > 0 and floor > 0.0:
                best = np.inf
                for i in range(k):
                    p = near[r, n, i]
                    if p < 0:
                        break
                    v = 0.0
                    for j in range(d):
                        diff = rows[r, p, j] - xn[j]
                        v += diff * diff
                    if not v >= 0.0:  # NaN
                        c = -1
                        break
                    if v < best or (v == best and p < c):
                        best = v
                        c = p
                if c >= 0 and np.sqrt(best) * (1.0 + slack) >= floor * (1.0 - slack):
                    c = -1
                if c >= 0:
                    bound[r, n] = floor
            if c < 0:
                for p in range(p_count):
                    dist[p] = 0.0
                for j in range(d):
                    xj = xn[j]
                    for p in range(p_count):
                        diff = columns[r, j, p] - xj
                        dist[p] += diff * diff
                if k == 0:
                    c = _first_minimum(dist)
                else:
                    kept = _nearest(dist, order, value)
                    if kept < 0:
                        c = -1 - kept
                        bound[r, n] = -np.inf
                    else:
                        c = order[0]
                        for i in range(k):
                            near[r, n, i] = order[i] if i < kept else -1
                        bound[r, n] = np.sqrt(value[k]) if kept > k else np.inf
            step = rate if labels[r, c] == y[r, n] else -rate
            gap = 0.0
            for j in range(d):
                diff = xn[j] - rows[r, c, j]
                gap += diff * diff
                new = rows[r, c, j] + step * diff
                rows[r, c, j] = new
                columns[r, j, c] = new
            moved[r, c] += rate * np.sqrt(gap)
            drift = max(drift, moved[r, c] - snapshot[r, c])
        snapshot[r] = start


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
        Arithmetic of the training loop: ``float64`` (default; the same networks as :func:`lvq1_reference`
        for fewer than 8 input columns, where numpy sums the squares in order) or ``float32`` (less memory
        traffic; the prototypes differ from float64 by rounding).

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
    rows = np.ascontiguousarray(w0, dtype=dtype)  # (R, P, d)
    columns = np.ascontiguousarray(w0.transpose(0, 2, 1), dtype=dtype)  # (R, d, P)
    xs = np.ascontiguousarray(xs_all, dtype=dtype)
    ys = np.ascontiguousarray(ys_all, dtype=np.int64)
    lab = np.ascontiguousarray(labels, dtype=np.int64)
    p_count = rows.shape[1]
    remembered = NEAREST if p_count >= REMEMBER_FROM else 0
    moved = np.zeros((n_r, p_count))
    snapshot = np.zeros((n_r, p_count))
    near = np.full((n_r, n, remembered), -1, dtype=np.int64)
    bound = np.full((n_r, n), -np.inf)
    # The bound's margin for rounding: far above the distances' relative error in the training arithmetic.
    slack = 1e4 * float(np.finfo(dtype).eps)
    scratch = np.empty(p_count, dtype=dtype)
    # A diverging codebook overflows (float32 first); it is flagged afterwards, not an error here.
    with np.errstate(over="ignore", invalid="ignore"):
        for _ in range(int(epochs)):
            orders = np.stack([rng.permutation(n) for rng in rngs])  # (R, N), drawn as lvq1_reference draws
            _lvq1_epoch(columns, rows, lab, xs, ys, orders, dtype(rate), moved, snapshot, near, bound, slack, scratch)
    w = np.asarray(rows, dtype=np.float64)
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
