"""EgomotionTracker: hand-checkable motions first, then real photographs warped by known maps.

The photographs are scikit-image's bundled ones (offline). A sequence is a 640x480 view into a photo
enlarged to 960x720, moved by a known map per frame; the true fixation is where the composed map takes
the image centre. Frames carry sensor noise and two textured patches that move on their own (independent
movers, as people walking through the view): without outliers the study's pseudo-inverse fit is as good
as RANSAC (checked below), so the outliers are what the robust default is for.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from skimage import data

from bhr_perception.egomotion import ESTIMATORS, EgomotionTracker, _affine_pinv, in_plane_rotation, to_gray

W, H = 640, 480
CENTRE = np.array([W / 2.0, H / 2.0])
# Frame 0 is the centre of the enlarged photo: base pixel = frame pixel + (160, 120).
OFFSET = np.array([[1.0, 0.0, 160.0], [0.0, 1.0, 120.0], [0.0, 0.0, 1.0]])
K = np.array([[554.0, 0.0, CENTRE[0]], [0.0, 554.0, CENTRE[1]], [0.0, 0.0, 1.0]])  # config/robot.yaml
PHOTOS = ("astronaut", "coffee", "rocket")


def photo(name: str) -> np.ndarray:
    """A scikit-image photograph as 960x720 grey."""
    image = getattr(data, name)()
    if image.ndim == 3:
        image = cv2.cvtColor(image[..., :3], cv2.COLOR_RGB2GRAY)
    return cv2.resize(image, (960, 720), interpolation=cv2.INTER_AREA)


MOVER = cv2.resize(cv2.cvtColor(data.chelsea()[40:260, 100:320], cv2.COLOR_RGB2GRAY), (110, 110))


def view(base: np.ndarray, motion: np.ndarray) -> np.ndarray:
    """The frame seen after ``motion`` (3x3, frame-0 pixels -> this frame's pixels)."""
    inverse = OFFSET @ np.linalg.inv(motion)  # this frame's pixel -> base pixel
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    if np.allclose(inverse[2], [0.0, 0.0, 1.0]):
        return cv2.warpAffine(base, inverse[:2], (W, H), flags=flags, borderMode=cv2.BORDER_REFLECT)
    return cv2.warpPerspective(base, inverse, (W, H), flags=flags, borderMode=cv2.BORDER_REFLECT)


def about_centre(matrix: np.ndarray) -> np.ndarray:
    shift = np.array([[1.0, 0.0, CENTRE[0]], [0.0, 1.0, CENTRE[1]], [0.0, 0.0, 1.0]])
    return shift @ matrix @ np.linalg.inv(shift)


def affine_steps(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """Small random rotations (0.4 deg), scalings (0.4 %) and translations (1.5 px) about the centre."""
    steps = []
    for _ in range(n):
        angle = math.radians(rng.normal(0.0, 0.4))
        scale = math.exp(rng.normal(0.0, 0.004))
        c, s = scale * math.cos(angle), scale * math.sin(angle)
        tx, ty = rng.normal(0.0, 1.5, 2)
        steps.append(about_centre(np.array([[c, -s, tx], [s, c, ty], [0.0, 0.0, 1.0]])))
    return steps


def rotation_steps(rng: np.random.Generator, n: int, sigma_deg: float = 0.1) -> list[np.ndarray]:
    """Pure camera rotations: the image moves by the homography K R K^-1."""
    return [K @ cv2.Rodrigues(np.radians(rng.normal(0.0, sigma_deg, 3)))[0] @ np.linalg.inv(K) for _ in range(n)]


def sequence(
    base: np.ndarray, steps: list[np.ndarray], rng: np.random.Generator, noise: float = 0.0, movers: int = 0
) -> tuple[list[np.ndarray], np.ndarray]:
    """Frames and the true fixation trajectory ``(n + 1, 2)`` (px relative to the centre)."""
    motion = np.eye(3)
    frames, truth = [], [np.zeros(2)]
    for k in range(len(steps) + 1):
        if k:
            motion = steps[k - 1] @ motion
            p = motion @ np.array([*CENTRE, 1.0])
            truth.append(p[:2] / p[2] - CENTRE)
        frame = view(base, motion)
        for m in range(movers):
            # Independent movers: 3-4 px per frame against the background, wrapping around the view.
            x = int(60 + 260 * m + 3 * k) % (W - 110)
            y = int(300 - 170 * m + (2 if m else -1.5) * k) % (H - 110)
            frame[y : y + 110, x : x + 110] = MOVER
        if noise:
            frame = np.clip(frame + rng.normal(0.0, noise, frame.shape), 0, 255).astype(np.uint8)
        frames.append(frame)
    return frames, np.array(truth)


def track(frames: list[np.ndarray], **kwargs) -> tuple[np.ndarray, EgomotionTracker]:
    tracker = EgomotionTracker(**kwargs)
    fixations = []
    for frame in frames:
        tracker.update(frame)
        fixations.append(tracker.fixation)
    return np.array(fixations), tracker


def shifted_crops(base: np.ndarray, shift: tuple[int, int], n: int) -> list[np.ndarray]:
    """Exact integer translations: the scene moves by ``shift`` px per frame (no interpolation)."""
    dx, dy = shift
    return [base[120 - dy * k : 120 - dy * k + H, 160 - dx * k : 160 - dx * k + W].copy() for k in range(n)]


BASE = photo("astronaut")


# --- hand-checkable cases -----------------------------------------------------------------------------------


def test_identity_does_not_drift():
    frames = [view(BASE, np.eye(3))] * 10
    fixations, tracker = track(frames)
    assert np.abs(fixations).max() < 1e-3
    assert tracker.counters.applied == 9 and tracker.counters.skipped == 0


@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_pure_translation(estimator):
    fixations, tracker = track(shifted_crops(BASE, (3, -2), 11), estimator=estimator)
    # lstsq keeps every track, also those of features sliding out of the view at the border.
    assert fixations[-1] == pytest.approx((30.0, -20.0), abs=1.0 if estimator == "lstsq" else 0.05)
    assert tracker.counters.skipped == 0


def test_pseudo_inverse_fit_is_exact_on_exact_pairs():
    rng = np.random.default_rng(0)
    src = rng.uniform(0, 640, (50, 2))
    affine = np.array([[1.01, -0.02, 3.0], [0.015, 0.99, -2.0], [0.0, 0.0, 1.0]])
    dst = src @ affine[:2, :2].T + affine[:2, 2]
    assert np.allclose(_affine_pinv(src, dst), affine, atol=1e-9)


def test_rotation_about_the_centre_leaves_the_fixation():
    frames = [view(BASE, np.eye(3)), view(BASE, about_centre(_rotation(3.0)))]
    fixations, _ = track(frames)
    assert np.abs(fixations[-1]).max() < 0.05


def test_rotation_about_the_corner_moves_the_fixation_by_r_c_minus_c():
    # A map fitted in pixel coordinates must be conjugated into centred ones: here the centre moves.
    motion = _rotation(2.0)  # about pixel (0, 0)
    expected = (motion @ np.array([*CENTRE, 1.0]))[:2] - CENTRE  # about (-8.57, 11.02)
    fixations, _ = track([view(BASE, np.eye(3)), view(BASE, motion)])
    assert fixations[-1] == pytest.approx(expected, abs=0.1)


def test_textureless_frame_is_skipped_and_the_fixation_stays_put():
    crops = shifted_crops(BASE, (2, 1), 4)
    blank = np.full((H, W), 128, np.uint8)
    tracker = EgomotionTracker()
    tracker.update(crops[0])
    tracker.update(crops[1])
    before = tracker.fixation
    step = tracker.update(blank)
    assert step.skipped and step.reason.startswith("too few tracks")
    assert tracker.fixation == before
    assert tracker.counters.skipped == 1 and tracker.counters.skip_reasons == {"too few tracks": 1}
    # The last good frame stayed the reference: the motion across the blank frame is not lost.
    tracker.update(crops[3])
    assert tracker.fixation == pytest.approx((6.0, 3.0), abs=0.05)


def test_a_frame_of_another_scene_never_flings_the_fixation():
    crops = shifted_crops(BASE, (2, 1), 3)
    other = shifted_crops(photo("coffee"), (0, 0), 1)[0]
    tracker = EgomotionTracker()
    for frame in crops:
        tracker.update(frame)
    before = tracker.fixation
    step = tracker.update(other)
    assert step.skipped
    assert tracker.fixation == before


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="ransac, lmeds, lstsq, homography"):
        EgomotionTracker("kalman")
    with pytest.raises(ValueError, match="min_inliers"):
        EgomotionTracker(min_inliers=1)
    tracker = EgomotionTracker()
    tracker.update(np.zeros((H, W), np.uint8))
    with pytest.raises(ValueError, match="differs from the first frame"):
        tracker.update(np.zeros((240, 320), np.uint8))
    with pytest.raises(ValueError, match="uint8"):
        to_gray(np.zeros((H, W), np.float32))


def test_recentre_and_reset():
    _, tracker = track(shifted_crops(BASE, (3, 0), 3))
    assert tracker.fixation[0] == pytest.approx(6.0, abs=0.05)
    tracker.recentre()
    assert tracker.fixation == (0.0, 0.0)
    tracker.reset()
    assert tracker.counters.frames == 0 and tracker.fixation == (0.0, 0.0)


# --- the in-plane rotation of the view -------------------------------------------------------------------------


def test_in_plane_rotation_of_a_map_is_its_angle_x_towards_y():
    assert in_plane_rotation(_rotation(3.0)) == pytest.approx(math.radians(3.0), abs=1e-12)
    assert in_plane_rotation(1.2 * _rotation(-40.0)[:2]) == pytest.approx(math.radians(-40.0), abs=1e-12)
    assert in_plane_rotation(np.eye(3)) == 0.0


@pytest.mark.parametrize("degrees", [3.0, -2.0])
def test_a_rotated_image_gives_its_angle(degrees):
    tracker = EgomotionTracker()
    tracker.update(view(BASE, np.eye(3)))
    tracker.update(view(BASE, about_centre(_rotation(degrees))))
    assert tracker.rotation == pytest.approx(math.radians(degrees), abs=2e-4)


def test_rotation_accumulates_over_the_frames_through_movers_and_noise():
    rng = np.random.default_rng(5)
    # A steady turn of 0.3 deg per frame under the random small motions: 18 deg in all.
    steps = [about_centre(_rotation(0.3)) @ step for step in affine_steps(rng, 60)]
    frames, _ = sequence(BASE, steps, rng, noise=2.0, movers=2)
    truth = sum(in_plane_rotation(step) for step in steps)  # about-centre similarities: the angles add
    tracker = EgomotionTracker()
    for frame in frames:
        tracker.update(frame)
    print(f"accumulated rotation {tracker.rotation:.5f} rad, truth {truth:.5f} rad")
    assert tracker.rotation == pytest.approx(truth, abs=4e-3)  # seeds 0-5: within 1.4e-3 rad


def test_rotation_stays_over_a_skip_and_resets_with_the_fixation():
    tracker = EgomotionTracker()
    tracker.update(view(BASE, np.eye(3)))
    tracker.update(view(BASE, about_centre(_rotation(2.0))))
    before = tracker.rotation
    assert tracker.update(np.full((H, W), 128, np.uint8)).skipped
    assert tracker.rotation == before
    tracker.recentre()
    assert tracker.rotation == 0.0
    tracker.update(view(BASE, about_centre(_rotation(3.0))))  # still the 2-degree frame's reference
    assert tracker.rotation == pytest.approx(math.radians(1.0), abs=2e-4)
    tracker.reset()
    assert tracker.rotation == 0.0


def test_same_frames_same_result():
    rng = np.random.default_rng(3)
    frames, _ = sequence(BASE, affine_steps(rng, 20), rng, noise=2.0, movers=2)
    first, _ = track(frames)
    second, _ = track(frames)
    assert np.array_equal(first, second)


def test_rgb_and_grey_frames_agree():
    rgb = [cv2.cvtColor(f, cv2.COLOR_GRAY2RGB) for f in shifted_crops(BASE, (1, 2), 4)]
    from_rgb, _ = track(rgb)
    from_grey, _ = track([f[..., 0].copy() for f in rgb])
    assert np.array_equal(from_rgb, from_grey)


def _rotation(degrees: float) -> np.ndarray:
    a = math.radians(degrees)
    return np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])


