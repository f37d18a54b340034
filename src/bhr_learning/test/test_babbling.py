"""Babbling references (hand-checkable properties) and the session player on a hand-driven clock."""

from __future__ import annotations

import numpy as np
import pytest

from bhr_driver.robot_model import RobotDescription
from bhr_learning.stage1.babbling import (
    DESIGNS,
    END_OF_BABBLING,
    BabblingPlan,
    BabblingRun,
    babbling_joints,
    babbling_references,
    plan_babbling,
)

Q0 = np.array([0.0, 0.1, -0.2, 0.0, 0.3, 0.0])


@pytest.mark.parametrize("design", DESIGNS)
def test_references_start_and_end_at_the_initial_pose_and_stay_smooth(design):
    refs = babbling_references(Q0, design=design, amplitude=0.3, trials=5, steps=100, seed=1)
    assert refs.shape == (5, 100, 6)
    np.testing.assert_allclose(refs[:, 0], np.broadcast_to(Q0, (5, 6)), atol=1e-12)
    np.testing.assert_allclose(refs[:, -1], np.broadcast_to(Q0, (5, 6)), atol=1e-12)
    assert np.abs(refs - Q0).max() <= 0.3 + 1e-12
    # Smooth, never white noise: the second difference of a sine of at most 7 half periods in 99 steps is
    # at most d (7 pi / 99)^2 ~ 0.015 rad; white noise of that amplitude would be ~40x larger.
    assert np.abs(np.diff(refs, 2, axis=1)).max() <= 0.3 * (7 * np.pi / 99) ** 2 + 1e-9


def test_study_design_moves_every_joint_with_one_waveform_and_a_random_sign():
    refs = babbling_references(np.zeros(6), design="study", amplitude=0.2, trials=20, steps=50, seed=3)
    wave = np.sin(2 * np.pi * np.arange(50) / 49)
    signs = refs[:, 12] / (0.2 * wave[12])
    np.testing.assert_allclose(np.abs(signs), 1.0)
    np.testing.assert_allclose(refs, 0.2 * signs[:, None, :] * wave[None, :, None], atol=1e-12)
    assert 0 < (signs > 0).mean() < 1  # both signs occur


def test_independent_design_decorrelates_the_joints_within_every_trial():
    refs = babbling_references(np.zeros(6), design="independent", trials=10, steps=100, seed=0)
    for trial in refs:
        corr = np.corrcoef(trial.T)
        assert np.abs(corr[~np.eye(6, dtype=bool)]).max() < 0.1


def test_limits_and_speed_shrink_the_amplitude_not_the_waveform():
    lo, hi = np.full(6, -1.0), np.full(6, 1.0)
    q0 = np.array([0.0, 0.9, -0.95, 0.0, 0.0, 0.0])
    refs = babbling_references(q0, amplitude=0.3, trials=4, steps=60, seed=0, limits=(lo, hi))
    assert refs.min() >= -1.0 + 0.02 - 1e-12 and refs.max() <= 1.0 - 0.02 + 1e-12
    # Room to the limit minus the margin (the sampled sine peaks just below 1).
    assert np.abs(refs[:, :, 1] - 0.9).max() == pytest.approx(0.08, abs=1e-3)
    slow = babbling_references(
        np.zeros(6), design="independent", amplitude=0.3, trials=3, steps=60, seed=0, period=0.125, max_speed_rad_s=0.5
    )
    assert np.abs(np.diff(slow, axis=1)).max() / 0.125 <= 0.5 + 1e-9


def test_references_are_seeded_and_mappings_keep_their_order():
    a = babbling_references({2: 0.1, 1: 0.0, 3: 0.0, 4: 0.0, 5: 0.0, 6: 0.0}, seed=5, trials=3, steps=10)
    b = babbling_references(np.array([0.1, 0, 0, 0, 0, 0]), seed=5, trials=3, steps=10)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, babbling_references(np.array([0.1, 0, 0, 0, 0, 0]), seed=6, trials=3, steps=10))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"design": "noise"}, "unknown babbling design 'noise'; valid: study, independent"),
        ({"amplitude": 0.0}, "amplitude"),
        ({"steps": 2}, "steps >= 3"),
        ({"limits": (np.full(6, 0.5), np.full(6, 1.0))}, "outside the limits"),
    ],
)
def test_bad_reference_arguments_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        babbling_references(np.zeros(6), **kwargs)


