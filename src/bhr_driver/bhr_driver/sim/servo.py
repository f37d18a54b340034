"""One simulated Dynamixel AX-12A: Protocol 1.0 instruction semantics and motion over its control table.

Written from the AX-12A e-Manual, independent of the driver's codec (``bhr_driver.protocol`` /
``bhr_driver.ax12``); the register map, codes and units are in :mod:`bhr_driver.sim.control_table`.
Motion model, all time from the caller in simulated seconds (no sleeps):

* joint mode, torque on: the position follows the goal as a first-order lag ``tau``, speed clipped to the
  moving speed (0 = none) and the no-load speed; wheel mode (both angle limits 0): speed from the moving
  speed register (bit 10 = CW); never past the joint's mechanical stops (through the mounting) or 0..1023;
* load (0..1023 = fraction of maximum torque, bit 10 = CW): ``free_load_fraction * 1023 * |v| / v_no_load``
  moving; ``torque_limit * clip((|e| - margin) / slope, 0, 1)`` pushing into a stop (``e`` the goal error);
  0 holding, limp or with torque off (no gravity);
* overload: ``overload_trip_s`` at maximum load sets the overload bit; with alarm shutdown bit 5 the torque
  limit drops to 0 and the bit stays until it is rewritten, otherwise it clears when the push ends;
* temperature and voltage are configured constants; their alarm bits follow the control table's limits;
* imperfections (both 0 by default): ``position_noise_ticks``, the standard deviation of Gaussian noise on every
  READ of the present position (rounded to ticks; the shaft itself is where the model says), and
  ``dead_band_ticks``, the play of the position loop: once within this many ticks of the goal the servo stops
  correcting, so the shaft rests up to that far short of the goal, on the side it came from.

See docs/design.md, "Deliberate pairs" and "Simulation and time".
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

from bhr_driver.sim.control_table import (
    ACTION,
    ADDR_ALARM_SHUTDOWN,
    ADDR_BAUD_RATE,
    ADDR_CCW_ANGLE_LIMIT,
    ADDR_CCW_MARGIN,
    ADDR_CCW_SLOPE,
    ADDR_CW_ANGLE_LIMIT,
    ADDR_CW_MARGIN,
    ADDR_CW_SLOPE,
    ADDR_GOAL_POSITION,
    ADDR_ID,
    ADDR_LOCK,
    ADDR_MAX_TORQUE,
    ADDR_MAX_VOLTAGE,
    ADDR_MIN_VOLTAGE,
    ADDR_MOVING,
    ADDR_MOVING_SPEED,
    ADDR_PRESENT_LOAD,
    ADDR_PRESENT_POSITION,
    ADDR_PRESENT_SPEED,
    ADDR_PRESENT_TEMPERATURE,
    ADDR_PRESENT_VOLTAGE,
    ADDR_REGISTERED,
    ADDR_RETURN_DELAY,
    ADDR_STATUS_RETURN_LEVEL,
    ADDR_TEMPERATURE_LIMIT,
    ADDR_TORQUE_ENABLE,
    ADDR_TORQUE_LIMIT,
    DIRECTION_BIT,
    EEPROM_END,
    ERR_ANGLE_LIMIT,
    ERR_CHECKSUM,
    ERR_INSTRUCTION,
    ERR_OVERHEATING,
    ERR_OVERLOAD,
    ERR_RANGE,
    ERR_VOLTAGE,
    ITEM_AT,
    ITEMS,
    PING,
    READ,
    REG_WRITE,
    RESET,
    RPM_PER_SPEED_UNIT,
    SYNC_WRITE,
    TABLE_SIZE,
    WRITE,
    Item,
    physical_deg_to_ticks,
    rpm_to_ticks_per_s,
    status_packet,
    ticks_to_physical_deg,
)


@dataclass
class GoalRecord:
    """Every goal position value that arrived on the wire for one servo (before any clamping).

    Lets tests prove that the driver never sent a goal outside its limits.
    """

    count: int = 0
    min: int | None = None
    max: int | None = None
    last: int | None = None

    def add(self, value: int) -> None:
        """Record one received goal position value."""
        self.count += 1
        self.min = value if self.min is None else min(self.min, value)
        self.max = value if self.max is None else max(self.max, value)
        self.last = value


class SimServo:
    """A simulated AX-12A servo: control table, instruction execution and a motion model.

    Parameters
    ----------
    servo_id : int
        ID at power-on (0..253).
    joint : str
        Name of the physical joint the servo turns (ground truth only).
    mirrored : bool
        Mounted turning the opposite way: ``physical_angle = -(ticks - 512) * 300 / 1023`` degrees.
    stops_deg : tuple of float
        Mechanical stops of the physical joint, degrees ``(low, high)``.
    initial_deg : float
        Physical joint angle at power-on, degrees.
    no_load_speed_rpm : float
        Speed cap of the motor.
    time_constant_s : float
        First-order lag of the position loop.
    overload_trip_s : float
        Time at maximum load before the overload alarm trips.
    temperature_c : int
        Present temperature (constant).
    voltage_v : float
        Present input voltage (constant).
    free_load_fraction : float
        Present load at no-load speed in free motion, as a fraction of the maximum torque.
    baud_register : int
        Baud rate register at power-on.
    t0 : float
        Simulated time of power-on, seconds.
    position_noise_ticks : float
        Standard deviation of the noise on each READ of the present position, ticks (0 = exact).
    dead_band_ticks : float
        The servo stops correcting once within this many ticks of its goal (0 = it settles on the goal).
    noise_seed : int or str
        Seed of the read noise generator.
    """

    #: Longest physics step; the lag is integrated exactly, the speed clip and the stops to this step.
    MAX_STEP_S = 0.001

    def __init__(
        self,
        servo_id: int,
        *,
        joint: str = "",
        mirrored: bool = False,
        stops_deg: tuple[float, float] = (-150.0, 150.0),
        initial_deg: float = 0.0,
        no_load_speed_rpm: float = 59.0,
        time_constant_s: float = 0.03,
        overload_trip_s: float = 0.3,
        temperature_c: int = 32,
        voltage_v: float = 12.0,
        free_load_fraction: float = 0.1,
        baud_register: int = 1,
        t0: float = 0.0,
        position_noise_ticks: float = 0.0,
        dead_band_ticks: float = 0.0,
        noise_seed: int | str = 0,
    ) -> None:
        if not 0 <= servo_id <= 253:
            raise ValueError(f"servo id must be in 0..253, got {servo_id}")
        if time_constant_s <= 0 or no_load_speed_rpm <= 0 or overload_trip_s < 0:
            raise ValueError("time_constant_s and no_load_speed_rpm must be > 0, overload_trip_s >= 0")
        if not position_noise_ticks >= 0 or not dead_band_ticks >= 0:
            raise ValueError("position_noise_ticks and dead_band_ticks must be >= 0")
        self.position_noise_ticks = float(position_noise_ticks)
        self.dead_band_ticks = float(dead_band_ticks)
        self._noise_rng = random.Random(noise_seed)
        self.joint = joint
        self.mirrored = bool(mirrored)
        self.no_load_speed_rpm = float(no_load_speed_rpm)
        self.time_constant_s = float(time_constant_s)
        self.overload_trip_s = float(overload_trip_s)
        self.free_load_fraction = float(free_load_fraction)
        self.temperature_c = int(temperature_c)
        self.voltage_v = float(voltage_v)
        a, b = (physical_deg_to_ticks(d, self.mirrored) for d in stops_deg)
        # The potentiometer only covers 0..1023, so a stop beyond it is the end of the pot's range.
        self.stop_ticks = (max(0.0, min(a, b)), min(1023.0, max(a, b)))
        pos = physical_deg_to_ticks(initial_deg, self.mirrored)
        if not self.stop_ticks[0] - 1e-9 <= pos <= self.stop_ticks[1] + 1e-9:
            raise ValueError(f"servo {servo_id}: initial_deg {initial_deg} lies outside its stops {stops_deg}")
        self.position = pos  # float ticks (the true shaft angle)
        self.velocity = 0.0  # ticks/s
        self.load = 0.0  # signed fraction of max torque, + = CCW
        self.goals = GoalRecord()
        self.instruction_counts: dict[int, int] = {}
        self._t = float(t0)
        self._stall_s = 0.0
        self._overload = False
        self._registered: tuple[int, bytes] | None = None
        self.table = bytearray(TABLE_SIZE)
        self._power_on(servo_id, baud_register)

    # --- control table ---------------------------------------------------------------------------------
    def _power_on(self, servo_id: int, baud_register: int) -> None:
        """Factory table with the given ID and baud; RAM initialised as a real servo does at power-on."""
        self.table[:] = bytes(TABLE_SIZE)
        for it in ITEMS:
            self._set(it.address, it.size, it.default)
        self._set(ADDR_ID, 1, servo_id)
        self._set(ADDR_BAUD_RATE, 1, baud_register)
        # At power-on the torque limit is copied from max torque and the goal is the present position,
        # so enabling torque does not make the servo jump.
        self._set(ADDR_TORQUE_LIMIT, 2, self.get(ADDR_MAX_TORQUE, 2))
        self._set(ADDR_GOAL_POSITION, 2, self._position_ticks())
        self._registered = None
        self._overload = False
        self._stall_s = 0.0
        self._refresh_state()

    def _set(self, address: int, size: int, value: int) -> None:
        self.table[address : address + size] = int(value).to_bytes(size, "little")

    def get(self, address: int, size: int = 1) -> int:
        """Value of ``size`` little-endian bytes of the control table at ``address``."""
        return int.from_bytes(self.table[address : address + size], "little")

    @property
    def id(self) -> int:
        """Current ID (address 3)."""
        return self.table[ADDR_ID]

    @property
    def baud_register(self) -> int:
        """Current baud rate register (address 4)."""
        return self.table[ADDR_BAUD_RATE]

    @property
    def return_delay_s(self) -> float:
        """Delay before a status packet: address 5 times 2 microseconds."""
        return self.table[ADDR_RETURN_DELAY] * 2e-6

    @property
    def status_return_level(self) -> int:
        """Address 16: 0 = answer PING only, 1 = PING and READ, 2 = all instructions."""
        return self.table[ADDR_STATUS_RETURN_LEVEL]

    @property
    def wheel_mode(self) -> bool:
        """Both angle limits 0 select endless turn (wheel mode)."""
        return self.get(ADDR_CW_ANGLE_LIMIT, 2) == 0 and self.get(ADDR_CCW_ANGLE_LIMIT, 2) == 0

    @property
    def overload(self) -> bool:
        """True while the overload alarm is active."""
        return self._overload

    def physical_angle_rad(self) -> float:
        """Ground-truth physical joint angle in radians."""
        return math.radians(ticks_to_physical_deg(self.position, self.mirrored))

    def _position_ticks(self) -> int:
        return int(min(1023, max(0, round(self.position))))

    def alarm_bits(self) -> int:
        """Persistent condition bits that every status packet carries."""
        bits = 0
        volts10 = round(self.voltage_v * 10)
        if not self.table[ADDR_MIN_VOLTAGE] <= volts10 <= self.table[ADDR_MAX_VOLTAGE]:
            bits |= ERR_VOLTAGE
        if self.temperature_c > self.table[ADDR_TEMPERATURE_LIMIT]:
            bits |= ERR_OVERHEATING
        if self._overload:
            bits |= ERR_OVERLOAD
        return bits

    def _refresh_state(self) -> None:
        """Copy the physical state into the read-only RAM items."""
        self._set(ADDR_PRESENT_POSITION, 2, self._position_ticks())
        rpm = abs(self.velocity) / rpm_to_ticks_per_s(1.0)
        speed = min(1023, round(rpm / RPM_PER_SPEED_UNIT))
        if self.velocity < 0 and speed:
            speed |= DIRECTION_BIT
        self._set(ADDR_PRESENT_SPEED, 2, speed)
        load = min(1023, round(abs(self.load) * 1023))
        if self.load < 0 and load:
            load |= DIRECTION_BIT
        self._set(ADDR_PRESENT_LOAD, 2, load)
        self._set(ADDR_PRESENT_VOLTAGE, 1, min(255, max(0, round(self.voltage_v * 10))))
        self._set(ADDR_PRESENT_TEMPERATURE, 1, min(255, max(0, self.temperature_c)))
        self._set(ADDR_REGISTERED, 1, 1 if self._registered is not None else 0)
        self._set(ADDR_MOVING, 1, 1 if self._is_moving() else 0)

    def _is_moving(self) -> bool:
        if abs(self.velocity) > 1.0:  # more than ~1 tick/s
            return True
        if self._limp() or self.wheel_mode:
            return False
        err = self.get(ADDR_GOAL_POSITION, 2) - self.position
        margin = self.table[ADDR_CCW_MARGIN] if err > 0 else self.table[ADDR_CW_MARGIN]
        blocked = (err > 0 and self.position >= self.stop_ticks[1]) or (err < 0 and self.position <= self.stop_ticks[0])
        return abs(err) > max(margin, 0.5, self.dead_band_ticks) and not blocked

    # --- physics ----------------------------------------------------------------------------------------
    def _limp(self) -> bool:
        return self.table[ADDR_TORQUE_ENABLE] == 0 or self.get(ADDR_TORQUE_LIMIT, 2) == 0

    def _max_speed(self) -> float:
        """Speed cap in ticks/s from the moving speed register and the no-load speed."""
        cap = rpm_to_ticks_per_s(self.no_load_speed_rpm)
        units = self.get(ADDR_MOVING_SPEED, 2) & 0x3FF
        if units == 0:
            return cap
        return min(cap, rpm_to_ticks_per_s(units * RPM_PER_SPEED_UNIT))

    def advance(self, t: float) -> None:
        """Advance the motion model to simulated time ``t`` (seconds); earlier times are ignored."""
        dt_total = t - self._t
        if dt_total <= 0:
            return
        self._t = t
        while dt_total > 1e-12:
            dt = min(self.MAX_STEP_S, dt_total)
            dt_total -= dt
            if self._step(dt):
                # Settled: nothing changes until a new instruction arrives.
                break
        self._refresh_state()

    def _rest(self) -> bool:
        """Nothing drives the shaft (limp, or inside the dead band): it stays, unloaded; returns True (at rest)."""
        self.velocity = 0.0
        self.load = 0.0
        self._stall_s = 0.0
        if self._overload and self.table[ADDR_ALARM_SHUTDOWN] & ERR_OVERLOAD == 0:
            self._overload = False
        return True

    def _step(self, dt: float) -> bool:
        """One physics step; returns True when the servo is at rest and will stay so."""
        lo, hi = self.stop_ticks
        if self._limp():
            return self._rest()
        torque_limit = self.get(ADDR_TORQUE_LIMIT, 2) / 1023.0
        vmax = self._max_speed()
        goal = float(self.get(ADDR_GOAL_POSITION, 2))
        p0 = self.position
        if self.wheel_mode:
            raw = self.get(ADDR_MOVING_SPEED, 2)
            v_cmd = min(vmax, rpm_to_ticks_per_s((raw & 0x3FF) * RPM_PER_SPEED_UNIT))
            v_cmd = -v_cmd if raw & DIRECTION_BIT else v_cmd
            p1 = p0 + v_cmd * dt
            push = 1.0 if v_cmd > 0 else -1.0 if v_cmd < 0 else 0.0
            push_mag = torque_limit if v_cmd else 0.0
        else:
            err = goal - p0
            if self.dead_band_ticks > 0 and abs(err) <= self.dead_band_ticks:
                # Inside the play of the position loop nothing drives the shaft: it rests where it is.
                return self._rest()
            if abs(err) / self.time_constant_s <= vmax:
                # Inside the linear region the lag is integrated exactly.
                p1 = goal - err * math.exp(-dt / self.time_constant_s)
            else:
                p1 = p0 + math.copysign(vmax * dt, err)
                # Do not overshoot into the linear region's far side within one step.
                if (goal - p1) * err < 0:
                    p1 = goal
            push = 1.0 if err > 0 else -1.0 if err < 0 else 0.0
            margin = self.table[ADDR_CCW_MARGIN] if err > 0 else self.table[ADDR_CW_MARGIN]
            slope = max(1, self.table[ADDR_CCW_SLOPE] if err > 0 else self.table[ADDR_CW_SLOPE])
            push_mag = torque_limit * min(1.0, max(0.0, (abs(err) - margin) / slope))
        blocked = False
        if p1 >= hi:
            p1, blocked = hi, push > 0
        elif p1 <= lo:
            p1, blocked = lo, push < 0
        self.velocity = (p1 - p0) / dt
        self.position = p1
        v_free = rpm_to_ticks_per_s(self.no_load_speed_rpm)
        if blocked:
            self.load = push * push_mag
        else:
            self.load = self.free_load_fraction * self.velocity / v_free
        saturated = blocked and push_mag >= torque_limit - 1e-9 and torque_limit > 0
        if saturated:
            self._stall_s += dt
            if self._stall_s >= self.overload_trip_s - 1e-12:
                self._overload = True
                if self.table[ADDR_ALARM_SHUTDOWN] & ERR_OVERLOAD:
                    self._set(ADDR_TORQUE_LIMIT, 2, 0)
                    self.velocity = 0.0
                    self.load = 0.0
        else:
            self._stall_s = 0.0
            if self._overload and self.table[ADDR_ALARM_SHUTDOWN] & ERR_OVERLOAD == 0:
                self._overload = False
        if self.wheel_mode:
            return False
        at_rest = abs(goal - self.position) < 1e-3 and not blocked
        if at_rest:
            self.position = goal
            self.velocity = 0.0
            self.load = 0.0
        return at_rest

    # --- instructions -----------------------------------------------------------------------------------
    def _validate_write(self, address: int, data: bytes) -> tuple[int, bytearray | None]:
        """Dry-run a write: returns (error bits, new table) or (ERR_RANGE, None) if it must be rejected."""
        if not data or address + len(data) > TABLE_SIZE:
            return ERR_RANGE, None
        new = bytearray(self.table)
        touched: set[Item] = set()
        for i, byte in enumerate(data):
            it = ITEM_AT.get(address + i)
            if it is None or not it.writable:
                return ERR_RANGE, None
            if self.table[ADDR_LOCK] and it.address < EEPROM_END:
                return ERR_RANGE, None  # EEPROM locked until power-off
            new[address + i] = byte
            touched.add(it)
        for it in touched:
            value = int.from_bytes(new[it.address : it.address + it.size], "little")
            if not it.low <= value <= it.high:
                return ERR_RANGE, None
        if self.table[ADDR_LOCK] and new[ADDR_LOCK] == 0:
            return ERR_RANGE, None  # once locked, only a power cycle unlocks
        cw = int.from_bytes(new[ADDR_CW_ANGLE_LIMIT : ADDR_CW_ANGLE_LIMIT + 2], "little")
        ccw = int.from_bytes(new[ADDR_CCW_ANGLE_LIMIT : ADDR_CCW_ANGLE_LIMIT + 2], "little")
        if cw > ccw:
            return ERR_RANGE, None
        wheel = cw == 0 and ccw == 0
        speed = int.from_bytes(new[ADDR_MOVING_SPEED : ADDR_MOVING_SPEED + 2], "little")
        if not wheel and speed > 1023:
            return ERR_RANGE, None
        error = 0
        if not wheel and any(it.address == ADDR_GOAL_POSITION for it in touched):
            goal = int.from_bytes(new[ADDR_GOAL_POSITION : ADDR_GOAL_POSITION + 2], "little")
            if not cw <= goal <= ccw:
                # Out-of-limit goals are flagged and clamped into the limits (e-Manual, angle limit error).
                error |= ERR_ANGLE_LIMIT
                new[ADDR_GOAL_POSITION : ADDR_GOAL_POSITION + 2] = min(ccw, max(cw, goal)).to_bytes(2, "little")
        return error, new

    def _record_goal(self, address: int, data: bytes) -> None:
        if address <= ADDR_GOAL_POSITION + 1 and address + len(data) > ADDR_GOAL_POSITION:
            new = bytearray(self.table[ADDR_GOAL_POSITION : ADDR_GOAL_POSITION + 2])
            for i, byte in enumerate(data):
                if ADDR_GOAL_POSITION <= address + i <= ADDR_GOAL_POSITION + 1:
                    new[address + i - ADDR_GOAL_POSITION] = byte
            self.goals.add(int.from_bytes(new, "little"))

    def _commit(self, address: int, data: bytes, new: bytearray) -> None:
        """Install a validated table produced by :meth:`_validate_write`."""
        self.table[:] = new
        if address <= ADDR_TORQUE_LIMIT + 1 and address + len(data) > ADDR_TORQUE_LIMIT:
            # Rewriting the torque limit is how the host recovers from an overload shutdown.
            self._overload = False
            self._stall_s = 0.0
        self._refresh_state()

    def _write(self, address: int, data: bytes) -> int:
        """Execute a write; returns the instruction's error bits."""
        self._record_goal(address, data)
        error, new = self._validate_write(address, data)
        if new is not None:
            self._commit(address, data, new)
        return error

    def execute(self, instruction: int, params: bytes, *, broadcast: bool, checksum_ok: bool = True) -> bytes | None:
        """Execute one instruction packet addressed to this servo (or broadcast).

        Parameters
        ----------
        instruction : int
            Instruction byte.
        params : bytes
            Parameter bytes.
        broadcast : bool
            The packet was sent to 0xFE: execute, never answer.
        checksum_ok : bool
            False when the packet's checksum failed: nothing is executed, a checksum error is returned.

        Returns
        -------
        bytes or None
            The status packet, or None when the servo must stay silent (broadcast or status return level).
        """
        self.instruction_counts[instruction] = self.instruction_counts.get(instruction, 0) + 1
        reply_id = self.id  # a RESET still answers under the ID it was addressed with
        error = 0
        reply_params = b""
        if not checksum_ok:
            error = ERR_CHECKSUM
        elif instruction == PING:
            pass
        elif instruction == READ:
            if len(params) != 2:
                error = ERR_INSTRUCTION
            else:
                address, length = params
                if address + length > TABLE_SIZE:
                    error = ERR_RANGE
                else:
                    reply_params = self._read(address, length)
        elif instruction == WRITE:
            error = ERR_INSTRUCTION if len(params) < 2 else self._write(params[0], bytes(params[1:]))
        elif instruction == REG_WRITE:
            if len(params) < 2:
                error = ERR_INSTRUCTION
            else:
                address, data = params[0], bytes(params[1:])
                self._record_goal(address, data)
                error, new = self._validate_write(address, data)
                if new is not None:  # only a write that would succeed is registered
                    self._registered = (address, data)
                    self._refresh_state()
        elif instruction == ACTION:
            if self._registered is None:
                error = ERR_INSTRUCTION
            else:
                address, data = self._registered
                self._registered = None
                # The goal was already recorded when it arrived with REG_WRITE; the table may have changed
                # since, so the write is validated again.
                error, new = self._validate_write(address, data)
                if new is not None:
                    self._commit(address, data, new)
                self._refresh_state()
        elif instruction == RESET:
            # Factory defaults: the ID becomes 1 and the baud rate 1 Mbps, as the e-Manual warns.
            self._power_on(1, 1)
        elif instruction == SYNC_WRITE:
            if not broadcast:
                error = ERR_INSTRUCTION
            else:
                self._sync_write(params)
        else:
            error = ERR_INSTRUCTION
        if broadcast:
            return None
        level = self.status_return_level
        if instruction == PING or (instruction == READ and level >= 1) or level >= 2:
            return status_packet(reply_id, error | self.alarm_bits(), reply_params)
        return None

    def _read(self, address: int, length: int) -> bytes:
        """The bytes a READ returns: the control table, with the present position as noisy as configured."""
        data = bytearray(self.table[address : address + length])
        overlap = range(max(address, ADDR_PRESENT_POSITION), min(address + length, ADDR_PRESENT_POSITION + 2))
        if self.position_noise_ticks > 0 and overlap:
            noisy = round(self.position + self._noise_rng.gauss(0.0, self.position_noise_ticks))
            value = min(1023, max(0, noisy)).to_bytes(2, "little")
            for a in overlap:
                data[a - address] = value[a - ADDR_PRESENT_POSITION]
        return bytes(data)

    def _sync_write(self, params: bytes) -> None:
        """Pick this servo's block out of a SYNC_WRITE (addr, L, then (id, L bytes) per servo)."""
        if len(params) < 2:
            return
        address, length = params[0], params[1]
        blocks = params[2:]
        if length == 0 or len(blocks) % (length + 1):
            return  # malformed: a real servo cannot find its block either
        for i in range(0, len(blocks), length + 1):
            if blocks[i] == self.id:
                self._write(address, bytes(blocks[i + 1 : i + 1 + length]))
                return

    def __repr__(self) -> str:
        return f"SimServo(id={self.id}, joint={self.joint!r}, position={self.position:.1f})"
