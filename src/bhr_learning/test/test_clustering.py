"""k-means, the silhouette (against scikit-learn) and the similarity-matrix estimate, on hand-checkable cases."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.metrics import silhouette_samples as sk_silhouette_samples

from bhr_learning.stage1.clustering import (
    choose_k,
    kmeans,
    silhouette_curve,
    silhouette_samples,
    silhouette_score,
    similarity_matrix,
    singular_value_estimate,
)


def blobs(k=3, n=40, spread=0.3, seed=0):
    rng = np.random.default_rng(seed)
    centres = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0], [10.0, 10.0]])[:k]
    return np.concatenate([c + spread * rng.normal(size=(n, 2)) for c in centres]), np.repeat(np.arange(k), n)


def test_kmeans_on_a_hand_checkable_case():
    x = np.array([[0.0], [1.0], [10.0], [11.0]])
    r = kmeans(x, 2, seed=0)
    assert list(r.labels) == [0, 0, 1, 1]  # numbered by first appearance
    np.testing.assert_allclose(r.centres, [[0.5], [10.5]])
    assert r.inertia == pytest.approx(4 * 0.25)


def test_kmeans_finds_separated_blobs_and_is_seeded():
    x, truth = blobs(4)
    r = kmeans(x, 4, seed=3)
    assert len(set(zip(r.labels, truth, strict=True))) == 4  # a relabelling of the truth
    again = kmeans(x, 4, seed=3)
    np.testing.assert_array_equal(r.labels, again.labels)
    np.testing.assert_array_equal(r.centres, again.centres)


@pytest.mark.parametrize("k", [0, 5])
def test_kmeans_rejects_impossible_k(k):
    with pytest.raises(ValueError, match=r"k must be in 1\.\.4"):
        kmeans(np.zeros((4, 2)), k)


def test_silhouette_by_hand():
    # a = 1 (the other member), b = mean distance to {10, 11} = 9.5 for point 0 -> 1 - 1/9.5.
    x = np.array([[0.0], [1.0], [10.0], [11.0]])
    s = silhouette_samples(x, [0, 0, 1, 1])
    assert s[0] == pytest.approx(1 - 1 / 10.5)
    assert s[1] == pytest.approx(1 - 1 / 9.5)
    # A point alone in its class scores 0, as in scikit-learn.
    assert silhouette_samples(x, [0, 0, 1, 2])[2] == 0.0


@pytest.mark.parametrize("seed", [0, 1])
def test_silhouette_matches_scikit_learn(seed):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(300, 2)) * [30, 10]
    for labels in (rng.integers(0, 6, 300), kmeans(x, 7, seed=seed).labels):
        np.testing.assert_allclose(silhouette_samples(x, labels), sk_silhouette_samples(x, labels), atol=1e-8)


def test_silhouette_curve_peaks_at_the_number_of_blobs():
    x, _ = blobs(3)
    curve = silhouette_curve(x, range(2, 7), seed=0)
    assert choose_k(curve) == 3
    assert curve[3] == pytest.approx(silhouette_score(x, kmeans(x, 3, seed=0).labels))


def test_similarity_matrix_is_scaled_by_the_spread():
    x = np.array([[0.0, 0.0], [2.0, 0.0]])  # standardised: (-1, 0) and (1, 0); d = 2 -> exp(-2)
    np.testing.assert_allclose(similarity_matrix(x), [[1, np.exp(-2)], [np.exp(-2), 1]])
    np.testing.assert_allclose(similarity_matrix(x, standardise=False)[0, 1], np.exp(-2))


def test_singular_values_count_the_blobs():
    x, _ = blobs(4, n=30, spread=0.3)
    values, k = singular_value_estimate(x, k_max=10)
    assert k == 4
    assert np.all(np.diff(values) <= 1e-9)
