"""Stage 3 takes stage 2's visibility data from the run folder: each hand's model over the limb that moves it, what
dtw.json will say of it, and a missing or damaged file."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from bhr_imitation.demos import write_demos
from bhr_imitation.features import ImitationError
from bhr_imitation.planning import prepare_imitation, read_demonstrations
from bhr_imitation.stage2_inputs import load_stage2, planned_hidden_steps
from bhr_learning.stage2 import read_validation
from bhr_learning.stage2.visibility import VisibilityData, write_visibility


@pytest.fixture
def run(stage2_run, tmp_path):
    copy = tmp_path / "run"
    shutil.copytree(stage2_run, copy)
    return copy


def test_without_visibility_data_stage3_says_so(run):
    stage2 = load_stage2(run)
    assert stage2.visibility["weight"] == 0.0 and "visibility.csv is missing" in stage2.visibility["source"]
    assert stage2.inverse.visibility == {}


def test_each_hand_is_modelled_over_the_limb_that_drives_it(run, tmp_path):
    columns, rows = read_validation(run / "ponnet_validation.csv")
    names = columns[:6]
    poses = rows[:, :6]
    # The right hand is lost whenever its elbow is past the middle of what was explored; the left never.
    elbow = poses[:, names.index("r_elbow")]
    seen = np.column_stack([elbow < np.median(elbow), np.ones(len(poses), bool)])
    write_visibility(VisibilityData(tuple(names), ("red", "green"), poses, seen), run / "visibility.csv")
    stage2 = load_stage2(run)
    record = stage2.visibility
    assert record["source"] == "visibility.csv (stage 2)" and record["weight"] == 0.0  # off by default
    assert record["frames"] == len(poses) and record["seen"]["green"] == len(poses)
    assert set(record["hands"]) == {"red", "green"}
    assert set(record["hands"]["red"]["joints"]) == {"r_shoulder_pitch", "r_shoulder_roll", "r_elbow"}
    assert set(record["hands"]["green"]["joints"]) == {"l_shoulder_pitch", "l_shoulder_roll", "l_elbow"}
    assert record["hands"]["red"]["cv"]["accuracy"] > record["hands"]["red"]["cv"]["base_accuracy"]
    # Weight 0 (the default): fitted and reported, but the refinement has no visibility term; weight 1 plans with it.
    used = load_stage2(run, hidden_weight=1.0)
    assert used.visibility["weight"] == 1.0 and used.visibility["hands"] == record["hands"]
    assert stage2.inverse.hidden_weight == 0.0 and used.inverse.hidden_weight == 1.0
    demos = read_demonstrations(write_demos(tmp_path / "demos", 1, kinds=("push", "lift-right")), scale="cm")
    prep = prepare_imitation(demos, stage2)
    hidden = planned_hidden_steps(stage2, prep.plans, prep.labels)
    assert set(hidden) == {"push", "lift-right"}
    for label, plan in zip(prep.labels, prep.plans, strict=True):
        # The model's verdict on each planned step, counted; the left hand, never lost, is never expected hidden.
        assert 0 <= hidden[label]["red"] <= len(plan.times) and hidden[label]["green"] == 0


def test_damaged_visibility_data_is_one_error_naming_the_file(run):
    (run / "visibility.csv").write_text("r_elbow,seen_red\n0.1,0.5\n")
    with pytest.raises(ImitationError, match=r"visibility\.csv: the seen_<colour> columns must be 0 or 1"):
        load_stage2(run)
    (run / "visibility.csv").write_text("r_elbow,seen_red\n0.1,1\n0.2,0\n")
    with pytest.raises(ImitationError, match="no column for joint"):
        load_stage2(run)
