"""``ax12_sim``: a simulated AX-12A chain served on a pty or a loopback TCP port, as a ROS 2 node.

The driver talks to it exactly as to hardware (Protocol 1.0 bytes on a device path or ``socket://``
URL). The node itself is thin: it builds a :class:`~bhr_driver.sim.chain.SimChain` from the sim
configuration, serves it with :mod:`bhr_driver.sim.ports`, publishes ``/clock`` from the simulation's
clock (for ``use_sim_time`` consumers; this node runs on wall time itself) and the ground-truth
``sim/joint_states``, and offers ``~/vanish`` to pull the simulated cable.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from std_srvs.srv import Trigger

from bhr_driver.node_utils import StartupError, descriptor, run_node
from bhr_driver.sim.chain import FaultConfig, SimChain, SimClock, SimConfigError, default_config_dir
from bhr_driver.sim.ports import PtyServer, TcpServer
from bhr_driver.sim.ros_outputs import SimOutputs

TRANSPORTS = ("pty", "tcp")


#: (name, default, description, range). The defaults equal config/ax12_sim.yaml; ``silent_ids`` is
#: declared separately because an empty list needs dynamic typing.
PARAMETERS = (
    ("transport", "pty", "'pty' (a pseudo-terminal device) or 'tcp' (socket:// URL)", None),
    ("tcp_port", 0, "TCP port on 127.0.0.1 for transport 'tcp'; 0 = ephemeral", (0, 65535)),
    ("link", "", "symlink kept pointing at the pty slave (stable path across vanish); '' = none", None),
    ("port_file", "", "file the client device path / URL is written to once serving; '' = none", None),
    ("config", "", "sim configuration YAML; '' = sim_robot.yaml in the packaged config folder", None),
    ("real_time_factor", 1.0, "simulated seconds per wall second", (0.001, 1000.0)),
    ("publish_clock", True, "publish /clock from the simulation clock", None),
    ("clock_rate_hz", 100.0, "rate of /clock and sim/joint_states (wall time)", (1.0, 1000.0)),
    ("drop_rate", 0.0, "fraction of status packets dropped", (0.0, 1.0)),
    ("corrupt_rate", 0.0, "fraction of status packets corrupted (byte flipped or truncated)", (0.0, 1.0)),
    ("delay_rate", 0.0, "fraction of status packets delayed by delay_s", (0.0, 1.0)),
    ("delay_s", 0.0, "extra delay of the delayed status packets, seconds", (0.0, 10.0)),
    ("vanish_duration_s", 1.0, "how long ~/vanish removes the port, seconds", (0.0, 3600.0)),
    ("seed", 0, "seed of the fault injection", (0, 2**31 - 1)),
)


def write_atomically(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to ``path`` so a reader sees either no file or the whole content."""
    target = Path(path)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


class Ax12SimNode(Node):
    """Serves a simulated AX-12A chain and publishes its clock and ground truth.

    Raises
    ------
    ValueError
        At construction, when a parameter is invalid (the message names it) or the sim config is
        malformed.
    """

    def __init__(self) -> None:
        super().__init__("ax12_sim")
        self._server: PtyServer | TcpServer | None = None
        self._port_file: Path | None = None
        try:
            self._setup()
        except BaseException:
            self.close()  # a half-built node must not leave a pty, socket or port file behind
            raise

    def _setup(self) -> None:
        p = self._declare_parameters()

        transport = p["transport"]
        if transport not in TRANSPORTS:
            raise ValueError(f"parameter 'transport' must be one of {list(TRANSPORTS)}, got {transport!r}")
        if not p["real_time_factor"] > 0:
            raise ValueError(f"parameter 'real_time_factor' must be > 0, got {p['real_time_factor']}")
        silent = self._silent_ids()
        try:
            faults = FaultConfig(
                drop_rate=p["drop_rate"],
                corrupt_rate=p["corrupt_rate"],
                delay_rate=p["delay_rate"],
                delay_s=p["delay_s"],
                silent_ids=frozenset(silent),
            )
        except ValueError as exc:
            raise ValueError(f"parameter {exc}") from None
        config_path = p["config"] or str(default_config_dir() / "sim_robot.yaml")
        try:
            self.sim_clock = SimClock(p["real_time_factor"])
            self.chain = SimChain(config_path, clock=self.sim_clock, faults=faults, seed=p["seed"])
        except SimConfigError as exc:
            raise ValueError(f"parameter 'config' ({config_path}): {exc}") from None
        self.vanish_duration_s = p["vanish_duration_s"]

        if transport == "pty":
            self._server = PtyServer(self.chain, link=p["link"] or None)
            client_path = self._server.path
            self.get_logger().info(f"pty slave {self._server.device}")
        else:
            self._server = TcpServer(self.chain, port=p["tcp_port"])
            client_path = self._server.url
        self.client_path = client_path
        if p["port_file"]:
            write_atomically(p["port_file"], client_path + "\n")
            self._port_file = Path(p["port_file"])
        # Harnesses read this one line to find the port.
        print(f"ax12_sim: serving {len(self.chain)} AX-12A servos on {client_path}", flush=True)

        self.outputs = SimOutputs(self, self.chain, self.sim_clock, p["publish_clock"], p["clock_rate_hz"])
        self.create_service(Trigger, "~/vanish", self._on_vanish)

    def _declare_parameters(self) -> dict:
        values = {}
        for name, default, description, value_range in PARAMETERS:
            if value_range is None:
                desc = descriptor(description)
            elif isinstance(default, float):
                desc = descriptor(description, float_range=value_range)
            else:
                desc = descriptor(description, int_range=value_range)
            values[name] = self.declare_parameter(name, default, desc).value
        return values

    def _silent_ids(self) -> list[int]:
        # An empty list has no type in ROS parameters (a YAML `[]` arrives as NOT_SET, a Python [] as a
        # byte array), so the parameter is dynamically typed and checked here.
        desc = ParameterDescriptor(
            description="servo ids that execute instructions but never answer; [] = none",
            dynamic_typing=True,
        )
        param = self.declare_parameter("silent_ids", [], desc)
        if param.type_ == param.Type.NOT_SET:
            return []
        if param.type_ == param.Type.BYTE_ARRAY and len(param.value) == 0:
            return []
        if param.type_ != param.Type.INTEGER_ARRAY or not all(0 <= i <= 253 for i in param.value):
            raise ValueError(f"parameter 'silent_ids' must be a list of servo ids 0..253, got {param.value!r}")
        return list(param.value)

    def _on_vanish(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.chain.vanish(self.vanish_duration_s)
        response.success = True
        response.message = f"port {self.client_path} vanished for {self.vanish_duration_s} s"
        return response

    def close(self) -> None:
        """Stop serving and remove the port file (so nobody connects to a dead path)."""
        if self._server is not None:
            self._server.close()
            self._server = None
        if self._port_file is not None:
            with contextlib.suppress(FileNotFoundError):
                self._port_file.unlink()
            self._port_file = None


def _make_node() -> Ax12SimNode:
    try:
        return Ax12SimNode()
    except (ValueError, OSError) as exc:
        raise StartupError(str(exc)) from exc


def main(args: list[str] | None = None) -> None:
    """Entry point of the ``ax12_sim`` executable."""
    run_node(_make_node, args=args, cleanup=lambda node: node.close())


if __name__ == "__main__":
    main()
