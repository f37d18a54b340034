"""Sit scene (stages 2, 3): the marker truth agrees with the drawn pixels, with occlusion and the image border."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from bhr_driver.robot_model import RobotDescription
from bhr_perception.render import MARKER_COLOURS, Realism, SitRenderer, benchmark_fps, make_renderer

ROBOT = RobotDescription.load()
# Hands raised in front of the camera, apart: both markers fully in view.
REACH = {"r_shoulder_pitch": 1.0, "l_shoulder_pitch": 0.8, "r_elbow": 0.4, "l_elbow": 0.6}
# Moderate values of every knob, the ones the documented HSV ranges are checked against.
ALL_KNOBS = Realism(noise_sigma=6, blur_sigma=1.5, flicker=0.2, jpeg_quality=60, red_distractor=True, moving_patches=3)
HSV_RANGES = {  # documented in bhr_perception.render for the marker tracker
    "red": [((0, 120, 80), (10, 255, 255)), ((170, 120, 80), (180, 255, 255))],
    "green": [((45, 110, 60), (75, 255, 255))],
}


@pytest.fixture(scope="module")
def renderer() -> SitRenderer:
    return SitRenderer(ROBOT)


def marker_pixels(image: np.ndarray, colour: str) -> np.ndarray:
    """Boolean mask of the pixels drawn in exactly that marker's fill or rim colour (realism off)."""
    _, fill, rim = MARKER_COLOURS[colour]
    return np.all(image == fill, axis=2) | np.all(image == rim, axis=2)


def hsv_mask(image: np.ndarray, colour: str) -> np.ndarray:
    hsv = cv2.cvtColor(image, cv2.COLOR_RGB2HSV)
    mask = np.zeros(image.shape[:2], bool)
    for lo, hi in HSV_RANGES[colour]:
        mask |= cv2.inRange(hsv, np.array(lo, np.uint8), np.array(hi, np.uint8)) > 0
    return mask


def centroid(mask: np.ndarray) -> np.ndarray:
    ys, xs = np.nonzero(mask)
    return np.array([xs.mean(), ys.mean()])


def test_unoccluded_markers_match_their_pixels(renderer):
    frame = renderer.render(REACH)
    for colour in ("red", "green"):
        truth = frame.markers[colour]
        assert truth is not None and truth.visible == 1.0, (colour, truth)
        pixels = marker_pixels(frame.image, colour)
        assert np.hypot(*(centroid(pixels) - [truth.x, truth.y])) < 0.5
        # The drawn disc's area matches the reported diameter (within a pixel).
        assert 2 * np.sqrt(pixels.sum() / np.pi) == pytest.approx(truth.size, abs=1.0)


def test_size_is_two_f_r_over_z_and_grows_as_the_hand_comes_closer(renderer):
    sizes, depths = [], []
    for pitch in (-0.5, 0.0, 0.5, 1.0, 1.5):
        angles = {"r_shoulder_pitch": pitch, "r_elbow": 0.4}
        hand = ROBOT.hand_position("right", {**dict.fromkeys(ROBOT.joint_names, 0.0), **angles})
        _, depth = renderer.camera.project(hand)
        size = renderer.render(angles).markers["red"].size
        assert size == pytest.approx(2 * ROBOT.camera.fx * ROBOT.hand_marker_radius / depth)
        sizes.append(size)
        depths.append(float(depth))
    order = np.argsort(depths)
    assert np.ptp(depths) > 0.05
    assert list(np.argsort(sizes)[::-1]) == list(order)  # nearer -> larger


def test_hands_cover_most_of_the_image_across_the_joint_ranges(renderer):
    rng = np.random.default_rng(0)
    seen = []
    for _ in range(150):
        angles = {j.name: rng.uniform(j.min, j.max) for j in ROBOT.joints}
        seen += [(m.x, m.y) for m in renderer.render(angles).markers.values() if m is not None]
    xy = np.array(seen)
    assert len(xy) > 0.6 * 300
    cells, _, _ = np.histogram2d(xy[:, 0], xy[:, 1], bins=[4, 3], range=[[0, 640], [0, 480]])
    assert (cells > 0).all(), cells


def find_pose(renderer: SitRenderer, wanted, seed: int = 1, tries: int = 3000):
    rng = np.random.default_rng(seed)
    for _ in range(tries):
        angles = {j.name: float(rng.uniform(j.min, j.max)) for j in ROBOT.joints}
        frame = renderer.render(angles)
        for colour, truth in frame.markers.items():
            if truth is not None and wanted(truth):
                return angles, frame, colour
    raise AssertionError("no pose found")


