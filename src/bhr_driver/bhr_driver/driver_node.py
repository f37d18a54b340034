"""The ``dynamixel_driver`` node: the robot's servo bus on ROS topics.

``joint_commands`` in, ``joint_states`` and ``diagnostics`` out, one bus cycle per period of the node clock (a
late timer tick runs the cycles it missed: :class:`~bhr_driver.sync_loop.CycleSchedule`). The bus work is
:class:`~bhr_driver.sync_loop.ServoChain` (ROS-free); this module converts messages and parameters at the
edges and, with ``port:=sim``, runs the simulated chain in this process. ``rate_hz``, the failure and recovery
knobs and ``diagnostics_period_s`` are live (``ros2 param set`` changes the running bus cycle); the port, baud,
files and simulation settings are read-only. Readings are stamped when they are taken; under simulated time,
with the simulated time read between ``/clock`` messages (:mod:`bhr_driver.sim_time`). See docs/design.md,
"Robot I/O" and "Live parameters".
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass

from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from bhr_driver import sim
from bhr_driver.bus import BusError, ServoBus
from bhr_driver.node_utils import DiagnosticsPublisher, LiveParameters, StartupError, declare_parameters, run_node
from bhr_driver.params import param
from bhr_driver.robot_model import RobotDescription
from bhr_driver.sim.chain import SimChain, SimClock, load_sim_config
from bhr_driver.sim.ros_outputs import SimOutputs
from bhr_driver.sim_time import SimTimeEstimate
from bhr_driver.sync_loop import ChainSettings, CycleSchedule, DriverError, ServoChain
from bhr_driver.transport import SerialTransport, TransportError

SIM_ONLY = "port:=sim only: "


@dataclass(frozen=True)
class DriverParams:
    """The driver's parameters (config/dynamixel_driver.yaml)."""

    port: str = param(
        "sim",
        "Serial device (/dev/ttyUSB0), pyserial URL (socket://127.0.0.1:PORT) or 'sim' for the built-in "
        "simulated AX-12A chain",
    )
    baud: int = param(1_000_000, "Bus baud rate", value_range=(9600, 3_000_000))
    rate_hz: float = param(50.0, "Bus cycles (and joint_states) per second", value_range=(1.0, 1000.0), live=True)
    robot_description: str = param(
        "", "Robot description YAML (ids, joint names, offsets, directions, limits); '' = config/robot.yaml"
    )
    adapter_latency_s: float = param(
        0.005,
        "Worst-case USB adapter latency added to every reply deadline (FTDI with a 1 ms latency timer: about 0.002)",
        value_range=(0.0, 0.1),
    )
    reply_margin_s: float = param(0.002, "Extra slack on every reply deadline", value_range=(0.0, 0.1))
    offline_after: int = param(
        10, "Consecutive failed reads that put a servo offline", value_range=(1, 1000), live=True
    )
    reping_period_s: float = param(1.0, "How often an offline servo is pinged", value_range=(0.05, 60.0), live=True)
    overload_recovery_s: float = param(
        0.5, "Pause after an overload alarm before the torque limit is restored", value_range=(0.0, 10.0), live=True
    )
    default_velocity: float = param(
        0.0,
        "Joint speed (rad/s) for commands without velocity; 0 = the servo's maximum",
        value_range=(0.0, 12.0),
        live=True,
    )
    startup_ping_attempts: int = param(3, "Pings per servo at start before it counts as missing", value_range=(1, 100))
    sim_config: str = param("", SIM_ONLY + "simulated chain YAML (wiring, mounting, stops); '' = config/sim_robot.yaml")
    real_time_factor: float = param(1.0, SIM_ONLY + "simulated seconds per wall second", value_range=(0.01, 100.0))
    publish_clock: bool = param(False, SIM_ONLY + "publish the simulation's time on /clock")
    diagnostics_period_s: float = param(1.0, "Period of the diagnostics message", value_range=(0.1, 60.0), live=True)

    def __post_init__(self) -> None:
        if not self.port.strip():
            raise StartupError(
                "parameter port: empty; expected a serial device (/dev/ttyUSB0), a pyserial URL "
                "(socket://127.0.0.1:PORT) or 'sim'"
            )

    def chain_settings(self) -> ChainSettings:
        """The failure and recovery knobs of :class:`ServoChain`."""
        return ChainSettings(
            offline_after=self.offline_after,
            reping_period_s=self.reping_period_s,
            overload_recovery_s=self.overload_recovery_s,
            default_velocity=self.default_velocity,
            startup_ping_attempts=self.startup_ping_attempts,
        )


