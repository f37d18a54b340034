"""The limb-model readout on views built by hand: it finds the limbs a view really separates, and only those."""

from __future__ import annotations

import numpy as np
import pytest

from bhr_learning.stage1.limb_model import _groupings, limb_model_readout

IDS = [1, 2, 3, 4, 5, 6]
TRUTH = [[1, 3, 5], [2, 4, 6]]  # columns 0, 2, 4 and 1, 3, 5


def babbling(trials: int = 12, steps: int = 40, seed: int = 0, together: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Joint angles: every joint its own sine per trial (or all joints one and the same sine)."""
    rng = np.random.default_rng(seed)
    k = np.arange(steps) / (steps - 1)
    q, trial = [], []
    for t in range(trials):
        half = rng.permutation(np.arange(2, 8))[:6] if not together else np.full(6, 2)
        signs = rng.choice([-1.0, 1.0], 6) if not together else np.ones(6)
        q.append(0.2 + 0.3 * signs * np.sin(np.pi * half[None, :] * k[:, None]))
        trial.append(np.full(steps, t))
    return np.concatenate(q), np.concatenate(trial)


def two_limb_view(q: np.ndarray, noise: float = 0.01, seed: int = 1) -> np.ndarray:
    """A view moved by two limbs, each through one scalar of its own (a "support height"), mixed non-linearly."""
    a = q[:, 0] + 0.5 * q[:, 2] ** 2 - 0.8 * q[:, 0] * q[:, 4] + 0.3 * q[:, 4]
    b = -0.7 * q[:, 1] + q[:, 3] * q[:, 5] + 0.4 * q[:, 3] ** 2 + 0.5 * q[:, 5]
    view = np.stack([a - b, 0.5 * (a + b) + 0.2 * a * b, a + 0.6 * b], 1)
    return view + np.random.default_rng(seed).normal(0, noise, view.shape)


def test_every_split_into_two_limbs_is_weighed_once():
    # 2^(6-1) - 1 = 31 ways to split six joints into two non-empty limbs; 10 of them are three + three.
    splits = _groupings(6)
    assert len(splits) == 31 and len({frozenset(map(frozenset, s)) for s in splits}) == 31
    assert sum(len(a) == 3 for a, _ in splits) == 10
    assert _groupings(2) == [((0,), (1,))]


def test_a_view_moved_by_two_limbs_gives_those_limbs_with_confidence():
    q, trial = babbling()
    r = limb_model_readout(q, two_limb_view(q), trial, IDS, limb_sizes=[3])
    assert r.decided and r.limbs == TRUTH and r.rank1_best == TRUTH
    assert r.confidence > 3 * r.min_confidence
    # The true grouping predicts held-out trials almost perfectly; every other one does not.
    assert r.best.heldout_error < 0.01 < r.runner_up.heldout_error
    assert len(r.groupings) == 10 and r.groupings[0] == r.best
    assert "predicts held-out trials best" in r.why


def test_mirrored_servos_and_other_ids_do_not_change_the_limbs():
    q, trial = babbling(seed=4)
    view = two_limb_view(q)
    mirrored = q * np.array([1, -1, -1, 1, 1, -1])  # three servos turning the other way round
    r = limb_model_readout(mirrored, view, trial, [11, 7, 3, 9, 5, 1], limb_sizes=[3])
    assert r.decided and r.limbs == [[1, 7, 9], [3, 5, 11]]


def test_every_split_is_weighed_without_the_belief_in_limb_sizes():
    q, trial = babbling(trials=16)
    r = limb_model_readout(q, two_limb_view(q), trial, IDS)
    assert len(r.groupings) == 31 and r.best.limbs == TRUTH


def test_a_blind_view_or_joints_moving_together_leave_it_undecided():
    q, trial = babbling()
    blind = np.random.default_rng(5).normal(size=(len(q), 3))
    r = limb_model_readout(q, blind, trial, IDS, limb_sizes=[3])
    assert not r.decided and r.limbs is None and r.why.startswith("undecided: ")
    assert "babble longer" in r.why
    q, trial = babbling(together=True)
    r = limb_model_readout(q, two_limb_view(q), trial, IDS, limb_sizes=[3])
    assert not r.decided and r.limbs is None and r.independence < 0.01 and "moved together" in r.why
    # Too few trials for a decision, however clear the view.
    q, trial = babbling(trials=6)
    r = limb_model_readout(q, two_limb_view(q), trial, IDS, limb_sizes=[3])
    assert not r.decided and "only 6 trials" in r.why and r.independence > 0.5


def test_bad_input_is_named():
    q, trial = babbling(trials=4)
    view = two_limb_view(q)
    with pytest.raises(ValueError, match="at least 4 trials"):
        limb_model_readout(q[trial < 3], view[trial < 3], trial[trial < 3], IDS)
    with pytest.raises(ValueError, match="finite"):
        limb_model_readout(np.where(q > 0.4, np.nan, q), view, trial, IDS)
    with pytest.raises(ValueError, match="and n motor ids"):
        limb_model_readout(q, view, trial, IDS[:5])
    with pytest.raises(ValueError, match="no grouping of 6 joints has a limb of size"):
        limb_model_readout(q, view, trial, IDS, limb_sizes=[4, 5])
