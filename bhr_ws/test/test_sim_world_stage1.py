"""The offline simulated babbling session (bhr_ws.sim_world): deterministic, the world's truth, the tracker."""

from __future__ import annotations

import numpy as np
import pytest

from bhr_driver.robot_model import RobotDescription
from bhr_driver.sim.chain import sim_config_from_dict
from bhr_learning.stage1.babbling import BabblingData
from bhr_ws.sim_world import simulate_babbling, truth_limbs_from_sim, world_config


def _world(kind: str):
    return sim_config_from_dict(world_config(kind), kind)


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


def test_the_wiring_truth_of_each_world():
    robot = RobotDescription.load()
    assert truth_limbs_from_sim(_world("default"), robot) == ([[1, 3, 5], [2, 4, 6]], [])
    assert truth_limbs_from_sim(_world("permuted"), robot) == ([[3, 4, 6], [1, 2, 5]], [])
    assert truth_limbs_from_sim(_world("mirrored"), robot)[1] == [2, 4, 6]
    with pytest.raises(ValueError, match="unknown wiring 'swapped'"):
        world_config("swapped")
