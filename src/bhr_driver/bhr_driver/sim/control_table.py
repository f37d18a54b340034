"""The AX-12A as its e-Manual describes it: Protocol 1.0 codes and framing, the control table, units.

The register map and the conversions the simulated servo (:mod:`bhr_driver.sim.servo`) is built on, written
from the AX-12A e-Manual (Protocol 1.0) and deliberately apart from the driver's codec (``bhr_driver.protocol``
/ ``bhr_driver.ax12``), so that a misreading of the protocol cannot hide on both sides of the wire. See
docs/design.md, "Simulation and time" and "Deliberate pairs".
"""

from __future__ import annotations

from dataclasses import dataclass

# --- Protocol 1.0 constants (e-Manual "Communication Protocol 1.0") -----------------------------------
BROADCAST_ID = 0xFE

PING = 0x01
READ = 0x02
WRITE = 0x03
REG_WRITE = 0x04
ACTION = 0x05
RESET = 0x06
SYNC_WRITE = 0x83

ERR_VOLTAGE = 1 << 0
ERR_ANGLE_LIMIT = 1 << 1
ERR_OVERHEATING = 1 << 2
ERR_RANGE = 1 << 3
ERR_CHECKSUM = 1 << 4
ERR_OVERLOAD = 1 << 5
ERR_INSTRUCTION = 1 << 6

# --- AX-12A control table ------------------------------------------------------------------------------
TABLE_SIZE = 50
EEPROM_END = 24  # addresses below this are EEPROM (lockable)

ADDR_MODEL_NUMBER = 0
ADDR_FIRMWARE = 2
ADDR_ID = 3
ADDR_BAUD_RATE = 4
ADDR_RETURN_DELAY = 5
ADDR_CW_ANGLE_LIMIT = 6
ADDR_CCW_ANGLE_LIMIT = 8
ADDR_TEMPERATURE_LIMIT = 11
ADDR_MIN_VOLTAGE = 12
ADDR_MAX_VOLTAGE = 13
ADDR_MAX_TORQUE = 14
ADDR_STATUS_RETURN_LEVEL = 16
ADDR_ALARM_LED = 17
ADDR_ALARM_SHUTDOWN = 18
ADDR_TORQUE_ENABLE = 24
ADDR_LED = 25
ADDR_CW_MARGIN = 26
ADDR_CCW_MARGIN = 27
ADDR_CW_SLOPE = 28
ADDR_CCW_SLOPE = 29
ADDR_GOAL_POSITION = 30
ADDR_MOVING_SPEED = 32
ADDR_TORQUE_LIMIT = 34
ADDR_PRESENT_POSITION = 36
ADDR_PRESENT_SPEED = 38
ADDR_PRESENT_LOAD = 40
ADDR_PRESENT_VOLTAGE = 42
ADDR_PRESENT_TEMPERATURE = 43
ADDR_REGISTERED = 44
ADDR_MOVING = 46
ADDR_LOCK = 47
ADDR_PUNCH = 48


@dataclass(frozen=True)
class Item:
    """One control-table item: where it is, how wide, its power-on default and what may be written."""

    name: str
    address: int
    size: int
    default: int
    writable: bool
    low: int = 0
    high: int = 0


