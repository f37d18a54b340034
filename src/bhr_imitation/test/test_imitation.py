"""The ROS-free imitation core: hand-checkable trajectory sampling, Table-3 files, stub inverse models, bad input."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from bhr_imitation import rehearsal
from bhr_imitation.arms import assign_arms, choose_drives, read_limbs
from bhr_imitation.demos import demo_bvh, write_demos
from bhr_imitation.execution import ExecutedTrajectory, MarkerLog, executed_trajectory
from bhr_imitation.features import FEATURES, ImitationError
from bhr_imitation.planning import command_velocities, prepare_imitation, read_demonstrations
from bhr_imitation.refine import AVOID_RADIUS, PonnetInverseModel
from bhr_imitation.rehearsal import lost_poses, rehearsal_plans, to_rehearse
from bhr_imitation.retarget import BOX_POINT_NAMES, ImitationPlan
from bhr_imitation.stage2_inputs import Stage2Model, load_stage2
from bhr_imitation.table3 import (
    TABLE3_VERSION,
    Table3File,
    Table3FileError,
    figure_groups,
    score_imitation,
    table3_checks,
    table3_margins,
    write_results,
)
from bhr_learning.stage2.limit_points import LIMIT_POINT_NAMES, limit_points


# -- executed trajectory ---------------------------------------------------------------------------------------
def log_of(red: list, green: list) -> MarkerLog:
    log = MarkerLog()
    for colour, rows in (("red", red), ("green", green)):
        for t, value in rows:
            log.add(t, colour, value)
    return log


def test_nearest_frame_within_tolerance_and_lost_steps_interpolated():
    red = [(0.0, (10, 20, 30)), (0.1, (12, 22, 32)), (0.2, None), (0.3, (16, 26, 36))]
    green = [(0.01, (1, 1, 1)), (0.11, (2, 2, 2)), (0.21, (3, 3, 3)), (0.31, (4, 4, 4))]
    log = log_of(red, green)
    log.add(0.05, "blue", (0, 0, 0))  # a colour stage 3 does not use is ignored
    run = executed_trajectory(log, np.array([0.0, 0.1, 0.2, 0.3, 0.5]), tolerance_s=0.06)
    # Step 0.2: the nearest red frame reported the marker lost -> interpolated between steps 0.1 and 0.3.
    # Step 0.5: no frame within 0.06 s -> lost, held at the last seen value.
    np.testing.assert_allclose(
        run.features[:, :3], [[10, 20, 30], [12, 22, 32], [14, 24, 34], [16, 26, 36], [16, 26, 36]]
    )
    np.testing.assert_allclose(run.features[:, 3:], [[1, 1, 1], [2, 2, 2], [3, 3, 3], [4, 4, 4], [4, 4, 4]])
    assert run.lost[:, 0].tolist() == [False, False, True, False, True]
    assert run.lost_counts == {"red": 2, "green": 1}


def test_ties_go_to_the_earlier_frame_and_order_does_not_matter():
    log = log_of([(0.2, (5, 5, 5)), (0.0, (1, 1, 1))], [(0.1, (0, 0, 0))])
    run = executed_trajectory(log, np.array([0.1]), tolerance_s=0.15)
    assert run.features[0, :3].tolist() == [1, 1, 1]


def test_a_marker_never_seen_is_an_error_naming_it():
    log = log_of([(0.0, (1, 1, 1))], [(0.0, None), (0.1, None)])
    with pytest.raises(ImitationError, match=r"green marker was never seen during push"):
        executed_trajectory(log, np.array([0.0, 0.1]), tolerance_s=0.05, label="push")


def test_a_marker_hidden_for_the_whole_motion_is_held_where_last_seen_and_counted():
    # Green seen at (5, 6, 7) before the motion, then reported lost at every frame of it.
    log = log_of([(1.0, (1, 1, 1)), (1.1, (2, 2, 2))], [(0.5, (5, 6, 7)), (1.0, None), (1.1, None)])
    executed = executed_trajectory(log, np.array([1.0, 1.1]), tolerance_s=0.05, label="pull")
    np.testing.assert_array_equal(executed.features[:, 3:], [[5, 6, 7], [5, 6, 7]])
    assert executed.lost_counts == {"red": 0, "green": 2}


def test_command_velocities_reach_the_target_in_one_period():
    speed = command_velocities([1.0, 0.0, 0.5, 0.2], [0.5, 0.0, math.nan, 0.2 - 10.0], 0.125, ceiling=6.0)
    np.testing.assert_allclose(speed, [4.0, 0.1, 6.0, 6.0])  # 0.5 rad in 0.125 s; at least the floor; capped


# -- tables and figures ----------------------------------------------------------------------------------------
def test_table3_checks_on_a_hand_made_matrix():
    labels = ["a", "b", "c"]
    matrix = np.array([[1.0, 2.0, 3.0], [0.5, 1.5, 4.0], [3.0, 3.0, 2.0]])
    checks = table3_checks(matrix, labels)
    assert checks["nearest"] == {"a": "a", "b": "a", "c": "c"}
    assert checks["diagonal_is_row_minimum"] == {"a": True, "b": False, "c": True}
    assert checks["diagonal_is_column_minimum"] == {"a": False, "b": True, "c": True}
    assert not checks["every_diagonal_is_minimum"]
    assert checks["off_diagonal_range"] == [0.5, 4.0]
    # a: nearest other 0.5 (its column) -> 0.5 / 1 - 1; b: 0.5 (its row) / 1.5 - 1; c: 3 / 2 - 1.
    assert checks["margins"] == pytest.approx({"a": -0.5, "b": -2 / 3, "c": 0.5})
    assert np.isnan(table3_margins(np.array([[1.0]])))[0]


@pytest.mark.parametrize(
    ("labels", "expected"),
    [
        (["lift-right", "push", "lift-left", "pull"], {"figure35": [1], "figure36": [3], "figure37": [2, 0]}),
        (["x", "y", "z"], {"figure35": [0], "figure36": [1], "figure37": [2]}),
        (["a", "b", "c", "d", "e"], {"figure35": [0, 1], "figure36": [2, 3], "figure37": [4]}),
        (["only"], {"figure35": [0]}),
    ],
)
def test_figure_groups(labels, expected):
    assert figure_groups(labels) == expected


# -- a stub inverse model through prepare, score and write ---------------------------------------------------------
class LinearInverse:
    """Joint angles = features scaled to radians, as a stand-in for PONNET (6 features -> 6 joints)."""

    joint_names = ("j1", "j2", "j3", "j4", "j5", "j6")
    last_clamped = 0

    def joint_angles(self, targets: np.ndarray) -> np.ndarray:
        return np.asarray(targets) / 1000.0


def stub_stage2(tmp_path: Path, with_samples: bool = True) -> Stage2Model:
    # Robot limit points: each hand's box in image px (right hand on the right), sizes 40..60.
    right = [[300, 250, 50], [600, 200, 45], [450, 20, 40], [500, 470, 60]]
    left = [[20, 200, 45], [340, 250, 50], [190, 20, 40], [140, 470, 60]]
    rng = np.random.default_rng(0)
    samples = None
    if with_samples:
        samples = (
            np.column_stack([rng.uniform(300, 600, 50), rng.uniform(20, 470, 50), rng.uniform(35, 70, 50)]),
            np.column_stack([rng.uniform(20, 340, 50), rng.uniform(20, 470, 50), rng.uniform(35, 70, 50)]),
        )
    return Stage2Model(
        tmp_path, LinearInverse(), np.array(right + left, float), np.full(6, -2.0), np.full(6, 2.0), "test", samples
    )


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    folder = tmp_path_factory.mktemp("demos")
    return read_demonstrations(write_demos(folder, seed=3), scale="cm")


def human_hands(demos) -> tuple[np.ndarray, np.ndarray]:
    """Every demonstration's right and left hand samples, stacked."""
    return tuple(np.vstack([getattr(d.hands, name) for d in demos]) for name in ("right", "left"))


