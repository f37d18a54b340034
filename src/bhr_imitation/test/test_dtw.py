"""DTW: the dtaidistance fast path against the plain reference, on hand-checkable and random cases."""

from __future__ import annotations

import numpy as np
import pytest

from bhr_imitation.dtw import METHODS, dtw, dtw_distance, dtw_matrix, local_costs, normalise


@pytest.mark.parametrize("method", METHODS)
def test_identical_series_score_zero_on_the_diagonal(method):
    a = np.random.default_rng(1).normal(size=(12, 3))
    result = dtw(a, a, method=method)
    assert result.distance == 0.0 and result.cost == 0.0
    np.testing.assert_array_equal(result.path, np.column_stack([np.arange(12), np.arange(12)]))


@pytest.mark.parametrize("method", METHODS)
def test_time_stretched_copy_scores_zero(method):
    a = np.array([0.0, 1.0, 2.0, 3.0])
    stretched = np.repeat(a, 2)
    result = dtw(a, stretched, method=method)
    assert result.cost == 0.0
    assert result.path_length == 8


@pytest.mark.parametrize("method", METHODS)
def test_one_dimensional_case_by_hand(method):
    # Local costs |a_i - b_j|:       b=0  b=2        accumulated:  0  2
    #                          a=0    0    2                       1  1
    #                          a=1    1    1                       3  1
    #                          a=2    2    0
    # Cost 1 along (0,0) (1,0) (2,1): K = 3 (the tie at (2,1) goes to the diagonal), score 1/3.
    result = dtw([0.0, 1.0, 2.0], [0.0, 2.0], method=method)
    assert result.cost == pytest.approx(1.0)
    np.testing.assert_array_equal(result.path, [[0, 0], [1, 0], [2, 1]])
    assert result.distance == pytest.approx(1 / 3)


@pytest.mark.parametrize("method", METHODS)
def test_local_cost_is_euclidean_not_squared(method):
    # (0,0)-(0,0) costs 0 and (3,4)-(0,0) costs 5; squared Euclidean would give 25.
    result = dtw([[0.0, 0.0], [3.0, 4.0]], [[0.0, 0.0]], method=method)
    assert result.cost == pytest.approx(5.0)
    assert result.distance == pytest.approx(2.5)
    np.testing.assert_allclose(local_costs([[3.0, 4.0]], [[0.0, 0.0]]), [[5.0]])


def test_fast_and_reference_agree_on_random_cases():
    rng = np.random.default_rng(7)
    for _ in range(60):
        dims = int(rng.integers(1, 7))
        a = rng.normal(size=(int(rng.integers(1, 25)), dims))
        b = rng.normal(size=(int(rng.integers(1, 25)), dims))
        fast, reference = dtw(a, b, method="fast"), dtw(a, b, method="reference")
        assert fast.cost == pytest.approx(reference.cost, rel=1e-12, abs=1e-12)
        np.testing.assert_array_equal(fast.path, reference.path)


def test_fast_path_avoids_the_warping_path_inner_dist_bug():
    """dtaidistance's C ``warping_path`` follows the squared-Euclidean path whatever ``inner_dist`` says."""
    from dtaidistance import dtw_ndim

    rng = np.random.default_rng(3)
    for _ in range(50):
        a, b = rng.normal(size=(15, 3)), rng.normal(size=(17, 3))
        buggy = np.array(dtw_ndim.warping_path(a, b, inner_dist="euclidean", use_c=True))
        ours = dtw(a, b).path
        if buggy.shape != ours.shape or not np.array_equal(buggy, ours):
            np.testing.assert_array_equal(ours, dtw(a, b, method="reference").path)
            return
    pytest.skip("this dtaidistance's warping_path honours inner_dist: the workaround is no longer needed")


def test_input_errors():
    with pytest.raises(ValueError, match="non-empty"):
        dtw([], [1.0])
    with pytest.raises(ValueError, match="non-finite"):
        dtw([np.nan], [1.0])
    with pytest.raises(ValueError, match="2 dimensions but b has 3"):
        dtw(np.zeros((2, 2)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="fast, reference"):
        dtw([1.0], [1.0], method="fastdtw")


def test_normalisations():
    a = np.array([[0.0, 5.0], [2.0, 5.0], [4.0, 5.0]])
    b = np.array([[10.0, 5.0], [14.0, 5.0]])
    za, zb = normalise([a, b], "zscore", "series")
    np.testing.assert_allclose(za[:, 0], [-np.sqrt(1.5), 0, np.sqrt(1.5)])
    np.testing.assert_allclose(za[:, 1], 0.0)  # an axis that never moves is only centred
    np.testing.assert_allclose(zb[:, 0], [-1.0, 1.0])
    ma, mb = normalise([a, b], "minmax", "pooled")
    np.testing.assert_allclose(ma[:, 0], [0.0, 2 / 14, 4 / 14])
    np.testing.assert_allclose(mb[:, 0], [10 / 14, 1.0])
    pooled = np.vstack(normalise([a, b], "zscore", "pooled"))
    np.testing.assert_allclose(pooled.mean(axis=0), 0.0, atol=1e-12)
    # One scale for both axes: the RMS of the standard deviations, sqrt((8/3 + 0) / 2), so the still axis
    # stays still and the moving one keeps its size against it.
    (ca,) = normalise([a], "common", "series")
    np.testing.assert_allclose(ca[:, 0], [-np.sqrt(3), 0, np.sqrt(3)])
    np.testing.assert_allclose(ca[:, 1], 0.0)
    wide = np.column_stack([a[:, 0], 10 * a[:, 0]])
    (cw,) = normalise([wide], "common", "pooled")
    np.testing.assert_allclose(cw[:, 1], 10 * cw[:, 0])  # ratios between axes are kept
    np.testing.assert_allclose(np.mean(cw.var(axis=0)), 1.0)
    np.testing.assert_array_equal(normalise([a], "none")[0], a)
    with pytest.raises(ValueError, match="zscore, common, minmax, none"):
        normalise([a], "l2")
    with pytest.raises(ValueError, match="pooled, series"):
        normalise([a], "zscore", "global")
    with pytest.raises(ValueError, match="different dimensions"):
        normalise([a, a[:, :1]])


def test_dtw_matrix_symmetric_with_zero_diagonal_and_rectangular():
    rng = np.random.default_rng(5)
    series = [rng.normal(size=(int(n), 3)) for n in (10, 14, 9)]
    square = dtw_matrix(series)
    np.testing.assert_array_equal(np.diag(square), 0.0)
    np.testing.assert_allclose(square, square.T)
    normalised = normalise(series)
    assert square[0, 1] == pytest.approx(dtw_distance(normalised[0], normalised[1]))
    rect = dtw_matrix(series[:2], series, normalisation="none")
    assert rect.shape == (2, 3)
    assert rect[1, 2] == pytest.approx(dtw_distance(series[1], series[2], method="reference"))
    np.testing.assert_allclose(dtw_matrix(series, method="reference"), square)
    with pytest.raises(ValueError, match="at least one"):
        dtw_matrix([])
