"""``ax12_sim``: a simulated AX-12A chain served on a pty or a loopback TCP port, as a ROS 2 node.

The driver talks to it exactly as to hardware (Protocol 1.0 bytes on a device path or ``socket://``
URL). The node itself is thin: it builds a :class:`~bhr_driver.sim.chain.SimChain` from the sim
configuration, serves it with :mod:`bhr_driver.sim.ports`, publishes ``/clock`` from the simulation's
clock (for ``use_sim_time`` consumers; this node runs on wall time itself) and the ground-truth
``sim/joint_states``, and offers ``~/vanish`` to pull the simulated cable. The fault rates, ``delay_s`` and
``vanish_duration_s`` are live (``ros2 param set`` changes the faults of the next status packets); the transport,
ports, files, configuration, clock and seed are read-only.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

from rclpy.node import Node
from std_srvs.srv import Trigger

from bhr_driver.node_utils import LiveParameters, StartupError, declare_parameters, run_node
from bhr_driver.params import param
from bhr_driver.sim.chain import FaultConfig, SimChain, SimClock, SimConfigError, default_config_dir
from bhr_driver.sim.ports import PtyServer, TcpServer
from bhr_driver.sim.ros_outputs import SimOutputs

TRANSPORTS = ("pty", "tcp")


@dataclass(frozen=True)
class Ax12SimParams:
    """The simulated chain's parameters (config/ax12_sim.yaml)."""

    transport: str = param("pty", "'pty' (a pseudo-terminal device) or 'tcp' (socket:// URL)")
    tcp_port: int = param(0, "TCP port on 127.0.0.1 for transport 'tcp'; 0 = ephemeral", value_range=(0, 65535))
    link: str = param("", "symlink kept pointing at the pty slave (stable path across vanish); '' = none")
    port_file: str = param("", "file the client device path / URL is written to once serving; '' = none")
    config: str = param("", "sim configuration YAML; '' = sim_robot.yaml in the packaged config folder")
    real_time_factor: float = param(1.0, "simulated seconds per wall second", value_range=(0.001, 1000.0))
    publish_clock: bool = param(True, "publish /clock from the simulation clock")
    clock_rate_hz: float = param(100.0, "rate of /clock and sim/joint_states (wall time)", value_range=(1.0, 1000.0))
    drop_rate: float = param(0.0, "fraction of status packets dropped", value_range=(0.0, 1.0), live=True)
    corrupt_rate: float = param(
        0.0, "fraction of status packets corrupted (byte flipped or truncated)", value_range=(0.0, 1.0), live=True
    )
    delay_rate: float = param(0.0, "fraction of status packets delayed by delay_s", value_range=(0.0, 1.0), live=True)
    delay_s: float = param(
        0.0, "extra delay of the delayed status packets, seconds", value_range=(0.0, 10.0), live=True
    )
    silent_ids: list = param(
        [], "servo ids that execute instructions but never answer; [] = none", array_type="integer"
    )
    vanish_duration_s: float = param(
        1.0, "how long ~/vanish removes the port, seconds", value_range=(0.0, 3600.0), live=True
    )
    seed: int = param(0, "seed of the fault injection", value_range=(0, 2**31 - 1))

    def __post_init__(self) -> None:
        if self.transport not in TRANSPORTS:
            raise ValueError(f"parameter 'transport' must be one of {list(TRANSPORTS)}, got {self.transport!r}")
        if not all(0 <= i <= 253 for i in self.silent_ids):
            raise ValueError(f"parameter 'silent_ids' must be a list of servo ids 0..253, got {self.silent_ids!r}")

    def fault_config(self) -> FaultConfig:
        """The injected faults; raises ValueError naming the parameter that is out of bounds."""
        try:
            return FaultConfig(
                drop_rate=self.drop_rate,
                corrupt_rate=self.corrupt_rate,
                delay_rate=self.delay_rate,
                delay_s=self.delay_s,
                silent_ids=frozenset(self.silent_ids),
            )
        except ValueError as exc:
            raise ValueError(f"parameter {exc}") from None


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
        p = declare_parameters(self, Ax12SimParams)
        faults = p.fault_config()
        config_path = p.config or str(default_config_dir() / "sim_robot.yaml")
        try:
            self.sim_clock = SimClock(p.real_time_factor)
            self.chain = SimChain(config_path, clock=self.sim_clock, faults=faults, seed=p.seed)
        except SimConfigError as exc:
            raise ValueError(f"parameter 'config' ({config_path}): {exc}") from None
        self.vanish_duration_s = p.vanish_duration_s

        if p.transport == "pty":
            self._server = PtyServer(self.chain, link=p.link or None)
            client_path = self._server.path
            self.get_logger().info(f"pty slave {self._server.device}")
        else:
            self._server = TcpServer(self.chain, port=p.tcp_port)
            client_path = self._server.url
        self.client_path = client_path
        self.outputs = SimOutputs(self, self.chain, self.sim_clock, p.publish_clock, p.clock_rate_hz)
        self.create_service(Trigger, "~/vanish", self._on_vanish)
        # Announce the port only once the node is built: a client that pings while this process is still
        # creating its publishers (a second or more on a loaded machine) would see its first pings time out.
        if p.port_file:
            write_atomically(p.port_file, client_path + "\n")
            self._port_file = Path(p.port_file)
        self.params = LiveParameters(self, p, self._apply_params)
        # Harnesses read this one line to find the port.
        print(f"ax12_sim: serving {len(self.chain)} AX-12A servos on {client_path}", flush=True)

    def _apply_params(self, new: Ax12SimParams, _other: dict) -> None:
        """A ``ros2 param set`` of the faults (from the next status packet) or of the vanish duration."""
        self.chain.faults = new.fault_config()
        self.vanish_duration_s = new.vanish_duration_s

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
    run_node(_make_node, args=args, cleanup=lambda node: node.close(), params=Ax12SimParams)


if __name__ == "__main__":
    main()
