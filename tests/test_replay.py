"""``python -m bhr_ws.replay``: stage 3 replayed offline on a run folder (quick stage-2 outputs from renderer truth)."""

from __future__ import annotations

import json

import numpy as np
import yaml

from bhr_ws import replay
from bhr_ws.testing import REPO_ROOT

# ReplaySettings field -> imitator parameter, where the names differ.
PARAMETER_NAMES = {"normalisation": "dtw_normalisation", "scope": "dtw_scope"}


def test_replay_scores_the_generated_demonstrations(stage2_run, tmp_path, capsys):
    out = tmp_path / "replay.json"
    assert replay.main([str(stage2_run), "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "the study's Table 3 held in" in printed and "tracking table held in" in printed and "margins" in printed
    saved = json.loads(out.read_text())
    assert saved["failed"] == []
    # The replay's defaults are the imitator's (config/imitator.yaml), so a replay predicts a default run.
    imitator = yaml.safe_load((REPO_ROOT / "config" / "imitator.yaml").read_text())["imitator"]["ros__parameters"]
    for field, value in saved["settings"].items():
        assert imitator[PARAMETER_NAMES.get(field, field)] == value, field
    (result,) = saved["results"]
    assert result["labels"] == ["push", "pull", "lift-left", "lift-right"]
    matrix = np.array(result["matrix"])
    assert matrix.shape == (4, 4) and np.isfinite(matrix).all()
    study = np.array(result["study"]["matrix"])  # the robot against the mapped human: not its own targets
    assert study.shape == (4, 4) and np.isfinite(study).all() and not np.allclose(study, matrix)
    # The default fit is the workspace boxes' (docs/design.md); the study's 8-point residual is kept beside it.
    assert result["residual_px"]["fitted"] >= 0 and result["residual_px"]["limit_points"] > 0
    # The margins are the matrix's own: positive everywhere exactly when the strict check holds.
    assert all(v > 0 for v in result["margins"].values()) == result["every_diagonal_is_minimum"]
    for i, label in enumerate(result["labels"]):
        others = np.delete(np.concatenate([matrix[i], matrix[:, i]]), [i, 4 + i])
        assert result["margins"][label] == np.float64(others.min() / matrix[i, i] - 1)
    # Rendered poses that the model put where asked: the hands land within tens of pixels of the targets
    # (worst motion and hand here 38-49 px over view tilts 45-75 deg, the still hand of a lift; real demo run
    # folders 14-53 px).
    assert max(v for e in result["median_position_error_px"].values() for v in e.values()) < 60


def test_a_folder_without_stage2_is_named_and_the_rest_still_replay(stage2_run, tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert replay.main([str(empty), str(stage2_run)]) == 1
    captured = capsys.readouterr()
    assert str(empty) in captured.err and "run stage 2 first" in captured.err
    assert "Table 3 held in" in captured.out and "of 1 run folders" in captured.out
