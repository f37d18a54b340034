"""The ``dynamixel_driver`` node: the robot's servo bus on ROS topics.

Each cycle it sends one SYNC_WRITE with the pending goals, then one READ(36, 6) per servo (Protocol
1.0 has no SYNC_READ and the AX-12A no BULK_READ) and publishes ``joint_states``. Commands arrive on
``joint_commands`` by joint name and are clamped to the limits before they reach the wire. The bus
work lives in :class:`ServoChain` (ROS-free, testable without rclpy); this module only converts
messages and parameters at the edges.
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from dataclasses import dataclass, field

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState

from bhr_driver import ax12
from bhr_driver.bus import BusError, CorruptReply, NoReply, ServoBus
from bhr_driver.node_utils import StartupError, descriptor, run_node
from bhr_driver.protocol import ErrorBit, error_names
from bhr_driver.robot_model import JointSpec, RobotDescription
from bhr_driver.transport import PortLost, SerialTransport, TransportError


class DriverError(StartupError):
    """The driver cannot start: the message says what is missing."""


@dataclass
class JointServo:
    """What the driver knows of one servo (never invented: ``fresh`` only after a good read)."""

    joint: JointSpec
    cw_limit: int = 0
    ccw_limit: int = 1023
    max_torque: int = 1023
    replies_to_writes: bool = True
    online: bool = True
    needs_init: bool = False
    fresh: bool = False
    position: float = math.nan
    velocity: float = math.nan
    effort: float = math.nan
    position_ticks: int = -1
    error: int = 0
    consecutive_failures: int = 0
    reads_ok: int = 0
    no_reply: int = 0
    corrupt: int = 0
    overloads: int = 0
    goals_clamped: int = 0
    last_ping: float = 0.0
    torque_restore_at: float | None = None


@dataclass
class ChainSettings:
    """Bus behaviour knobs (from the node's parameters)."""

    offline_after: int = 10
    reping_period_s: float = 1.0
    overload_recovery_s: float = 0.5
    default_velocity: float = 0.0
    startup_ping_attempts: int = 3


@dataclass
class CycleResult:
    """One bus cycle: which joints were read fresh, and events worth logging."""

    fresh: list[JointServo] = field(default_factory=list)
    events: list[tuple[str, str]] = field(default_factory=list)  # (level, message)
    port_open: bool = True


class ServoChain:
    """The configured servos on one bus: start-up, the read/write cycle, faults and recovery.

    Parameters
    ----------
    bus : ServoBus
        The bus client (owns the transport).
    joints : sequence of JointSpec
        The robot's joints in bus order.
    settings : ChainSettings
        Failure and recovery behaviour.
    """

    def __init__(self, bus: ServoBus, joints: tuple[JointSpec, ...], settings: ChainSettings) -> None:
        self.bus = bus
        self.settings = settings
        self.servos = [JointServo(joint=j) for j in joints]
        self.by_name = {s.joint.name: s for s in self.servos}
        self._pending: dict[int, tuple[int, int]] = {}
        self._lock = threading.Lock()  # one bus user at a time: cycle, commands' bookkeeping, shutdown
        self.cycles = 0
        self.port_losses = 0
        self._was_open = True

    # -- start-up ---------------------------------------------------------------------------------
    def start(self) -> None:
        """Ping every servo, configure it and switch torque on holding its present position.

        Raises
        ------
        DriverError
            Listing every configured id that did not answer, or a servo that cannot be driven.
        """
        missing = [s.joint.servo_id for s in self.servos if not self._answers_ping(s.joint.servo_id)]
        if missing:
            names = ", ".join(f"{self.by_id(i).joint.name} (id {i})" for i in missing)
            raise DriverError(
                f"no reply from servo id(s) {missing} [{names}] after {self.settings.startup_ping_attempts} pings "
                f"on {self.bus.transport.url} at {self.bus.transport.baud} baud; check power, wiring, ids and baud"
            )
        for servo in self.servos:
            self._init_servo(servo)
        self._enable_torque([s for s in self.servos if s.online])

    def _answers_ping(self, servo_id: int) -> bool:
        """True once ``servo_id`` answers one of ``startup_ping_attempts`` pings.

        A garbled reply, or a valid one from another id (the late answer to the previous servo's ping on a
        slow host: the simulated chain on a loaded machine, a USB adapter holding bytes), is one failed
        attempt, not a fault: the next ping starts after the transport flushed what was left.
        """
        for _ in range(self.settings.startup_ping_attempts):
            try:
                if self.bus.ping(servo_id) is not None:
                    return True
            except CorruptReply:
                continue
        return False

    def by_id(self, servo_id: int) -> JointServo:
        return next(s for s in self.servos if s.joint.servo_id == servo_id)

    def _init_servo(self, servo: JointServo) -> None:
        """Configure one servo (also after it comes back online); raises BusError if it keeps failing."""
        sid = servo.joint.servo_id
        retry = self._retry
        level = retry(lambda: self.bus.read(sid, ax12.STATUS_RETURN_LEVEL, 1)).params[0]
        self.bus.set_status_return_level_known(sid, min(level, ax12.STATUS_RETURN_ALL))
        if level == ax12.STATUS_RETURN_NONE:
            # Level 0 answers PING only: the driver could not read state. Ask for READ replies.
            self.bus.write(sid, ax12.STATUS_RETURN_LEVEL, bytes([ax12.STATUS_RETURN_READ]), expect_reply=False)
        servo.replies_to_writes = self.bus.status_return_level(sid) == ax12.STATUS_RETURN_ALL
        # Return delay 0: the AX-12A's factory 500 us per reply would cost 3 ms of a 6-servo cycle.
        retry(lambda: self.bus.write(sid, ax12.RETURN_DELAY_TIME, bytes([0])))
        limits = retry(lambda: self.bus.read(sid, ax12.CW_ANGLE_LIMIT, 4)).params
        servo.cw_limit = ax12.u16_from(limits, 0)
        servo.ccw_limit = ax12.u16_from(limits, 2)
        if servo.cw_limit == 0 and servo.ccw_limit == 0:
            raise DriverError(
                f"servo id {sid} ({servo.joint.name}) is in wheel mode (both angle limits 0); "
                "set its CW/CCW angle limits for joint mode"
            )
        servo.max_torque = ax12.u16_from(retry(lambda: self.bus.read(sid, ax12.MAX_TORQUE, 2)).params)
        retry(lambda: self._read_state(servo))
        # Hold where it is: the first goal equals the present position, so torque-on never jumps.
        self._pending[sid] = (servo.position_ticks, 0)
        servo.online = True
        servo.needs_init = False
        servo.consecutive_failures = 0

    def _retry(self, transaction, attempts: int = 5):
        """Run a set-up transaction again after a dropped or corrupted reply (a noisy bus at start)."""
        for attempt in range(attempts):
            try:
                return transaction()
            except BusError:
                if attempt == attempts - 1:
                    raise
        raise AssertionError("unreachable")

    def _enable_torque(self, servos: list[JointServo]) -> None:
        if not servos:
            return
        goals = {
            s.joint.servo_id: ax12.goal_bytes(*self._pending.pop(s.joint.servo_id))
            for s in servos
            if s.joint.servo_id in self._pending
        }
        if goals:
            self.bus.sync_write(ax12.GOAL_POSITION, goals)
        self.bus.sync_write(ax12.TORQUE_ENABLE, {s.joint.servo_id: bytes([1]) for s in servos})

    def torque_off(self) -> bool:
        """Switch torque off on every servo (one broadcast SYNC_WRITE); False if the port is gone."""
        with self._lock:
            try:
                if not self.bus.transport.is_open:
                    return False
                self.bus.sync_write(ax12.TORQUE_ENABLE, {s.joint.servo_id: bytes([0]) for s in self.servos})
                return True
            except (PortLost, BusError, TransportError):
                return False

    # -- commands ---------------------------------------------------------------------------------
    def command(
        self, names: list[str], positions: list[float], velocities: list[float]
    ) -> tuple[str | None, list[str]]:
        """Queue goals by joint name.

        Returns
        -------
        rejection : str or None
            Why the whole command was rejected (nothing is queued then), or None.
        clamped : list of str
            Joints whose target was clamped to the limits.
        """
        if len(positions) != len(names):
            return f"{len(names)} names but {len(positions)} positions", []
        if velocities and len(velocities) != len(names):
            return f"{len(names)} names but {len(velocities)} velocities", []
        unknown = [n for n in names if n not in self.by_name]
        if unknown:
            return f"unknown joint name(s) {unknown}; known: {list(self.by_name)}", []
        duplicated = sorted({n for n in names if names.count(n) > 1})
        if duplicated:
            return f"joint name(s) {duplicated} given more than once", []
        bad = [n for n, p in zip(names, positions, strict=True) if not math.isfinite(p)]
        if bad:
            return f"non-finite position for {bad}", []
        if velocities:
            bad = [n for n, v in zip(names, velocities, strict=True) if not math.isfinite(v)]
            if bad:
                return f"non-finite velocity for {bad}", []
        clamped = []
        with self._lock:
            for i, name in enumerate(names):
                servo = self.by_name[name]
                joint = servo.joint
                ticks = ax12.clamp_goal(
                    positions[i],
                    joint.min,
                    joint.max,
                    servo.cw_limit,
                    servo.ccw_limit,
                    joint.offset,
                    joint.direction,
                )
                if not joint.min <= positions[i] <= joint.max:
                    clamped.append(name)
                    servo.goals_clamped += 1
                velocity = abs(velocities[i]) if velocities else self.settings.default_velocity
                # A velocity of 0 (or none given with default_velocity 0) means the servo's own maximum.
                speed = ax12.moving_speed_to_register(velocity) if velocity > 0 else 0
                self._pending[joint.servo_id] = (ticks, speed)
        return None, clamped

    # -- the cycle --------------------------------------------------------------------------------
    def cycle(self, now: float | None = None) -> CycleResult:
        """One bus cycle: write pending goals, read every online servo, re-ping offline ones."""
        now = time.monotonic() if now is None else now
        result = CycleResult()
        with self._lock:
            transport = self.bus.transport
            if not transport.ensure_open(now):
                if self._was_open:
                    self._was_open = False
                    self.port_losses += 1
                    result.events.append(("warn", f"port {transport.url} lost; reopening with backoff"))
                for servo in self.servos:
                    servo.fresh = False
                result.port_open = False
                return result
            if not self._was_open:
                self._was_open = True
                result.events.append(("info", f"port {transport.url} is back; re-initialising the servos"))
                for servo in self.servos:
                    servo.needs_init = True
            try:
                self._reinit_pending(now, result)
                self._write_goals()
                for servo in self.servos:
                    servo.fresh = False
                    if servo.online and not servo.needs_init:
                        self._read_cycle(servo, now, result)
                self._reping_offline(now, result)
            except PortLost as exc:
                self._was_open = False
                self.port_losses += 1
                result.events.append(("warn", f"port {transport.url} lost ({exc}); reopening with backoff"))
                result.port_open = False
            self.cycles += 1
        result.fresh = [s for s in self.servos if s.fresh]
        return result

    def _reinit_pending(self, now: float, result: CycleResult) -> None:
        ready = []
        for servo in self.servos:
            if not servo.needs_init:
                continue
            try:
                self._init_servo(servo)
                ready.append(servo)
            except (BusError, DriverError) as exc:
                servo.needs_init = False
                self._mark_offline(servo, now, result, f"re-initialisation failed: {exc}")
        if ready:
            self._enable_torque(ready)

    def _write_goals(self) -> None:
        goals = {
            sid: ax12.goal_bytes(t, v)
            for sid, (t, v) in self._pending.items()
            if self.by_id(sid).online and not self.by_id(sid).needs_init
        }
        if goals:
            self.bus.sync_write(ax12.GOAL_POSITION, goals)
            for sid in goals:
                del self._pending[sid]

    def _read_state(self, servo: JointServo) -> None:
        state = self.bus.read_state(servo.joint.servo_id)
        joint = servo.joint
        servo.position_ticks = state.position
        servo.position = ax12.ticks_to_rad(state.position, joint.offset, joint.direction)
        servo.velocity = ax12.present_speed_to_rad_s(state.speed_raw, joint.direction)
        servo.effort = ax12.load_to_fraction(state.load_raw, joint.direction)
        servo.error = state.error
        servo.fresh = True

    def _read_cycle(self, servo: JointServo, now: float, result: CycleResult) -> None:
        previous_error = servo.error
        try:
            self._read_state(servo)
        except BusError as exc:
            servo.consecutive_failures += 1
            if isinstance(exc, NoReply):
                servo.no_reply += 1
            else:
                servo.corrupt += 1
            if servo.consecutive_failures >= self.settings.offline_after:
                self._mark_offline(servo, now, result, f"{servo.consecutive_failures} failed reads in a row")
            return
        servo.consecutive_failures = 0
        servo.reads_ok += 1
        new_bits = servo.error & ~previous_error
        if new_bits:
            result.events.append(
                ("warn", f"{servo.joint.name} (id {servo.joint.servo_id}) reports {error_names(new_bits)}")
            )
        if servo.error & ErrorBit.OVERLOAD and servo.torque_restore_at is None:
            # Alarm shutdown dropped the torque limit to 0. Back the goal off to where the joint
            # is, then give the torque back after a pause, so the servo is not left pushing the stop.
            servo.overloads += 1
            self._pending[servo.joint.servo_id] = (servo.position_ticks, 0)
            servo.torque_restore_at = now + self.settings.overload_recovery_s
        if servo.torque_restore_at is not None and now >= servo.torque_restore_at:
            sid = servo.joint.servo_id
            try:
                self.bus.write(
                    sid,
                    ax12.TORQUE_LIMIT,
                    ax12.u16_bytes(servo.max_torque),
                    expect_reply=servo.replies_to_writes,
                )
                servo.torque_restore_at = None
                result.events.append(("info", f"{servo.joint.name} (id {sid}): torque limit restored"))
            except BusError:
                servo.torque_restore_at = now + self.settings.overload_recovery_s

    def _mark_offline(self, servo: JointServo, now: float, result: CycleResult, why: str) -> None:
        if servo.online:
            result.events.append(
                (
                    "error",
                    f"{servo.joint.name} (id {servo.joint.servo_id}) offline: {why}; re-pinging every "
                    f"{self.settings.reping_period_s} s",
                )
            )
        servo.online = False
        servo.fresh = False
        servo.last_ping = now

    def _reping_offline(self, now: float, result: CycleResult) -> None:
        for servo in self.servos:
            if servo.online or now - servo.last_ping < self.settings.reping_period_s:
                continue
            servo.last_ping = now
            if self.bus.ping(servo.joint.servo_id) is not None:
                servo.needs_init = True
                servo.online = True
                servo.consecutive_failures = 0
                result.events.append(("info", f"{servo.joint.name} (id {servo.joint.servo_id}) answers again"))

    def close(self) -> None:
        """Release the port."""
        with self._lock:
            self.bus.transport.close()


class DynamixelDriver(Node):
    """ROS edge of the servo chain: parameters, ``joint_commands`` in, ``joint_states`` and diagnostics out."""

    def __init__(self) -> None:
        super().__init__("dynamixel_driver")
        p = self.declare_parameter
        port = p(
            "port",
            "sim",
            descriptor(
                "Serial device (/dev/ttyUSB0), pyserial URL (socket://127.0.0.1:PORT) or 'sim' for the built-in "
                "simulated AX-12A chain"
            ),
        ).value
        baud = p("baud", 1_000_000, descriptor("Bus baud rate", int_range=(9600, 3_000_000))).value
        rate_hz = p(
            "rate_hz", 50.0, descriptor("Bus cycles (and joint_states) per second", float_range=(1.0, 1000.0))
        ).value
        robot_file = p(
            "robot_description",
            "",
            descriptor(
                "Robot description YAML (ids, joint names, offsets, directions, limits); '' = config/robot.yaml"
            ),
        ).value
        latency = p(
            "adapter_latency_s",
            0.005,
            descriptor(
                "Worst-case USB adapter latency added to every reply deadline (FTDI with a 1 ms latency timer: "
                "about 0.002)",
                float_range=(0.0, 0.1),
            ),
        ).value
        margin = p(
            "reply_margin_s", 0.002, descriptor("Extra slack on every reply deadline", float_range=(0.0, 0.1))
        ).value
        settings = ChainSettings(
            offline_after=p(
                "offline_after",
                10,
                descriptor("Consecutive failed reads that put a servo offline", int_range=(1, 1000)),
            ).value,
            reping_period_s=p(
                "reping_period_s",
                1.0,
                descriptor("How often an offline servo is pinged", float_range=(0.05, 60.0)),
            ).value,
            overload_recovery_s=p(
                "overload_recovery_s",
                0.5,
                descriptor(
                    "Pause after an overload alarm before the torque limit is restored",
                    float_range=(0.0, 10.0),
                ),
            ).value,
            default_velocity=p(
                "default_velocity",
                0.0,
                descriptor(
                    "Joint speed (rad/s) for commands without velocity; 0 = the servo's maximum",
                    float_range=(0.0, 12.0),
                ),
            ).value,
            startup_ping_attempts=p(
                "startup_ping_attempts",
                3,
                descriptor("Pings per servo at start before it counts as missing", int_range=(1, 100)),
            ).value,
        )
        sim_config = p(
            "sim_config",
            "",
            descriptor("port:=sim only: simulated chain YAML (wiring, mounting, stops); '' = config/sim_robot.yaml"),
        ).value
        rtf = p(
            "real_time_factor",
            1.0,
            descriptor("port:=sim only: simulated seconds per wall second", float_range=(0.01, 100.0)),
        ).value
        publish_clock = p(
            "publish_clock", False, descriptor("port:=sim only: publish the simulation's time on /clock")
        ).value
        diag_period = p(
            "diagnostics_period_s",
            1.0,
            descriptor("Period of the diagnostics message", float_range=(0.1, 60.0)),
        ).value

        try:
            self.robot = RobotDescription.load(robot_file or None)
        except (OSError, ValueError) as exc:
            raise DriverError(f"parameter robot_description: {exc}") from exc

        self._sim_clock = None
        url = port
        if port == "sim":
            url = self._start_simulation(sim_config, rtf, publish_clock)
        transport = SerialTransport(url, baud=baud, adapter_latency_s=latency, reply_margin_s=margin)
        try:
            transport.open()
        except TransportError as exc:
            raise DriverError(f"parameter port: {exc}") from exc
        self.chain = ServoChain(ServoBus(transport), self.robot.joints, settings)
        try:
            self.chain.start()
        except BusError as exc:
            self.chain.close()
            raise DriverError(f"servo set-up failed: {exc}") from exc
        except DriverError:
            self.chain.close()
            raise
        self.get_logger().info(
            f"driving {len(self.robot.joints)} servos on {url} at {baud} baud, {rate_hz:g} Hz; torque on"
        )

        self._states_pub = self.create_publisher(JointState, "joint_states", 10)
        self._diag_pub = self.create_publisher(DiagnosticArray, "diagnostics", 10)
        self.create_subscription(
            JointState,
            "joint_commands",
            self._on_command,
            10,
        )
        self._cycle_times: list[float] = []
        self.create_timer(1.0 / rate_hz, self._on_cycle)
        self.create_timer(
            diag_period,
            self._on_diagnostics,
            clock=Clock(clock_type=ClockType.STEADY_TIME),
        )

    def _start_simulation(self, sim_config: str, rtf: float, publish_clock: bool) -> str:
        from bhr_driver import sim
        from bhr_driver.sim.chain import SimChain, SimClock, load_sim_config
        from bhr_driver.sim.ros_outputs import SimOutputs

        try:
            config = load_sim_config(sim_config or None)
        except (OSError, ValueError) as exc:
            raise DriverError(f"parameter sim_config: {exc}") from exc
        self._sim_clock = SimClock(real_time_factor=rtf)
        self.sim_chain = SimChain(config, clock=self._sim_clock)
        name = f"dynamixel_driver-{os.getpid()}"
        sim.register_chain(name, self.sim_chain)
        # The chain lives in this process, so this process publishes its clock and ground truth.
        self.sim_outputs = SimOutputs(self, self.sim_chain, self._sim_clock, publish_clock, 100.0)
        return f"bhrsim://{name}"

    def _on_command(self, msg: JointState) -> None:
        rejection, clamped = self.chain.command(list(msg.name), list(msg.position), list(msg.velocity))
        if rejection is not None:
            self.get_logger().warning(f"joint_commands rejected: {rejection}")
        elif clamped:
            self.get_logger().debug(f"joint_commands: targets clamped to the limits for {clamped}")

    def _on_cycle(self) -> None:
        result = self.chain.cycle()
        self._cycle_times.append(time.monotonic())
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
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.name = [s.joint.name for s in result.fresh]
        msg.position = [s.position for s in result.fresh]
        msg.velocity = [s.velocity for s in result.fresh]
        msg.effort = [s.effort for s in result.fresh]
        self._states_pub.publish(msg)

    def _on_diagnostics(self) -> None:
        now = time.monotonic()
        recent = [t for t in self._cycle_times if now - t <= 5.0]
        self._cycle_times = recent
        rate = (len(recent) - 1) / (recent[-1] - recent[0]) if len(recent) > 1 and recent[-1] > recent[0] else 0.0
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        transport = self.chain.bus.transport
        bus = DiagnosticStatus(name=f"{self.get_name()}: bus", hardware_id=transport.url)
        bus.level = DiagnosticStatus.OK if transport.is_open else DiagnosticStatus.ERROR
        bus.message = f"{rate:.1f} cycles/s" if transport.is_open else "port lost, reopening"
        bus.values = _key_values(
            cycles=self.chain.cycles,
            rate_hz=round(rate, 2),
            port_losses_seen_by_driver=self.chain.port_losses,
            **vars(transport.stats),
        )
        array.status.append(bus)
        for servo in self.chain.servos:
            status = DiagnosticStatus(
                name=f"{self.get_name()}: {servo.joint.name}",
                hardware_id=f"{transport.url}#id{servo.joint.servo_id}",
            )
            if not servo.online:
                status.level, status.message = DiagnosticStatus.ERROR, "offline"
            elif servo.error:
                status.level, status.message = DiagnosticStatus.WARN, ", ".join(error_names(servo.error))
            elif not servo.fresh:
                status.level, status.message = DiagnosticStatus.STALE, "no fresh reading this cycle"
            else:
                status.level, status.message = DiagnosticStatus.OK, "ok"
            status.values = _key_values(
                servo_id=servo.joint.servo_id,
                reads_ok=servo.reads_ok,
                no_reply=servo.no_reply,
                corrupt=servo.corrupt,
                consecutive_failures=servo.consecutive_failures,
                overloads=servo.overloads,
                goals_clamped=servo.goals_clamped,
                error_bits=servo.error,
                position_ticks=servo.position_ticks,
            )
            array.status.append(status)
        self._diag_pub.publish(array)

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


def _key_values(**values: object) -> list[KeyValue]:
    return [KeyValue(key=k, value=str(v)) for k, v in values.items()]


def main(args: list[str] | None = None) -> None:
    """Run the driver until SIGINT/SIGTERM; torque is switched off on the way out."""
    # Single-threaded on purpose: rclpy's MultiThreadedExecutor busy-spins on ROS-time timers under
    # use_sim_time (measured: a full core, timers at a tenth of their rate). A bus cycle takes a few ms,
    # so commands, parameters and diagnostics still get most of every period.
    run_node(DynamixelDriver, args=args, cleanup=lambda node: node.shutdown_hardware())


if __name__ == "__main__":
    main()
