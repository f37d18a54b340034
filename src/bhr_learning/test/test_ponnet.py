"""PONNET: hand-checkable fits, normalisation, early stopping, determinism and input checks (ROS-free, fast)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from bhr_learning.stage2.ponnet import FEATURES, Ponnet, cycle_error, fit_both
from bhr_learning.stage2.ponnet_training import ACTIVATIONS, TrainConfig, data_sha256, train_validation_split

L1, L2 = 0.068, 0.074  # the robot's upper arm and forearm (config/robot.yaml)


def planar_arm(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Joint angles of a 2-joint planar arm and its hand position (m): a smooth, nonlinear, known map."""
    rng = np.random.default_rng(seed)
    q = np.column_stack([rng.uniform(-1.5, 1.5, n), rng.uniform(0.2, 2.4, n)])
    x = L1 * np.cos(q[:, 0]) + L2 * np.cos(q[:, 0] + q[:, 1])
    y = L1 * np.sin(q[:, 0]) + L2 * np.sin(q[:, 0] + q[:, 1])
    return q, np.column_stack([x, y])


def linear_data(n: int = 200, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    a = np.array([[2.0, -1.0], [0.5, 3.0], [-4.0, 0.25]])
    b = np.array([10.0, -3.0])
    x = rng.normal(size=(n, 3)) * [1.0, 5.0, 0.1] + [0.0, 100.0, -2.0]
    return x, x @ a + b, a, b


# --- hand-checkable fits --------------------------------------------------------------------------------
def test_identity_activation_fits_a_linear_map_exactly() -> None:
    x, y, _, _ = linear_data()
    config = TrainConfig(hidden=4, epochs=600, lr=0.05, activation="identity", patience=None)
    model, history = Ponnet.fit(x, y, ["a", "b", "c"], ["u", "v"], config)
    scale = y.std(axis=0)
    assert np.max(np.abs(model.predict(x) - y) / scale) < 1e-3
    assert history.val_loss[-1] < 1e-6
    assert set(history.val_rmse) == {"u", "v"}


def test_tanh_fits_a_linear_map_well() -> None:
    x, y, _, _ = linear_data()
    model, _ = Ponnet.fit(x, y, ["a", "b", "c"], ["u", "v"], TrainConfig(hidden=20, epochs=1000))
    relative_rmse = np.sqrt(np.mean((model.predict(x) - y) ** 2, axis=0)) / y.std(axis=0)
    assert np.all(relative_rmse < 0.02), relative_rmse


def test_fits_a_planar_arm_forward_kinematics() -> None:
    q, hand = planar_arm(500)
    model, history = Ponnet.fit(q, hand, ["shoulder", "elbow"], ["x", "y"], TrainConfig(epochs=1000))
    q_test, hand_test = planar_arm(300, seed=1)
    rmse = np.sqrt(np.mean((model.predict(q_test) - hand_test) ** 2, axis=0))
    # Under 2 mm on an arm that reaches 142 mm (measured: about 0.5 mm).
    assert np.all(rmse < 0.002), rmse
    assert history.val_rmse["x"] < 0.002


# --- normalisation --------------------------------------------------------------------------------------
def test_normalisation_uses_the_training_split_and_round_trips() -> None:
    x, y, _, _ = linear_data()
    config = TrainConfig(hidden=8, epochs=5, patience=None)
    model, _ = Ponnet.fit(x, y, ["a", "b", "c"], ["u", "v"], config)
    train, val = train_validation_split(len(x), config.val_fraction, config.seed)
    assert len(val) == 40 and len(train) == 160 and not set(train) & set(val)
    np.testing.assert_array_equal(model.input_mean, x[train].mean(axis=0))
    np.testing.assert_array_equal(model.input_std, x[train].std(axis=0))
    np.testing.assert_array_equal(model.output_mean, y[train].mean(axis=0))
    z = model._normalise_inputs(x)
    np.testing.assert_allclose(z * model.input_std + model.input_mean, x, rtol=1e-12)
    np.testing.assert_allclose(z[train].mean(axis=0), 0.0, atol=1e-9)
    np.testing.assert_allclose(z[train].std(axis=0), 1.0, rtol=1e-9)


def test_predictions_follow_a_change_of_units() -> None:
    q, hand = planar_arm(300)
    config = TrainConfig(hidden=30, epochs=200, patience=None)
    metres, _ = Ponnet.fit(q, hand, ["s", "e"], ["x", "y"], config)
    # degrees in, millimetres out (offset too): z-scoring makes this the same problem
    degrees, _ = Ponnet.fit(np.degrees(q) + 90.0, hand * 1000.0 - 5.0, ["s", "e"], ["x", "y"], config)
    np.testing.assert_allclose(degrees.predict(np.degrees(q) + 90.0), metres.predict(q) * 1000.0 - 5.0, atol=1e-3)


def test_a_constant_column_is_harmless() -> None:
    q, hand = planar_arm(200)
    q = np.column_stack([q, np.full(len(q), 0.3)])
    model, _ = Ponnet.fit(q, hand, ["s", "e", "fixed"], ["x", "y"], TrainConfig(hidden=10, epochs=20))
    assert model.input_std[2] == 1.0
    assert np.isfinite(model.predict(q)).all()


# --- early stopping -------------------------------------------------------------------------------------
def test_early_stopping_triggers_on_a_noisy_target_and_restores_the_best_epoch() -> None:
    rng = np.random.default_rng(3)
    x = rng.uniform(-1, 1, size=(80, 2))
    y = (x[:, :1] + rng.normal(0.0, 1.0, size=(80, 1))) * 50.0  # mostly noise: a big net overfits it
    config = TrainConfig(hidden=200, epochs=3000, lr=0.02, patience=30)
    model, history = Ponnet.fit(x, y, ["a", "b"], ["noisy"], config)
    assert history.stopped_early
    assert history.epochs_run == history.best_epoch + config.patience + 1 < config.epochs
    assert history.val_loss[history.best_epoch] == min(history.val_loss)
    assert history.val_loss[-1] > history.val_loss[history.best_epoch]
    # the returned weights are the best epoch's: their validation loss is the recorded minimum
    _, val = train_validation_split(len(x), config.val_fraction, config.seed)
    z_error = (model.predict(x[val]) - y[val]) / model.output_std
    assert math.isclose(float(np.mean(z_error**2)), history.val_loss[history.best_epoch], rel_tol=1e-4)


def test_without_patience_all_epochs_run_and_the_last_weights_are_kept() -> None:
    q, hand = planar_arm(100)
    config = TrainConfig(hidden=10, epochs=40, patience=None, restore_best=False)
    _, history = Ponnet.fit(q, hand, ["s", "e"], ["x", "y"], config)
    assert history.epochs_run == 40 and not history.stopped_early and history.best_epoch == 39


def test_mini_batches_train_too() -> None:
    q, hand = planar_arm(300)
    config = TrainConfig(hidden=30, epochs=60, batch_size=32, lr=0.003)
    model, history = Ponnet.fit(q, hand, ["s", "e"], ["x", "y"], config)
    assert history.train_loss[-1] < 0.05 * history.train_loss[0]
    again, _ = Ponnet.fit(q, hand, ["s", "e"], ["x", "y"], config)
    np.testing.assert_array_equal(model.predict(q), again.predict(q))


# --- determinism ----------------------------------------------------------------------------------------
def _state(model: Ponnet) -> dict[str, torch.Tensor]:
    return model.network.state_dict()


def test_same_seed_gives_identical_weights_bit_for_bit() -> None:
    q, hand = planar_arm(200)
    config = TrainConfig(hidden=25, epochs=80, seed=7)
    rng_before = torch.get_rng_state()
    threads_before = torch.get_num_threads()
    a, history_a = Ponnet.fit(q, hand, ["s", "e"], ["x", "y"], config)
    b, history_b = Ponnet.fit(q, hand, ["s", "e"], ["x", "y"], config)
    for key, tensor in _state(a).items():
        assert torch.equal(tensor, _state(b)[key]), key
    assert history_a.train_loss == history_b.train_loss and history_a.val_loss == history_b.val_loss
    # the caller's global generator and thread count are left as they were
    assert torch.equal(torch.get_rng_state(), rng_before)
    assert torch.get_num_threads() == threads_before
    c, _ = Ponnet.fit(q, hand, ["s", "e"], ["x", "y"], TrainConfig(hidden=25, epochs=80, seed=8))
    assert not torch.equal(_state(a)["hidden.weight"], _state(c)["hidden.weight"])


def test_split_is_seeded_and_complete() -> None:
    train, val = train_validation_split(10, 0.2, seed=1)
    assert sorted([*train, *val]) == list(range(10)) and len(val) == 2
    again = train_validation_split(10, 0.2, seed=1)
    np.testing.assert_array_equal(train, again[0])
    assert len(train_validation_split(10, 0.0, seed=1)[1]) == 0
    assert len(train_validation_split(3, 0.01, seed=1)[1]) == 1  # never an empty validation set by rounding


def test_data_hash_identifies_the_data() -> None:
    x, y, _, _ = linear_data(20)
    assert data_sha256(x, y) == data_sha256(x.copy(), y.copy())
    y2 = y.copy()
    y2[3, 1] += 1e-9
    assert data_sha256(x, y) != data_sha256(x, y2)


# --- inputs and configuration ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def small_model() -> Ponnet:
    q, hand = planar_arm(100)
    return Ponnet.fit(q, hand, ["shoulder", "elbow"], ["x", "y"], TrainConfig(hidden=10, epochs=10))[0]


def test_predict_is_batch_safe(small_model: Ponnet) -> None:
    q, _ = planar_arm(50, seed=2)
    batch = small_model.predict(q)
    assert batch.shape == (50, 2) and batch.dtype == np.float64
    one = small_model.predict(q[7])
    assert one.shape == (2,)
    np.testing.assert_allclose(one, batch[7], rtol=1e-6, atol=1e-9)
    assert small_model.predict(np.empty((0, 2))).shape == (0, 2)
    np.testing.assert_array_equal(small_model.predict(q.tolist()), batch)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_input_is_rejected_naming_the_column(small_model: Ponnet, bad: float) -> None:
    q, _ = planar_arm(5)
    q[3, 1] = bad
    with pytest.raises(ValueError, match=r"column 'elbow' has a non-finite value .* at row 3"):
        small_model.predict(q)


def test_wrong_width_is_rejected_naming_the_columns(small_model: Ponnet) -> None:
    with pytest.raises(ValueError, match=r"shape \(N, 2\) for columns \['shoulder', 'elbow'\]"):
        small_model.predict(np.zeros((4, 3)))


def test_fit_rejects_nan_targets_and_mismatched_rows() -> None:
    q, hand = planar_arm(20)
    hand[5, 0] = np.nan
    with pytest.raises(ValueError, match=r"Y column 'x' has a non-finite value"):
        Ponnet.fit(q, hand, ["s", "e"], ["x", "y"], TrainConfig(epochs=2))
    with pytest.raises(ValueError, match="20 rows but Y has 19"):
        Ponnet.fit(q, planar_arm(19)[1], ["s", "e"], ["x", "y"], TrainConfig(epochs=2))
    with pytest.raises(ValueError, match="too few"):
        Ponnet.fit(q[:1], hand[:1], ["s", "e"], ["x", "y"], TrainConfig(epochs=2))


def test_unknown_activation_lists_the_valid_ones() -> None:
    with pytest.raises(ValueError, match="unknown activation 'softplus'; valid activations: tanh, relu"):
        TrainConfig(activation="softplus")
    with pytest.raises(ValueError, match="unknown activation"):
        Ponnet(["a"], ["b"], activation="sigmoid")
    for name in ACTIVATIONS:
        assert Ponnet(["a"], ["b"], hidden=3, activation=name).predict(np.zeros((2, 1))).shape == (2, 1)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("hidden", 0, "hidden must be an integer >= 1"),
        ("epochs", 2.5, "epochs must be an integer >= 1"),
        ("lr", -0.1, "lr must be a finite number > 0"),
        ("lr", math.nan, "lr must be a finite number > 0"),
        ("batch_size", 0, "batch_size must be None or an integer >= 1"),
        ("val_fraction", 1.0, r"val_fraction must be in \[0, 1\)"),
        ("patience", 0, "patience must be None or an integer >= 1"),
        ("seed", -1, "seed must be an integer >= 0"),
        ("threads", 0, "threads must be an integer >= 1"),
    ],
)
def test_bad_config_values_name_the_field(field: str, value: object, message: str) -> None:
    with pytest.raises(ValueError, match=f"TrainConfig.{message}"):
        TrainConfig(**{field: value})


