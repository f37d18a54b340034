"""PONNET on stage-2-like data: random poses within the joint limits rendered by the simulated head camera
(ground-truth markers), both directions, the cycle through the forward model and through the renderer, figures.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from bhr_learning.stage2.ponnet import FEATURES, Ponnet, cycle_error, fit_both
from bhr_learning.stage2.ponnet_plots import plot_forward_predictions, plot_learning_curves, plot_workspace
from bhr_learning.stage2.ponnet_training import TrainConfig, train_validation_split
from bhr_perception.render import SitRenderer
from bhr_ws.sim_world import simulated_exploration

CONFIG = TrainConfig(epochs=500)  # the study's 1000 would double the time for little gain at 600 samples


@pytest.fixture(scope="module")
def data() -> tuple[np.ndarray, np.ndarray, list[str]]:
    return simulated_exploration(600, seed=0)


@pytest.fixture(scope="module")
def models(data) -> dict[str, tuple[Ponnet, Ponnet, dict]]:
    joints, markers, names = data
    return {method: fit_both(joints, markers, names, CONFIG, inverse=method) for method in ("direct", "distal")}


def test_simulated_exploration_is_seeded_and_in_view(data) -> None:
    joints, markers, names = data
    assert joints.shape == markers.shape == (600, 6)
    assert names == ["r_shoulder_pitch", "l_shoulder_pitch", "r_shoulder_roll", "l_shoulder_roll", "r_elbow", "l_elbow"]
    assert np.all(markers[:, [0, 3]] >= 0) and np.all(markers[:, [0, 3]] <= 639)
    assert np.all(markers[:, [1, 4]] >= 0) and np.all(markers[:, [1, 4]] <= 479)
    assert np.all(markers[:, [2, 5]] > 0)
    again = simulated_exploration(20, seed=0)
    np.testing.assert_array_equal(again[0], joints[:20])
    np.testing.assert_array_equal(again[1], markers[:20])
    with pytest.raises(RuntimeError, match="only 0 of 5 poses"):
        simulated_exploration(5, seed=0, min_visible=1.1, max_draws=30)


def test_forward_model_predicts_the_markers(models, data) -> None:
    histories = models["direct"][2]
    markers = data[1]
    rmse = histories["forward"].val_rmse
    assert list(rmse) == list(FEATURES)
    spread = dict(zip(FEATURES, markers.std(axis=0), strict=True))
    # Measured at 600 samples, 500 epochs: 0.11-0.18 of each feature's spread (16-21 px, 1.6-2.3 px in size);
    # predicting the mean would score 1.0.
    for name in FEATURES:
        assert rmse[name] < 0.3 * spread[name], (name, rmse[name], spread[name])
    assert histories["forward"].best_epoch > 100


def test_distal_inverse_closes_the_cycle_better_than_the_direct_one(models, data) -> None:
    _, markers, names = data
    _, val = train_validation_split(len(markers), CONFIG.val_fraction, CONFIG.seed)
    direct = np.median(cycle_error(*models["direct"][:2], markers[val]))
    distal = np.median(cycle_error(*models["distal"][:2], markers[val]))
    # Measured: direct 61 px (it averages the elbow-up and elbow-down poses), distal 21 px.
    assert distal < 0.6 * direct, (direct, distal)
    # The same through the simulated camera itself (not the learned forward model): render the proposed joints.
    renderer = SitRenderer()
    through_world = {}
    for method in ("direct", "distal"):
        proposed = models[method][1].predict(markers[val[:60]])
        errors = []
        for q, target in zip(proposed, markers[val[:60]], strict=True):
            seen = renderer.render(dict(zip(names, q, strict=True))).markers
            if seen["red"] is not None and seen["green"] is not None:
                got = [getattr(seen[colour], f) for colour in ("red", "green") for f in ("x", "y", "size")]
                errors.append(np.linalg.norm(np.array(got) - target))
        assert len(errors) > 40, method
        through_world[method] = float(np.median(errors))
    assert through_world["distal"] < through_world["direct"], through_world


def test_figures_are_written(models, data, tmp_path: Path) -> None:
    joints, markers, _ = data
    forward, _, histories = models["direct"]
    rng = np.random.default_rng(1)
    sampled = rng.uniform(joints.min(axis=0), joints.max(axis=0), size=(500, 6))
    paths = [
        plot_learning_curves(histories, tmp_path / "learning_curves.png"),
        plot_forward_predictions(forward, joints, markers, tmp_path / "forward_predictions.png"),
        plot_workspace(markers, tmp_path / "figures" / "workspace.png", predicted=forward.predict(sampled)),
        plot_learning_curves(histories["inverse"], tmp_path / "one_curve.png"),
    ]
    for path in paths:
        image = imread(path)
        assert image.ndim == 3 and image.shape[0] > 200 and image.shape[1] > 300, path
        assert image.std() > 0.01, f"{path} is blank"
    with pytest.raises(ValueError, match="shape \\(N, 6\\)"):
        plot_workspace(markers[:, :3], tmp_path / "bad.png")
