"""Stage 1 on robots we did not build: a fixed set of worlds through the offline harness, each one the body schema
must get right (the success rate over many random worlds is measured by ``bhr evaluate stage1``).

Each world babbles as the quick demo does (independent design, 16 x 40 steps) with the geometric fixation plus
the tracker's drift (``estimator='truth'``) to keep the suite fast; the learner sees config/robot.yaml only.
"""

from __future__ import annotations

import pytest

from bhr_learning.stage1 import learn_body_schema
from bhr_ws.sim_world import simulate_babbling
from bhr_ws.worlds import world_from_overlay

WORLDS = {
    # The start pose a user tried by hand (shoulder pitch 20 / -15, roll 10 / 5, elbows 30 / 25 deg): the
    # curvature readout read it as [1, 2, 4, 5, 6] / [3] with a margin of 0.99.
    "start pose": {
        "servos": {
            1: {"initial_deg": 20.0},
            2: {"initial_deg": -15.0},
            3: {"initial_deg": 10.0},
            4: {"initial_deg": 5.0},
            5: {"initial_deg": 30.0},
            6: {"initial_deg": 25.0},
        }
    },
    # Ids over the joints in another order, three servos mounted the other way round, off the zero pose.
    "permuted + mirrored": {
        "servos": {
            1: {"joint": "l_elbow", "mirrored": True, "initial_deg": 12.0},
            2: {"joint": "r_shoulder_roll", "initial_deg": -8.0},
            3: {"joint": "r_elbow", "mirrored": True, "initial_deg": 6.0},
            4: {"joint": "l_shoulder_pitch", "initial_deg": 10.0},
            5: {"joint": "r_shoulder_pitch", "mirrored": True, "initial_deg": -12.0},
            6: {"joint": "l_shoulder_roll", "initial_deg": 9.0},
        }
    },
    # Another build: segments and the camera mount a few mm and degrees off, servos that jitter and stop short.
    "build": {
        "servos": {5: {"initial_deg": 15.0}, 6: {"initial_deg": -10.0}},
        "build": {
            "upper_arm_length": 0.072,
            "forearm_length": 0.070,
            "camera": {"position": [0.024, 0.003, 0.071], "tilt_deg": 21.5},
        },
        "servo": {"position_noise_ticks": 0.8, "dead_band_ticks": 1.5},
    },
}
TRUTH = {
    "start pose": [[1, 3, 5], [2, 4, 6]],
    "permuted + mirrored": [[1, 4, 6], [2, 3, 5]],
    "build": [[1, 3, 5], [2, 4, 6]],
}


@pytest.mark.parametrize("name", list(WORLDS))
def test_the_body_schema_is_the_worlds_arms(name):
    world = world_from_overlay({"world": {"name": name, **WORLDS[name]}}, name)
    assert sorted(sorted(limb) for limb in world.truth_limbs()) == TRUTH[name]  # the world is what it says
    data = simulate_babbling(
        design="independent",
        seed=101,
        sim_config=world.sim_config,
        build_robot=world.build_robot(),
        trials=16,
        steps=40,
        estimator="truth",
    )
    result = learn_body_schema(
        data.X, data.trial, data.motor_ids, view_extra=data.image_rotation, limb_sizes=[3], study=False
    )
    assert result.readout == "limb_model"
    assert result.decided, result.evidence["readout"]["why"]
    assert sorted(result.limbs) == TRUTH[name]
    model = result.evidence["limb_model"]
    assert model["confidence"] >= model["min_confidence"]