def test_occluded_marker_reports_the_visible_part(renderer):
    def occluded_inside(m) -> bool:
        r = m.size / 2 + 2
        return 0.2 < m.visible < 0.9 and r < m.x < 640 - r and r < m.y < 480 - r

    _, frame, colour = find_pose(renderer, occluded_inside)
    truth = frame.markers[colour]
    pixels = marker_pixels(frame.image, colour)
    # Centroid and fraction of what is actually visible (the full disc has pi r^2 pixels).
    assert np.hypot(*(centroid(pixels) - [truth.x, truth.y])) < 0.5
    assert pixels.sum() / (np.pi * (truth.size / 2) ** 2) == pytest.approx(truth.visible, abs=0.03)


def test_marker_cut_by_the_image_border(renderer):
    def cut(m) -> bool:
        return 0.2 < m.visible < 0.9 and (m.x < m.size / 2 or m.x > 640 - m.size / 2)

    _, frame, colour = find_pose(renderer, cut, seed=2)
    truth = frame.markers[colour]
    pixels = marker_pixels(frame.image, colour)
    assert np.hypot(*(centroid(pixels) - [truth.x, truth.y])) < 0.5
    assert pixels.sum() / (np.pi * (truth.size / 2) ** 2) == pytest.approx(truth.visible, abs=0.03)


def test_nearer_arm_occludes_a_farther_marker(renderer):
    """Painter's order: the right arm swung inwards across the view hides part of the green disc."""
    left = {"l_shoulder_pitch": 0.8, "l_elbow": 0.6}
    free = renderer.render(left).markers["green"]
    assert free is not None and free.visible == 1.0
    frame = renderer.render({**left, "r_shoulder_pitch": 0.3, "r_shoulder_roll": -1.5})
    hidden = frame.markers["green"]
    assert 0.3 < hidden.visible < 0.95
    assert hidden.size == pytest.approx(free.size)  # the reported size ignores occlusion
    pixels = marker_pixels(frame.image, "green")
    assert np.hypot(*(centroid(pixels) - [hidden.x, hidden.y])) < 0.5
    assert np.hypot(hidden.x - free.x, hidden.y - free.y) > 0.5  # the centroid moved to the visible part


def test_out_of_view_is_none(renderer):
    frame = renderer.render({"r_shoulder_roll": 1.57, "l_shoulder_roll": 1.57})
    assert frame.markers == {"red": None, "green": None}
    assert frame.fixation is None


def test_realism_changes_the_image_not_the_truth():
    plain = SitRenderer(ROBOT, seed=5).render(REACH, t=1.0)
    noisy = SitRenderer(ROBOT, ALL_KNOBS, seed=5).render(REACH, t=1.0)
    assert plain.markers == noisy.markers
    assert np.mean(np.abs(plain.image.astype(int) - noisy.image.astype(int))) > 2


def test_documented_hsv_ranges_cover_the_markers_and_miss_the_background():
    renderer = SitRenderer(ROBOT, ALL_KNOBS, seed=2)
    for t in (0.0, 0.7, 1.9):
        frame = renderer.render(REACH, t=t)
        for colour in ("red", "green"):
            truth = frame.markers[colour]
            inner = np.zeros((480, 640), np.uint8)
            cv2.circle(inner, (round(truth.x), round(truth.y)), int(truth.size / 2 * 0.8), 255, -1)
            covered = hsv_mask(frame.image, colour)[inner > 0].mean()
            assert covered > 0.95, (colour, t, covered)
    background = SitRenderer(ROBOT, Realism(noise_sigma=6, flicker=0.2, jpeg_quality=60, moving_patches=3), seed=2)
    # Arms hanging out of view: only table, wall and patches remain.
    image = background.render({"r_shoulder_roll": 1.57, "l_shoulder_roll": 1.57}, t=0.3).image
    for colour in ("red", "green"):
        assert hsv_mask(image, colour).mean() < 1e-4, colour


def test_red_distractor_is_red_but_not_a_marker():
    angles = {"r_shoulder_roll": 1.57, "l_shoulder_roll": 1.57}
    frame = SitRenderer(ROBOT, Realism(red_distractor=True)).render(angles)
    assert frame.markers["red"] is None
    assert hsv_mask(frame.image, "red").sum() > 500


def test_same_seed_same_images():
    a = SitRenderer(ROBOT, ALL_KNOBS, seed=9)
    b = SitRenderer(ROBOT, ALL_KNOBS, seed=9)
    for t in (0.0, 0.1):
        assert np.array_equal(a.render(REACH, t).image, b.render(REACH, t).image)
    # Frame n's noise is drawn afresh: the same pose twice is not the same image.
    assert not np.array_equal(a.render(REACH, 0.2).image, a.render(REACH, 0.2).image)


def test_make_renderer_sit():
    assert isinstance(make_renderer("sit", robot=ROBOT, seed=1), SitRenderer)


def test_render_time_is_reported():
    start = time.perf_counter()
    fps = benchmark_fps("sit", frames=30)
    knobs = benchmark_fps("sit", frames=10, realism=ALL_KNOBS)
    print(f"sit renderer: {fps:.0f} frames/s plain, {knobs:.0f} with every knob ({time.perf_counter() - start:.2f} s)")
    assert fps > 0 and knobs > 0