def test_an_inverse_without_a_visibility_model_expects_nothing_hidden(demos, tmp_path):
    from bhr_imitation.stage2_inputs import planned_hidden_steps

    stage2 = stub_stage2(tmp_path)
    prep = prepare_imitation(demos, stage2)
    assert planned_hidden_steps(stage2, prep.plans, prep.labels) == {}


def test_prepare_fits_once_over_all_demonstrations(demos, tmp_path):
    prep = prepare_imitation(demos, stub_stage2(tmp_path))
    assert prep.labels == ["push", "pull", "lift-left", "lift-right"]
    assert prep.human_points.shape == (8, 3) and math.isfinite(prep.retargeting.residual_px)
    for demo, plan in zip(demos, prep.plans, strict=True):
        assert plan.targets.shape == (len(demo.hands.times), 6)
        np.testing.assert_allclose(plan.joint_angles, plan.targets / 1000.0)
    # Size by ranges: the human's whole size range lands on the robot's 5th..95th percentile of sizes.
    sizes = np.concatenate([np.concatenate([d.hands.right[:, 2], d.hands.left[:, 2]]) for d in demos])
    robot = np.concatenate(stub_stage2(tmp_path).workspace_samples)[:, 2]
    mapped = prep.retargeting.size_gain * np.array([sizes.min(), sizes.max()]) + prep.retargeting.size_offset
    np.testing.assert_allclose(mapped, np.percentile(robot, [5, 95]))
    fitted = prepare_imitation(demos, stub_stage2(tmp_path), size_map="limit_points")
    assert fitted.retargeting.size_gain == pytest.approx(fitted.size_fit[0])


