"""The limb-model readout: which motors form which limb, from how the view depends on the joints, with a confidence.

The physics it rests on: a crawling robot's limbs move its head camera only through where each limb puts its
own hand, and for the view that comes down to one number per limb, the limb's support height. So the view
``y`` (fixation x, y and, when measured, the image rotation; each standardised) is modelled, for a grouping of
the motors into two limbs ``A`` and ``B``, as

    ``y(q) = b_trial + G(phi_A(q_A), phi_B(q_B))``

with ``phi_A`` a quadratic polynomial of limb A's joints only and ``G`` a quadratic in the two scalars (the
torso's roll and pitch are one smooth function of both heights): fitted by alternating least squares of the
simpler model ``G = c_A phi_A + c_B phi_B`` (one fixed view direction per limb), then Gauss-Newton. Nothing in it
assumes a start pose, a sign convention (a mirrored servo only flips the sign of its terms in ``phi``), a wiring
or the arms' proportions. Every grouping into two non-empty limbs is fitted and scored by how well it predicts
trials it was not fitted on (k-fold over trials, the trial being the unit the fixation drift does not cross);
the grouping that predicts best is the answer, and its confidence is the paired z statistic of the held-out
error against the runner-up over the trials. The readout is *undecided* when that z is below the threshold,
when the simpler model prefers another grouping, when the joints moved together within trials, or from fewer
than :data:`MIN_DECIDING_TRIALS` trials: the data do not tell the groupings apart.

Per-trial Gram matrices of one quadratic feature set make the simpler model's fits cheap; the refinement works
on the rows (about 1 s for the ten three-plus-three groupings of a 16-trial session). See docs/design.md,
"Stage 1: babbling to a body schema"; measurements: docs/findings.md, "Stage 1 on any robot".
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["DEFAULT_MIN_Z", "GroupingScore", "LimbModelReadout", "limb_model_readout"]

#: Confidence (paired z of held-out error, best grouping against the runner-up) below which the readout is
#: undecided. Chosen on worlds random:0-49 only (benchmarks/stage1_threshold.py; docs/findings.md, "Stage 1 on any
#: robot"): there the only wrong best grouping had z = 0.32, and 2.0 kept 47 of 50 right, 3 undecided.
DEFAULT_MIN_Z = 2.0
#: Fewest trials, and least independence of the joints within trials, for a decision: the z statistic has one
#: sample per trial, and joints that move as one within every trial are told apart only by the few trials.
MIN_DECIDING_TRIALS = 8
MIN_INDEPENDENCE = 0.5
_ALS_ITERATIONS = 25
_GN_ITERATIONS = 15
_RIDGE = 1e-6
_DEGREE = 2


@dataclass(frozen=True)
class GroupingScore:
    """One grouping of the motors into two limbs and how well its limb model predicts held-out trials.

    Attributes
    ----------
    limbs : list of list of int
        The two limbs as motor ids (each sorted, ordered by their smallest id).
    heldout_error : float
        Held-out squared error of the standardised view, summed over trials, as a fraction of the view's
        total variance within trials (0 = perfect prediction, 1 = no better than each trial's mean).
    fit_error : float
        The same on the data it was fitted on (every trial).
    """

    limbs: list[list[int]]
    heldout_error: float
    fit_error: float


@dataclass(frozen=True)
class LimbModelReadout:
    """What the limb model concludes (see the module docstring).

    Attributes
    ----------
    limbs : list of list of int or None
        The grouping, or None when undecided.
    best : GroupingScore
        The grouping that predicts held-out trials best (also when undecided).
    runner_up : GroupingScore
        The second best.
    confidence : float
        Paired z statistic over trials of the runner-up's held-out error minus the best's.
    min_confidence : float
        The threshold the decision used.
    independence : float
        How independently the joints moved within trials: ``1 - `` the median over trials of the largest
        ``|corr(q_i, q_j)|`` (0 for the study's babbling, near 1 for the independent design).
    rank1_best : list of list of int
        The grouping the simpler model (one fixed view direction per limb, no interaction) predicts best;
        a decision needs both models to agree.
    groupings : list of GroupingScore
        Every grouping fitted, best first.
    folds : int
        Trial folds of the cross-validation.
    why : str
        One sentence: what was decided and on what evidence, or why it is undecided and what would help.
    """

    limbs: list[list[int]] | None
    best: GroupingScore
    runner_up: GroupingScore
    confidence: float
    min_confidence: float
    independence: float
    rank1_best: list[list[int]]
    groupings: list[GroupingScore]
    folds: int
    why: str

    @property
    def decided(self) -> bool:
        """True when the confidence reaches the threshold and :attr:`limbs` holds the grouping."""
        return self.limbs is not None


def _monomials(n: int) -> list[tuple[int, ...]]:
    """Linear and quadratic monomials of n variables, as index tuples."""
    return [m for d in range(1, _DEGREE + 1) for m in itertools.combinations_with_replacement(range(n), d)]


def _block_columns(monomials: list[tuple[int, ...]], block: Sequence[int]) -> np.ndarray:
    inside = set(block)
    return np.array([k for k, m in enumerate(monomials) if set(m) <= inside])


class _Grams:
    """Per-trial Gram matrices of the features (F) and view (Y), each demeaned within its trial."""

    def __init__(self, features: np.ndarray, view: np.ndarray, trial: np.ndarray) -> None:
        self.trials, inverse = np.unique(trial, return_inverse=True)
        t = len(self.trials)
        p, m = features.shape[1], view.shape[1]
        self.ff = np.zeros((t, p, p))
        self.fy = np.zeros((t, p, m))
        self.yy = np.zeros(t)
        for k in range(t):
            rows = inverse == k
            f = features[rows] - features[rows].mean(0)
            y = view[rows] - view[rows].mean(0)
            self.ff[k], self.fy[k], self.yy[k] = f.T @ f, f.T @ y, float(np.sum(y * y))


def _fit(ff: np.ndarray, fy: np.ndarray, cols_a: np.ndarray, cols_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Alternating least squares of the two-limb model on summed Grams.

    Returns ``B`` ``(p, 2)`` (each limb's polynomial over all features, zero outside the limb) and ``C`` ``(2, m)``
    (their view directions), so that the model's coefficient matrix is ``B @ C``.
    """
    p = ff.shape[0]
    # Every latent polynomial: (latent index, its feature columns); limb A's first.
    latent_cols = [cols_a, cols_b]
    pos = np.concatenate([np.full(len(c), u) for u, c in enumerate(latent_cols)])
    idx = np.concatenate(latent_cols)
    g = ff[np.ix_(idx, idx)]
    ridge = _RIDGE * np.trace(ff) / p
    coef = np.linalg.solve(g + ridge * np.eye(len(idx)), fy[idx])
    c = np.concatenate(
        [np.linalg.svd(part, full_matrices=False)[2][:1] for part in (coef[: len(cols_a)], coef[len(cols_a) :])]
    )
    b = np.zeros((p, 2))
    for _ in range(_ALS_ITERATIONS):
        # Given the directions C: normal equations for every latent's polynomial at once.
        cc = c @ c.T
        rhs = (fy @ c.T)[idx, pos]
        beta = np.linalg.solve(g * cc[np.ix_(pos, pos)] + ridge * np.eye(len(idx)), rhs)
        b[:] = 0.0
        b[idx, pos] = beta
        # Given the polynomials: their directions by least squares.
        pp = b.T @ ff @ b
        c = np.linalg.solve(pp + 1e-12 * np.trace(pp) * np.eye(len(pp)), b.T @ fy)
    return b, c


def _demean(a: np.ndarray, starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """``a`` (N, k), rows grouped by trial (trial k from ``starts[k]``, ``counts[k]`` rows), minus its trial's mean."""
    return a - np.repeat(np.add.reduceat(a, starts, axis=0) / counts[:, None], counts, axis=0)


class _Rows:
    """The rows of some trials, grouped by trial: features, view (demeaned within trials)."""

    def __init__(self, features: np.ndarray, view: np.ndarray, trial: np.ndarray) -> None:
        order = np.argsort(trial, kind="stable")
        _, self.starts, counts = np.unique(trial[order], return_index=True, return_counts=True)
        self.counts = counts.astype(float)
        self.features = features[order]
        self.view = self.demean(view[order])

    def demean(self, a: np.ndarray) -> np.ndarray:
        """``a`` (rows in this object's order) minus each trial's mean."""
        return _demean(a, self.starts, self.counts.astype(int))

    def per_trial(self, values: np.ndarray) -> np.ndarray:
        """Sums of ``values`` (N,) per trial."""
        return np.add.reduceat(values, self.starts)

    def latents(self, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The two limbs' scalars ``phi`` (N, 2), and the demeaned design ``[phi_A, phi_B, phi_A^2, phi_A phi_B,
        phi_B^2]`` (N, 5)."""
        phi = self.features @ b
        a, c = phi[:, 0], phi[:, 1]
        design = np.stack([a, c, a * a, a * c, c * c], 1)
        return phi, self.demean(design), design

    def errors_rank1(self, b: np.ndarray, c: np.ndarray) -> np.ndarray:
        """Squared error per trial of the rank-1 model ``y = phi_A c_A + phi_B c_B`` (``c`` (2, m))."""
        residual = self.view - self.demean(self.features @ b) @ c
        return self.per_trial(np.sum(residual * residual, 1))

    def errors(self, b: np.ndarray, c: np.ndarray) -> np.ndarray:
        """Squared error of the model per trial."""
        _, design, _ = self.latents(b)
        residual = self.view - design @ c
        return self.per_trial(np.sum(residual * residual, 1))


def _refine(rows: _Rows, b: np.ndarray, cols_a: np.ndarray, cols_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Newton (Levenberg-Marquardt damped) of the view as a quadratic of the two limbs' scalars.

    ``y = b_trial + G(phi_A, phi_B)``, ``G`` quadratic with coefficients ``C`` (5, m), the limbs interacting
    only through their scalars (the torso's roll and pitch are one smooth function of both support heights).
    ``C`` is solved exactly for every ``phi`` (variable projection); ``phi`` starts from the rank-1 fit.
    """
    cols = [cols_a, cols_b]
    b = b.copy()

    def project(bm: np.ndarray) -> tuple[np.ndarray, float]:
        _, design, _ = rows.latents(bm)
        gram = design.T @ design
        c = np.linalg.solve(gram + 1e-9 * np.trace(gram) * np.eye(5), design.T @ rows.view)
        residual = rows.view - design @ c
        return c, float(np.sum(residual * residual))

    c, cost = project(b)
    damping = 1e-3
    for _ in range(_GN_ITERATIONS):
        phi, _, _ = rows.latents(b)
        # d design / d beta_limb: columns (phi_A, phi_B, phi_A^2, phi_A phi_B, phi_B^2) by limb.
        dg = [
            np.stack([np.ones(len(phi)), np.zeros(len(phi)), 2 * phi[:, 0], phi[:, 1], np.zeros(len(phi))], 1),
            np.stack([np.zeros(len(phi)), np.ones(len(phi)), np.zeros(len(phi)), phi[:, 0], 2 * phi[:, 1]], 1),
        ]
        blocks = []
        for limb in range(2):
            weight = dg[limb] @ c  # (N, m): d y_k / d phi_limb
            f = rows.features[:, cols[limb]]
            jac = weight[:, :, None] * f[:, None, :]  # (N, m, p_limb)
            blocks.append(rows.demean(jac.reshape(len(f), -1)).reshape(jac.shape))
        jac = np.concatenate(blocks, 2).reshape(-1, len(cols_a) + len(cols_b))
        residual = (rows.view - rows.latents(b)[1] @ c).reshape(-1)
        jtj = jac.T @ jac
        jtr = jac.T @ residual
        improved = False
        for _ in range(8):
            step = np.linalg.solve(jtj + damping * (np.diag(np.diag(jtj)) + 1e-12 * np.eye(len(jtj))), jtr)
            trial_b = b.copy()
            trial_b[cols_a, 0] += step[: len(cols_a)]
            trial_b[cols_b, 1] += step[len(cols_a) :]
            trial_c, trial_cost = project(trial_b)
            if trial_cost < cost:
                b, c, cost, damping, improved = trial_b, trial_c, trial_cost, damping / 3.0, True
                break
            damping *= 10.0
        if not improved or damping < 1e-12:
            break
    return b, c


def _independence(z: np.ndarray, trial: np.ndarray) -> float:
    """``1 -`` the median over trials of the largest ``|corr(q_i, q_j)|`` between joints within the trial."""
    worst = []
    for k in np.unique(trial):
        rows = z[trial == k]
        moving = rows.std(0) > 1e-9
        if moving.sum() < 2:
            worst.append(1.0)
            continue
        corr = np.corrcoef(rows[:, moving].T)
        worst.append(float(np.max(np.abs(corr[~np.eye(len(corr), dtype=bool)]))))
    return float(1.0 - np.median(worst))


def _groupings(n: int) -> list[tuple[tuple[int, ...], tuple[int, ...]]]:
    """Every split of n joints into two non-empty groups (the one holding joint 0 first)."""
    out = []
    for size in range(1, n):
        for rest in itertools.combinations(range(1, n), size - 1):
            a = (0, *rest)
            b = tuple(i for i in range(n) if i not in a)
            if b:
                out.append((a, b))
    return out


def _label(ids: Sequence[int], a: Sequence[int], b: Sequence[int]) -> list[list[int]]:
    return sorted((sorted(ids[i] for i in g) for g in (a, b)), key=lambda g: g[0])


def limb_model_readout(
    joints: np.ndarray,
    view: np.ndarray,
    trial: np.ndarray,
    motor_ids: Sequence[int],
    *,
    min_confidence: float = DEFAULT_MIN_Z,
    folds: int = 8,
    limb_sizes: Sequence[int] | None = None,
) -> LimbModelReadout:
    """Group the motors into two limbs by the limb model, or say the data cannot tell (see the module docstring).

    Parameters
    ----------
    joints : numpy.ndarray
        ``(N, n)`` joint readings (rad), ``n >= 2``.
    view : numpy.ndarray
        ``(N, m)`` view features (fixation x, y; optionally the image rotation), any units: each is
        standardised.
    trial : numpy.ndarray
        ``(N,)`` trial id of each row; at least 4 trials.
    motor_ids : sequence of int
        Motor id of each joint column.
    min_confidence : float
        Paired z below which the readout is undecided.
    folds : int
        Trial folds for the held-out error (at most the number of trials).
    limb_sizes : sequence of int, optional
        Only consider groupings whose smaller limb has one of these sizes (e.g. ``[3]`` for two arms of
        three); default every split into two non-empty limbs.

    Returns
    -------
    LimbModelReadout

    Raises
    ------
    ValueError
        For mismatched shapes, non-finite values, fewer than 4 trials or no grouping to consider.
    """
    q = np.asarray(joints, dtype=float)
    y = np.asarray(view, dtype=float)
    y = y[:, None] if y.ndim == 1 else y
    t = np.asarray(trial).reshape(-1)
    ids = [int(i) for i in motor_ids]
    n = q.shape[1] if q.ndim == 2 else 0
    if n < 2 or len(ids) != n or y.ndim != 2 or len(y) != len(q) or len(t) != len(q):
        raise ValueError(
            f"expected joints (N, n >= 2), view (N, m), trial (N,) and n motor ids; got "
            f"{q.shape}, {y.shape}, {t.shape} and {len(ids)} ids"
        )
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(y))):
        raise ValueError("joints and view must be finite")
    trials = np.unique(t)
    if len(trials) < 4:
        raise ValueError(f"need at least 4 trials to cross-validate, got {len(trials)}")
    sd = q.std(0)
    z = (q - q.mean(0)) / np.where(sd > 0, sd, 1.0)
    ysd = y.std(0)
    ys = (y - y.mean(0)) / np.where(ysd > 0, ysd, 1.0)
    monomials = _monomials(n)
    features = np.stack([np.prod(z[:, list(mono)], axis=1) for mono in monomials], 1)
    grams = _Grams(features, ys, t)
    everything = _Rows(features, ys, t)
    total = float(np.sum(everything.view**2))
    k = max(2, min(int(folds), len(trials)))
    fold_of = np.arange(len(trials)) % k
    splits = _groupings(n)
    if limb_sizes is not None:
        sizes = {int(s) for s in limb_sizes}
        splits = [(a, b) for a, b in splits if min(len(a), len(b)) in sizes]
    if not splits:
        raise ValueError(f"no grouping of {n} joints has a limb of size {sorted(limb_sizes or [])}")
    folds_rows = []
    for f in range(k):
        held = np.isin(t, trials[fold_of == f])
        folds_rows.append(
            (
                grams.ff[fold_of != f].sum(0),
                grams.fy[fold_of != f].sum(0),
                _Rows(features[~held], ys[~held], t[~held]),
                _Rows(features[held], ys[held], t[held]),
                np.flatnonzero(fold_of == f),
            )
        )
    heldout = np.zeros((len(splits), len(trials)))
    heldout_rank1 = np.zeros(len(splits))
    fitted = np.zeros(len(splits))
    for s, (a, b) in enumerate(splits):
        cols_a, cols_b = _block_columns(monomials, a), _block_columns(monomials, b)
        bmat, _ = _fit(grams.ff.sum(0), grams.fy.sum(0), cols_a, cols_b)
        bmat, c = _refine(everything, bmat, cols_a, cols_b)
        fitted[s] = float(everything.errors(bmat, c).sum())
        for ff, fy, train, test, which in folds_rows:
            bmat, c = _fit(ff, fy, cols_a, cols_b)
            heldout_rank1[s] += float(test.errors_rank1(bmat, c).sum())
            bmat, c = _refine(train, bmat, cols_a, cols_b)
            heldout[s, which] = test.errors(bmat, c)
    order = np.argsort(heldout.sum(1), kind="stable")
    scores = [
        GroupingScore(_label(ids, *splits[i]), float(heldout[i].sum() / total), float(fitted[i] / total)) for i in order
    ]
    best, second = order[0], order[1] if len(order) > 1 else order[0]
    diff = heldout[second] - heldout[best]
    spread = float(diff.std(ddof=1)) if len(diff) > 1 else 0.0
    confidence = float(diff.mean() / (spread / math.sqrt(len(diff)))) if spread > 0 else 0.0
    rank1_best = _label(ids, *splits[int(np.argmin(heldout_rank1))])
    agree = rank1_best == scores[0].limbs
    independence = _independence(z, t)
    problems = []
    if confidence < min_confidence:
        problems.append(f"z < {min_confidence:g}")
    if not agree:
        problems.append(f"the simpler one-direction-per-limb model prefers {rank1_best}")
    if independence < MIN_INDEPENDENCE:
        problems.append(f"the joints moved together within trials (independence {independence:.2f})")
    if len(trials) < MIN_DECIDING_TRIALS:
        problems.append(f"only {len(trials)} trials (a decision needs {MIN_DECIDING_TRIALS})")
    decided = not problems and scores[0].heldout_error < 1.0
    evidence = (
        f"held-out error {scores[0].heldout_error:.3f} of the view's variance against the runner-up "
        f"{scores[1].limbs} {scores[1].heldout_error:.3f}, z = {confidence:.1f} over {len(trials)} trials"
    )
    if decided:
        why = f"the limb model of {scores[0].limbs} predicts held-out trials best ({evidence}; "
        why += f"threshold {min_confidence:g})"
    else:
        why = (
            f"undecided: the best grouping {scores[0].limbs} is not clear ({evidence}; {'; '.join(problems)}); "
            "babble longer, with the joints moving independently, and start from a pose where every joint moves "
            "the view"
        )
    return LimbModelReadout(
        limbs=scores[0].limbs if decided else None,
        best=scores[0],
        runner_up=scores[1],
        confidence=confidence,
        min_confidence=float(min_confidence),
        independence=independence,
        rank1_best=rank1_best,
        groupings=scores,
        folds=k,
        why=why,
    )
