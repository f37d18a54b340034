"""Retargeting maths on hand-checkable cases: limit points, affine and size fits, clamping, smoothing."""

from __future__ import annotations

import numpy as np
import pytest

from bhr_imitation.hands import HandTrajectories
from bhr_imitation.retarget import (
    BOX_POINT_NAMES,
    HandWorkspace,
    RetargetError,
    apply_affine_2d,
    box_points,
    convex_hull,
    fit_affine_2d,
    fit_linear_1d,
    fit_retargeting,
    plan_imitation,
    smooth,
)
from bhr_learning.stage2.limit_points import LIMIT_POINT_NAMES, limit_points
from bhr_learning.stage2.limits import LimitsError

AFFINE = np.array([[2.0, 0.5, 320.0], [-0.3, -1.5, 240.0]])


def test_limit_points_order_and_y_direction():
    right = np.array([[0.0, 0.0, 1.0], [2.0, 1.0, 2.0], [1.0, 3.0, 3.0], [1.0, -2.0, 4.0]])
    left = right + np.array([10.0, 0.0, 0.0])
    points = limit_points(right, left, y_up=True)
    assert LIMIT_POINT_NAMES[:4] == ("right_leftmost", "right_rightmost", "right_top", "right_bottom")
    np.testing.assert_array_equal(points[:4], right[[0, 1, 2, 3]])
    np.testing.assert_array_equal(points[4:], left[[0, 1, 2, 3]])
    # In image pixels y grows downward: the top is the smallest y.
    np.testing.assert_array_equal(limit_points(right, left, y_up=False)[2:4], right[[3, 2]])
    with pytest.raises(LimitsError, match="different columns"):
        limit_points(right, left[:, :2])


def test_exact_affine_recovered_with_zero_residual():
    src = np.random.default_rng(0).uniform(-1, 1, size=(8, 2))
    dst = apply_affine_2d(AFFINE, src)
    affine, rms = fit_affine_2d(src, dst)
    np.testing.assert_allclose(affine, AFFINE, atol=1e-10)
    assert rms < 1e-10


def test_affine_residual_is_the_rms_distance():
    src = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    dst = src.copy()
    dst[3] += [0.4, 0.0]  # a best affine fit spreads this 0.4 over the four points: each off by 0.1
    _, rms = fit_affine_2d(src, dst)
    assert rms == pytest.approx(0.1)


@pytest.mark.parametrize(
    ("points", "words"),
    [
        (np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [3.0, 3.0]]), "one line"),
        (np.ones((8, 2)), "all equal"),
        (np.array([[0.0, 0.0], [1.0, 0.0]]), "at least 3"),
    ],
)
def test_degenerate_point_sets_raise(points, words):
    with pytest.raises(RetargetError, match=words):
        fit_affine_2d(points, points)


def test_affine_shape_and_value_errors():
    with pytest.raises(RetargetError, match="source has 3 points but target has 4"):
        fit_affine_2d(np.eye(3)[:, :2], np.zeros((4, 2)))
    with pytest.raises(RetargetError, match="non-finite"):
        fit_affine_2d(np.array([[0, 0], [1, 0], [0, np.nan]]), np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r"\(2, 3\)"):
        apply_affine_2d(np.eye(3), np.zeros((1, 2)))


def test_linear_1d():
    gain, offset, rms = fit_linear_1d([1.0, 2.0, 3.0], [12.0, 14.0, 16.0])
    assert (gain, offset, rms) == pytest.approx((2.0, 10.0, 0.0), abs=1e-10)
    with pytest.raises(RetargetError, match="all equal"):
        fit_linear_1d([1.0, 1.0, 1.0], [1.0, 2.0, 3.0])
    with pytest.raises(RetargetError, match="at least 2"):
        fit_linear_1d([1.0], [1.0])


def test_convex_hull_and_box_clamping():
    square = np.array([[0.0, 0.0, 1.0], [10.0, 0.0, 2.0], [10.0, 10.0, 3.0], [0.0, 10.0, 4.0], [5.0, 5.0, 2.5]])
    hull = convex_hull(square[:, :2])
    assert len(hull) == 4  # the centre point is not a vertex
    box = HandWorkspace.from_points(square, "box")
    samples = np.array([[5.0, 5.0, 2.0], [15.0, 5.0, 2.0], [-3.0, -4.0, 9.0]])
    clamped, mask = box.clamp(samples)
    np.testing.assert_array_equal(clamped, [[5, 5, 2], [10, 5, 2], [0, 0, 4]])
    np.testing.assert_array_equal(mask, [False, True, True])
    with pytest.raises(RetargetError, match="one line"):
        convex_hull(np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]))
    with pytest.raises(ValueError, match="box, hull"):
        HandWorkspace.from_points(square, "sphere")


