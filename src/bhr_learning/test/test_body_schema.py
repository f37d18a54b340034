"""Readouts and scores on hand-checkable matrices and synthetic views with a known limb structure."""

from __future__ import annotations

import numpy as np
import pytest

from bhr_learning.stage1.babbling import babbling_references
from bhr_learning.stage1.body_schema import (
    best_partners,
    cosine_similarity,
    group_limbs,
    limbs_from_best_partners,
    network_effects,
    quadratic_effects,
    regression_effects,
    row_passes,
    score_against_truth,
    study_score,
    weight_correlation,
)

IDS = [1, 2, 3, 4, 5, 6]
TRUTH = [[1, 3, 5], [2, 4, 6]]
BLOCK = np.array(
    [
        [1.0, 0.1, 0.8, 0.0, 0.7, 0.2],
        [0.1, 1.0, 0.0, 0.9, 0.2, 0.6],
        [0.8, 0.0, 1.0, 0.1, 0.5, 0.0],
        [0.0, 0.9, 0.1, 1.0, 0.0, 0.3],
        [0.7, 0.2, 0.5, 0.0, 1.0, 0.1],
        [0.2, 0.6, 0.0, 0.3, 0.1, 1.0],
    ]
)


def test_weight_correlation_is_pearson_of_the_columns():
    rng = np.random.default_rng(0)
    w = rng.normal(size=(30, 6))
    np.testing.assert_allclose(weight_correlation(w), np.corrcoef(w.T))
    stack = weight_correlation(np.stack([w, 2 * w + 1]))
    np.testing.assert_allclose(stack[1], np.corrcoef(w.T))
    w[:, 2] = 5.0  # a column that never varies
    c = weight_correlation(w)
    assert c[2, 2] == 1.0 and np.all(c[2, [0, 1, 3, 4, 5]] == 0.0)


def test_the_studys_row_test_by_hand():
    assert best_partners(BLOCK).tolist() == [2, 3, 0, 1, 0, 1]
    assert row_passes(BLOCK, IDS, TRUTH).all()
    assert study_score(BLOCK, IDS, TRUTH) == 1.0
    wrong = BLOCK.copy()
    wrong[4, 1] = wrong[1, 4] = 0.95  # motor 5's best partner becomes motor 2 (other arm), and 2's becomes 5
    assert row_passes(wrong, IDS, TRUTH).tolist() == [True, False, True, True, False, True]
    assert study_score(wrong, IDS, TRUTH) == pytest.approx(4 / 6)
    # The same matrix read with a permuted wiring: labels only.
    assert study_score(BLOCK, [1, 2, 5, 3, 4, 6], [[1, 5, 4], [2, 3, 6]]) == 1.0


def test_chance_level_of_the_row_test_is_two_fifths():
    rng = np.random.default_rng(0)
    m = rng.normal(size=(4000, 6, 6))
    assert study_score(m, IDS, TRUTH).mean() == pytest.approx(0.4, abs=0.01)


def test_limbs_and_the_truth_score():
    assert limbs_from_best_partners(BLOCK, IDS) == TRUTH
    assert score_against_truth(TRUTH, [[2, 4, 6], [1, 3, 5]]) == 1.0
    assert score_against_truth([[1, 3], [5], [2, 4, 6]], TRUTH) == 0.5
    assert score_against_truth([[1, 3, 5]], TRUTH) == 0.5  # motors 2, 4, 6 missing
    limbs, quality = group_limbs(BLOCK, IDS)
    assert limbs == TRUTH
    assert quality["within"] > quality["between"]
    assert len(group_limbs(BLOCK, IDS, n_limbs=3)[0]) == 3


