"""Starting the robot in a node graph: the simulated one (``ax12_sim`` on a pty) or the real one on a port.

Every stage of ``bhr demo`` (:mod:`bhr_ws.pipeline`) and ``bhr imitate`` (:mod:`bhr_ws.imitate`) starts its
robot here, so both run the driver and camera the same way. See docs/design.md, "The demo".
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from bhr_ws.graph import GraphError, NodeGraph, NodeProcess

__all__ = ["start_robot", "wait_for_file"]


def start_robot(
    graph: NodeGraph,
    *,
    robot: str = "sim",
    rtf: float = 2.0,
    port: str = "/dev/ttyUSB0",
    camera: str = "0",
    scene: str = "sit",
    rate_hz: float = 10.0,
    seed: int = 0,
) -> dict[str, Any]:
    """Driver and camera of either robot; returns the parameters every other node needs (sim time or not).

    The simulated robot is ``ax12_sim`` serving Protocol 1.0 bytes on a pty (and ``/clock``, and the ground truth
    the camera renders from), with ``dynamixel_driver`` on that pty exactly as on a USB adapter.
    """
    if robot == "sim":
        timing = {"use_sim_time": True}
        port_file = graph.work_dir / "ax12_sim.port"
        port_file.unlink(missing_ok=True)
        sim = graph.start(
            "ax12_sim",
            {"port_file": str(port_file), "real_time_factor": float(rtf), "publish_clock": True, "seed": seed},
        )
        graph.start("dynamixel_driver", {"port": wait_for_file(port_file, sim, 30.0), **timing})
        graph.start("camera", {"source": "sim", "scene": scene, "rate_hz": rate_hz, **timing})
    else:
        timing = {}
        graph.start("dynamixel_driver", {"port": port})
        graph.start("camera", {"source": camera, "rate_hz": 30.0})
    return timing


def wait_for_file(path: Path, child: NodeProcess, timeout: float) -> str:
    """The stripped text of ``path`` once ``child`` has written it."""
    deadline = time.monotonic() + timeout
    while not (path.exists() and path.read_text().strip()):
        if not child.alive():
            raise GraphError(f"{child.name} exited early:\n{child.stderr()[-2000:]}")
        if time.monotonic() > deadline:
            raise GraphError(f"{child.name} did not write {path} within {timeout:.0f} s")
        time.sleep(0.05)
    return path.read_text().strip()