#: The AX-12A control table (e-Manual). ``low``/``high`` is the accepted write range; joint-mode moving
#: speed is further limited to 1023 at write time. ID, baud rate, torque limit and goal position defaults
#: are filled in at power-on.
ITEMS: tuple[Item, ...] = (
    Item("model_number", 0, 2, 12, False),
    Item("firmware_version", 2, 1, 24, False),
    Item("id", 3, 1, 1, True, 0, 253),
    Item("baud_rate", 4, 1, 1, True, 0, 254),
    Item("return_delay_time", 5, 1, 250, True, 0, 254),
    Item("cw_angle_limit", 6, 2, 0, True, 0, 1023),
    Item("ccw_angle_limit", 8, 2, 1023, True, 0, 1023),
    Item("temperature_limit", 11, 1, 70, True, 0, 99),
    Item("min_voltage_limit", 12, 1, 60, True, 50, 160),
    Item("max_voltage_limit", 13, 1, 140, True, 50, 160),
    Item("max_torque", 14, 2, 1023, True, 0, 1023),
    Item("status_return_level", 16, 1, 2, True, 0, 2),
    Item("alarm_led", 17, 1, 36, True, 0, 127),
    Item("alarm_shutdown", 18, 1, 36, True, 0, 127),
    Item("torque_enable", 24, 1, 0, True, 0, 1),
    Item("led", 25, 1, 0, True, 0, 1),
    Item("cw_compliance_margin", 26, 1, 1, True, 0, 255),
    Item("ccw_compliance_margin", 27, 1, 1, True, 0, 255),
    Item("cw_compliance_slope", 28, 1, 32, True, 1, 254),
    Item("ccw_compliance_slope", 29, 1, 32, True, 1, 254),
    Item("goal_position", 30, 2, 512, True, 0, 1023),
    Item("moving_speed", 32, 2, 0, True, 0, 2047),
    Item("torque_limit", 34, 2, 1023, True, 0, 1023),
    Item("present_position", 36, 2, 512, False),
    Item("present_speed", 38, 2, 0, False),
    Item("present_load", 40, 2, 0, False),
    Item("present_voltage", 42, 1, 120, False),
    Item("present_temperature", 43, 1, 32, False),
    Item("registered", 44, 1, 0, False),
    Item("moving", 46, 1, 0, False),
    Item("lock", 47, 1, 0, True, 0, 1),
    Item("punch", 48, 2, 32, True, 0, 1023),
)

#: address -> item, for every byte an item covers (reserved addresses are absent).
ITEM_AT: dict[int, Item] = {a: it for it in ITEMS for a in range(it.address, it.address + it.size)}

# --- units (e-Manual) ------------------------------------------------------------------------------------
TICKS_PER_DEGREE = 1023.0 / 300.0
CENTER_TICKS = 512
RPM_PER_SPEED_UNIT = 0.111  # moving speed / present speed unit
DIRECTION_BIT = 1 << 10  # present speed / load: set = CW (towards decreasing ticks)


def rpm_to_ticks_per_s(rpm: float) -> float:
    """Convert revolutions per minute into position ticks per second."""
    return rpm * 360.0 / 60.0 * TICKS_PER_DEGREE


def ticks_to_physical_deg(ticks: float, mirrored: bool) -> float:
    """Physical joint angle in degrees of a servo position: ``(+1 or -1) * (ticks - 512) * 300/1023``."""
    sign = -1.0 if mirrored else 1.0
    return sign * (ticks - CENTER_TICKS) / TICKS_PER_DEGREE


def physical_deg_to_ticks(deg: float, mirrored: bool) -> float:
    """Servo position (float ticks) that puts the physical joint at ``deg`` degrees."""
    sign = -1.0 if mirrored else 1.0
    return CENTER_TICKS + sign * deg * TICKS_PER_DEGREE


def baud_from_register(value: int) -> float:
    """Bus speed in bit/s selected by the baud rate register (e-Manual: 2 Mbps / (value + 1))."""
    return 2_000_000.0 / (value + 1)


def checksum(body: bytes | bytearray) -> int:
    """Protocol 1.0 checksum of ID, LEN, INSTR/ERR and parameters: ``~sum & 0xFF``."""
    return (~sum(body)) & 0xFF


def status_packet(servo_id: int, error: int, params: bytes | bytearray = b"") -> bytes:
    """Build a status packet ``FF FF ID LEN ERR P1..PN CHK``."""
    body = bytes([servo_id, len(params) + 2, error]) + bytes(params)
    return b"\xff\xff" + body + bytes([checksum(body)])
