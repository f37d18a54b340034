"""MarkerTracker on hand-drawn frames: discs, boxes and stripes whose answers can be checked by hand."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from bhr_perception.markers import DEFAULT_COLORS, ColorSpec, MarkerTracker, equivalent_diameter

H, W = 240, 320
RED, GREEN, ORANGE, PINK_RED = (230, 20, 20), (20, 200, 20), (230, 120, 20), (230, 20, 60)


def canvas() -> np.ndarray:
    image = np.empty((H, W, 3), np.uint8)
    image[:] = (110, 110, 110)
    return image


def disc(image: np.ndarray, x: float, y: float, r: float, colour=RED) -> np.ndarray:
    # 4 bits of sub-pixel precision: centres need not be on the pixel grid.
    cv2.circle(image, (round(x * 16), round(y * 16)), round(r * 16), colour, -1, cv2.LINE_8, 4)
    return image


def test_a_disc_is_found_at_its_centre_with_its_diameter():
    found = MarkerTracker().update(disc(canvas(), 150.3, 100.6, 15.0))
    red = found["red"]
    assert (red.x, red.y) == pytest.approx((150.3, 100.6), abs=0.1)
    assert red.size == pytest.approx(equivalent_diameter(red.area))
    assert red.size == pytest.approx(30.0, rel=0.05)  # a rasterised disc of radius 15 has ~ pi 15.5^2 pixels
    assert red.roundness == pytest.approx(1.0, abs=0.1)
    assert found["green"] is None


def test_equivalent_diameter():
    assert equivalent_diameter(math.pi * 100.0) == pytest.approx(20.0)
    assert equivalent_diameter(0.0) == 0.0


def test_red_wraps_around_hue_zero_and_orange_is_not_red():
    assert MarkerTracker().update(disc(canvas(), 100, 100, 12, PINK_RED))["red"] is not None  # hue about 175
    assert MarkerTracker().update(disc(canvas(), 100, 100, 12, RED))["red"] is not None  # hue 0
    assert MarkerTracker().update(disc(canvas(), 100, 100, 12, ORANGE))["red"] is None  # hue about 15


def test_gates_reject_specks_giants_and_stripes():
    image = disc(canvas(), 40, 40, 3)  # about 30 px: below min_area_px
    cv2.line(image, (100, 20), (300, 60), RED, 6)  # a thin stripe: roundness about 0.03
    image[150:240, 0:200] = RED  # 18000 px: above max_area_px
    assert MarkerTracker().update(image)["red"] is None


def test_first_frame_takes_the_largest_then_the_nearest_wins():
    tracker = MarkerTracker()
    first = tracker.update(disc(disc(canvas(), 80, 120, 14), 240, 120, 10))["red"]
    assert first.x == pytest.approx(80, abs=0.2)
    # The other disc grows larger than the tracked one; the tracked one moves 10 px: still followed.
    second = tracker.update(disc(disc(canvas(), 90, 120, 13), 240, 120, 16))["red"]
    assert second.x == pytest.approx(90, abs=0.2)


def test_a_jump_is_rejected_and_the_search_restarts():
    tracker = MarkerTracker(max_jump_px=50)
    tracker.update(disc(canvas(), 60, 120, 12))
    assert tracker.update(disc(canvas(), 260, 120, 12))["red"] is None  # 200 px in one frame: not the marker
    again = tracker.update(disc(canvas(), 260, 120, 12))["red"]  # lost: a fresh search takes it
    assert again.x == pytest.approx(260, abs=0.2)
    assert tracker.lost_counts["red"] == 1


def test_a_lost_marker_is_reported_not_guessed():
    tracker = MarkerTracker()
    tracker.update(disc(canvas(), 100, 100, 12))
    assert tracker.update(canvas())["red"] is None


def test_a_half_hidden_marker_keeps_its_track_and_reads_smaller():
    tracker = MarkerTracker()
    full = tracker.update(disc(canvas(), 160, 120, 16))["red"]
    image = disc(canvas(), 160, 120, 16)
    image[:, 160:] = (110, 110, 110)  # the right half hidden
    half = tracker.update(image)["red"]
    assert half is not None
    assert half.size / full.size == pytest.approx(math.sqrt(0.5), abs=0.05)
    assert half.x < 160 - 5  # the centroid of the visible half


def test_a_box_does_not_start_a_track_but_a_disc_does():
    box = canvas()
    box[100:130, 60:160] = RED  # 100 x 30: roundness about 0.3
    tracker = MarkerTracker()
    assert tracker.update(box)["red"] is None
    assert tracker.update(disc(box.copy(), 250, 60, 14))["red"].x == pytest.approx(250, abs=0.2)


def test_a_static_distractor_is_learnt_and_never_taken():
    square = canvas()
    square[150:176, 40:66] = RED  # 26 px: roundness 2 / pi, round enough to start a track
    tracker = MarkerTracker()
    for k in range(15):  # the marker (larger, so it wins the first frame) moves; the square stays
        found = tracker.update(disc(square.copy(), 200 + 3 * k, 60, 18))["red"]
        assert found.x == pytest.approx(200 + 3 * k, abs=0.2)
    assert tracker.distractors("red") == [pytest.approx((52.5, 162.5), abs=0.1)]
    assert tracker.update(square)["red"] is None  # the hand left the view: the square is not taken
    assert MarkerTracker().update(square)["red"] is not None  # (a fresh tracker would take it)


def test_color_spec_round_trip_and_validation():
    flat = DEFAULT_COLORS["red"].flat()
    assert flat == [0, 120, 70, 10, 255, 255, 170, 120, 70, 180, 255, 255]
    assert ColorSpec.from_flat(flat) == DEFAULT_COLORS["red"]
    with pytest.raises(ValueError, match="6 integers per HSV range"):
        ColorSpec.from_flat([1, 2, 3])
    with pytest.raises(ValueError, match="wraps at 180"):
        ColorSpec.from_flat([170, 0, 0, 10, 255, 255])
    with pytest.raises(ValueError, match="min_area_px"):
        MarkerTracker(min_area_px=0)
    with pytest.raises(ValueError, match="RGB"):
        MarkerTracker().update(np.zeros((H, W), np.uint8))


def test_reconfigure_changes_the_boxes_and_gates_it_searches_with():
    tracker = MarkerTracker()
    assert tracker.update(disc(canvas(), 150.0, 100.0, 15.0))["red"] is not None
    blue_only = ColorSpec.from_flat([100, 120, 70, 110, 255, 255])
    tracker.reconfigure({"red": blue_only, "green": DEFAULT_COLORS["green"]})
    assert tracker.update(disc(canvas(), 152.0, 100.0, 15.0))["red"] is None
    tracker.reconfigure(DEFAULT_COLORS, min_area_px=2000)
    assert tracker.update(disc(canvas(), 154.0, 100.0, 15.0))["red"] is None  # about 750 px: below the gate
    tracker.reconfigure(DEFAULT_COLORS, min_area_px=60)
    assert tracker.update(disc(canvas(), 156.0, 100.0, 15.0))["red"].x == pytest.approx(156.0, abs=0.2)
    with pytest.raises(ValueError, match="min_area_px"):
        tracker.reconfigure(DEFAULT_COLORS, min_area_px=7000)
    with pytest.raises(ValueError, match="fixed at start-up"):
        tracker.reconfigure({"red": DEFAULT_COLORS["red"]})
    assert tracker.min_area_px == 60
