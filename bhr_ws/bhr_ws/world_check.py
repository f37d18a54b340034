"""Stage 2's check through the world: PONNET's inverse drives the running robot, the camera says where the hands went.

Held-out marker features (the rows ``learn_stage2`` kept for validation, never trained on) go through PONNET's
inverse to joint angles (clamped to the learned limits), the robot is sent there, and the marker tracker's
centroids of the second frame after the joints settle are compared with the targets. The re-projection error
(px per hand, target vs observed centroid) is the figure the study's PONNET is for: can the robot put its hand
where it wants to see it. Used by ``bhr demo`` (``stage2_check.json``) and by tests/test_stage2_pipeline.py.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bhr_ws.graph import GraphError

#: What ``bhr demo`` and the stage 2 integration test accept (see tests/test_stage2_pipeline.py for how it was
#: measured): median and 95th percentile of the re-projection error in px.
REPROJECTION_BOUND_PX = {"median": 15.0, "p95": 80.0}


def stamp_s(msg: Any) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def observe_pose(
    probe_states, probe_markers, publisher, names: Sequence[str], command: np.ndarray, timeout: float = 20.0
) -> np.ndarray:
    """Send one pose, wait until the joints are there, return the markers of the second frame after that.

    Returns ``[x_red, y_red, s_red, x_green, y_green, s_green]`` with NaN for a marker the tracker lost.
    """
    from sensor_msgs.msg import JointState
    from visualization_msgs.msg import ImageMarker

    latest: dict[str, float] = {}
    settled_at: list[float] = []

    def reached(msg: JointState) -> bool:
        latest.update(zip(msg.name, msg.position, strict=True))
        ok = all(abs(latest.get(n, math.inf) - q) < 0.02 for n, q in zip(names, command, strict=True))
        if ok and not settled_at:
            settled_at.append(stamp_s(msg))
        return ok

    probe_states.clear()
    # A gentle move (1.5 rad/s), not a jump at the servo's full speed.
    publisher.publish(JointState(name=list(names), position=command.tolist(), velocity=[1.5] * len(names)))
    probe_states.wait(1, timeout=timeout, predicate=reached)
    t0 = settled_at[0]

    def frames() -> list[dict[str, Any]]:
        by_stamp: dict[float, dict[str, Any]] = {}
        for m in list(probe_markers.messages):
            if stamp_s(m) > t0:
                by_stamp.setdefault(stamp_s(m), {})[m.ns] = m
        return [f for _, f in sorted(by_stamp.items()) if {"red", "green"} <= set(f)]

    deadline = time.monotonic() + timeout
    while len(frames()) < 2:
        if time.monotonic() > deadline:
            raise GraphError(f"no two complete marker frames after the pose settled at {t0:.2f} s")
        time.sleep(0.02)
    frame = frames()[1]
    out: list[float] = []
    for colour in ("red", "green"):
        m = frame[colour]
        out += [m.position.x, m.position.y, m.scale] if m.action == ImageMarker.ADD else [math.nan] * 3
    return np.array(out)


def check_inverse(probe, run_dir: Path, *, targets: int, seed: int = 0, say=None) -> dict[str, Any]:
    """Drive the robot of ``probe``'s graph to ``targets`` held-out features of ``run_dir``; the errors.

    Returns
    -------
    dict
        ``targets`` (count), ``reprojection_px`` (median, p95, max, n, missing: per-hand statistics from
        :func:`bhr_learning.stage2.error_stats`), ``cycle_error_px`` (through the forward model, same targets),
        ``target_spread_px`` (the targets' distance from the image centre: what a model ignoring its input
        would score) and ``bound``.
    """
    from sensor_msgs.msg import JointState
    from visualization_msgs.msg import ImageMarker

    from bhr_learning.exploration import read_limits
    from bhr_learning.ponnet import Ponnet, cycle_error
    from bhr_learning.stage2 import error_stats, read_validation, reprojection_errors

    forward = Ponnet.load(run_dir / "ponnet_forward")
    inverse = Ponnet.load(run_dir / "ponnet_inverse")
    columns, rows = read_validation(run_dir / "ponnet_validation.csv")
    features = rows[:, [columns.index(f) for f in forward.output_names]]
    pick = np.random.default_rng(seed).permutation(len(features))[:targets]
    chosen = features[pick]
    limits = read_limits(run_dir / "limits.yaml")
    lower, upper = limits.explore_bounds()
    joints = np.clip(inverse.predict(chosen), lower, upper)  # never command beyond the learned limits
    names = list(inverse.output_names)
    states = probe.subscribe("joint_states", JointState, 50)
    markers = probe.subscribe("markers", ImageMarker, 50)
    publisher = probe.publisher("joint_commands", JointState)
    observed = []
    for k, q in enumerate(joints):
        observed.append(observe_pose(states, markers, publisher, names, q))
        if say is not None and (k + 1) % 5 == 0:
            say(f"checked {k + 1}/{len(joints)} targets")
    errors = reprojection_errors(chosen, np.stack(observed))
    centre = np.array([320.0, 240.0])
    return {
        "targets": len(chosen),
        "reprojection_px": error_stats(errors),
        "cycle_error_px": error_stats(cycle_error(forward, inverse, chosen)),
        "target_spread_px": error_stats(np.hypot(*(chosen[:, [0, 1, 3, 4]].reshape(-1, 2) - centre).T)),
        "bound": REPROJECTION_BOUND_PX,
    }


def within_bound(check: dict[str, Any]) -> bool:
    """The re-projection median and 95th percentile are inside :data:`REPROJECTION_BOUND_PX`."""
    stats = check["reprojection_px"]
    return bool(stats["median"] < REPROJECTION_BOUND_PX["median"] and stats["p95"] < REPROJECTION_BOUND_PX["p95"])
