"""Stage 2's check of PONNET's inverse: which held-out rows make targets, and the check replayed offline."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from bhr_learning.stage2 import read_validation
from bhr_learning.stage2.limits import read_limits
from bhr_ws import world_check
from bhr_ws.graph import GraphError
from bhr_ws.world_check import plan_check, whole_in_view

GREEN_INSIDE = [320.0, 240.0, 30.0]


@pytest.mark.parametrize(
    ("red", "inside"),
    [
        ([320.0, 240.0, 30.0], True),
        ([15.0, 240.0, 30.0], True),  # the disc touches the left pixel column's centre
        ([14.9, 240.0, 30.0], False),
        ([624.0, 240.0, 30.0], True),  # 624 + 15 = 639, the last column
        ([624.1, 240.0, 30.0], False),
        ([320.0, 15.0, 30.0], True),
        ([320.0, 465.0, 30.0], False),  # 465 + 15 = 480: one row below the image
        ([320.0, 464.0, 30.0], True),
        ([620.0, 100.0, 60.0], False),  # centre inside, disc cut by the right border
        ([math.nan, 240.0, 30.0], False),
    ],
)
def test_whole_in_view_asks_for_the_whole_disc_inside_the_image(red, inside):
    row = np.array([red + GREEN_INSIDE])
    assert whole_in_view(row, 640, 480).tolist() == [inside]
    swapped = np.array([GREEN_INSIDE + red])  # the same for the green marker
    assert whole_in_view(swapped, 640, 480).tolist() == [inside]


def test_the_plan_draws_only_targets_wholly_in_view(stage2_run):
    columns, rows = read_validation(stage2_run / "ponnet_validation.csv")
    plan = plan_check(stage2_run, targets=10, seed=0, image_size=(640, 480))
    assert plan.held_out == len(rows)
    assert len(plan.targets) == 10 and whole_in_view(plan.targets, 640, 480).all()
    features = rows[:, len(columns) - 6 :]
    assert plan.whole_in_view == int(whole_in_view(features, 640, 480).sum())
    # Every target is a held-out row, and the same seed draws the same targets.
    assert all(np.isclose(features, t, atol=1e-9).all(axis=1).any() for t in plan.targets)
    again = plan_check(stage2_run, targets=10, seed=0, image_size=(640, 480))
    np.testing.assert_array_equal(again.targets, plan.targets)
    # The joint commands stay within the learned limits, one per PONNET inverse output.
    lower, upper = read_limits(stage2_run / "limits.yaml").explore_bounds()
    assert plan.joints.shape == (10, len(plan.joint_names))
    assert (plan.joints >= lower).all() and (plan.joints <= upper).all()
    # A tiny image has no target wholly inside it: one clear error.
    with pytest.raises(GraphError, match=r"none of the \d+ held-out rows .* wholly inside the 20 x 20 image"):
        plan_check(stage2_run, targets=10, seed=0, image_size=(20, 20))


def test_the_offline_replay_reports_the_check(stage2_run, tmp_path, capsys):
    out = tmp_path / "check.json"
    assert world_check.main([str(stage2_run), "--targets", "8", "--json", str(out)]) == 0
    assert "hand positions lost" in capsys.readouterr().out
    (check,) = json.loads(out.read_text()).values()
    assert check["targets"] == 8 and check["target_pool"]["image_size"] == [640, 480]
    stats = check["reprojection_px"]
    assert stats["n"] + stats["missing"] == 16
    # The fixture's small PONNET (400 rows, 300 epochs) puts the hands near where it was asked: median 20 px
    # here (demo runs: 3-9 px), against 182 px from the targets to the image centre (a model ignoring its input).
    assert stats["median"] < 0.25 * check["target_spread_px"]["median"]
    # A folder without stage 2's files: named on stderr, exit 1, the other folders still checked.
    empty = tmp_path / "empty"
    empty.mkdir()
    assert world_check.main([str(empty), str(stage2_run)]) == 1
    captured = capsys.readouterr()
    assert f"{empty}: missing stage-2 output" in captured.err and "run stage 2 first" in captured.err
    assert str(stage2_run) in captured.out


def test_the_check_file_is_written_and_read_back(stage2_run, tmp_path):
    check = world_check.replay_check(stage2_run, targets=4)
    path = tmp_path / world_check.CHECK_FILE
    check.write(path)
    data = json.loads(path.read_text())
    assert data["version"] == world_check.CHECK_FILE_VERSION and data["within_bound"] == check.within_bound
    back = world_check.WorldCheck.read(path)
    assert back.target_pool == check.target_pool and back.reprojection_px["n"] == check.reprojection_px["n"]
    assert back.to_dict() == data
    # A file from before the version field reads as version 0; a damaged one names what is missing.
    del data["version"]
    assert world_check.WorldCheck.from_dict(data).version == 0
    with pytest.raises(world_check.CheckFileError, match="missing or malformed targets, target_pool, reprojection_px"):
        world_check.WorldCheck.from_dict({"bound": 15.0})
    path.write_text("{")
    with pytest.raises(world_check.CheckFileError, match="not valid JSON"):
        world_check.WorldCheck.read(path)