def test_the_workspace_fit_maps_the_hands_boxes_and_keeps_the_studys_residual(demos, tmp_path):
    stage2 = stub_stage2(tmp_path)
    study = prepare_imitation(demos, stage2, fit="limit_points")
    prep = prepare_imitation(demos, stage2, fit="workspace", smoothing="savgol", window=7)
    assert (prep.fit, study.fit) == ("workspace", "limit_points") and prep.smoothing == ("savgol", 7)
    assert prepare_imitation(demos, stage2).fit == "workspace"  # the default
    assert prep.limit_points_residual_px == pytest.approx(study.retargeting.residual_px)
    # The 8 corners: per hand the 5th / 95th percentiles of x and y over every demonstration (human: y up).
    for c, human in enumerate(human_hands(demos)):
        (x0, x1), (y0, y1) = np.percentile(human[:, 0], [5, 95]), np.percentile(human[:, 1], [5, 95])
        np.testing.assert_allclose(prep.human_points[4 * c : 4 * c + 4, :2], [[x0, y1], [x1, y1], [x0, y0], [x1, y0]])
        robot = stage2.workspace_samples[c]
        (u0, u1), (v0, v1) = np.percentile(robot[:, 0], [5, 95]), np.percentile(robot[:, 1], [5, 95])
        np.testing.assert_allclose(prep.robot_points[4 * c : 4 * c + 4, :2], [[u0, v0], [u1, v0], [u0, v1], [u1, v1]])
    # Its residual is the RMS distance of the mapped human corners from the robot's.
    mapped = prep.human_points[:, :2] @ prep.retargeting.affine[:, :2].T + prep.retargeting.affine[:, 2]
    rms = np.sqrt(np.mean(np.sum((mapped - prep.robot_points[:, :2]) ** 2, axis=1)))
    assert prep.retargeting.residual_px == pytest.approx(rms)
    # The human's top corners land near the robot's top (small image y) and the bottom ones near its bottom.
    assert mapped[[0, 1, 4, 5], 1].max() < mapped[[2, 3, 6, 7], 1].min()
    # Without stage 2's observed samples there are no robot boxes: the study's fit, and the record says so.
    assert prepare_imitation(demos, stub_stage2(tmp_path, with_samples=False), fit="workspace").fit == "limit_points"
    with pytest.raises(ValueError, match="limit_points, workspace"):
        prepare_imitation(demos, stage2, fit="hull")


def test_local_size_map_asks_only_for_sizes_seen_near_each_position(demos, tmp_path):
    """Right hand: sizes 30-32 px were seen left of x = 450, 60-62 px right of it; the asked size follows that."""
    stage2 = stub_stage2(tmp_path)
    rng = np.random.default_rng(4)
    x = rng.uniform(300, 600, 400)
    right = np.column_stack([x, rng.uniform(20, 470, 400), np.where(x < 450, 30, 60) + rng.uniform(0, 2, 400)])
    stage2 = Stage2Model(**{**stage2.__dict__, "workspace_samples": (right, stage2.workspace_samples[1])})
    # A level view (no tilt) keeps the right hand's targets long on either side of x = 450.
    level = read_demonstrations([d.path for d in demos], scale="cm", view_tilt_deg=0.0)
    prep = prepare_imitation(level, stage2, size_map="local")
    targets = np.vstack([plan.targets for plan in prep.plans])
    assert np.all(targets[:, 2] >= 30 - 1e-9) and np.all(targets[:, 2] <= 62 + 1e-9)
    far_left, far_right = targets[:, 0] < 400, targets[:, 0] > 500
    assert far_left.any() and far_right.any()
    # The asked size is smoothed in time, so a step just after a crossing of x = 450 may lie between the bands.
    assert np.median(targets[far_left, 2]) <= 32 and np.median(targets[far_right, 2]) >= 60
    assert np.all(targets[far_left, 2] < 45) and np.all(targets[far_right, 2] > 45)
    # The global range map asks for the same sizes anywhere: some far-left steps get sizes never seen there.
    ranged = np.vstack([plan.targets for plan in prepare_imitation(level, stage2, size_map="range").plans])
    assert np.any(ranged[ranged[:, 0] < 400, 2] > 32)


def test_targets_outside_the_workspace_are_clamped_and_counted(demos, tmp_path):
    stage2 = stub_stage2(tmp_path, with_samples=False)
    tiny = (np.array([[440, 240, 45], [460, 260, 55]], float), np.array([[180, 240, 45], [200, 260, 55]], float))
    prep = prepare_imitation(demos, Stage2Model(**{**stage2.__dict__, "workspace_samples": tiny}))
    for plan in prep.plans:
        assert sum(plan.clamped.values()) > 0
        assert np.all(plan.targets[:, 0] >= 440 - 1e-9) and np.all(plan.targets[:, 0] <= 460 + 1e-9)


