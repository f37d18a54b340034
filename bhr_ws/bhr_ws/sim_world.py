"""The offline harness's simulated world: stage data built from the simulated robot's ground truth.

Learning and imitation code never builds a world (docs/design.md, "Simulation and time"); tests, benchmarks
and the offline checks build one here, each stage in its own section.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from bhr_perception.render import SitRenderer


# -- stage 2: simulated exploration --
def simulated_exploration(
    count: int,
    seed: int = 0,
    robot: Any = None,
    min_visible: float = 0.0,
    max_draws: int | None = None,
) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Stage-2-like data from the simulated head camera's ground truth (tests and benchmarks).

    Random joint poses, uniform within the robot description's joint limits, are rendered by
    :class:`bhr_perception.render.SitRenderer`; each pose whose two markers are both in view (and at least
    ``min_visible`` of each disc visible) gives one row. The real pipeline trains on
    :func:`bhr_learning.datasets.exploration_dataset` instead.

    Parameters
    ----------
    count : int
        Rows wanted.
    seed : int
        Seeds the poses.
    robot : bhr_driver.robot_model.RobotDescription, optional
        Default: ``config/robot.yaml``.
    min_visible : float
        Minimum visible fraction of each marker, 0..1 (0 = any pixel visible).
    max_draws : int, optional
        Give up after this many poses (default ``10 * count + 100``).

    Returns
    -------
    (joints (count, 6) rad, markers (count, 6) px in :data:`bhr_learning.stage2.ponnet.FEATURES` order, joint names)

    Raises
    ------
    RuntimeError
        When ``max_draws`` poses do not give ``count`` rows.
    """
    renderer = SitRenderer(robot=robot, seed=seed)
    robot = renderer.robot
    names = robot.joint_names
    low = np.array([j.min for j in robot.joints])
    high = np.array([j.max for j in robot.joints])
    rng = np.random.default_rng(seed)
    limit = max_draws if max_draws is not None else 10 * count + 100
    joints, markers = [], []
    draws = 0
    while len(joints) < count:
        if draws >= limit:
            raise RuntimeError(f"only {len(joints)} of {count} poses had both markers in view after {draws} draws")
        q = rng.uniform(low, high)
        draws += 1
        truth = renderer.render(dict(zip(names, q.tolist(), strict=True))).markers
        red, green = truth.get("red"), truth.get("green")
        if red is None or green is None or min(red.visible, green.visible) < max(min_visible, 1e-12):
            continue
        joints.append(q)
        markers.append([red.x, red.y, red.size, green.x, green.y, green.size])
    return np.array(joints), np.array(markers), names
