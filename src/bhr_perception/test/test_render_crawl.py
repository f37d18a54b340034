"""Crawl scene (stage 1): the kinematics move the view with every joint, and the fixation truth is the true motion."""

from __future__ import annotations

import math
import time

import cv2
import numpy as np
import pytest

from bhr_driver.robot_model import RobotDescription
from bhr_perception.render import CrawlRenderer, Realism, benchmark_fps, make_renderer
from bhr_perception.scene import CrawlGeometry, crawl_torso_pose

ROBOT = RobotDescription.load()
NAMES = ROBOT.joint_names
RIGHT = ["r_shoulder_pitch", "r_shoulder_roll", "r_elbow"]
LEFT = ["l_shoulder_pitch", "l_shoulder_roll", "l_elbow"]


@pytest.fixture(scope="module")
def renderer() -> CrawlRenderer:
    return CrawlRenderer(ROBOT)


def fixation_after(renderer: CrawlRenderer, angles: dict[str, float]) -> np.ndarray:
    renderer.reset_fixation({})
    return np.array(renderer.fixation(*renderer.camera_pose(angles)))


def test_zero_pose_is_level_nose_up_and_symmetric():
    pose = crawl_torso_pose(ROBOT, {})
    assert pose.roll == pytest.approx(0.0, abs=1e-12)
    assert pose.yaw == pytest.approx(0.0, abs=1e-12)
    # Straight arms (0.142 m) on hips at 0.10 m with a 0.12 m torso: about 17 degrees nose up.
    assert math.degrees(pose.pitch) == pytest.approx(-17.3, abs=0.5)
    assert pose.support_heights["right"] == pytest.approx(pose.support_heights["left"])
    # The heights are self-consistent: the shoulder sits at the height the rotated arm reaches down.
    shoulder = pose.origin + pose.rotation @ np.asarray(ROBOT.arms["right"].shoulder)
    assert shoulder[2] == pytest.approx(pose.support_heights["right"], abs=1e-6)


def test_bending_the_right_arm_lowers_the_right_shoulder_and_shifts_the_view_right(renderer):
    base = crawl_torso_pose(ROBOT, {})
    for joint in ("r_elbow", "r_shoulder_pitch"):
        bent = crawl_torso_pose(ROBOT, {joint: 0.3})
        assert bent.support_heights["right"] < base.support_heights["right"] - 0.003, joint
        assert bent.roll > 0.01, joint  # right side down
        x, _ = fixation_after(renderer, {joint: 0.3})
        assert x > 2.0, f"{joint}: fixation x {x:.2f} px"
    for joint in ("l_elbow", "l_shoulder_pitch"):
        x, _ = fixation_after(renderer, {joint: 0.3})
        assert x < -2.0, f"{joint}: fixation x {x:.2f} px"


def test_every_joint_moves_the_view_and_the_arms_mirror_each_other(renderer):
    effects = {}
    for joint in NAMES:
        for dq in (0.2, -0.2):
            shift = fixation_after(renderer, {joint: dq})
            assert np.hypot(*shift) > 1.0, f"{joint} {dq:+}: fixation moved only {shift}"
        effects[joint] = fixation_after(renderer, {joint: 0.2})
    for right, left in zip(RIGHT, LEFT, strict=True):
        # Mirror images: same vertical effect, opposite horizontal one, so the arms move the view differently.
        assert effects[right][0] == pytest.approx(-effects[left][0], abs=1e-6)
        assert effects[right][1] == pytest.approx(effects[left][1], abs=1e-6)
        assert abs(effects[right][0]) > 1.0
    print({j: np.round(e, 2).tolist() for j, e in effects.items()})


def test_hand_grip_zero_removes_the_yaw():
    pose = crawl_torso_pose(ROBOT, {"r_shoulder_roll": 0.4, "r_elbow": 0.3}, CrawlGeometry(hand_grip=0.0))
    assert pose.yaw == 0.0
    gripped = crawl_torso_pose(ROBOT, {"r_shoulder_roll": 0.4})
    assert gripped.yaw > 0  # abducting the planted right hand pushes the torso (and the view) to the left


def test_unknown_joint_is_a_clear_error(renderer):
    with pytest.raises(KeyError, match="r_wrist"):
        renderer.render({"r_wrist": 0.1})


def test_first_render_anchors_the_fixation_at_zero():
    renderer = CrawlRenderer(ROBOT)
    first = renderer.render({"r_elbow": 0.3, "l_shoulder_roll": -0.2})
    assert first.fixation == pytest.approx((0.0, 0.0), abs=1e-9)
    second = renderer.render({"r_elbow": 0.35, "l_shoulder_roll": -0.2})
    assert np.hypot(*second.fixation) > 0.1
    renderer.reset_fixation()
    assert renderer.render({"r_elbow": 0.35, "l_shoulder_roll": -0.2}).fixation == pytest.approx((0, 0), abs=1e-9)