def test_hull_clamping_projects_to_the_nearest_boundary_point():
    diamond = np.array([[0.0, -10.0, 1.0], [10.0, 0.0, 1.0], [0.0, 10.0, 2.0], [-10.0, 0.0, 2.0]])
    hull = HandWorkspace.from_points(diamond, "hull")
    samples = np.array([[1.0, 1.0, 1.5], [10.0, 10.0, 1.5], [20.0, 0.0, 1.5], [9.0, 0.0, 1.5]])
    clamped, mask = hull.clamp(samples)
    np.testing.assert_allclose(clamped[0], samples[0])
    np.testing.assert_allclose(clamped[1], [5.0, 5.0, 1.5])  # onto the middle of the edge
    np.testing.assert_allclose(clamped[2], [10.0, 0.0, 1.5])  # onto the vertex
    np.testing.assert_array_equal(mask, [False, True, True, False])
    # A box around the same points would have let (10, 10) through.
    assert not HandWorkspace.from_points(diamond, "box").clamp(samples[1:2])[1][0]


def test_smoothing():
    step = np.repeat([[0.0], [1.0]], 5, axis=0)
    np.testing.assert_allclose(smooth(step, "moving_average", 3)[3:7, 0], [0, 1 / 3, 2 / 3, 1])
    constant = np.full((6, 2), 4.0)
    np.testing.assert_allclose(smooth(constant, "moving_average", 5), constant)
    t = np.linspace(0, 1, 20)[:, None]
    quadratic = 3 * t**2 - t + 1
    np.testing.assert_allclose(smooth(quadratic, "savgol", 7, 2), quadratic, atol=1e-10)
    np.testing.assert_array_equal(smooth(step, "none"), step)
    assert smooth(np.ones((2, 1)), "moving_average", 9).shape == (2, 1)  # window shortened to fit
    with pytest.raises(ValueError, match="odd"):
        smooth(step, "moving_average", 4)
    with pytest.raises(ValueError, match="none, moving_average, savgol"):
        smooth(step, "kalman")


def test_smoothing_keeps_a_wave_that_a_moving_average_halves():
    """A sine at 0.16 cycles per sample (the real wave clip's 1.28 Hz at the 125 ms control period)."""
    f = 0.16
    wave = np.sin(2 * np.pi * f * np.arange(200))[:, None]
    middle = slice(20, 180)

    def gain(smoothed: np.ndarray) -> float:
        return float(np.std(smoothed[middle]) / np.std(wave[middle]))

    # A centred mean of 5 samples has the gain sin(5 pi f) / (5 sin(pi f)) at frequency f: 0.34 here.
    assert gain(smooth(wave, "moving_average", 5)) == pytest.approx(
        np.sin(5 * np.pi * f) / (5 * np.sin(np.pi * f)), abs=0.01
    )
    assert gain(smooth(wave, "moving_average", 5)) < 0.4
    # A quadratic fit over 5 samples keeps most of it.
    assert gain(smooth(wave, "savgol", 5, 2)) > 0.85


def test_box_points_are_each_hands_percentile_corners():
    grid = np.arange(101.0)  # percentiles 5 and 95 of 0..100 are 5 and 95
    right = np.column_stack([grid, 2 * grid, 30 + grid / 10])
    left = np.column_stack([grid - 200, grid, 20 + grid / 10])
    assert BOX_POINT_NAMES[:4] == ("right_top_left", "right_top_right", "right_bottom_left", "right_bottom_right")
    up = box_points(right, left, y_up=True)
    np.testing.assert_allclose(
        up[:4], [[5, 190, 30.5], [95, 190, 30.5], [5, 10, 39.5], [95, 10, 39.5]]
    )  # top = the larger y when y points up
    np.testing.assert_allclose(up[4:, :2], [[-195, 95], [-105, 95], [-195, 5], [-105, 5]])
    down = box_points(right, left, y_up=False, percentiles=(0.0, 100.0))
    np.testing.assert_allclose(down[:4, :2], [[0, 0], [100, 0], [0, 200], [100, 200]])  # image px: top = smallest y
    with pytest.raises(RetargetError, match="left hand samples"):
        box_points(right, left[:, :2], y_up=True)
    with pytest.raises(ValueError, match="percentiles"):
        box_points(right, left, y_up=True, percentiles=(95.0, 5.0))


