"""The study's Table 3 (robot vs the human mapped into its view) beside the tracking table (robot vs its targets).

The mapping is checked against a least-squares fit written out here, the axis shares on a hand-made path, and the
file's study table against one recomputed from the saved trajectory CSVs with the slow reference DTW.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from bhr_imitation.demos import write_demos
from bhr_imitation.dtw import dtw
from bhr_imitation.execution import ExecutedTrajectory
from bhr_imitation.features import FEATURES
from bhr_imitation.planning import prepare_imitation, read_demonstrations
from bhr_imitation.stage2_inputs import Stage2Model
from bhr_imitation.table3 import (
    HUMAN_COLUMNS,
    Table3File,
    axis_shares,
    human_in_robot_view,
    human_table,
    score_imitation,
    write_results,
)


class LinearInverse:
    joint_names = ("a", "b", "c", "d", "e", "f")
    last_clamped = 0

    def joint_angles(self, targets: np.ndarray) -> np.ndarray:
        return np.asarray(targets) / 1000.0


RIGHT_POINTS = [[300, 250, 50], [600, 200, 45], [450, 20, 40], [500, 470, 60]]
LEFT_POINTS = [[20, 200, 45], [340, 250, 50], [190, 20, 40], [140, 470, 60]]
ROBOT_POINTS = np.array([*RIGHT_POINTS, *LEFT_POINTS], float)


def stage2(tmp_path: Path, workspace: tuple[np.ndarray, np.ndarray] | None = None) -> Stage2Model:
    return Stage2Model(tmp_path, LinearInverse(), ROBOT_POINTS, np.full(6, -2.0), np.full(6, 2.0), "test", workspace)


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    return read_demonstrations(write_demos(tmp_path_factory.mktemp("demos"), seed=3), scale="cm")


def test_the_human_columns_are_the_retargeting_fit_alone(demos, tmp_path):
    # A tiny workspace clamps nearly every target; the study's columns must not see that.
    tiny = (np.array([[440, 240, 45], [460, 260, 55]], float), np.array([[180, 240, 45], [200, 260, 55]], float))
    prep = prepare_imitation(demos, stage2(tmp_path, tiny), size_map="range", fit="limit_points")
    human = prep.human_points
    # The 8-point fits written out: x, y = [hx, hy, 1] @ A (least squares), size = gain * hs + offset.
    design = np.column_stack([human[:, :2], np.ones(8)])
    affine, *_ = np.linalg.lstsq(design, ROBOT_POINTS[:, :2], rcond=None)
    gain, offset = np.polyfit(human[:, 2], ROBOT_POINTS[:, 2], 1)
    mapped = human_in_robot_view(prep)
    for demo, columns, plan in zip(demos, mapped, prep.plans, strict=True):
        raw = demo.hands.features()
        for hand in (slice(0, 3), slice(3, 6)):
            xy = np.column_stack([raw[:, hand][:, :2], np.ones(len(raw))]) @ affine
            np.testing.assert_allclose(columns[:, hand][:, :2], xy, atol=1e-6)
            np.testing.assert_allclose(columns[:, hand][:, 2], gain * raw[:, hand][:, 2] + offset, atol=1e-6)
        assert sum(plan.clamped.values()) > 0
        assert np.abs(columns - plan.targets).max() > 20.0  # the targets were clamped, the columns were not


def test_axis_shares_on_a_hand_made_path():
    robot = np.array([[1.0, 0.0], [0.0, 0.0]])
    human = np.array([[0.0, 0.0], [0.0, 2.0]])
    # Path steps (0, 0) and (1, 1): squared differences (1, 0) and (0, 4), so the axes carry 1/5 and 4/5.
    np.testing.assert_allclose(axis_shares(robot, human, np.array([[0, 0], [1, 1]])), [0.2, 0.8])
    assert np.isnan(axis_shares(robot, robot, np.array([[0, 0], [1, 1]]))).all()


def test_a_robot_that_follows_its_clamped_targets_is_scored_against_the_human(demos, tmp_path):
    tiny = (np.array([[440, 240, 45], [460, 260, 55]], float), np.array([[180, 240, 45], [200, 260, 55]], float))
    prep = prepare_imitation(demos, stage2(tmp_path, tiny), size_map="range", fit="limit_points")
    on_targets = [ExecutedTrajectory(p.times, p.targets.copy(), np.zeros((len(p.times), 2), bool)) for p in prep.plans]
    study = human_table(prep, on_targets)
    tracking = score_imitation([e.features for e in on_targets], [p.targets for p in prep.plans], prep.labels)
    assert np.allclose(np.diag(tracking.matrix), 0.0)  # perfect tracking of its own commands ...
    assert min(np.diag(np.array(study["matrix"]))) > 0.05  # ... is not the human's motion
    assert study["columns"] == HUMAN_COLUMNS["limit_points"] and study["normalisation"] == "common"
    for label in prep.labels:
        assert sum(study["axis_shares"][label].values()) == pytest.approx(1.0)
    # A robot whose hands went exactly where the mapped human's went: every diagonal entry 0, each the minimum.
    mapped = human_in_robot_view(prep)
    exact = [
        ExecutedTrajectory(p.times, m, np.zeros((len(p.times), 2), bool))
        for p, m in zip(prep.plans, mapped, strict=True)
    ]
    perfect = human_table(prep, exact)
    assert np.allclose(np.diag(np.array(perfect["matrix"])), 0.0) and perfect["every_diagonal_is_minimum"]


def reference_common_pooled(series: list[np.ndarray]) -> list[np.ndarray]:
    """Centre every axis on the pooled mean; divide by the root of the mean per-axis variance (written out here)."""
    pooled = np.vstack(series)
    centre = pooled.mean(axis=0)
    spread = np.sqrt(np.mean(pooled.var(axis=0)))
    return [(s - centre) / spread for s in series]


def test_the_study_table_in_dtw_json_is_recomputed_from_the_saved_trajectories(demos, tmp_path):
    prep = prepare_imitation(demos, stage2(tmp_path), size_map="range")
    rng = np.random.default_rng(5)
    executed = [
        ExecutedTrajectory(p.times, p.targets + rng.normal(0, 3.0, p.targets.shape), np.zeros((len(p.times), 2), bool))
        for p in prep.plans
    ]
    scores = score_imitation([e.features for e in executed], [p.targets for p in prep.plans], prep.labels)
    out = tmp_path / "out"
    write_results(out, prep, executed, scores)
    record = Table3File.read(out)
    robot, human = [], []
    for label in prep.labels:
        with open(out / f"trajectory_{label}.csv", newline="") as handle:
            rows = list(csv.DictReader(handle))
        robot.append(np.array([[float(r[f"robot_{f}"]) for f in FEATURES] for r in rows]))
        human.append(np.array([[float(r[f"mapped_{f}"]) for f in FEATURES] for r in rows]))
    normalised = reference_common_pooled(robot + human)
    n = len(robot)
    expected = np.array([[dtw(normalised[i], normalised[n + j], method="reference").distance for j in range(n)]
                         for i in range(n)])  # fmt: skip
    np.testing.assert_allclose(np.array(record.human["matrix"]), expected, rtol=1e-4, atol=1e-4)
    assert record.version == 2 and "tracking" in record.columns