def synthetic_view(mirrored=(), design="independent", seed=0):
    """A view driven by two limbs, like the crawl: each limb's joints act through its support height
    ``h = sum b_j q_j - a_j q_j^2``, and the shoulder rolls (columns 2, 3) act linearly only through the torso's
    yaw, one channel shared by both arms (their height effect is even in the angle)."""
    rng = np.random.default_rng(seed)
    q = babbling_references(np.zeros(6), design=design, amplitude=0.3, trials=20, steps=100, seed=seed)
    q = q.reshape(-1, 6)
    n = len(q)
    lin = np.array([0.5, 0.4, 0.0, 0.0, 0.7, 0.45])
    curv = np.array([1.0, 0.8, 1.2, 0.9, 0.7, 1.1])
    h_right = (lin[[0, 2, 4]] * q[:, [0, 2, 4]] - curv[[0, 2, 4]] * q[:, [0, 2, 4]] ** 2).sum(1)
    h_left = (lin[[1, 3, 5]] * q[:, [1, 3, 5]] - curv[[1, 3, 5]] * q[:, [1, 3, 5]] ** 2).sum(1)
    yaw = 0.8 * (q[:, 2] - q[:, 3])
    view = np.stack([10 * (h_left - h_right) + 15 * yaw, -20 * (h_left + h_right)], 1)
    view += 0.01 * rng.normal(size=(n, 2))
    reading = q.copy()
    reading[:, list(mirrored)] *= -1
    return reading, view, np.repeat(np.arange(n // 100), 100)


def test_regression_effects_recover_a_linear_map():
    rng = np.random.default_rng(1)
    q = np.cumsum(rng.normal(size=(500, 6)), 0)
    j = rng.normal(size=(2, 6))
    y = q @ j.T + 3.0
    np.testing.assert_allclose(regression_effects(q, y), j, atol=1e-6)
    np.testing.assert_allclose(network_effects(q, y), j, atol=1e-6)


def test_a_mirrored_arm_makes_the_shoulder_rolls_look_alike_to_any_linear_readout():
    # The rolls act linearly only through the shared yaw: opposite effects with one sign convention,
    # the same effect when the left arm is mounted mirrored, whatever other view features are added.
    q, view, trial = synthetic_view()
    assert cosine_similarity(regression_effects(q, view, trial))[2, 3] < -0.95
    q, view, trial = synthetic_view(mirrored=(1, 3, 5))
    assert cosine_similarity(regression_effects(q, view, trial))[2, 3] > 0.95


@pytest.mark.parametrize("mirrored", [(), (1, 3, 5), (0, 3)])
def test_curvature_finds_the_limbs_whatever_the_mounting(mirrored):
    q, view, trial = synthetic_view(mirrored=mirrored)
    quad = quadratic_effects(q, view, trial)
    assert quad.curvature_identifiable > 0.5
    assert group_limbs(cosine_similarity(quad.curvature), IDS)[0] == TRUTH


def test_curvature_is_not_identifiable_from_the_studys_babbling():
    q, view, trial = synthetic_view(design="study")
    assert quadratic_effects(q, view, trial).curvature_identifiable < 0.05


def test_two_fixation_classes_give_a_rank_one_network_map_which_the_sweep_labels():
    # LVQ prototypes stand for their class's mean fixation point: with two classes the targets take two
    # values, the affine fit maps every joint onto the line through them, and all effects are parallel.
    from bhr_learning.stage1.learn import class_fixation
    from bhr_learning.stage1.sweep import _effects_unable, _rank

    rng = np.random.default_rng(0)
    fix = rng.normal(size=(200, 2))
    targets = (fix[:, 0] > 0).astype(int)
    joints = rng.normal(size=(12, 6))
    labels = np.repeat([0, 1], 6)
    j = network_effects(joints, class_fixation(fix, targets, labels))
    assert j.shape == (2, 6) and _rank(j) == 1
    np.testing.assert_allclose(np.abs(cosine_similarity(j)), 1.0, atol=1e-9)
    assert "k = 2 fixation classes" in _effects_unable(1, [2, 2])
    three = (fix[:, 0] > 0).astype(int) + (fix[:, 1] > 0.5)
    assert _rank(network_effects(joints, class_fixation(fix, three, np.repeat([0, 1, 2], 4)))) == 2
    assert _effects_unable(2, [3]) is None
