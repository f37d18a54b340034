"""The demonstration generator: valid, seeded BVH with the motions it promises."""

from __future__ import annotations

import numpy as np
import pytest

from bhr_imitation.bvh import parse_bvh, read_bvh
from bhr_imitation.demos import DEMO_KINDS, demo_bvh, demo_motion, write_demos
from bhr_imitation.hands import hand_trajectories


def test_same_seed_byte_identical_other_seed_different(tmp_path):
    assert demo_bvh("push", 3) == demo_bvh("push", 3)
    assert demo_bvh("push", 3) != demo_bvh("push", 4)
    first = [p.read_bytes() for p in write_demos(tmp_path / "a", seed=5)]
    second = [p.read_bytes() for p in write_demos(tmp_path / "b", seed=5)]
    assert first == second
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == sorted(f"{k}.bvh" for k in DEMO_KINDS)
    # A kind's file does not depend on which other kinds are written.
    alone = write_demos(tmp_path / "c", seed=5, kinds=("pull",))[0].read_bytes()
    assert alone == first[DEMO_KINDS.index("pull")]


def test_unknown_kind_lists_the_kinds(tmp_path):
    with pytest.raises(ValueError, match="expected one of push, pull, lift-left, lift-right"):
        demo_bvh("wave")
    with pytest.raises(ValueError, match="unknown demonstration kind"):
        write_demos(tmp_path, kinds=("jump",))


def test_variation_changes_timing_and_zero_variation_does_not():
    lengths = {demo_motion("push", seed).frame_count for seed in range(6)}
    assert len(lengths) > 3
    assert len({demo_motion("push", seed, variation=0.0).frame_count for seed in range(3)}) == 1


def hands_of(kind: str, seed: int = 1):
    return hand_trajectories(demo_motion(kind, seed, scale=0.01))


def test_push_goes_forward_and_back_pull_comes_in():
    push = hands_of("push")
    for hand in (push.right, push.left):
        # Apparent size falls as the hands move away and comes back.
        assert hand[0, 2] - hand[:, 2].min() > 0.2
        assert abs(hand[-1, 2] - hand[0, 2]) < 0.05
    pull = hands_of("pull")
    for hand in (pull.right, pull.left):
        assert hand[-1, 2] - hand[0, 2] > 0.2
        assert hand[0, 2] - hand[:, 2].min() < 0.03


@pytest.mark.parametrize(("kind", "moving", "still"), [("lift-left", "left", "right"), ("lift-right", "right", "left")])
def test_lift_raises_one_hand_the_other_stays(kind, moving, still):
    hands = hands_of(kind)
    up, rest = getattr(hands, moving), getattr(hands, still)
    assert up[:, 1].max() > 0.1  # above the head joint
    assert up[:, 1].max() - up[0, 1] > 0.6
    assert abs(up[-1, 1] - up[0, 1]) < 0.05  # and back down
    assert np.ptp(rest[:, 1]) < 0.05


@pytest.mark.parametrize("kind", DEMO_KINDS)
def test_demos_read_the_same_by_bvhio(tmp_path, kind):
    import bvhio

    path = write_demos(tmp_path, seed=2, kinds=(kind,), fps=30.0)[0]
    motion = read_bvh(path)
    root = bvhio.readAsHierarchy(str(path))
    layout = [j for j, _, _ in root.layout()]
    assert root.getKeyframeRange()[1] + 1 == motion.frame_count
    ours = motion.world_positions()
    for frame in (0, motion.frame_count // 2, motion.frame_count - 1):
        root.loadPose(frame)
        for joint in layout:
            np.testing.assert_allclose(ours[frame, motion.index(joint.Name)], tuple(joint.PositionWorld), atol=1e-3)


def test_demo_motion_is_the_parsed_file():
    text = demo_bvh("lift-left", 9, fps=50.0)
    np.testing.assert_array_equal(demo_motion("lift-left", 9, fps=50.0).frames, parse_bvh(text).frames)
    assert parse_bvh(text).frame_time == pytest.approx(0.02)
