"""Hand trajectories in the actor's view: joint lookup, the view frame, size, resampling."""

from __future__ import annotations

import numpy as np
import pytest

from bhr_imitation.bvh import Joint, format_bvh, parse_bvh, read_bvh
from bhr_imitation.hands import HandError, find_joint, hand_trajectories

ROOT6 = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
ROT3 = ("Zrotation", "Xrotation", "Yrotation")


def actor(names: dict[str, str] | None = None, frames: list[list[float]] | None = None, frame_time: float = 0.1):
    """A static stick actor facing +Z: head 60 above the hips, shoulders 40 apart, hands 40 in front.

    Hand positions in world: left (20, 20, 40), right (-20, 20, 40); the head at (0, 60, 0).
    The left hand has position channels so tests can move it.
    """
    names = names or {}
    spec = [
        ("Hips", -1, (0, 0, 0), ROOT6),
        ("Head", 0, (0, 60, 0), ROT3),
        ("LeftUpLeg", 0, (10, -5, 0), ROT3),
        ("RightUpLeg", 0, (-10, -5, 0), ROT3),
        ("LeftArm", 0, (20, 50, 0), ROT3),
        ("LeftHand", 4, (0, -30, 40), ("Xposition", "Yposition", "Zposition")),
        ("RightArm", 0, (-20, 50, 0), ROT3),
        ("RightHand", 6, (0, -30, 40), ROT3),
    ]
    joints, column = [], 0
    for name, parent, offset, channels in spec:
        joints.append(Joint(names.get(name, name), parent, np.array(offset, float), channels, column))
        column += len(channels)
    if frames is None:
        row = [0.0] * column
        first = joints[5].first_column
        row[first : first + 3] = [0.0, -30.0, 40.0]  # the left hand's position channels = its offset
        frames = [row]
    text = format_bvh(joints, np.array(frames, float), frame_time)
    return parse_bvh(text, source="actor.bvh")


def left_hand_columns(motion):
    joint = motion.joints[motion.index("LeftHand")]
    return slice(joint.first_column, joint.first_column + 3)


def test_static_actor_hand_checked():
    hands = hand_trajectories(actor())
    # Right hand relative to the head: (-20, -40, 40); right axis -X, up +Y, forward +Z.
    distance = np.sqrt(20**2 + 40**2 + 40**2)  # 60
    np.testing.assert_allclose(hands.right[0], [20, -40, 40 / distance], atol=1e-12)
    np.testing.assert_allclose(hands.left[0], [-20, -40, 40 / distance], atol=1e-12)
    assert hands.joints == {
        "left_hand": "LeftHand",
        "right_hand": "RightHand",
        "eye": "Head",
        "left_body": "LeftUpLeg",
        "right_body": "RightUpLeg",
    }
    np.testing.assert_allclose(hands.features()[0], [*hands.right[0], *hands.left[0]])
    assert hands.select("left") is hands.left
    with pytest.raises(ValueError, match="'both', 'right' or 'left'"):
        hands.select("feet")


def test_a_view_tilted_down_sees_a_forward_hand_rise():
    # Right hand relative to the head: up -40, forward 40. Tilted down 45 degrees the view's up axis is
    # (0, cos 45, sin 45): y = (-40 + 40) / sqrt 2 = 0; at 90 degrees y is the forward distance.
    level = hand_trajectories(actor())
    tilted = hand_trajectories(actor(), view_tilt_deg=45.0)
    np.testing.assert_allclose(tilted.right[0], [20, 0, level.right[0, 2]], atol=1e-12)
    np.testing.assert_allclose(hand_trajectories(actor(), view_tilt_deg=90.0).right[0, 1], 40, atol=1e-12)
    # Pushed forward by 20: level, y does not change; tilted, the hand rises by 20 sin 45.
    motion = actor()
    pushed = motion.frames[0].copy()
    pushed[left_hand_columns(motion)] = [0.0, -30.0, 60.0]
    both = parse_bvh(format_bvh(motion.joints, np.array([motion.frames[0], pushed]), 0.125))
    assert hand_trajectories(both).left[1, 1] == pytest.approx(-40)
    rise = hand_trajectories(both, view_tilt_deg=45.0).left[:, 1]
    assert rise[1] - rise[0] == pytest.approx(20 * np.sin(np.radians(45)))
    with pytest.raises(ValueError, match="view_tilt_deg"):
        hand_trajectories(actor(), view_tilt_deg=120.0)


def test_size_grows_as_the_hand_comes_closer():
    motion = actor()
    far = motion.frames[0].copy()
    near = motion.frames[0].copy()
    near[left_hand_columns(motion)] = [0.0, 10.0, 15.0]  # world (20, 60, 15): 25 from the eyes
    closer = parse_bvh(format_bvh(motion.joints, np.array([far, near]), 0.125))
    hands = hand_trajectories(closer)
    assert hands.left[1, 2] > hands.left[0, 2]
    np.testing.assert_allclose(hands.left[1], [-20, 0, 40 / 25])
    # Touching the eyes is clamped at a quarter shoulder width: size 4.
    touching = motion.frames[0].copy()
    touching[left_hand_columns(motion)] = [-20.0, 10.0, 0.0]
    hands = hand_trajectories(parse_bvh(format_bvh(motion.joints, touching[None], 0.1)))
    np.testing.assert_allclose(hands.left[0], [0, 0, 4.0])


