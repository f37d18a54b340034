"""MarkerTracker on the simulated sit camera (stages 2, 3), with a red box on the table as a distractor.

Ground truth comes from the renderer: centroid of the visible marker pixels and the apparent diameter
``2 f R / Z``. Position and size are compared where the marker is fully visible (a partly hidden marker's
visible centroid is the truth, but its size is not: see bhr_perception.markers); elsewhere every
detection must still be the marker, never the box.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from bhr_perception.markers import MarkerTracker
from bhr_perception.render import Realism, SitRenderer

REALISM = Realism(noise_sigma=3.0, blur_sigma=0.8, red_distractor=True)


def babbling(names: list[str], steps: int, phase: float = 0.0) -> list[dict[str, float]]:
    """Smooth arm motions in front of the camera (shoulder pitch about 0.9 rad, everything swinging)."""
    return [
        {n: 0.9 * (j < 2) + 0.5 * math.sin(0.05 * k * (1 + 0.3 * j) + phase) for j, n in enumerate(names)}
        for k in range(steps)
    ]


def run(renderer: SitRenderer, poses: list[dict[str, float]], tracker: MarkerTracker):
    for k, pose in enumerate(poses):
        frame = renderer.render(pose, t=k / 30.0)
        yield frame, tracker.update(frame.image)


@pytest.fixture(scope="module")
def babbling_run():
    renderer = SitRenderer(realism=REALISM, seed=1)
    tracker = MarkerTracker()
    return list(run(renderer, babbling(renderer.robot.joint_names, 200), tracker)), tracker


def test_position_and_size_match_the_truth(babbling_run):
    frames, _ = babbling_run
    errors, size_errors = [], []
    for frame, found in frames:
        for colour, truth in frame.markers.items():
            if truth is not None and truth.visible > 0.99 and found[colour] is not None:
                errors.append(math.hypot(found[colour].x - truth.x, found[colour].y - truth.y))
                size_errors.append((found[colour].size - truth.size) / truth.size)
    detected = len(errors) / sum(1 for f, _ in frames for t in f.markers.values() if t is not None and t.visible > 0.99)
    print(
        f"{len(errors)} fully visible markers ({detected:.0%} detected): centroid error median "
        f"{np.median(errors):.3f} px, max {np.max(errors):.3f}; size error median {np.median(size_errors):+.1%}, "
        f"range {np.min(size_errors):+.1%}..{np.max(size_errors):+.1%}"
    )
    assert np.median(errors) < 1.0
    assert np.median(np.abs(size_errors)) < 0.10
    assert detected > 0.9


def test_every_detection_is_the_marker(babbling_run):
    frames, tracker = babbling_run
    for k, (frame, found) in enumerate(frames):
        for colour, detection in found.items():
            truth = frame.markers[colour]
            if detection is None:
                continue
            assert truth is not None, f"frame {k}: {colour} reported where no marker is in view: {detection}"
            # The centroid of the visible pixels, even when the marker is partly hidden.
            assert math.hypot(detection.x - truth.x, detection.y - truth.y) < 3.0, f"frame {k} {colour}"
    assert tracker.distractors("red"), "the red box was never recognised as scenery"


@pytest.mark.parametrize("memory", [300, 0])
def test_hand_out_of_view_is_none_and_the_box_is_never_taken(memory):
    """Holds with and without the distractor memory: the box is not round enough to start a track."""
    renderer = SitRenderer(realism=REALISM, seed=2)
    tracker = MarkerTracker(distractor_memory_frames=memory)
    names = renderer.robot.joint_names
    start = babbling(names, 60)
    last = start[-1]
    # Then the right arm swings out to the side (roll to 1.5 rad), out of view, stays there, and comes back.
    roll = last["r_shoulder_roll"]
    out = [dict(last, r_shoulder_roll=roll + (1.5 - roll) * min(k / 20, 1.0)) for k in range(40)]
    back = [dict(last, r_shoulder_roll=roll + (1.5 - roll) * (1 - k / 20)) for k in range(21)]
    seen_out = seen_back = 0
    for k, (frame, found) in enumerate(run(renderer, start + out + back, tracker)):
        truth, detection = frame.markers["red"], found["red"]
        if truth is None:
            seen_out += 1
            assert detection is None, f"frame {k}: the red hand is out of view but {detection} was reported"
        elif detection is not None:
            assert math.hypot(detection.x - truth.x, detection.y - truth.y) < 3.0, f"frame {k}"
            seen_back += k >= len(start) + len(out)
    assert seen_out >= 10, "the hand never left the view: the test poses are wrong"
    assert bool(tracker.distractors("red")) == bool(memory), "the red box was never in view beside the marker"
    assert seen_back >= 5, "the marker was not picked up again when the hand came back"
