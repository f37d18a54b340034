"""Stage 1 end to end on the simulated robot: the body schema matches the wiring the simulation used.

Sessions are short (10 trials x 60 steps) and use the geometric fixation point with the tracker's drift
(``estimator='truth'``) to keep the suite fast; benchmarks/stage1_sweep.py measures the success rate over
many seeds, full sessions and the rendered-image egomotion.
"""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import yaml

from bhr_driver.sim.chain import sim_config_from_dict
from bhr_learning.stage1 import (
    BODY_SCHEMA_VERSION,
    learn_body_schema,
    read_body_schema,
    read_sweep_summary,
    run_sweep,
    write_body_schema,
)
from bhr_learning.stage1.body_schema import score_against_truth
from bhr_learning.stage1.sweep import SWEEP_SUMMARY_VERSION
from bhr_ws.sim_world import simulate_babbling, world_config

# The study's networks kept small; two arms of three joints, as config/robot.yaml believes.
FAST = {"restarts": 2, "epochs": 5, "ks": range(2, 8), "limb_sizes": [3]}


def world(kind: str, tmp_path=None):
    """The simulated world: default wiring, left arm = ids 1, 2, 5, or the left arm's servos mirrored."""
    data = world_config(kind)
    if tmp_path is not None:
        path = tmp_path / f"sim_{kind}.yaml"
        path.write_text(yaml.safe_dump(data))
        return path
    return sim_config_from_dict(data, kind)


@pytest.fixture(scope="module")
def sessions():
    return {
        kind: simulate_babbling(
            design="independent", seed=3, sim_config=world(kind), estimator="truth", trials=10, steps=60
        )
        for kind in ("default", "permuted", "mirrored")
    }


@pytest.mark.parametrize("kind", ["default", "permuted", "mirrored"])
def test_the_body_schema_matches_the_simulated_wiring(sessions, kind):
    d = sessions[kind]
    result = learn_body_schema(d.X, d.trial, d.motor_ids, seed=0, view_extra=d.image_rotation, **FAST)
    assert result.readout == "limb_model" and result.decided
    assert sorted(result.limbs) == sorted(d.truth_limbs)
    assert score_against_truth(result.limbs, d.truth_limbs) == 1.0
    model = result.evidence["limb_model"]
    assert model["confidence"] >= model["min_confidence"] and model["rank1_best"] == model["best"]


def test_a_world_file_in_a_folder_works_like_the_packaged_one(tmp_path):
    d = simulate_babbling(
        design="independent", seed=4, sim_config=world("permuted", tmp_path), estimator="truth", trials=10, steps=60
    )
    assert d.truth_limbs == [[3, 4, 6], [1, 2, 5]]
    result = learn_body_schema(d.X, d.trial, d.motor_ids, seed=1, view_extra=d.image_rotation, **FAST)
    assert sorted(result.limbs) == sorted(d.truth_limbs)


def test_the_studys_babbling_leaves_the_schema_undecided_and_says_why():
    # Every joint of a trial follows one waveform: no grouping predicts held-out trials better than another.
    d = simulate_babbling(design="study", seed=1, estimator="truth", trials=10, steps=60)
    result = learn_body_schema(d.X, d.trial, d.motor_ids, seed=0, view_extra=d.image_rotation, **FAST)
    assert result.evidence["curvature"]["identifiable"] < 0.1
    assert result.readout == "limb_model" and not result.decided and result.limbs is None
    assert result.evidence["readout"]["why"].startswith("undecided: ")
    assert "babble longer" in result.evidence["readout"]["why"]
    # The study's readout is reported for every method, with its agreement with the babbling schedule.
    for method in ("SOM", "LVQ", "LVQS"):
        assert 0.0 <= result.evidence["study"][method]["agreement_with_schedule"] <= 1.0
        assert np.asarray(result.evidence["study"][method]["correlation_mean"]).shape == (6, 6)


