"""pytest fixtures for integration tests that start real BHR nodes (loaded by the root conftest.py).

``ros_graph`` gives each test a :class:`~bhr_ws.graph.NodeGraph` with its own ROS domain, loopback-only
discovery and a log folder under the test's tmp_path; children are stopped by PID at the end and, when
the test failed, their stdout/stderr are attached to the report. ``shared_data`` locates the real data
folder next to the repository and skips with a clear message when it is absent. ``stage2_run`` is a run folder
with quick stage-2 outputs (:func:`write_quick_stage2`), for what stage 3 needs to start. ``colcon_install`` is the
packages built once per session into the ``ros2 run`` layout, and :func:`sourced_environment` the environment that
sourcing its ``setup.sh`` gives.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bhr_ws.graph import GraphError, NodeGraph, find_executable

REPO_ROOT = Path(__file__).resolve().parents[2]

# Any rclpy context this test process creates must also stay on loopback.
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.pop("ROS_LOCALHOST_ONLY", None)


def needs_executables(*names: str) -> pytest.MarkDecorator:
    """Skip a test, naming what is missing, unless every node executable is installed (``make setup``)."""
    missing = []
    for name in names:
        try:
            find_executable(name)
        except GraphError:
            missing.append(name)
    return pytest.mark.skipif(bool(missing), reason=f"needs executables {missing} (run make setup)")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    graph = getattr(item, "_bhr_graph", None)
    if graph is None or not report.failed:
        return
    for child in graph.children:
        for stream, text in (("stdout", child.stdout()), ("stderr", child.stderr())):
            if text.strip():
                report.sections.append((f"{child.name} {stream} (pid {child.pid})", text[-8000:]))


@pytest.fixture
def ros_graph(request, tmp_path):
    """A NodeGraph in an isolated ROS domain; every child is stopped when the test ends."""
    graph = NodeGraph(tmp_path / "graph")
    request.node._bhr_graph = graph
    try:
        yield graph
    finally:
        graph.close()


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real test data folder ``../shared/data`` (skips the test when it is absent)."""
    candidates = [REPO_ROOT.parent / "shared" / "data"]
    if os.environ.get("BHR_SHARED_DATA"):
        candidates.insert(0, Path(os.environ["BHR_SHARED_DATA"]))
    for candidate in candidates:
        if candidate.is_dir():
            return candidate
    pytest.skip(f"real test data not found (looked in {', '.join(map(str, candidates))})")


@pytest.fixture(scope="session")
def colcon_install(tmp_path_factory) -> Path:
    """The four packages built by colcon (from the venv) into ``<tmp>/install``, once per session."""
    base = tmp_path_factory.mktemp("colcon")
    colcon = Path(sys.executable).parent / "colcon"
    env = dict(os.environ, COLCON_LOG_PATH=str(base / "log"))
    result = subprocess.run(
        [
            str(colcon),
            "build",
            "--base-paths",
            str(REPO_ROOT / "src"),
            "--build-base",
            str(base / "build"),
            "--install-base",
            str(base / "install"),
        ],
        cwd=base,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, f"colcon build failed:\n{result.stdout[-4000:]}\n{result.stderr[-4000:]}"
    return base / "install"


def sourced_environment(install_base: Path, base: dict[str, str]) -> dict[str, str]:
    """``base`` as ``. <install_base>/setup.sh`` leaves it, for the ROS 2 command line.

    colcon's own script sets AMENT_PREFIX_PATH, PYTHONPATH and COLCON_PREFIX_PATH from each package's hooks; the
    ROS 2 wheels keep their ament index under the venv's prefix, so that goes on AMENT_PREFIX_PATH last (without it
    ``ros2 interface show sensor_msgs/msg/JointState`` finds no package), and the venv's bin (``ros2``) on PATH.
    """
    result = subprocess.run(
        ["sh", "-c", '. "$0/setup.sh" && env -0', str(install_base)],
        env=base,
        capture_output=True,
        timeout=60,
        check=True,
    )
    env = dict(line.split("=", 1) for line in result.stdout.decode().split("\0") if "=" in line)
    prefixes = [p for p in env.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    env["AMENT_PREFIX_PATH"] = os.pathsep.join([*prefixes, sys.prefix])
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])
    return env


def write_quick_stage2(run: Path, rows: int = 400, epochs: int = 300, seed: int = 0) -> None:
    """The stage-2 files stage 3 reads, from the renderer's truth instead of an exploration bag.

    ``limits.yaml`` holds the simulated body's stops as the explorer would learn them (a stop inside a software
    limit becomes that side), and the poses are drawn inside those limits, as the explorer's would be.
    """
    import dataclasses
    import math

    from bhr_driver.robot_model import RobotDescription
    from bhr_driver.sim.chain import load_sim_config
    from bhr_learning.stage2.limit_points import robot_limit_points, write_limit_points
    from bhr_learning.stage2.limits import LearnedLimits, write_limits
    from bhr_learning.stage2.ponnet import FEATURES, fit_both
    from bhr_learning.stage2.ponnet_training import TrainConfig
    from bhr_learning.stage2.stops import StopEvidence
    from bhr_ws.sim_world import simulated_exploration

    robot = RobotDescription.load()
    limits = LearnedLimits.from_software(
        robot.joint_names, [j.min for j in robot.joints], [j.max for j in robot.joints], robot=robot.name
    )
    for servo in load_sim_config(None).servos:
        joint = limits.joint(servo.joint)
        low, high = (math.radians(v) for v in servo.stops_deg)
        if low > joint.software[0]:
            limits.record_stop(servo.joint, "min", StopEvidence(low, -0.9, 0.0, 0.1))
        if high < joint.software[1]:
            limits.record_stop(servo.joint, "max", StopEvidence(high, 0.9, 0.0, 0.1))
    write_limits(limits, run / "limits.yaml")
    lower, upper = limits.explore_bounds()
    inside = dataclasses.replace(
        robot,
        joints=tuple(
            dataclasses.replace(j, min=float(lo), max=float(hi))
            for j, lo, hi in zip(robot.joints, lower, upper, strict=True)
        ),
    )
    joints, markers, names = simulated_exploration(rows, seed=seed, robot=inside)
    forward, inverse, _ = fit_both(joints, markers, names, TrainConfig(hidden=100, epochs=epochs, seed=seed))
    forward.save(run / "ponnet_forward")
    inverse.save(run / "ponnet_inverse")
    write_limit_points(robot_limit_points(markers[:, :3], markers[:, 3:]), run / "limit_points.yaml", source="test")
    held_out = np.random.default_rng(seed).permutation(rows)[: rows // 5]
    np.savetxt(
        run / "ponnet_validation.csv",
        np.hstack([joints[held_out], markers[held_out]]),
        delimiter=",",
        header=",".join([*names, *FEATURES]),
        comments="",
        fmt="%.6f",
    )


@pytest.fixture(scope="session")
def stage2_run(tmp_path_factory) -> Path:
    """A run folder with quick stage-2 outputs (a few seconds, once per session)."""
    run = tmp_path_factory.mktemp("stage2_run")
    write_quick_stage2(run)
    return run