def test_score_and_write_results(demos, tmp_path):
    prep = prepare_imitation(demos, stub_stage2(tmp_path))
    rng = np.random.default_rng(1)
    executed = []
    for plan in prep.plans:
        log = MarkerLog()
        for t, row in zip(plan.times, plan.targets, strict=True):
            noisy = row + rng.normal(0, 2.0, 6)
            log.add(t, "red", noisy[:3])
            log.add(t, "green", None if t == plan.times[2] else noisy[3:])
        executed.append(executed_trajectory(log, plan.times, tolerance_s=0.01))
    scores = score_imitation([e.features for e in executed], [p.targets for p in prep.plans], prep.labels)
    report = write_results(tmp_path / "out", prep, executed, scores, extra={"note": "stub"})
    saved = json.loads((tmp_path / "out" / "dtw.json").read_text())
    # The file's checks are its own matrix's, recomputed here by hand (not that a stub's Table 3 holds).
    matrix = np.array(saved["matrix"])
    np.testing.assert_allclose(matrix, scores.matrix)
    by_hand = all(matrix[i, i] == matrix[i].min() == matrix[:, i].min() for i in range(len(matrix)))
    assert saved["every_diagonal_is_minimum"] == report.every_diagonal_is_minimum == by_hand
    nearest = {label: prep.labels[int(np.argmin(row))] for label, row in zip(prep.labels, matrix, strict=True)}
    assert saved["nearest"] == nearest
    for key in (
        "labels", "matrix", "matrix_pooled", "matrix_series", "nearest", "every_diagonal_is_minimum", "study_table3",
        "retargeting", "clamped", "joint_clamped", "lost_markers", "samples", "files", "note",
    ):  # fmt: skip
        assert key in saved, key
    assert saved["lost_markers"]["push"] == {"red": 0, "green": 1}
    assert saved["study_table3"]["diagonal"]["lift-right"] == 2.69
    assert saved["samples"]["pull"]["steps"] == len(prep.plans[1].times)
    fit = saved["retargeting"]
    assert fit["fit"] == "workspace" and fit["point_names"] == list(BOX_POINT_NAMES)
    assert fit["smoothing"] == {"method": "savgol", "window": 5}
    np.testing.assert_allclose(fit["human_points"], prep.human_points)
    np.testing.assert_allclose(fit["human_limit_points"], limit_points(*human_hands(demos), y_up=True))
    assert fit["limit_points_residual_px"] != fit["residual_px"]
    with open(tmp_path / "out" / "dtw.csv", newline="") as handle:
        rows = list(csv.reader(handle))
    assert rows[0][1:] == prep.labels and [r[0] for r in rows[1:]] == prep.labels
    np.testing.assert_allclose(np.array([r[1:] for r in rows[1:]], float), scores.matrix, atol=1e-6)
    for name in ("figure35.png", "figure36.png", "figure37.png", "trajectory_lift-left.csv"):
        assert (tmp_path / "out" / name).stat().st_size > 0, name


def test_dtw_json_reads_back_as_written_and_older_files_still_read(demos, tmp_path):
    prep = prepare_imitation(demos, stub_stage2(tmp_path))
    executed = [
        ExecutedTrajectory(plan.times, plan.targets + 1.0, np.zeros((len(plan.times), 2), bool)) for plan in prep.plans
    ]
    scores = score_imitation([e.features for e in executed], [p.targets for p in prep.plans], prep.labels)
    run = {"run_dir": "RUN", "period_s": 0.125, "rehearsal": {"rounds": 1}, "settings": {"seed": 0}}
    written = write_results(tmp_path / "out", prep, executed, scores, extra={"note": "stub"}, **run)
    saved = json.loads((tmp_path / "out" / "dtw.json").read_text())
    assert saved["version"] == TABLE3_VERSION and saved["run_dir"] == "RUN" and saved["note"] == "stub"
    assert "marker_tolerance_s" not in saved  # not given: not written
    read = Table3File.read(tmp_path / "out")
    assert read.to_dict() == saved == written.to_dict()
    np.testing.assert_array_equal(read.matrices["series"], scores.matrix_other)
    assert read.checks() == table3_checks(scores.matrix, prep.labels)
    # A file from before the version and normalisation keys (per-axis z-scores then), with a key of its own.
    old = {k: v for k, v in saved.items() if k not in ("version", "normalisation")} | {"retargeting_residual_px": 3}
    (tmp_path / "old.json").write_text(json.dumps(old))
    older = Table3File.read(tmp_path / "old.json")
    assert older.version == 0 and older.normalisation == "zscore" and older.extra["retargeting_residual_px"] == 3
    for broken, expected in (
        ({"matrix": [[1.0]]}, "'labels'"),
        ({"labels": ["a", "b"], "matrix": [[1.0, 2.0]]}, "expected 2 x 2"),
        ({"labels": ["a"]}, "no 'matrix'"),
    ):
        (tmp_path / "bad.json").write_text(json.dumps(broken))
        with pytest.raises(Table3FileError, match=expected):
            Table3File.read(tmp_path / "bad.json")
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(Table3FileError, match=r"bad\.json: cannot read"):
        Table3File.read(tmp_path / "bad.json")


# -- the PONNET adapter ----------------------------------------------------------------------------------------------
def test_ponnet_inverse_is_clamped_and_refinement_moves_toward_the_targets():
    from bhr_learning.stage2.ponnet import Ponnet

    joints = [f"j{k}" for k in range(6)]
    inverse = Ponnet(list(FEATURES), joints, hidden=8, seed=1)
    inverse.output_std = np.full(6, 10.0)  # untrained: outputs of several rad, so clamping shows
    forward = Ponnet(joints, list(FEATURES), hidden=8, seed=2)
    lower, upper = np.full(6, -0.5), np.full(6, 0.5)
    targets = np.random.default_rng(0).normal(size=(12, 6))
    plain = PonnetInverseModel(inverse, lower, upper, refine_steps=0)
    q0 = plain.joint_angles(targets)
    assert plain.last_clamped > 0 and np.all(q0 >= lower) and np.all(q0 <= upper)
    refined = PonnetInverseModel(inverse, lower, upper, forward=forward, refine_steps=100, smoothness=0.0)
    q1 = refined.joint_angles(targets)
    assert np.all(q1 >= lower) and np.all(q1 <= upper)
    error = lambda q: np.mean((forward.predict(q) - targets) ** 2)  # noqa: E731
    assert error(q1) < error(q0)
    np.testing.assert_array_equal(q1, refined.joint_angles(targets))  # same inputs, same joints
    with pytest.raises(ImitationError, match="forward model"):
        PonnetInverseModel(inverse, lower, upper, refine_steps=10)