def test_learning_is_deterministic_and_the_yaml_round_trips(sessions, tmp_path):
    d = sessions["default"]
    a = learn_body_schema(d.X, d.trial, d.motor_ids, seed=5, **FAST)
    b = learn_body_schema(d.X, d.trial, d.motor_ids, seed=5, **FAST)
    assert a.limbs == b.limbs
    np.testing.assert_array_equal(
        a.evidence["study"]["LVQ"]["correlation_mean"], b.evidence["study"]["LVQ"]["correlation_mean"]
    )
    path = tmp_path / "run" / "body_schema.yaml"
    write_body_schema(a, path)
    text = path.read_text()
    assert text.startswith("# Body schema")
    back = read_body_schema(path)
    assert back.limbs == a.limbs and back.readout == a.readout
    assert back.evidence["readout"]["chosen"] == a.readout
    assert back.evidence["clustering"]["k_silhouette"] == a.evidence["clustering"]["k_silhouette"]
    assert back.version == BODY_SCHEMA_VERSION and yaml.safe_load(text)["version"] == BODY_SCHEMA_VERSION
    assert back.motor_ids == a.motor_ids
    # Rewriting what was read gives the same file.
    again = tmp_path / "again.yaml"
    back.write(again)
    assert again.read_text() == text


def test_bad_inputs_are_named(tmp_path):
    with pytest.raises(ValueError, match="unknown readout 'magic'"):
        learn_body_schema(np.zeros((60, 8)), np.zeros(60), range(1, 7), readout="magic")
    with pytest.raises(ValueError, match=r"expected \(N, 8\)"):
        learn_body_schema(np.zeros((60, 7)), np.zeros(60), range(1, 7))
    (tmp_path / "x.yaml").write_text("limbs: []\n")
    with pytest.raises(ValueError, match="key 'body_schema'"):
        read_body_schema(tmp_path / "x.yaml")
    (tmp_path / "new.yaml").write_text("version: 99\nbody_schema: {limbs: []}\n")
    with pytest.raises(ValueError, match="version 99"):
        read_body_schema(tmp_path / "new.yaml")
    (tmp_path / "sweep.json").write_text('{"version": 1, "study": {}}')
    with pytest.raises(ValueError, match="expected keys chance"):
        read_sweep_summary(tmp_path / "sweep.json")


def test_a_small_sweep_writes_every_figure_and_table(sessions, tmp_path):
    study = simulate_babbling(design="study", seed=0, estimator="truth", trials=6, steps=40)
    summary = run_sweep(
        {"study": study, "independent": sessions["default"]},
        tmp_path / "sweep",
        restarts=2,
        grids=((3, 3), (4, 4)),
        epochs=3,
        lvqs_example_epochs=3,
        ks=range(2, 6),
        limb_sizes=[3],
    )
    out = tmp_path / "sweep"
    for name in ("figure34", "figure29", "figure32", "figure14", "figure28", "figure33"):
        assert (out / f"{name}.png").stat().st_size > 1000, name
    rows = list(csv.DictReader((out / "figure34.csv").open()))
    assert len(rows) == 2 * 3 * 2
    assert {r["method"] for r in rows} == {"SOM", "LVQ", "LVQS"}
    for name in ("study", "independent"):
        assert (out / f"table1_som_{name}.csv").exists() and (out / f"table2_lvqs_{name}.csv").exists()
    saved = json.loads((out / "summary.json").read_text())
    assert saved["study"]["silhouette_k"] == 10
    assert saved["version"] == SWEEP_SUMMARY_VERSION
    typed = read_sweep_summary(out / "summary.json")
    assert typed.restarts == 2 and typed.grids == [[3, 3], [4, 4]] and set(typed.datasets) == {"study", "independent"}
    assert typed.datasets["independent"].body_schema == saved["datasets"]["independent"]["body_schema"]
    assert typed.to_dict() == saved
    ind = saved["datasets"]["independent"]
    assert ind["body_schema"]["score"] == 1.0 and ind["body_schema"]["decided"]
    # The study's babbling separates the joints only through its random signs: decided or not, never wrong.
    study_schema = saved["datasets"]["study"]["body_schema"]
    assert study_schema["score"] == (1.0 if study_schema["decided"] else 0.0)
    assert 0.0 <= summary["datasets"]["study"]["figure34"]["LVQ"]["3x3"]["mean"] <= 1.0
    # The network-effects readout says when it cannot separate two arms (LVQS with the silhouette's k = 2).
    for name, entry in saved["datasets"].items():
        lvqs = entry["network_effects"]["LVQS"]["3x3"]
        if entry["clustering"]["k_silhouette"] == 2:
            assert lvqs["rank"] == 1 and "k = 2 fixation classes" in lvqs["unable"], name
        assert {r["network_effects_unable"] for r in rows if r["dataset"] == name and r["method"] == "SOM"} == {""}
