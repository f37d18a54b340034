"""Robot description loading, arm kinematics and the head camera model."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from bhr_driver.robot_model import RobotDescription, RobotDescriptionError, find_config

ROBOT = RobotDescription.load()


def test_default_description_matches_the_design():
    assert ROBOT.joint_names == [
        "r_shoulder_pitch",
        "l_shoulder_pitch",
        "r_shoulder_roll",
        "l_shoulder_roll",
        "r_elbow",
        "l_elbow",
    ]
    assert [j.servo_id for j in ROBOT.joints] == [1, 2, 3, 4, 5, 6]
    assert ROBOT.camera.width == 640 and ROBOT.camera.height == 480
    # Software limits stay inside the AX-12A's 300-degree range.
    assert all(-math.radians(150) < j.min < j.max < math.radians(150) for j in ROBOT.joints)


def test_arm_straight_down_at_zero():
    zero = dict.fromkeys(ROBOT.joint_names, 0.0)
    points = ROBOT.arm_points("right", zero)
    shoulder, elbow, hand = points
    assert np.allclose(elbow - shoulder, [0, 0, -ROBOT.upper_arm_length])
    assert np.allclose(hand - shoulder, [0, 0, -(ROBOT.upper_arm_length + ROBOT.forearm_length)])


def test_pitch_swings_forward_and_roll_lifts_outwards_on_both_sides():
    angles = dict.fromkeys(ROBOT.joint_names, 0.0)
    angles.update(r_shoulder_pitch=math.pi / 2, l_shoulder_roll=math.pi / 2)
    right = ROBOT.hand_position("right", angles) - np.asarray(ROBOT.arms["right"].shoulder)
    left = ROBOT.hand_position("left", angles) - np.asarray(ROBOT.arms["left"].shoulder)
    reach = ROBOT.upper_arm_length + ROBOT.forearm_length
    assert np.allclose(right, [reach, 0, 0], atol=1e-12)  # straight forward
    assert np.allclose(left, [0, reach, 0], atol=1e-12)  # straight out to the left
    angles = dict.fromkeys(ROBOT.joint_names, 0.0)
    angles["r_shoulder_roll"] = math.pi / 2
    assert ROBOT.hand_position("right", angles)[1] < ROBOT.arms["right"].shoulder[1] - 0.1


def test_elbow_bends_the_forearm_forward():
    angles = dict.fromkeys(ROBOT.joint_names, 0.0)
    angles["l_elbow"] = math.pi / 2
    _, elbow, hand = ROBOT.arm_points("left", angles)
    assert np.allclose(hand - elbow, [ROBOT.forearm_length, 0, 0], atol=1e-12)


def test_camera_projects_the_optical_axis_to_the_principal_point():
    cam = ROBOT.camera
    tilt = math.radians(cam.tilt_deg)
    # A point 1 m along the tilted optical axis.
    point = np.asarray(cam.position) + np.array([math.cos(tilt), 0.0, -math.sin(tilt)])
    pixel, depth = cam.project(point)
    assert np.allclose(pixel, [cam.cx, cam.cy]) and math.isclose(depth, 1.0)
    # Left of the robot is left in the image; below the axis is lower in the image.
    left_pixel, _ = cam.project(point + np.array([0, 0.1, 0]))
    low_pixel, _ = cam.project(point + np.array([0, 0, -0.1]))
    assert left_pixel[0] < cam.cx and low_pixel[1] > cam.cy


def test_hands_are_in_view_when_the_arms_reach_forward():
    angles = dict.fromkeys(ROBOT.joint_names, 0.0)
    angles.update(r_shoulder_pitch=1.2, l_shoulder_pitch=1.2, r_elbow=0.5, l_elbow=0.5)
    for side in ("right", "left"):
        pixel, depth = ROBOT.camera.project(ROBOT.hand_position(side, angles))
        assert depth > 0 and 0 <= pixel[0] < 640 and 0 <= pixel[1] < 480
    right, _ = ROBOT.camera.project(ROBOT.hand_position("right", angles))
    left, _ = ROBOT.camera.project(ROBOT.hand_position("left", angles))
    assert right[0] > left[0]  # the right hand appears on the right of the image


@pytest.mark.parametrize(
    ("mutate", "expected"),
    [
        (lambda r: r["joints"][0].pop("id"), "missing key 'id'"),
        (lambda r: r["joints"][1].update(id=1), "duplicate servo ids"),
        (lambda r: r["joints"][0].update(direction=2), "direction must be 1 or -1"),
        (lambda r: r["joints"][0].update(min=2.0), r"need finite min < max"),
        (lambda r: r["arms"]["left"].update(joints=["l_elbow", "nope", "l_elbow"]), "needs 3 known joints"),
    ],
)
def test_malformed_descriptions_name_the_problem(tmp_path, mutate, expected):
    data = yaml.safe_load(find_config("robot.yaml").read_text())
    mutate(data["robot"])
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(RobotDescriptionError, match=expected) as info:
        RobotDescription.load(path)
    assert str(path) in str(info.value)


def test_unknown_joint_lists_the_known_ones():
    with pytest.raises(KeyError, match="r_elbow"):
        ROBOT.joint("tail")


def test_find_config_honours_the_environment(tmp_path, monkeypatch):
    (tmp_path / "robot.yaml").write_text("robot: {}\n")
    monkeypatch.setenv("BHR_CONFIG_DIR", str(tmp_path))
    assert find_config("robot.yaml") == tmp_path / "robot.yaml"
    with pytest.raises(FileNotFoundError, match=r"nothing\.yaml"):
        find_config("nothing.yaml")