def _locate(template: np.ndarray, image: np.ndarray) -> np.ndarray:
    """Sub-pixel position (x, y) of the template's centre in ``image`` (NCC peak + parabola fit)."""
    score = cv2.matchTemplate(image, template, cv2.TM_CCOEFF_NORMED)
    _, _, _, (px, py) = cv2.minMaxLoc(score)

    def vertex(m: float, c: float, p: float) -> float:
        denom = m - 2 * c + p
        return 0.0 if denom == 0 else 0.5 * (m - p) / denom

    dx = vertex(score[py, px - 1], score[py, px], score[py, px + 1])
    dy = vertex(score[py - 1, px], score[py, px], score[py + 1, px])
    half = template.shape[0] // 2
    return np.array([px + dx + half, py + dy + half])


@pytest.mark.parametrize(
    "motion",
    [{"r_elbow": 0.06}, {"l_shoulder_pitch": -0.03}, {"r_shoulder_roll": 0.08}, {"l_elbow": 0.04, "r_elbow": -0.03}],
)
def test_fixation_truth_matches_the_true_image_motion(motion):
    renderer = CrawlRenderer(ROBOT)
    start = {"r_shoulder_pitch": 0.1, "l_shoulder_pitch": 0.1}
    reference = cv2.cvtColor(renderer.render(start).image, cv2.COLOR_RGB2GRAY)
    half = 20
    cx, cy = int(ROBOT.camera.cx), int(ROBOT.camera.cy)
    template = reference[cy - half : cy + half + 1, cx - half : cx + half + 1]
    moved = renderer.render({**start, **motion})
    found = _locate(template, cv2.cvtColor(moved.image, cv2.COLOR_RGB2GRAY)) - [cx, cy]
    truth = np.array(moved.fixation)
    assert np.hypot(*truth) > 2.0, f"motion {motion} too small to test: {truth}"
    assert np.hypot(*(found - truth)) < 1.0, f"template found at {found}, truth {truth}"


def test_image_changes_with_the_pose_and_is_a_photo_texture(renderer):
    a = renderer.render({}).image
    b = renderer.render({"l_elbow": 0.3}).image
    assert a.shape == (480, 640, 3) and a.dtype == np.uint8
    assert np.mean(np.abs(a.astype(int) - b.astype(int))) > 5
    # Textured everywhere (a photo, not flat colour): strong gradients in every 80 x 80 block.
    grey = cv2.cvtColor(a, cv2.COLOR_RGB2GRAY).astype(np.float32)
    for y in range(0, 480, 80):
        for x in range(0, 640, 80):
            assert grey[y : y + 80, x : x + 80].std() > 5, (x, y)


def test_extreme_poses_render_without_error(renderer):
    for sign in (-1, 1):
        angles = {j.name: sign * j.max for j in ROBOT.joints}
        frame = renderer.render(angles)
        assert frame.image.shape == (480, 640, 3)


def test_realism_changes_the_image_not_the_truth():
    angles = {"r_elbow": 0.2, "l_shoulder_roll": 0.1}
    plain = CrawlRenderer(ROBOT, seed=3)
    plain.reset_fixation({})
    noisy = CrawlRenderer(
        ROBOT,
        Realism(noise_sigma=5, blur_sigma=1.0, flicker=0.2, jpeg_quality=60, red_distractor=True, moving_patches=3),
        seed=3,
    )
    noisy.reset_fixation({})
    a, b = plain.render(angles, t=0.5), noisy.render(angles, t=0.5)
    assert a.fixation == b.fixation
    assert np.mean(np.abs(a.image.astype(int) - b.image.astype(int))) > 2
    again = CrawlRenderer(ROBOT, noisy.realism, seed=3)
    again.reset_fixation({})
    assert np.array_equal(again.render(angles, t=0.5).image, b.image)  # same seed, same calls: same image
    other = CrawlRenderer(ROBOT, noisy.realism, seed=4)
    other.reset_fixation({})
    assert not np.array_equal(other.render(angles, t=0.5).image, b.image)


def test_moving_patches_move_with_time_not_with_the_camera():
    renderer = CrawlRenderer(ROBOT, Realism(moving_patches=2), seed=1)
    a, b = renderer.render({}, t=0.0).image, renderer.render({}, t=0.5).image
    changed = np.any(a != b, axis=2)
    assert 0.005 < changed.mean() < 0.2  # only the patches moved


def test_make_renderer_names_the_valid_scenes():
    assert isinstance(make_renderer("crawl", robot=ROBOT), CrawlRenderer)
    with pytest.raises(ValueError, match="crawl, sit"):
        make_renderer("walk")


@pytest.mark.parametrize("bad", [{"noise_sigma": -1}, {"flicker": 1.5}, {"jpeg_quality": 101}, {"moving_patches": -1}])
def test_bad_realism_names_the_field(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        Realism(**bad)


def test_render_time_is_reported(capsys):
    fps = benchmark_fps("crawl", frames=30)
    start = time.perf_counter()
    CrawlRenderer(ROBOT).render({})
    first = time.perf_counter() - start
    print(f"crawl renderer: {fps:.0f} frames/s ({1000 / fps:.1f} ms/frame); first frame {first:.3f} s")
    assert fps > 0
