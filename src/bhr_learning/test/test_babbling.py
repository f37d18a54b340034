"""Babbling references (hand-checkable properties) and the offline simulated babbling session."""

from __future__ import annotations

import numpy as np
import pytest

from bhr_driver.sim.chain import sim_config_from_dict
from bhr_learning.babbling import DESIGNS, BabblingData, babbling_references, sim_world, simulate_babbling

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


def _world(kind: str):
    return sim_config_from_dict(sim_world(kind), kind)


def test_simulated_session_is_deterministic_and_reports_the_worlds_truth():
    a = simulate_babbling(seed=2, trials=2, steps=12, estimator="truth", sim_config=_world("permuted"))
    b = simulate_babbling(seed=2, trials=2, steps=12, estimator="truth", sim_config=_world("permuted"))
    np.testing.assert_array_equal(a.X, b.X)
    assert a.X.shape == (24, 8) and list(a.trial) == [0] * 12 + [1] * 12
    assert a.motor_ids == [1, 2, 3, 4, 5, 6]
    assert a.truth_limbs == [[3, 4, 6], [1, 2, 5]]
    assert isinstance(a, BabblingData)
    # The readings (the driver's ticks, 0.29 degrees each) follow the references one step later.
    np.testing.assert_allclose(a.joints[1:12], a.references[0:11], atol=0.006)


def test_coarse_physics_step_gives_the_same_readings():
    fine = simulate_babbling(seed=0, trials=1, steps=20, estimator="truth", physics_step_s=None)
    coarse = simulate_babbling(seed=0, trials=1, steps=20, estimator="truth", physics_step_s=0.025)
    np.testing.assert_allclose(coarse.X, fine.X, atol=1e-9)


def test_a_mirrored_servo_reads_the_opposite_of_its_physical_angle():
    normal = simulate_babbling(seed=1, trials=1, steps=15, estimator="truth", truth_noise_px=0.0)
    mirrored = simulate_babbling(
        seed=1, trials=1, steps=15, estimator="truth", truth_noise_px=0.0, sim_config=_world("mirrored")
    )
    assert mirrored.mirrored_truth == [2, 4, 6]
    # Same commands, so the mirrored left arm physically moves the other way and the view differs.
    np.testing.assert_allclose(mirrored.joints, normal.joints, atol=1e-9)
    assert np.abs(mirrored.fixation - normal.fixation).max() > 1.0


def test_rendered_session_tracks_the_true_fixation():
    d = simulate_babbling(seed=0, trials=1, steps=25, estimator="ransac")
    assert d.info["egomotion"]["skipped"] == 0
    assert np.abs(d.fixation - d.fixation_truth).max() < 2.0
    assert np.abs(d.fixation_truth).max() > 3.0  # the view really moved
    assert d.step_transforms.shape == (25, 3, 3)


def test_unknown_estimator_is_named():
    with pytest.raises(ValueError, match="unknown estimator 'flow'; valid: ransac"):
        simulate_babbling(estimator="flow")