def test_per_frame_view_follows_the_actor_and_first_frame_view_does_not():
    motion = actor()
    still = motion.frames[0].copy()
    turned = still.copy()
    turned[0:3] = [100.0, 0.0, -50.0]  # walked away
    turned[5] = 90.0  # and turned 90 degrees about the vertical (root Yrotation)
    moved = parse_bvh(format_bvh(motion.joints, np.array([still, turned]), 0.1))
    per_frame = hand_trajectories(moved, period=0.1)
    np.testing.assert_allclose(per_frame.right[1], per_frame.right[0], atol=1e-9)
    np.testing.assert_allclose(per_frame.left[1], per_frame.left[0], atol=1e-9)
    first = hand_trajectories(moved, period=0.1, body_frame="first")
    np.testing.assert_allclose(first.right[0], per_frame.right[0])
    assert np.abs(first.right[1, :2] - first.right[0, :2]).max() > 10


def test_resampled_to_the_control_period_by_linear_interpolation():
    motion = actor()
    rows = []
    for k in range(5):  # the left hand rises 7.5 per 0.1 s frame: y relative to the head = -40 + 75 t
        row = motion.frames[0].copy()
        row[left_hand_columns(motion)] = [0.0, -30.0 + 7.5 * k, 40.0]
        rows.append(row)
    hands = hand_trajectories(parse_bvh(format_bvh(motion.joints, np.array(rows), 0.1)))
    np.testing.assert_allclose(hands.times, [0.0, 0.125, 0.25, 0.375])
    np.testing.assert_allclose(hands.left[:, 1], -40 + 75 * hands.times, atol=1e-9)
    assert hands.period == 0.125
    with pytest.raises(ValueError, match="period"):
        hand_trajectories(motion, period=0.0)
    with pytest.raises(ValueError, match="start_frame"):
        hand_trajectories(motion, start_frame=3)
    with pytest.raises(ValueError, match="body_frame"):
        hand_trajectories(motion, body_frame="head")


@pytest.mark.parametrize(
    ("left", "right"),
    [
        ("Hand_L", "Hand_R"),
        ("hand_l", "HAND_R"),
        ("LeftWrist", "RightWrist"),
        ("l_hand", "r_hand"),
        ("L-Hand", "R-Hand"),
    ],
)
def test_hands_found_by_common_names(left, right):
    hands = hand_trajectories(actor({"LeftHand": left, "RightHand": right}))
    assert (hands.joints["left_hand"], hands.joints["right_hand"]) == (left, right)


def test_hands_named_by_parameter_and_missing_hands_list_the_joints():
    motion = actor({"LeftHand": "paw_a", "RightHand": "paw_b"})
    with pytest.raises(HandError, match=r"no left hand joint .*its joints are: Hips, Head, .*paw_a"):
        hand_trajectories(motion)
    hands = hand_trajectories(motion, left_hand="paw_a", right_hand="paw_b")
    np.testing.assert_allclose(hands.left[0, :2], [-20, -40])
    with pytest.raises(HandError, match="no right hand joint \\('nope'\\)"):
        find_joint(motion, "right_hand", "nope")
    with pytest.raises(ValueError, match="unknown joint role"):
        find_joint(motion, "tail")


def test_shoulders_stand_in_for_missing_hips():
    motion = actor({"LeftUpLeg": "a", "RightUpLeg": "b"})
    hands = hand_trajectories(motion)
    assert hands.joints["left_body"] == "LeftArm"
    np.testing.assert_allclose(hands.right[0], hand_trajectories(actor()).right[0], atol=1e-12)


def test_real_bandai_raise_up_left(shared_data):
    motion = read_bvh(shared_data / "bvh" / "dataset-2_raise-up-left-hand_normal_001.bvh", scale="cm")
    hands = hand_trajectories(motion)
    assert hands.joints["left_hand"] == "Hand_L" and hands.joints["eye"] == "Head"
    assert len(hands.times) == 15  # 55 frames at 30 fps = 1.8 s, every 0.125 s
    # The left hand is on the actor's left (x < 0) and rises by more than half a metre; the right one stays.
    assert np.all(hands.left[:, 0] < 0) and np.all(hands.right[:, 0] > 0)
    assert np.ptp(hands.left[:, 1]) > 0.5
    assert np.ptp(hands.right[:, 1]) < 0.05
    # Raised, the hand is nearer the eyes than hanging at the side.
    top = np.argmax(hands.left[:, 1])
    assert hands.left[top, 2] > hands.left[0, 2]


def test_real_cmu_walk_after_the_t_pose(shared_data):
    motion = read_bvh(shared_data / "bvh" / "cmu_12_01_walk.bvh", scale="cmu")
    hands = hand_trajectories(motion, start_frame=1)
    assert hands.joints["left_hand"] == "LeftHand" and hands.joints["left_body"] == "LeftUpLeg"
    # Walking, the arms hang: hands below the head, on their own sides, in a per-frame view.
    assert np.all(hands.right[:, 1] < -0.3) and np.all(hands.left[:, 1] < -0.3)
    assert np.all(hands.right[:, 0] > 0) and np.all(hands.left[:, 0] < 0)
