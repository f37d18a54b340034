"""DTW on hand trajectories recognises motions: real Bandai clips, and generated demonstrations.

The study's Table 3 requires each robot motion to be closest to its own human demonstration. Before
any robot is involved, the same must hold human vs human: a demonstration is nearest to another
performance of the same motion.
"""

from __future__ import annotations

import numpy as np
import pytest

from bhr_imitation.bvh import read_bvh
from bhr_imitation.demos import DEMO_KINDS, demo_motion
from bhr_imitation.dtw import dtw_matrix
from bhr_imitation.hands import hand_trajectories

BANDAI = ("raise-up-left-hand", "raise-up-right-hand", "wave-right-hand")


@pytest.fixture(scope="module")
def bandai(shared_data):
    return [
        hand_trajectories(read_bvh(shared_data / "bvh" / f"dataset-2_{name}_normal_001.bvh", scale="cm")).features()
        for name in BANDAI
    ]


def demo_features(seed: int, noise_deg: float = 0.5) -> list[np.ndarray]:
    return [
        hand_trajectories(demo_motion(kind, seed, scale=0.01, noise_deg=noise_deg)).features() for kind in DEMO_KINDS
    ]


def test_real_clips_each_nearest_to_itself(bandai):
    matrix = dtw_matrix(bandai)
    np.testing.assert_array_equal(np.diag(matrix), 0.0)
    for i in range(len(BANDAI)):
        assert np.argmin(matrix[i]) == i
        assert np.delete(matrix[i], i).min() > 1.0  # distinct motions are far apart, not a tie at zero


@pytest.mark.parametrize(("seed_a", "seed_b"), [(100, 200), (101, 201), (102, 202)])
def test_each_demo_kind_nearest_to_a_noisier_regeneration_of_itself(seed_a, seed_b):
    matrix = dtw_matrix(demo_features(seed_a), demo_features(seed_b, noise_deg=1.0))
    for i, kind in enumerate(DEMO_KINDS):
        assert np.argmin(matrix[i]) == i, f"{kind}: {np.round(matrix[i], 2)}"


def test_generated_lifts_nearest_to_the_real_raise_ups(bandai):
    demos = demo_features(7)
    for scope in ("pooled", "series"):
        matrix = dtw_matrix(demos, bandai, scope=scope)
        lift_left, lift_right = matrix[DEMO_KINDS.index("lift-left")], matrix[DEMO_KINDS.index("lift-right")]
        assert lift_left[0] < lift_left[1], (scope, lift_left)
        assert lift_right[1] < lift_right[0], (scope, lift_right)
