"""Starting the robot in a node graph: the simulated one (``ax12_sim`` on a pty) or the real one on a port.

Every stage of ``bhr demo`` (:mod:`bhr_ws.pipeline`) and ``bhr imitate`` (:mod:`bhr_ws.imitate`) starts its
robot here, so both run the driver and camera the same way. The simulated robot can be any world
(:mod:`bhr_ws.worlds`): the simulator and the camera get its files, the driver keeps the user's belief
(config/robot.yaml). See docs/design.md, "The demo".
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from bhr_ws.graph import GraphError, NodeGraph, NodeProcess, normalise_namespace
from bhr_ws.worlds import SIM_FILE, World

__all__ = ["IMAGE_COMPRESSION", "IMAGE_TOPIC", "start_robot", "wait_for_file"]

#: The camera's images, and the MCAP chunk compression they are recorded with (``bhr demo --record-images``): lz4
#: keeps 1.3-1.4x less on disk for about 5 % of a core at the demo's rates, where zstd keeps 1.9x for 15-40 %
#: (benchmarks/image_bag_size.py), too much beside a stage on two cores.
IMAGE_TOPIC = "camera/image_raw"
IMAGE_COMPRESSION = "lz4"
#: Driver settings against the simulated chain on a pty (see :func:`start_robot`).
SIM_REPLY_MARGIN_S = 0.02
SIM_STARTUP_PINGS = 10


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
    world: World | None = None,
    world_dir: Path | None = None,
    namespace: str = "/",
    publish_clock: bool = True,
) -> dict[str, Any]:
    """Driver and camera of either robot; returns the parameters every other node needs (sim time or not).

    The simulated robot is ``ax12_sim`` serving Protocol 1.0 bytes on a pty (and ``/clock``, and the ground truth
    the camera renders from), with ``dynamixel_driver`` on that pty exactly as on a USB adapter. With ``world``,
    the world's files are written into ``world_dir`` (default ``<graph work dir>/world``) and ``ax12_sim``
    simulates it, the camera renders its build, power-on pose and imperfections (seeded with ``seed``).

    With ``namespace`` (``"/bhr2"``) every node of the robot runs in it, so its topics are ``/bhr2/joint_states``,
    ``/bhr2/camera/image_raw``, ... and a second robot can share the domain. ``/clock`` stays global (the ROS
    convention: one time source per domain): of two simulated robots in one domain only the first publishes it;
    start the others with ``publish_clock=False`` and the same ``rtf``, and they run on the first one's time (their
    nodes still ``use_sim_time``). See README, "Two robots, two machines".

    Raises
    ------
    ValueError
        For a ``world`` with the real robot (a world is the simulated robot's truth).
    """
    if world is not None and robot != "sim":
        raise ValueError("a world is the simulated robot's physical truth; the real robot has its own")
    ns = normalise_namespace(namespace)
    # Files of one robot: apart from another robot's in the same graph folder.
    prefix = "" if ns == "/" else ns.strip("/").replace("/", "_") + "_"
    if robot == "sim":
        timing = {"use_sim_time": True}
        port_file = graph.work_dir / f"{prefix}ax12_sim.port"
        port_file.unlink(missing_ok=True)
        simulator = {
            "port_file": str(port_file),
            "real_time_factor": float(rtf),
            "publish_clock": publish_clock,
            "seed": seed,
        }
        view = {"source": "sim", "scene": scene, "rate_hz": rate_hz}
        if world is not None:
            folder = world.write(world_dir if world_dir is not None else graph.work_dir / f"{prefix}world")
            simulator["config"] = str(folder / SIM_FILE)
            view |= {**world.camera_parameters(folder), "seed": seed}
        sim = graph.start("ax12_sim", simulator, namespace=ns)
        # The simulated chain is a Python process sharing the host's cores with the rest of the graph, not a servo
        # answering in microseconds: while the graph starts (every node importing at once) its replies can come
        # tens of ms late, so the driver allows it more time and more start-up pings than a USB adapter needs.
        patient = {"reply_margin_s": SIM_REPLY_MARGIN_S, "startup_ping_attempts": SIM_STARTUP_PINGS}
        port = wait_for_file(port_file, sim, 30.0)
        graph.start("dynamixel_driver", {"port": port, **patient, **timing}, namespace=ns)
        graph.start("camera", {**view, **timing}, namespace=ns)
    else:
        timing = {}
        graph.start("dynamixel_driver", {"port": port}, namespace=ns)
        graph.start("camera", {"source": camera, "rate_hz": 30.0}, namespace=ns)
    return timing


def wait_for_file(path: Path, child: NodeProcess, timeout: float) -> str:
    """The stripped text of ``path`` once ``child`` has written it."""
    deadline = time.monotonic() + timeout
    while not (path.exists() and path.read_text().strip()):
        if not child.alive():
            raise GraphError(child.failure())
        if time.monotonic() > deadline:
            raise GraphError(f"{child.name} did not write {path} within {timeout:.0f} s")
        time.sleep(0.05)
    return path.read_text().strip()
