"""Egomotion on the simulated crawl camera: a babbling-like trial against the renderer's exact fixation.

Tolerance, and why: the crawl view is a textured wall and floor seen by a head camera that pivots with
the torso about the hip, so it rotates *and* translates. Neither plane then moves by one affine map (a
plane under perspective moves by a homography), and the two planes disagree with each other
(parallax). The default affine estimator follows the truth to within 3 px over trajectories spanning
50-120 px (measured 1.4-2.5 px at worst); the homography option, which models one plane's perspective
and fits the dominant one, to within 1 px (measured 0.2-0.8 px).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from bhr_perception.egomotion import EgomotionTracker
from bhr_perception.render import CrawlRenderer, Realism


def babbling_trial(names: list[str], seed: int, amplitude: float = 0.3, steps: int = 100) -> list[dict[str, float]]:
    """Stage 1 babbling: one smooth sinusoid of every joint over the trial, a random sign per joint."""
    signs = np.random.default_rng(seed).choice([-1.0, 1.0], len(names))
    return [
        {n: float(signs[j]) * amplitude * math.sin(2 * math.pi * k / steps) for j, n in enumerate(names)}
        for k in range(steps + 1)
    ]


@pytest.fixture(scope="module", params=[0, 1])
def crawl_trial(request):
    renderer = CrawlRenderer(realism=Realism(noise_sigma=3.0), seed=request.param)
    frames = [
        renderer.render(q, t=0.125 * k) for k, q in enumerate(babbling_trial(renderer.robot.joint_names, request.param))
    ]
    return [f.image for f in frames], np.array([f.fixation for f in frames])


@pytest.mark.parametrize(("estimator", "tolerance_px"), [("ransac", 3.0), ("homography", 1.0)])
def test_fixation_follows_the_renderers_truth(crawl_trial, estimator, tolerance_px):
    images, truth = crawl_trial
    tracker = EgomotionTracker(estimator)
    recovered = []
    for image in images:
        tracker.update(image)
        recovered.append(tracker.fixation)
    error = np.linalg.norm(np.array(recovered) - truth, axis=1)
    span = np.ptp(truth, axis=0).max()
    print(f"{estimator}: worst error {error.max():.2f} px, final {error[-1]:.2f} px over a {span:.0f} px trajectory")
    assert span > 20, "the trial hardly moved the view: the test poses are wrong"
    assert tracker.counters.skipped == 0
    assert error.max() < tolerance_px
