"""pytest fixtures for integration tests that start real BHR nodes (loaded by the root conftest.py).

``ros_graph`` gives each test a :class:`~bhr_ws.graph.NodeGraph` with its own ROS domain, loopback-only
discovery and a log folder under the test's tmp_path; children are stopped by PID at the end and, when
the test failed, their stdout/stderr are attached to the report. ``shared_data`` locates the real data
folder next to the repository and skips with a clear message when it is absent.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from bhr_ws.graph import NodeGraph

REPO_ROOT = Path(__file__).resolve().parents[2]

# Any rclpy context this test process creates must also stay on loopback.
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.pop("ROS_LOCALHOST_ONLY", None)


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