# -- the session player -------------------------------------------------------------------------
MS = 1_000_000


def _plan(trials: int = 2, steps: int = 5):
    names = ("a", "b")
    limits = np.array([[-1.0, 1.0], [-1.0, 1.0]])
    return plan_babbling(
        names,
        np.zeros(2),
        limits,
        design="study",
        amplitude=0.1,
        trials=trials,
        steps=steps,
        period_s=0.1,
        seed=0,
        max_speed_rad_s=10.0,
    )


def test_the_player_sends_every_row_on_time_and_marks_the_trials():
    plan = _plan()
    wall = iter(np.arange(0.0, 100.0, 0.5))
    run = BabblingRun(plan, begin_ns=1000 * MS, wall=lambda: next(wall))
    assert run.tick(999 * MS).row is None  # still settling
    sent, markers, milestones = [], [], []
    t = 1000 * MS
    while not run.finished:
        tick = run.tick(t)
        if tick.row is not None:
            sent.append(tick.row)
        if tick.marker is not None:
            markers.append(tick.marker)
        if tick.milestone is not None:
            milestones.append(tick.milestone)
        t += 25 * MS  # four ticks per 100 ms period
    assert sent == list(range(len(plan))) and run.skipped == 0
    assert markers == [0, 1, END_OF_BABBLING]
    assert milestones[0] == "trial 1/2" and milestones[1].startswith("trial 2/2, ETA ")
    # The references end at the initial pose, so there is no ramp back: the last trial ends at the finish.
    assert len(milestones) == 3 and milestones[2].startswith("back at the initial pose after ")
    assert run.tick(t).row is None


def test_a_ramp_back_ends_the_last_trial_and_says_babbling_is_done():
    plan = _plan(trials=1, steps=3)
    ramped = BabblingPlan(
        plan.joint_names,
        np.vstack([plan.positions, [[0.05, 0.05], [0.0, 0.0]]]),
        np.concatenate([plan.trial, [END_OF_BABBLING, END_OF_BABBLING]]),
        plan.period_s,
        plan.initial,
    )
    run = BabblingRun(ramped, begin_ns=0)
    ticks = [run.tick(k * 100 * MS) for k in range(len(ramped) + 1)]
    assert [t.marker for t in ticks] == [0, None, None, END_OF_BABBLING, None, None]
    assert ticks[3].milestone == "babbling done; returning to the initial pose (2 steps)"
    assert ticks[-1].finished and ticks[-1].marker is None


def test_a_late_tick_skips_rows_instead_of_stretching_the_schedule():
    plan = _plan()
    run = BabblingRun(plan, begin_ns=0)
    assert run.tick(0).row == 0
    assert run.tick(350 * MS).row == 3
    assert run.skipped == 2
    tick = run.tick(100_000 * MS)
    assert tick.finished and "2 step(s) skipped" in tick.milestone


def test_a_plan_that_ends_inside_a_trial_ends_it_when_finishing():
    plan = _plan(trials=1, steps=3)
    run = BabblingRun(plan, begin_ns=0)
    rows = [run.tick(k * 100 * MS).row for k in range(len(plan))]
    assert rows == list(range(len(plan)))
    end = run.tick(len(plan) * 100 * MS)
    assert end.finished and end.marker == (END_OF_BABBLING if plan.trial[-1] >= 0 else None)


def test_babbling_joints_default_to_every_joint_by_servo_id_and_name_the_unknown():
    robot = RobotDescription.load()
    names, limits = babbling_joints([""], robot)
    assert names == tuple(j.name for j in sorted(robot.joints, key=lambda j: j.servo_id))
    assert limits.shape == (len(names), 2) and np.all(limits[:, 0] < limits[:, 1])
    with pytest.raises(ValueError, match="unknown joint\\(s\\) tail"):
        babbling_joints(["r_elbow", "tail"], robot)
    with pytest.raises(ValueError, match="listed twice"):
        babbling_joints(["r_elbow", "r_elbow"], robot)