def test_size_weight_trades_the_size_error_for_x_and_y():
    """A size the arm cannot take where it is asked: weighted less, the refinement keeps x and y instead."""
    from bhr_learning.stage2.ponnet import Ponnet

    joints = [f"j{k}" for k in range(6)]
    inverse = Ponnet(list(FEATURES), joints, hidden=8, seed=1)
    forward = Ponnet(joints, list(FEATURES), hidden=8, seed=2)
    lower, upper = np.full(6, -1.0), np.full(6, 1.0)
    reachable = forward.predict(np.random.default_rng(3).uniform(-0.5, 0.5, (10, 6)))
    targets = reachable.copy()
    targets[:, [2, 5]] += 3.0 * forward.output_std[[2, 5]]  # three spreads off: out of reach
    out = {}
    for weight in (1.0, 0.1):
        model = PonnetInverseModel(
            inverse, lower, upper, forward=forward, refine_steps=150, smoothness=0.0, size_weight=weight
        )
        z = (forward.predict(model.joint_angles(targets)) - targets) / forward.output_std
        out[weight] = (np.abs(z[:, [0, 1, 3, 4]]).mean(), np.abs(z[:, [2, 5]]).mean())
    assert out[0.1][0] < out[1.0][0] and out[0.1][1] > out[1.0][1], out
    with pytest.raises(ValueError, match="size_weight"):
        PonnetInverseModel(inverse, lower, upper, forward=forward, size_weight=-1.0)


def test_common_scale_keeps_a_barely_moving_size_small():
    """Two motions told apart by x; the size axis holds only noise. Per-axis z-scores raise that noise to the
    scale of x and blur the matrix; one scale for all pixel axes keeps it at its true, small size."""
    rng = np.random.default_rng(0)
    t = np.linspace(0, 1, 30)
    human = [np.column_stack([100 * t, 0 * t, 30 + 0 * t]), np.column_stack([100 * t**3, 0 * t, 30 + 0 * t])]
    robot = [h + np.column_stack([rng.normal(0, 1, 30), rng.normal(0, 1, 30), rng.normal(0, 1.5, 30)]) for h in human]
    common = score_imitation(robot, human, ["a", "b"])
    per_axis = score_imitation(robot, human, ["a", "b"], normalisation="zscore")
    assert common.normalisation == "common" and per_axis.normalisation == "zscore"
    ratio = lambda m: min(m[0, 1], m[1, 0]) / max(m[0, 0], m[1, 1])  # noqa: E731
    # Each robot motion nearest its own demonstration with the common scale, not with per-axis z-scores.
    assert ratio(common.matrix) > 1.1 and ratio(per_axis.matrix) < 1.0, (common.matrix, per_axis.matrix)
    with pytest.raises(ValueError, match="normalisation"):
        score_imitation(robot, human, ["a", "b"], normalisation="l2")


def test_rehearsal_picks_motions_that_lost_a_hand_and_the_poses_to_avoid():
    times = np.arange(4) * 0.125

    def run(lost_red, lost_green):
        lost = np.column_stack([lost_red, lost_green]).astype(bool)
        return ExecutedTrajectory(times, np.zeros((4, 6)), lost)

    executed = [run([0, 0, 0, 0], [0, 1, 0, 0]), run([1, 1, 1, 0], [0, 0, 0, 0]), run([0, 0, 0, 0], [0, 0, 0, 0])]
    assert to_rehearse(executed, 0.5) == [1]  # red lost 3 of 4 steps
    assert to_rehearse(executed, 0.0) == [0, 1]
    assert to_rehearse(executed, 0.75) == []
    plans = [
        ImitationPlan(times, np.zeros((4, 6)), np.arange(8.0).reshape(4, 2) + 10 * k, ("a", "b"), {}) for k in range(3)
    ]
    poses = lost_poses(plans, executed)
    np.testing.assert_array_equal(poses["green"], [[2.0, 3.0]])
    np.testing.assert_array_equal(poses["red"], [[10.0, 11.0], [12.0, 13.0], [14.0, 15.0]])


