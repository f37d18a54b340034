"""The SOM: hand-checkable behaviour, batched restarts = one by one, and MiniSom on the same data."""

from __future__ import annotations

import numpy as np
import pytest
from minisom import MiniSom

from bhr_learning.stage1.som import grid_coordinates, quantisation_error, train_som


def clusters(seed=0, n=100):
    rng = np.random.default_rng(seed)
    centres = np.array([[0, 0, 0], [4, 0, 0], [0, 4, 0], [0, 0, 4]], float)
    return np.concatenate([c + 0.3 * rng.normal(size=(n, 3)) for c in centres])


def test_grid_coordinates_are_row_major():
    np.testing.assert_array_equal(grid_coordinates(2, 3), [[0, 0], [0, 1], [0, 2], [1, 0], [1, 1], [1, 2]])


def test_quantisation_error_by_hand():
    data = np.array([[0.0, 0.0], [3.0, 4.0]])
    assert quantisation_error(data, np.array([[0.0, 0.0]])) == pytest.approx(2.5)
    np.testing.assert_allclose(quantisation_error(data, np.zeros((2, 1, 2))), [2.5, 2.5])


@pytest.mark.parametrize("algorithm", ["batch", "online"])
def test_a_map_with_one_unit_per_cluster_finds_the_centres(algorithm):
    x = clusters()
    r = train_som(x, (2, 2), epochs=30, algorithm=algorithm, sigma_start=1.0, sigma_end=0.05, seed=1)
    w = r.weights[0]
    centres = np.array([[0, 0, 0], [4, 0, 0], [0, 4, 0], [0, 0, 4]], float)
    # Every centre has a unit within 0.3 (the clusters' spread).
    assert np.linalg.norm(w[:, None] - centres[None], axis=-1).min(0).max() < 0.3


@pytest.mark.parametrize("algorithm", ["batch", "online"])
def test_restarts_in_one_call_equal_restarts_one_by_one_and_are_seeded(algorithm):
    x = clusters(n=20)
    together = train_som(x, (3, 3), epochs=3, restarts=3, seed=4, algorithm=algorithm)
    again = train_som(x, (3, 3), epochs=3, restarts=3, seed=4, algorithm=algorithm)
    np.testing.assert_array_equal(together.weights, again.weights)
    fewer = train_som(x, (3, 3), epochs=3, restarts=1, seed=4, algorithm=algorithm)
    if algorithm == "batch":
        np.testing.assert_allclose(together.weights[0], fewer.weights[0], atol=1e-12)
    assert not np.allclose(together.weights[0], together.weights[1])


@pytest.mark.parametrize("grid", [(5, 5), (7, 7)])
def test_quantisation_error_is_no_worse_than_minisom(grid):
    x = clusters(seed=2, n=100)
    ours = train_som(x, grid, epochs=20, restarts=3, seed=0)
    theirs = []
    for seed in range(3):
        m = MiniSom(grid[0], grid[1], 3, sigma=max(grid) / 2, learning_rate=0.5, random_seed=seed)
        m.random_weights_init(x)
        m.train(x, 20 * len(x), random_order=True)
        theirs.append(m.quantization_error(x))
    assert ours.quantisation_error.mean() <= 1.05 * np.mean(theirs)


def test_unknown_algorithm_is_named():
    with pytest.raises(ValueError, match="unknown SOM algorithm 'kohonen'; valid: batch, online"):
        train_som(np.zeros((4, 2)), (2, 2), algorithm="kohonen")
