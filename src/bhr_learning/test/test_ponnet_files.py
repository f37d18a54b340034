"""PONNET files: save/load round trip, the sidecar's contents, and every kind of damage as a PonnetFileError."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from safetensors.torch import load_file

from bhr_learning.stage2.ponnet import Ponnet
from bhr_learning.stage2.ponnet_files import FILE_FORMAT, PonnetFileError
from bhr_learning.stage2.ponnet_training import TrainConfig, data_sha256


def _data(n: int = 120, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    q = rng.uniform(-1.0, 1.0, size=(n, 3))
    return q, np.column_stack([np.sin(q[:, 0]) * 100 + 320, np.cos(q[:, 1] + q[:, 2]) * 80 + 240])


@pytest.fixture(scope="module")
def trained() -> tuple[Ponnet, np.ndarray, np.ndarray]:
    q, m = _data()
    model, _ = Ponnet.fit(q, m, ["a", "b", "c"], ["x", "y"], TrainConfig(hidden=16, epochs=30))
    return model, q, m


@pytest.fixture
def saved(trained, tmp_path: Path) -> tuple[Path, Path, Path]:
    model, _, _ = trained
    weights, sidecar = model.save(tmp_path / "run" / "ponnet_forward")
    return tmp_path / "run" / "ponnet_forward", weights, sidecar


def test_save_load_round_trip_gives_identical_outputs(trained, saved) -> None:
    model, q, m = trained
    stem, weights, sidecar = saved
    assert weights.name == "ponnet_forward.safetensors" and sidecar.name == "ponnet_forward.json"
    loaded = Ponnet.load(stem)
    np.testing.assert_array_equal(loaded.predict(q), model.predict(q))
    assert loaded.input_names == ("a", "b", "c") and loaded.output_names == ("x", "y")
    assert loaded.hidden == 16 and loaded.activation == "tanh"
    assert loaded.config == model.config and loaded.data_sha256 == data_sha256(q, m)
    assert loaded.training_summary["epochs_run"] == model.history.epochs_run
    # the path of either file works as the stem too
    np.testing.assert_array_equal(Ponnet.load(sidecar).predict(q), model.predict(q))
    assert not list(stem.parent.glob(".*.tmp")), "temporary files left behind"


def test_sidecar_says_what_a_reader_needs(trained, saved) -> None:
    model, q, m = trained
    _, weights, sidecar = saved
    meta = json.loads(sidecar.read_text())
    assert meta["format"] == FILE_FORMAT and meta["format_version"] == 1
    assert meta["weights_sha256"] == hashlib.sha256(weights.read_bytes()).hexdigest()
    assert meta["architecture"]["layers"] == [3, 16, 2] and meta["architecture"]["activation"] == "tanh"
    assert meta["input_names"] == ["a", "b", "c"] and meta["output_names"] == ["x", "y"]
    assert meta["normalisation"]["output_mean"] == model.output_mean.tolist()
    assert meta["training"]["data_sha256"] == data_sha256(q, m)
    assert meta["training"]["config"]["epochs"] == 30 and meta["training"]["method"] == {"name": "direct"}
    assert set(meta["training"]["history"]["val_rmse"]) == {"x", "y"}
    assert {"torch", "numpy", "safetensors", "bhr_learning", "python"} <= set(meta["versions"])
    # plain safetensors, readable without this module (and without pickle)
    assert set(load_file(weights)) == {"hidden.weight", "hidden.bias", "output.weight", "output.bias"}


def _flip_byte(weights: Path, sidecar: Path) -> None:
    data = bytearray(weights.read_bytes())
    data[len(data) - 10] ^= 0x01  # inside the last tensor's bytes
    weights.write_bytes(bytes(data))


def _truncate(weights: Path, sidecar: Path) -> None:
    weights.write_bytes(weights.read_bytes()[:-100])


def _rehash(weights: Path, sidecar: Path, meta: dict) -> None:
    meta["weights_sha256"] = hashlib.sha256(weights.read_bytes()).hexdigest()
    sidecar.write_text(json.dumps(meta))


def _edit(change: Callable[[dict], None]) -> Callable[[Path, Path], None]:
    def apply(weights: Path, sidecar: Path) -> None:
        meta = json.loads(sidecar.read_text())
        change(meta)
        sidecar.write_text(json.dumps(meta))

    return apply


def _hidden_edited(weights: Path, sidecar: Path) -> None:
    meta = json.loads(sidecar.read_text())
    meta["architecture"]["layers"] = [3, 50, 2]
    sidecar.write_text(json.dumps(meta))


def _other_weights(weights: Path, sidecar: Path) -> None:
    q, m = _data(40)
    other, _ = Ponnet.fit(q, m, ["a", "b", "c"], ["x", "y"], TrainConfig(hidden=8, epochs=2))
    other_weights, _ = other.save(weights.parent / "other")
    weights.write_bytes(other_weights.read_bytes())
    _rehash(weights, sidecar, json.loads(sidecar.read_text()))  # a consistent hash: only the shapes disagree


def _not_safetensors(weights: Path, sidecar: Path) -> None:
    weights.write_bytes(b"\x80\x04\x95 this is a pickle, not safetensors")
    _rehash(weights, sidecar, json.loads(sidecar.read_text()))


@pytest.mark.parametrize(
    ("damage", "which", "message"),
    [
        (_flip_byte, "weights", "sha256 .* does not match .*damaged, truncated or not the one"),
        (_truncate, "weights", "sha256 .* does not match"),
        (lambda w, s: w.unlink(), "weights", "weights file is missing"),
        (lambda w, s: s.unlink(), "sidecar", "sidecar is missing"),
        (lambda w, s: s.write_text(s.read_text()[:200]), "sidecar", "not valid JSON"),
        (lambda w, s: s.write_text("[1, 2]"), "sidecar", "not a PONNET sidecar"),
        (_edit(lambda m: m.update(format="onnx")), "sidecar", "not a PONNET sidecar .*'onnx'"),
        (_edit(lambda m: m.update(format_version=99)), "sidecar", "format_version 99 is not supported"),
        (_edit(lambda m: m.pop("normalisation")), "sidecar", "missing field 'normalisation'"),
        (_edit(lambda m: m["normalisation"].update(input_std=[1.0, 0.0, 1.0])), "sidecar", "input_std must be > 0"),
        (_edit(lambda m: m["normalisation"].update(output_mean=[1.0])), "sidecar", "output_mean must be 2 finite"),
        (_edit(lambda m: m.update(input_names=["a", "b"])), "sidecar", r"layers \[3, 16, 2\] do not fit 2 inputs"),
        (_edit(lambda m: m["architecture"].update(activation="gelu")), "sidecar", "unknown activation 'gelu'"),
        (_hidden_edited, "weights", r"architecture mismatch: hidden.weight is \(16, 3\)"),
        (_other_weights, "weights", r"architecture mismatch: hidden.weight is \(8, 3\)"),
        (_not_safetensors, "weights", "not a readable safetensors file"),
    ],
    ids=[
        "flipped-byte",
        "truncated",
        "missing-weights",
        "missing-sidecar",
        "truncated-sidecar",
        "sidecar-not-a-mapping",
        "wrong-format",
        "future-version",
        "missing-field",
        "zero-std",
        "short-normalisation",
        "names-vs-layers",
        "bad-activation",
        "hidden-size-edited",
        "other-model-weights",
        "not-safetensors",
    ],
)
def test_damaged_or_mismatched_files_are_a_clear_error(saved, damage, which: str, message: str) -> None:
    stem, weights, sidecar = saved
    damage(weights, sidecar)
    with pytest.raises(PonnetFileError, match=message) as error:
        Ponnet.load(stem)
    named = weights if which == "weights" else sidecar
    assert str(error.value).startswith(str(named)), f"the message should start with the file: {error.value}"


def test_saving_twice_replaces_both_files(trained, saved) -> None:
    model, q, _ = trained
    stem, weights, _ = saved
    before = weights.read_bytes()
    model.save(stem)
    assert weights.read_bytes() == before  # same weights, same bytes
    np.testing.assert_array_equal(Ponnet.load(stem).predict(q), model.predict(q))