def test_a_second_rehearsal_avoids_the_poses_lost_in_every_earlier_pass(monkeypatch):
    times = np.arange(4) * 0.125
    plan = ImitationPlan(times, np.zeros((4, 6)), np.arange(8.0).reshape(4, 2), ("a", "b"), {})
    repeat = ImitationPlan(times, np.zeros((4, 6)), np.arange(8.0).reshape(4, 2) + 100, ("a", "b"), {})
    lost_first = ExecutedTrajectory(times, np.zeros((4, 6)), np.array([[1, 0], [1, 0], [1, 0], [0, 0]], bool))
    lost_again = ExecutedTrajectory(times, np.zeros((4, 6)), np.array([[0, 0], [1, 0], [1, 0], [1, 0]], bool))
    seen = {}

    def replan(demonstrations, stage2, **planning):
        seen["avoid"] = stage2.inverse.avoid
        return SimpleNamespace(plans=["replanned"])

    monkeypatch.setattr(rehearsal, "prepare_imitation", replan)
    stage2 = SimpleNamespace(inverse=SimpleNamespace(avoid=None))
    # The repeat lost the hand again: planned once more, away from where it was lost in both passes.
    out = rehearsal_plans([], stage2, [repeat], [lost_again], 0.5, earlier=[(plan, lost_first)])
    assert out == {0: "replanned"} and stage2.inverse.avoid is None
    np.testing.assert_array_equal(seen["avoid"]["red"], [[102, 103], [104, 105], [106, 107], [0, 1], [2, 3], [4, 5]])
    assert seen["avoid"]["green"].size == 0
    # A repeat that kept its hands in view is not rehearsed again.
    assert rehearsal_plans([], stage2, [repeat], [lost_first], 0.75, earlier=[(plan, lost_first)]) == {}


def wired_refinement(**options) -> tuple[PonnetInverseModel, np.ndarray]:
    """A refined inverse on :class:`WiredForward` with the arms decoupled (limits +-1 rad), and 5 steps of targets."""
    from bhr_learning.stage2.ponnet import Ponnet

    forward = WiredForward()
    limbs = (tuple(ARM_JOINTS[k] for k in RIGHT), tuple(ARM_JOINTS[k] for k in LEFT))
    arms = assign_arms(forward, limbs, np.random.default_rng(0).uniform(-1, 1, (40, 6)), source="test")
    inverse = Ponnet(list(FEATURES), ARM_JOINTS, hidden=8, seed=1)
    model = PonnetInverseModel(
        inverse, np.full(6, -1.0), np.full(6, 1.0), forward=forward, refine_steps=150, arms=arms, seen_weight=0,
        **options,
    )  # fmt: skip
    return model, np.tile([0.3, -0.2, 0.1, -0.3, 0.2, 0.1], (5, 1))


def test_the_refinement_keeps_away_from_poses_where_a_hand_was_lost():
    model, targets = wired_refinement()
    lower, upper = model.lower, model.upper
    free = model.joint_angles(targets)
    model.avoid = {"red": free[:1], "green": np.zeros((0, 6))}  # where the first step put the right arm
    kept_away = model.joint_angles(targets)
    span = upper - lower
    distance = np.linalg.norm((kept_away[:, RIGHT] - free[0, RIGHT]) / span[RIGHT], axis=1)
    assert distance.min() > 0.8 * AVOID_RADIUS, distance
    # The green limb had nothing to avoid: it stays where it was.
    np.testing.assert_allclose(kept_away[:, LEFT], free[:, LEFT], atol=1e-3)


def test_the_refinement_keeps_a_hand_off_poses_the_visibility_model_calls_hidden():
    from bhr_learning.stage2.visibility import VisibilityData, fit_hand_visibility

    plain, targets = wired_refinement()
    free = plain.joint_angles(targets)
    # Explored poses: the red hand was lost within 0.25 rad of where the free refinement put the right arm.
    rng = np.random.default_rng(4)
    explored = rng.uniform(-1.0, 1.0, (600, 6))
    near = np.linalg.norm(explored[:, RIGHT] - free[0, RIGHT], axis=1) < 0.25
    data = VisibilityData(tuple(ARM_JOINTS), ("red", "green"), explored, np.column_stack([~near, np.ones(600, bool)]))
    hands = {c: fit_hand_visibility(data, c, list(plain.arms.joints_of(c))) for c in ("red", "green")}
    assert hands["red"].hidden_probability(free, ARM_JOINTS).min() > 0.5  # the free plan is in the hidden region
    kept_off = wired_refinement(visibility=hands, hidden_weight=1.0)[0].joint_angles(targets)
    assert hands["red"].hidden_probability(kept_off, ARM_JOINTS).max() < 0.5
    # The green hand was never lost: its limb stays where it was.
    np.testing.assert_allclose(kept_off[:, LEFT], free[:, LEFT], atol=1e-3)
    # Weight 0, the default, is the free refinement.
    off = wired_refinement(visibility=hands)[0]
    assert off.hidden_weight == 0.0
    np.testing.assert_allclose(off.joint_angles(targets), free, atol=1e-6)
    with pytest.raises(ImitationError, match="tail"):
        bad = VisibilityData(("tail",), ("red",), explored[:, :1], near[:, None])
        wired_refinement(visibility={"red": fit_hand_visibility(bad, "red", ["tail"])})


# -- decoupled arms --------------------------------------------------------------------------------------------------
ARM_JOINTS = ["r_shoulder_pitch", "l_shoulder_pitch", "r_shoulder_roll", "l_shoulder_roll", "r_elbow", "l_elbow"]
RIGHT, LEFT = [0, 2, 4], [1, 3, 5]