class DynamixelDriver(Node):
    """ROS edge of the servo chain: parameters, ``joint_commands`` in, ``joint_states`` and diagnostics out."""

    def __init__(self) -> None:
        super().__init__("dynamixel_driver")
        params = declare_parameters(self, DriverParams)
        try:
            self.robot = RobotDescription.load(params.robot_description or None)
        except (OSError, ValueError) as exc:
            raise DriverError(f"parameter robot_description: {exc}") from exc

        url = self._start_simulation(params) if params.port == "sim" else params.port
        transport = SerialTransport(
            url, baud=params.baud, adapter_latency_s=params.adapter_latency_s, reply_margin_s=params.reply_margin_s
        )
        try:
            transport.open()
        except TransportError as exc:
            raise DriverError(f"parameter port: {exc}") from exc
        self.chain = ServoChain(ServoBus(transport), self.robot.joints, params.chain_settings())
        try:
            self.chain.start()
        except BusError as exc:
            self.chain.close()
            raise DriverError(f"servo set-up failed: {exc}") from exc
        except DriverError:
            self.chain.close()
            raise
        self.get_logger().info(
            f"driving {len(self.robot.joints)} servos on {url} at {params.baud} baud, {params.rate_hz:g} Hz; torque on"
        )

        self._states_pub = self.create_publisher(JointState, "joint_states", 10)
        # Under simulated time the node clock is the last /clock processed, tens of ms late on a busy machine:
        # readings are stamped with the simulated time read between messages (bhr_driver.sim_time).
        self.sim_time: SimTimeEstimate | None = None
        if self.get_parameter("use_sim_time").value:
            self.sim_time = SimTimeEstimate()
            # Depth 1: after a stall only the newest message counts (the queued ones say less, and late).
            qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
            self.create_subscription(Clock, "/clock", self._on_clock, qos)
        self.create_subscription(JointState, "joint_commands", self._on_command, 10)
        # The timer ticks at the cycle rate; the schedule runs the cycles a late tick missed (rcl's timers drop
        # them), so joint_states keeps its rate on a loaded machine or under a jumpy simulated /clock.
        self._schedule = CycleSchedule(round(1e9 / params.rate_hz))
        self._cycle_timer = self.create_timer(1.0 / params.rate_hz, self._on_tick)
        self.diagnostics = DiagnosticsPublisher(self, params.diagnostics_period_s, self.chain.health)
        self.params = LiveParameters(self, params, self._apply_params)

    def _apply_params(self, new: DriverParams, _other: dict) -> None:
        """A ``ros2 param set`` of a live parameter: the cycle rate, the chain's knobs, the diagnostics period."""
        self._cycle_timer.timer_period_ns = round(1e9 / new.rate_hz)
        self._schedule.set_period(round(1e9 / new.rate_hz))
        self.diagnostics.timer.timer_period_ns = round(1e9 / new.diagnostics_period_s)
        self.chain.settings = new.chain_settings()

    def _start_simulation(self, params: DriverParams) -> str:
        """Build the simulated chain in this process and return its ``bhrsim://`` URL."""
        try:
            config = load_sim_config(params.sim_config or None)
        except (OSError, ValueError) as exc:
            raise DriverError(f"parameter sim_config: {exc}") from exc
        clock = SimClock(real_time_factor=params.real_time_factor)
        self.sim_chain = SimChain(config, clock=clock)
        name = f"dynamixel_driver-{os.getpid()}"
        sim.register_chain(name, self.sim_chain)
        # The chain lives in this process, so this process publishes its clock and ground truth.
        self.sim_outputs = SimOutputs(self, self.sim_chain, clock, params.publish_clock, 100.0)
        return f"bhrsim://{name}"

    def _on_command(self, msg: JointState) -> None:
        rejection, clamped = self.chain.command(list(msg.name), list(msg.position), list(msg.velocity))
        if rejection is not None:
            self.get_logger().warning(f"joint_commands rejected: {rejection}")
        elif clamped:
            self.get_logger().debug(f"joint_commands: targets clamped to the limits for {clamped}")

    def _on_clock(self, msg: Clock) -> None:
        self.sim_time.observe(Time.from_msg(msg.clock).nanoseconds, time.monotonic_ns())

    def _reading_stamp(self):
        """The time a reading just taken was taken at, on the node's time base."""
        now = self.get_clock().now()
        if self.sim_time is None:
            return now.to_msg()
        stamp_ns = self.sim_time.now(time.monotonic_ns(), now.nanoseconds)
        return Time(nanoseconds=stamp_ns, clock_type=now.clock_type).to_msg()

    def _on_tick(self) -> None:
        skipped = self._schedule.skipped
        for _ in range(self._schedule.due(self.get_clock().now().nanoseconds)):
            self._on_cycle()
        if self._schedule.skipped > skipped:
            self.get_logger().warning(
                f"{self._schedule.skipped} bus cycle(s) skipped so far: the timer came more than "
                f"{self._schedule.max_catch_up} periods late (a stalled process or a jump of the node clock)",
                throttle_duration_sec=5.0,
            )

    def _on_cycle(self) -> None:
        result = self.chain.cycle()
        logger = self.get_logger()
        for level, text in result.events:
            # One call site per severity: rclpy refuses a call site whose severity changes.
            if level == "error":
                logger.error(text)
            elif level == "warn":
                logger.warning(text)
            else:
                logger.info(text)
        if not result.fresh:
            return
        msg = JointState()
        msg.header.stamp = self._reading_stamp()
        msg.name, msg.position, msg.velocity, msg.effort = result.readings()
        self._states_pub.publish(msg)

    def shutdown_hardware(self) -> None:
        """Torque off and release the port (called once, from ``main``'s ``finally``).

        Reported on stderr rather than through the node's logger: by now the signal handler has shut
        the ROS context down, so /rosout can no longer carry it.
        """
        if self.chain.torque_off():
            print(f"[{self.get_name()}] torque off, port closed", file=sys.stderr, flush=True)
        else:
            print(f"[{self.get_name()}] could not switch torque off: the port is gone", file=sys.stderr, flush=True)
        self.chain.close()


def main(args: list[str] | None = None) -> None:
    """Run the driver until SIGINT/SIGTERM; torque is switched off on the way out."""
    # Single-threaded on purpose: rclpy's MultiThreadedExecutor busy-spins on ROS-time timers under
    # use_sim_time (docs/design.md, "Executor"). A bus cycle takes a few ms, so commands, parameters and
    # diagnostics still get most of every period.
    run_node(DynamixelDriver, args=args, cleanup=lambda node: node.shutdown_hardware(), params=DriverParams)


if __name__ == "__main__":
    main()