def test_box_corners_recover_a_scale_and_shift_between_two_clouds():
    """The human's view (y up, metres) and the robot's image (y down, px): each axis scaled and shifted, y flipped."""
    rng = np.random.default_rng(5)
    right = np.column_stack([rng.uniform(0.0, 0.3, 300), rng.normal(0.1, 0.2, 300), rng.uniform(0.4, 0.9, 300)])
    left = np.column_stack([rng.uniform(-0.3, 0.0, 300), rng.normal(0.0, 0.25, 300), rng.uniform(0.4, 0.9, 300)])
    truth = np.array([[800.0, 0.0, 320.0], [0.0, -400.0, 260.0]])

    def seen(hand: np.ndarray) -> np.ndarray:
        return np.column_stack([apply_affine_2d(truth, hand[:, :2]), 50 * hand[:, 2] + 5])

    fit = fit_retargeting(box_points(right, left, y_up=True), box_points(seen(right), seen(left), y_up=False))
    np.testing.assert_allclose(fit.affine, truth, atol=1e-9)
    assert fit.residual_px < 1e-9 and (fit.size_gain, fit.size_offset) == pytest.approx((50.0, 5.0))


def square_hand(centre_x: float, scale: float, y_up: bool) -> np.ndarray:
    """A hand tracing a diamond (leftmost, rightmost, top, bottom) with sizes 1..4."""
    sign = 1.0 if y_up else -1.0
    return np.array(
        [
            [centre_x - scale, 0.0, 1.0],
            [centre_x + scale, 0.0, 2.0],
            [centre_x, sign * scale, 3.0],
            [centre_x, -sign * scale, 4.0],
        ]
    )


def test_fit_retargeting_maps_limits_onto_limits_and_clamps():
    human = limit_points(square_hand(0.2, 0.1, True), square_hand(-0.2, 0.1, True), y_up=True)
    # The robot sees the same diamonds in pixels: x * 1000 + 320, y flipped, sizes * 5 + 2.
    robot = human.copy()
    robot[:, 0] = human[:, 0] * 1000 + 320
    robot[:, 1] = -human[:, 1] * 1000 + 240
    robot[:, 2] = human[:, 2] * 5 + 2
    fit = fit_retargeting(human, robot, workspace="hull")
    assert fit.residual_px < 1e-9 and fit.size_residual < 1e-9
    assert (fit.size_gain, fit.size_offset) == pytest.approx((5.0, 2.0))
    np.testing.assert_allclose(fit.map_hand(human[:4]), robot[:4], atol=1e-9)
    # A right-hand trajectory from the centre to twice the reach: the last samples are clamped.
    path = np.column_stack([np.linspace(0.2, 0.4, 5), np.zeros(5), np.full(5, 2.5)])
    features = np.hstack([path, human[4:5].repeat(5, axis=0)])
    result = fit.apply(features, smoothing="none")
    assert result.clamped_counts == {"right": 2, "left": 0}
    np.testing.assert_allclose(result.targets[-1, :2], [620.0, 240.0], atol=1e-9)  # the rightmost vertex
    with pytest.raises(RetargetError, match="expected 8 points on each side"):
        fit_retargeting(human[:6], robot[:6])
    with pytest.raises(RetargetError, match=r"\(T, 6\)"):
        fit.apply(np.zeros((3, 7)))


class TwoJointModel:
    """A stand-in inverse model: joint angles are the right hand's x and y scaled."""

    joint_names = ("r_shoulder_pitch", "r_elbow")

    def joint_angles(self, targets: np.ndarray) -> np.ndarray:
        return targets[:, :2] * 0.001


def test_plan_imitation_with_a_pluggable_inverse_model():
    human = limit_points(square_hand(0.2, 0.1, True), square_hand(-0.2, 0.1, True))
    fit = fit_retargeting(human, human * [1000, 1000, 1])
    times = np.arange(4) * 0.125
    right = np.column_stack([np.full(4, 0.2), np.linspace(-0.1, 0.1, 4), np.full(4, 2.0)])
    hands = HandTrajectories(times, right, right - [0.4, 0, 0], 0.125, {}, "test")
    plan = plan_imitation(hands, fit, TwoJointModel(), smoothing="none")
    assert plan.joint_names == TwoJointModel.joint_names
    np.testing.assert_allclose(plan.joint_angles, right[:, :2])
    assert plan.command(3) == pytest.approx({"r_shoulder_pitch": 0.2, "r_elbow": 0.1})
    assert plan.clamped == {"right": 0, "left": 0}

    class Broken(TwoJointModel):
        def joint_angles(self, targets):
            return targets[:, :1]

    with pytest.raises(ValueError, match=r"returned shape \(4, 1\); expected \(4, 2\)"):
        plan_imitation(hands, fit, Broken())
