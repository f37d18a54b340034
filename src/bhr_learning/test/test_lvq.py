"""LVQ1: prototype allocation by hand, the batched trainer against the plain per-sample reference."""

from __future__ import annotations

import numpy as np
import pytest

from bhr_learning.stage1.lvq import allocate_prototypes, lvq1_reference, predict, train_lvq1


def two_classes(seed=0, n=60):
    rng = np.random.default_rng(seed)
    x = np.concatenate([rng.normal(size=(n, 2)) * 0.4 + [-2, 0], rng.normal(size=(n, 2)) * 0.4 + [2, 0]])
    return x, np.repeat([0, 1], n)


def test_allocation_is_proportional_with_at_least_one_each():
    y = np.array([0] * 70 + [1] * 20 + [2] * 10)
    assert list(allocate_prototypes(y, 10)) == [0] * 7 + [1] * 2 + [2]
    # 7 prototypes for 70 / 20 / 10: ideal 4.9 / 1.4 / 0.7 -> floors 4 / 1 / 1 (at least one), one left for
    # the largest remainder (class 0).
    assert np.bincount(allocate_prototypes(y, 7)).tolist() == [5, 1, 1]
    assert np.bincount(allocate_prototypes(y, 3)).tolist() == [1, 1, 1]
    with pytest.raises(ValueError, match="2 prototypes cannot represent 3 classes"):
        allocate_prototypes(y, 2)


def test_one_step_by_hand():
    # One prototype per class at x = +-1; one epoch over a single sample at 0.5 of class 1 with rate 0.5:
    # the nearest prototype (+1, class 1) moves halfway towards it -> 0.75.
    x = np.array([[0.5], [-3.0]])
    y = np.array([1, 0])
    w, labels = lvq1_reference(x, y, 2, epochs=1, rate=0.5, rng=np.random.default_rng(0))
    assert labels.tolist() == [0, 1]
    # Starting points are samples of each class: class 0 -> -3, class 1 -> 0.5; both samples sit on their
    # own prototype, so nothing moves.
    np.testing.assert_allclose(w, [[-3.0], [0.5]])


@pytest.mark.parametrize("restart", [0, 2])
def test_batched_training_equals_the_reference(restart):
    x, y = two_classes()
    batched = train_lvq1(x, y, 6, epochs=4, rate=0.05, restarts=3, seed=7)
    w, labels = lvq1_reference(x, y, 6, epochs=4, rate=0.05, rng=np.random.default_rng([7, restart]))
    np.testing.assert_allclose(batched.weights[restart], w, atol=1e-12)
    np.testing.assert_array_equal(batched.labels[restart], labels)


def test_separable_classes_are_learned_and_float32_agrees():
    x, y = two_classes(seed=1)
    r = train_lvq1(x, y, 4, epochs=20, rate=0.05, restarts=2, seed=0)
    assert r.accuracy.min() == 1.0
    np.testing.assert_array_equal(predict(r.weights[0], r.labels[0], x), y)
    r32 = train_lvq1(x, y, 4, epochs=20, rate=0.05, restarts=2, seed=0, dtype=np.float32)
    np.testing.assert_allclose(r32.weights, r.weights, atol=1e-4)


def test_per_restart_targets_and_samples():
    x, y = two_classes()
    flipped = 1 - y
    r = train_lvq1(np.stack([x, x]), np.stack([y, flipped]), 4, epochs=5, rate=0.05, seed=0)
    assert r.weights.shape == (2, 4, 2)
    assert r.accuracy.min() == 1.0
    with pytest.raises(ValueError, match="rate must be in"):
        train_lvq1(x, y, 4, rate=0.0)


def test_overlapping_classes_make_lvq1_run_away_and_it_is_flagged():
    # Labels that say nothing about the inputs: most samples push their nearest prototype away.
    rng = np.random.default_rng(0)
    x = rng.normal(size=(100, 2))
    y = rng.integers(0, 8, 100)
    r = train_lvq1(x, y, 8, epochs=30, rate=0.1, restarts=3, seed=0)
    assert r.diverged.all()
    assert np.abs(r.weights).max() > 1e3 * np.abs(x).max()
    separable = train_lvq1(*two_classes(), 4, epochs=20, rate=0.05, restarts=3, seed=0)
    assert not separable.diverged.any()


def test_pulls_by_hand():
    # Class 0: samples 0 (twice), so its prototype starts at 0; class 1: samples 2 and 3, its prototype
    # starts at 2 or 3. Rate 0.5, one epoch. A class-0 sample sits on its prototype (no move); a class-1
    # sample is nearer to the class-1 prototype (inside [2, 3]) than to 0, which moves halfway towards it:
    # from 2, visiting 3 then 2: 2.5 -> 2.25, visiting 2 then 3: 2 -> 2.5; from 3: 3 -> 2.5 or 2.5 -> 2.75.
    x = np.array([[0.0], [0.0], [2.0], [3.0]])
    y = np.array([0, 0, 1, 1])
    fast = train_lvq1(x, y, 2, epochs=1, rate=0.5, restarts=8, seed=0)
    np.testing.assert_array_equal(fast.weights[:, 0, 0], 0.0)
    assert set(fast.weights[:, 1, 0].tolist()) <= {2.25, 2.5, 2.75}
    for r in range(8):
        w, _ = lvq1_reference(x, y, 2, epochs=1, rate=0.5, rng=np.random.default_rng([0, r]))
        np.testing.assert_array_equal(fast.weights[r], w)


@pytest.mark.parametrize("prototypes", [30, 320])
def test_compiled_training_equals_the_reference_on_stage1_sized_networks(prototypes):
    # Six joint columns and overlapping classes as in the sweep; 320 prototypes take the path that skips
    # distances which cannot change the winner (lvq.REMEMBER_FROM): the networks must still be the reference's.
    rng = np.random.default_rng(5)
    x = rng.normal(size=(400, 6))
    y = (x[:, 0] + 0.5 * rng.normal(size=400) > 0).astype(int) + 2 * (x[:, 3] > 0.3)
    fast = train_lvq1(x, y, prototypes, epochs=6, rate=0.01, restarts=2, seed=11)
    for r in range(2):
        w, labels = lvq1_reference(x, y, prototypes, epochs=6, rate=0.01, rng=np.random.default_rng([11, r]))
        np.testing.assert_array_equal(fast.labels[r], labels)
        np.testing.assert_array_equal(fast.weights[r], w)