class WiredForward:
    """A stub PONNET forward: each marker's features depend on one arm's joints only (``swap``: the other arm)."""

    def __init__(self, swap: bool = False) -> None:
        import torch

        class Wired(torch.nn.Module):
            def __init__(self) -> None:
                super().__init__()
                self.register_buffer("a", torch.tensor([[1.0, 0.3, -0.2], [0.4, -1.0, 0.5], [0.2, 0.6, 0.8]]))

            def forward(self, z):
                red, green = (LEFT, RIGHT) if swap else (RIGHT, LEFT)
                return torch.cat([torch.tanh(z[:, red] @ self.a), torch.tanh(z[:, green] @ self.a)], dim=1)

        self.input_names, self.output_names = tuple(ARM_JOINTS), FEATURES
        self.input_mean, self.input_std = np.zeros(6), np.ones(6)
        self.output_mean, self.output_std = np.zeros(6), np.ones(6)
        self.network = Wired()


def test_limbs_from_the_body_schema_else_the_robot_description(tmp_path):
    from bhr_driver.robot_model import RobotDescription

    robot = RobotDescription.load()
    limbs, source = read_limbs(tmp_path, robot, ARM_JOINTS)
    assert source == "robot description arms"
    assert limbs == (tuple(robot.arms["right"].joints), tuple(robot.arms["left"].joints))
    # Stage 1's limbs are motor ids (config/robot.yaml: 1, 3, 5 = the right arm), in the schema's order.
    (tmp_path / "body_schema.yaml").write_text(
        "body_schema:\n  limbs:\n  - {name: limb_1, motors: [2, 4, 6]}\n  - {name: limb_2, motors: [1, 3, 5]}\n"
    )
    limbs, source = read_limbs(tmp_path, robot, ARM_JOINTS)
    assert source == "body_schema.yaml (stage 1)"
    assert limbs == (
        ("l_shoulder_pitch", "l_shoulder_roll", "l_elbow"),
        ("r_shoulder_pitch", "r_shoulder_roll", "r_elbow"),
    )
    (tmp_path / "body_schema.yaml").write_text("body_schema:\n  limbs:\n  - {name: all, motors: [1, 2, 3, 4, 5, 6]}\n")
    with pytest.raises(ImitationError, match=r"1 limb.*one limb per hand"):
        read_limbs(tmp_path, robot, ARM_JOINTS)
    (tmp_path / "body_schema.yaml").write_text("body_schema:\n  limbs:\n  - {name: a, motors: [1, 99]}\n")
    with pytest.raises(ImitationError, match=r"motor id\(s\) \[99\]"):
        read_limbs(tmp_path, robot, ARM_JOINTS)


def test_which_limb_drives_which_marker_is_found_from_the_forward_model():
    limbs = (tuple(ARM_JOINTS[k] for k in RIGHT), tuple(ARM_JOINTS[k] for k in LEFT))
    samples = np.random.default_rng(0).uniform(-1, 1, size=(40, 6))
    straight = assign_arms(WiredForward(), limbs, samples, source="test")
    assert straight.drives == {"red": 0, "green": 1} and "Jacobian" in straight.samples
    # Wired the other way round (the red marker on the left hand), the model says so.
    swapped = assign_arms(WiredForward(swap=True), limbs, samples, source="test")
    assert swapped.drives == {"red": 1, "green": 0}
    assert swapped.sensitivity[0, 0] == 0.0 and swapped.sensitivity[0, 1] > 0.1


def test_observed_samples_decide_over_the_forward_model():
    """Red follows the right arm in the data; a forward model that says otherwise is not asked."""
    limbs = (tuple(ARM_JOINTS[k] for k in RIGHT), tuple(ARM_JOINTS[k] for k in LEFT))
    rng = np.random.default_rng(2)
    q = rng.uniform(-1, 1, size=(60, 6))
    mix = np.array([[200.0, 30.0, 2.0], [-40.0, 150.0, 1.0], [60.0, 90.0, -3.0]])
    features = np.hstack([q[:, RIGHT] @ mix, q[:, LEFT] @ mix]) + rng.normal(0, 2.0, (60, 6))
    arms = assign_arms(WiredForward(swap=True), limbs, q, source="test", samples_source="60 rows", observed=features)
    assert arms.drives == {"red": 0, "green": 1} and arms.samples == "60 rows, linear fit"
    # Standardised, each marker's own arm explains nearly everything, the other arm nothing.
    assert arms.sensitivity[0, 0] > 0.9 and arms.sensitivity[1, 1] > 0.9
    assert arms.sensitivity[0, 1] < 0.3 and arms.sensitivity[1, 0] < 0.3