# --- real photographs, known warps, 100 frames ----------------------------------------------------------------


def drift_after_100(estimator: str, steps_of, noise: float, movers: int, photos=PHOTOS) -> list[float]:
    drifts = []
    for seed, name in enumerate(photos):
        rng = np.random.default_rng(seed)
        frames, truth = sequence(photo(name), steps_of(rng, 100), rng, noise=noise, movers=movers)
        fixations, _ = track(frames, estimator=estimator)
        drifts.append(float(np.linalg.norm(fixations[-1] - truth[-1])))
    return drifts


@pytest.fixture(scope="module")
def affine_drifts() -> dict[str, list[float]]:
    return {est: drift_after_100(est, affine_steps, noise=2.0, movers=2) for est in ("ransac", "lstsq")}


def test_default_estimator_stays_under_a_pixel_on_affine_warps(affine_drifts):
    drifts = affine_drifts["ransac"]
    print(f"ransac drift after 100 frames (px): {np.round(drifts, 3)}")
    assert np.median(drifts) < 1.0


def test_the_studys_pseudo_inverse_drifts_far_more(affine_drifts):
    ransac, lstsq = np.median(affine_drifts["ransac"]), np.median(affine_drifts["lstsq"])
    print(
        f"lstsq drift after 100 frames (px): {np.round(affine_drifts['lstsq'], 1)}; median {lstsq:.1f} vs {ransac:.3f}"
    )
    assert lstsq > 5.0 and lstsq > 10 * ransac


