"""The driver's sync loop, ROS-free: the configured servos on one bus, their start-up, cycle and faults.

One cycle = one SYNC_WRITE of the pending goals, then one READ(36, 6) per online servo (Protocol 1.0 has
no SYNC_READ, the AX-12A no BULK_READ), then a PING of each offline servo that is due. Commands are queued
by joint name and clamped to the limits here, before they reach the wire. Sits on top of
``protocol -> ax12 -> transport -> bus``; the ``dynamixel_driver`` node only converts messages.
See docs/design.md, "Robot I/O".
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

from bhr_driver import ax12
from bhr_driver.bus import BusError, CorruptReply, NoReply, ServoBus
from bhr_driver.diagnostics import RateMeter, Status
from bhr_driver.params import StartupError
from bhr_driver.protocol import ErrorBit, error_names
from bhr_driver.robot_model import JointSpec
from bhr_driver.transport import PortLost, TransportError

__all__ = ["ChainSettings", "CycleResult", "CycleSchedule", "DriverError", "JointServo", "ServoChain"]


class DriverError(StartupError):
    """The driver cannot start: the message says what is missing."""


class CycleSchedule:
    """Bus cycles due at a fixed rate on the caller's clock; a late tick catches up instead of losing its cycle.

    Cycle k is due at ``t0 + k * period`` from the first tick ``t0`` (within half a period, the timer's jitter).
    :meth:`due` says how many cycles to run now: 0 before the next one is due, 1 on time, and for a tick that came
    a period or more late (a loaded
    machine delayed the process, or the simulation's ``/clock`` jumped) every cycle missed, up to
    ``max_catch_up``; cycles further behind are skipped and counted in :attr:`skipped`. A timer that drops
    its missed periods (rcl's do) then still gives ``rate`` cycles per second of its clock. A clock that goes
    back (a simulation restarted) starts the schedule again.

    Parameters
    ----------
    period_ns : int
        Time between cycles on the caller's clock (ns).
    max_catch_up : int
        Most cycles one tick runs (the bus needs about 3 ms a cycle, so 3 fit in one 20 ms period).
    """

    def __init__(self, period_ns: int, max_catch_up: int = 3) -> None:
        if period_ns <= 0 or max_catch_up < 1:
            raise ValueError(f"need period_ns > 0 and max_catch_up >= 1, got {period_ns}, {max_catch_up}")
        self.period_ns = int(period_ns)
        self.max_catch_up = int(max_catch_up)
        self.skipped = 0
        self.caught_up = 0
        self._next: int | None = None

    def due(self, now_ns: int) -> int:
        """How many cycles to run at ``now_ns``; the schedule moves past them."""
        if self._next is None or now_ns < self._next - 2 * self.period_ns:
            self._next = now_ns  # the first tick, or the clock went back
        # Half a period of slack: a tick a little early (timer jitter around the first tick's phase) is on time.
        slack = self.period_ns // 2
        if now_ns < self._next - slack:
            return 0
        behind = (now_ns - self._next + slack) // self.period_ns + 1
        self._next += behind * self.period_ns
        run = min(behind, self.max_catch_up)
        self.caught_up += run - 1
        self.skipped += behind - run
        return run

    def set_period(self, period_ns: int) -> None:
        """A new rate from the next cycle on (``ros2 param set rate_hz``)."""
        if period_ns <= 0:
            raise ValueError(f"need period_ns > 0, got {period_ns}")
        if self._next is not None:
            self._next += period_ns - self.period_ns
        self.period_ns = int(period_ns)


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

    def readings(self) -> tuple[list[str], list[float], list[float], list[float]]:
        """Names, positions (rad), velocities (rad/s) and efforts (signed load, -1..1) of the joints read fresh."""
        return (
            [s.joint.name for s in self.fresh],
            [s.position for s in self.fresh],
            [s.velocity for s in self.fresh],
            [s.effort for s in self.fresh],
        )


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
        self.cycle_rate = RateMeter(window_s=5.0)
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
        joint = servo.joint
        try:
            ax12.goal_tick_range(joint.min, joint.max, servo.cw_limit, servo.ccw_limit, joint.offset, joint.direction)
        except ValueError as exc:
            # Refused before torque comes on: every command to this joint would otherwise fail.
            raise DriverError(
                f"servo id {sid} ({joint.name}): its software limits {math.degrees(joint.min):.1f}.."
                f"{math.degrees(joint.max):.1f} deg (robot description) and its angle limits {servo.cw_limit}.."
                f"{servo.ccw_limit} ticks leave no goal it may take ({exc}); fix the robot description's limits "
                "or the servo's CW/CCW angle limits"
            ) from None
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
        self.cycle_rate.tick(now)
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
            try:
                answered = self.bus.ping(servo.joint.servo_id) is not None
            except CorruptReply as exc:
                # A garbled answer (a late reply of an earlier read, noise on the line) is not the servo back:
                # it stays offline until a clean ping, and the driver keeps running.
                result.events.append(("warn", f"{servo.joint.name} re-ping: {exc}; still offline"))
                continue
            if answered:
                servo.needs_init = True
                servo.online = True
                servo.consecutive_failures = 0
                result.events.append(("info", f"{servo.joint.name} (id {servo.joint.servo_id}) answers again"))

    # -- diagnostics ------------------------------------------------------------------------------
    def health(self, now: float | None = None) -> list[Status]:
        """The bus's status and one per servo: offline, an error bit set, stale this cycle, or ok."""
        now = time.monotonic() if now is None else now
        rate = self.cycle_rate.rate(now)
        transport = self.bus.transport
        statuses = [
            Status(
                "bus",
                transport.url,
                "ok" if transport.is_open else "error",
                f"{rate:.1f} cycles/s" if transport.is_open else "port lost, reopening",
                {
                    "cycles": self.cycles,
                    "rate_hz": round(rate, 2),
                    "port_losses_seen_by_driver": self.port_losses,
                    **vars(transport.stats),
                },
            )
        ]
        for servo in self.servos:
            if not servo.online:
                level, message = "error", "offline"
            elif servo.error:
                level, message = "warn", ", ".join(error_names(servo.error))
            elif not servo.fresh:
                level, message = "stale", "no fresh reading this cycle"
            else:
                level, message = "ok", "ok"
            counters = {
                "servo_id": servo.joint.servo_id,
                "reads_ok": servo.reads_ok,
                "no_reply": servo.no_reply,
                "corrupt": servo.corrupt,
                "consecutive_failures": servo.consecutive_failures,
                "overloads": servo.overloads,
                "goals_clamped": servo.goals_clamped,
                "error_bits": servo.error,
                "position_ticks": servo.position_ticks,
            }
            statuses.append(
                Status(servo.joint.name, f"{transport.url}#id{servo.joint.servo_id}", level, message, counters)
            )
        return statuses

    def close(self) -> None:
        """Release the port."""
        with self._lock:
            self.bus.transport.close()