def test_the_limb_to_marker_assignment_is_one_to_one_and_must_be_clear():
    # A real run's Jacobian effects: the right arm largest for both markers; one to one, right -> red wins,
    # but only by 6.04 / 5.25 = 1.15, too close to call.
    drives, ratio = choose_drives(np.array([[3.217, 2.218], [3.034, 2.826]]))
    assert drives == {"red": 0, "green": 1} and ratio == pytest.approx(6.043 / 5.252)
    drives, ratio = choose_drives(np.array([[0.31, 1.33], [1.63, 0.42]]))
    assert drives == {"red": 1, "green": 0} and ratio == pytest.approx(2.96 / 0.73)
    limbs = (tuple(ARM_JOINTS[k] for k in RIGHT), tuple(ARM_JOINTS[k] for k in LEFT))
    q = np.random.default_rng(3).uniform(-1, 1, size=(60, 6))
    same = np.hstack([q[:, RIGHT] + q[:, LEFT]] * 2)  # each marker moved alike by both arms
    with pytest.raises(ImitationError, match="cannot tell which limb moves which hand"):
        assign_arms(WiredForward(), limbs, q, source="test", observed=same)


@pytest.mark.parametrize("refine_steps", [0, 60])
def test_decoupled_inverse_keeps_the_left_arm_when_only_the_right_target_changes(refine_steps):
    from bhr_learning.stage2.ponnet import Ponnet

    forward = WiredForward()
    limbs = (tuple(ARM_JOINTS[k] for k in RIGHT), tuple(ARM_JOINTS[k] for k in LEFT))
    arms = assign_arms(forward, limbs, np.random.default_rng(0).uniform(-1, 1, (40, 6)), source="test")
    inverse = Ponnet(list(FEATURES), ARM_JOINTS, hidden=8, seed=1)  # untrained: every output sees every input
    lower, upper = np.full(6, -1.0), np.full(6, 1.0)
    targets = np.random.default_rng(1).uniform(-0.5, 0.5, size=(15, 6))
    moved = targets.copy()
    moved[:, :3] += 0.4  # the red (right-hand) target only
    kwargs = {"forward": forward, "refine_steps": refine_steps, "smoothness": 0.1}
    decoupled = PonnetInverseModel(inverse, lower, upper, arms=arms, **kwargs)
    before, after = decoupled.joint_angles(targets), decoupled.joint_angles(moved)
    np.testing.assert_array_equal(before[:, LEFT], after[:, LEFT])
    assert np.abs(before[:, RIGHT] - after[:, RIGHT]).max() > 1e-3
    coupled = PonnetInverseModel(inverse, lower, upper, **kwargs)
    assert np.abs(coupled.joint_angles(targets)[:, LEFT] - coupled.joint_angles(moved)[:, LEFT]).max() > 1e-3
    if refine_steps:
        plain = PonnetInverseModel(inverse, lower, upper, arms=arms, forward=forward, refine_steps=0)
        error = lambda q: np.mean((forward.network(torch_of(q)).numpy() - moved) ** 2)  # noqa: E731
        assert error(after) < error(plain.joint_angles(moved))


def torch_of(values: np.ndarray):
    import torch

    return torch.as_tensor(values, dtype=torch.float32)


# -- bad input --------------------------------------------------------------------------------------------------------
GOOD = demo_bvh("push", 0)


def _truncated() -> str:
    return GOOD[: len(GOOD) // 2]


def _nan() -> str:
    lines = GOOD.splitlines()
    lines[-1] = " ".join(["nan", *lines[-1].split()[1:]])
    return "\n".join(lines) + "\n"


def _zero_frames() -> str:
    head = GOOD.split("MOTION")[0]
    return head + "MOTION\nFrames: 0\nFrame Time: 0.008333\n"


def _no_hands() -> str:
    return GOOD.replace("LeftHand", "LeftPaw").replace("RightHand", "RightPaw")


@pytest.mark.parametrize(
    ("make", "expected"),
    [
        (_truncated, r"expected|truncated"),
        (_nan, r"finite"),
        (_zero_frames, r"0 frames"),
        (_no_hands, r"(?i)hand"),
        (lambda: "HIERARCHY\nROOT Hips\n{\n", r"expected"),
    ],
    ids=["truncated", "nan", "zero-frames", "no-hand-joints", "malformed"],
)
def test_bad_bvh_is_one_error_naming_the_file(tmp_path, make, expected):
    path = tmp_path / "bad_motion.bvh"
    path.write_text(make())
    with pytest.raises(ImitationError, match=expected) as info:
        read_demonstrations([path])
    assert "bad_motion.bvh" in str(info.value) and "\n" not in str(info.value).strip()


def test_missing_bvh_file_and_bad_scale(tmp_path):
    with pytest.raises(ImitationError, match=r"nowhere\.bvh: no such BVH file"):
        read_demonstrations([tmp_path / "nowhere.bvh"])
    with pytest.raises(ImitationError, match="scale"):
        read_demonstrations([tmp_path / "x.bvh"], scale="furlong")
    with pytest.raises(ImitationError, match="no BVH files"):
        read_demonstrations([])


def test_missing_stage2_files_say_to_run_stage_2(tmp_path):
    with pytest.raises(ImitationError, match=r"ponnet_inverse.json.*run stage 2 first"):
        load_stage2(tmp_path)
    with pytest.raises(ImitationError, match=r"does not exist; run stage 2 first"):
        load_stage2(tmp_path / "absent")
    assert len(LIMIT_POINT_NAMES) == 8
