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


def drift(frames: list[np.ndarray], estimator: str) -> tuple[float, float, EgomotionTracker]:
    tracker = EgomotionTracker(estimator)
    largest = 0.0
    for frame in frames:
        tracker.update(frame)
        largest = max(largest, float(np.hypot(*tracker.fixation)))
    return float(np.hypot(*tracker.fixation)), largest, tracker


def test_static_camera_fixation_stays_put(vtest_frames):
    final, largest, tracker = drift(vtest_frames, "ransac")
    lstsq_final, lstsq_largest, _ = drift(vtest_frames, "lstsq")
    print(
        f"vtest.avi, {len(vtest_frames)} frames: ransac drift {final:.3f} px (largest {largest:.3f}); "
        f"lstsq {lstsq_final:.1f} px (largest {lstsq_largest:.1f}); ransac skipped {tracker.counters.skipped}"
    )
    assert largest < 2.0
    assert tracker.counters.skipped < 0.01 * len(vtest_frames)
    assert lstsq_largest > 5 * largest