def test_no_validation_split_needs_no_early_stopping() -> None:
    with pytest.raises(ValueError, match="leaves no validation set"):
        TrainConfig(val_fraction=0.0)
    q, hand = planar_arm(50)
    config = TrainConfig(hidden=5, epochs=5, val_fraction=0.0, patience=None, restore_best=False)
    _, history = Ponnet.fit(q, hand, ["s", "e"], ["x", "y"], config)
    assert history.val_loss == [] and history.epochs_run == 5


def test_bad_names_are_rejected() -> None:
    with pytest.raises(ValueError, match="duplicates"):
        Ponnet(["a", "a"], ["b"])
    with pytest.raises(ValueError, match="sequence of column names"):
        Ponnet("ab", ["b"])
    with pytest.raises(ValueError, match="non-empty strings"):
        Ponnet(["a", ""], ["b"])


def test_progress_callable_sees_every_epoch_and_the_bar_runs(capsys: pytest.CaptureFixture[str]) -> None:
    q, hand = planar_arm(60)
    seen: list[tuple[int, float, float]] = []
    config = TrainConfig(hidden=5, epochs=12, patience=None)
    _, history = Ponnet.fit(q, hand, ["s", "e"], ["x", "y"], config, progress=lambda *a: seen.append(a))
    assert [s[0] for s in seen] == list(range(12))
    assert [s[1] for s in seen] == history.train_loss and [s[2] for s in seen] == history.val_loss
    Ponnet.fit(q, hand, ["s", "e"], ["x", "y"], config, progress=True)
    assert "PONNET" in capsys.readouterr().err
    with pytest.raises(ValueError, match="progress must be"):
        Ponnet.fit(q, hand, ["s", "e"], ["x", "y"], config, progress="yes")  # type: ignore[arg-type]


# --- both directions ------------------------------------------------------------------------------------
def test_cycle_error_of_an_exact_linear_pair_is_tiny() -> None:
    rng = np.random.default_rng(0)
    a = np.linalg.qr(rng.normal(size=(6, 6)))[0] * 40.0 + np.eye(6) * 30.0
    joints = rng.uniform(-1.0, 1.0, size=(300, 6))
    markers = joints @ a + 300.0
    names = [f"j{i}" for i in range(6)]
    config = TrainConfig(hidden=8, epochs=800, lr=0.05, activation="identity", patience=None)
    forward, inverse, histories = fit_both(joints, markers, names, config)
    assert set(histories) == {"forward", "inverse"}
    assert forward.output_names == FEATURES and inverse.input_names == FEATURES
    error = cycle_error(forward, inverse, markers)
    assert error.shape == (300,) and np.max(error) < 0.05  # px, on markers spread over ~100 px
    with pytest.raises(ValueError, match="not two directions"):
        cycle_error(forward, forward, markers)
    with pytest.raises(ValueError, match="unknown inverse method 'magic'; valid methods: direct, distal"):
        fit_both(joints, markers, names, config, inverse="magic")
