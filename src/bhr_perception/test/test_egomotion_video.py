"""Egomotion on real footage: vtest.avi, a static camera with people walking (true egomotion = identity).

Every fixation drift is estimator error; the walkers are independent movers (outliers). Runs in CI,
where ``../shared/data`` is present; skips with a message elsewhere.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from bhr_perception.egomotion import EgomotionTracker


@pytest.fixture(scope="module")
def vtest_frames(shared_data) -> list[np.ndarray]:
    path = shared_data / "video" / "vtest.avi"
    if not path.is_file():
        pytest.skip(f"{path} not found")
    capture = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY))
    capture.release()
    assert len(frames) > 700, f"decoded only {len(frames)} frames of {path} (795 expected)"
    return frames


def drift(frames: list[np.ndarray], estimator: str) -> tuple[float, float, EgomotionTracker, float]:
    """Final and largest fixation drift (px), the tracker, and the largest |rotation| (rad) over the frames."""
    tracker = EgomotionTracker(estimator)
    largest = largest_rotation = 0.0
    for frame in frames:
        tracker.update(frame)
        largest = max(largest, float(np.hypot(*tracker.fixation)))
        largest_rotation = max(largest_rotation, abs(tracker.rotation))
    return float(np.hypot(*tracker.fixation)), largest, tracker, largest_rotation


@pytest.fixture(scope="module")
def ransac_run(vtest_frames) -> tuple[float, float, EgomotionTracker, float]:
    return drift(vtest_frames, "ransac")


def test_static_camera_fixation_stays_put(vtest_frames, ransac_run):
    final, largest, tracker, _ = ransac_run
    lstsq_final, lstsq_largest, _, _ = drift(vtest_frames, "lstsq")
    print(
        f"vtest.avi, {len(vtest_frames)} frames: ransac drift {final:.3f} px (largest {largest:.3f}); "
        f"lstsq {lstsq_final:.1f} px (largest {lstsq_largest:.1f}); ransac skipped {tracker.counters.skipped}"
    )
    assert largest < 2.0
    assert tracker.counters.skipped < 0.01 * len(vtest_frames)
    assert lstsq_largest > 5 * largest


def test_static_camera_rotation_stays_near_zero(vtest_frames, ransac_run):
    _, _, tracker, largest_rotation = ransac_run
    print(
        f"vtest.avi, {len(vtest_frames)} frames: ransac rotation {tracker.rotation:.2e} rad at the end, "
        f"largest {largest_rotation:.2e} rad"
    )
    # 1 mrad turns the 768-px frame's edge by under 0.4 px about its centre.
    assert largest_rotation < 1e-3