def test_without_outliers_the_pseudo_inverse_is_as_good():
    # The study's drift comes from the outliers, not from its fit.
    drifts = drift_after_100("lstsq", affine_steps, noise=0.0, movers=0, photos=("astronaut",))
    assert drifts[0] < 0.5


def test_pure_rotation_default_under_a_pixel_and_homography_better():
    """Head rotation K R K^-1, 0.1 deg per axis per frame (about 1 px of image motion per frame).

    An affine map cannot follow the perspective part of a rotation: least squares over the whole view
    biases the centre's motion by about omega E[x^2] / f per frame, which random-walks over the frames
    (measured here: about 0.5-0.8 px after 100 frames at 0.1 deg, 1.1-2.6 px at 0.2 deg). The
    homography option models it exactly.
    """
    affine = drift_after_100("ransac", rotation_steps, noise=2.0, movers=0)
    homography = drift_after_100("homography", rotation_steps, noise=2.0, movers=0)
    print(f"rotation drift (px): ransac {np.round(affine, 3)}, homography {np.round(homography, 3)}")
    assert np.median(affine) < 1.0
    assert np.median(homography) < np.median(affine) / 3


def test_reconfigure_changes_the_fits_and_keeps_the_fixation_features_and_counters():
    frames = shifted_crops(BASE, (3, -2), 11)
    tracker = EgomotionTracker()
    for frame in frames[:6]:
        tracker.update(frame)
    tracker.reconfigure("lmeds", min_inliers=10, max_corners=150, min_features=50)
    assert (tracker.estimator, tracker.min_inliers, tracker.max_corners) == ("lmeds", 10, 150)
    for frame in frames[6:]:
        tracker.update(frame)
    assert tracker.fixation == pytest.approx((30.0, -20.0), abs=0.05)
    assert tracker.counters.applied == 10 and tracker.counters.redetections <= 1
    with pytest.raises(ValueError, match="estimator"):
        tracker.reconfigure("magic")
    with pytest.raises(ValueError, match="min_inliers"):
        tracker.reconfigure("ransac", min_inliers=500)
    assert (tracker.estimator, tracker.min_inliers) == ("lmeds", 10)
