"""AX-12A control table and raw <-> SI conversions (pure functions, numpy-friendly where cheap).

Conventions (config/robot.yaml): ``angle [rad] = direction * (ticks - 512) * (300 deg / 1023) + offset``.
Ticks grow with the servo's counter-clockwise (CCW) rotation; the CW angle limit is the lower tick bound.
Speed and load registers carry a magnitude in bits 0..9 and the direction in bit 10 (set = CW, i.e.
towards decreasing ticks); the signed values returned here are in the joint's frame, so a positive
speed or load means towards increasing joint angle whatever the mounting direction.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

# --- control table (EEPROM 0..23, RAM 24..49) -------------------------------------------------------

MODEL_NUMBER = 0  # 2 bytes
FIRMWARE_VERSION = 2
ID = 3
BAUD_RATE = 4
RETURN_DELAY_TIME = 5
CW_ANGLE_LIMIT = 6  # 2 bytes
CCW_ANGLE_LIMIT = 8  # 2 bytes
TEMPERATURE_LIMIT = 11
MIN_VOLTAGE_LIMIT = 12
MAX_VOLTAGE_LIMIT = 13
MAX_TORQUE = 14  # 2 bytes
STATUS_RETURN_LEVEL = 16
ALARM_LED = 17
ALARM_SHUTDOWN = 18
TORQUE_ENABLE = 24
LED = 25
CW_COMPLIANCE_MARGIN = 26
CCW_COMPLIANCE_MARGIN = 27
CW_COMPLIANCE_SLOPE = 28
CCW_COMPLIANCE_SLOPE = 29
GOAL_POSITION = 30  # 2 bytes
MOVING_SPEED = 32  # 2 bytes
TORQUE_LIMIT = 34  # 2 bytes
PRESENT_POSITION = 36  # 2 bytes
PRESENT_SPEED = 38  # 2 bytes
PRESENT_LOAD = 40  # 2 bytes
PRESENT_VOLTAGE = 42
PRESENT_TEMPERATURE = 43
REGISTERED = 44
MOVING = 46
LOCK = 47
PUNCH = 48  # 2 bytes

MODEL_NUMBER_AX12A = 12

STATE_ADDRESS = PRESENT_POSITION
STATE_LENGTH = 6
"""One READ(36, 6) returns present position, speed and load: the driver's per-servo cycle read."""

STATUS_RETURN_NONE = 0  # only PING answers
STATUS_RETURN_READ = 1  # PING and READ answer
STATUS_RETURN_ALL = 2  # every instruction answers (factory default)

# --- physical constants ------------------------------------------------------------------------------

CENTER_TICK = 512
MAX_TICK = 1023
RANGE_RAD = math.radians(300.0)
RAD_PER_TICK = RANGE_RAD / MAX_TICK
"""0.29 degrees per tick: 1023 ticks span 300 degrees."""
SPEED_RPM_PER_UNIT = 0.111
"""Moving/present speed unit (e-Manual: about 0.111 rpm; 1023 is about 114 rpm)."""
RAD_S_PER_SPEED_UNIT = SPEED_RPM_PER_UNIT * 2.0 * math.pi / 60.0
MAX_SPEED_UNIT = 1023
MAX_LOAD_UNIT = 1023
DIRECTION_BIT = 1 << 10
"""Bit 10 of present speed / present load: set when turning (or pushing) CW, towards decreasing ticks."""
STALL_TORQUE_NM = 1.5
"""Approximate stall torque at 12 V: load 1.0 (full scale) is roughly this torque."""
BAUD_BASE_BPS = 2_000_000
RETURN_DELAY_UNIT_S = 2e-6
FACTORY_RETURN_DELAY_REGISTER = 250
"""Factory default return delay register: 250 * 2 us = 0.5 ms."""

ArrayLike = float | int | npt.ArrayLike


def _check_direction(direction: int) -> int:
    if direction not in (1, -1):
        raise ValueError(f"direction must be +1 or -1, got {direction!r}")
    return int(direction)


def _scalar_or_array(x: np.ndarray, as_int: bool):
    if x.ndim == 0:
        return int(x) if as_int else float(x)
    return x


# --- position ----------------------------------------------------------------------------------------


def ticks_to_rad(ticks: ArrayLike, offset: float = 0.0, direction: int = 1):
    """Joint angle in rad from a position register value.

    Parameters
    ----------
    ticks : int or array_like
        Position register value(s), 0..1023 (not checked: use :func:`decode_state` for raw replies).
    offset : float
        Joint angle at the centre tick 512, rad.
    direction : {1, -1}
        -1 for a servo mounted mirrored.

    Returns
    -------
    float or ndarray
        ``direction * (ticks - 512) * RAD_PER_TICK + offset``.
    """
    d = _check_direction(direction)
    t = np.asarray(ticks, dtype=float)
    return _scalar_or_array(d * (t - CENTER_TICK) * RAD_PER_TICK + offset, as_int=False)


def rad_to_ticks(rad: ArrayLike, offset: float = 0.0, direction: int = 1):
    """Nearest position register value for a joint angle, clamped to 0..1023.

    This only clamps to the servo's physical range; to put a goal on the wire use :func:`clamp_goal`,
    which also honours the joint's software limits and the servo's angle limits.

    Parameters
    ----------
    rad : float or array_like
        Joint angle(s), rad; +/-inf clamp to the ends.
    offset, direction
        As in :func:`ticks_to_rad`.

    Returns
    -------
    int or ndarray of int

    Raises
    ------
    ValueError
        If an angle is NaN (there is no sensible tick for it).
    """
    d = _check_direction(direction)
    r = np.asarray(rad, dtype=float)
    if np.isnan(r).any():
        raise ValueError("cannot convert a NaN angle to ticks")
    # Clip in the angle domain first so huge values do not overflow before rounding.
    span = (MAX_TICK - CENTER_TICK + 1) * RAD_PER_TICK
    r = np.clip(r - offset, -span, span)
    t = np.clip(np.rint(d * r / RAD_PER_TICK + CENTER_TICK), 0, MAX_TICK).astype(np.int64)
    return _scalar_or_array(t, as_int=True)


def goal_tick_range(
    joint_min: float,
    joint_max: float,
    cw_limit_ticks: int,
    ccw_limit_ticks: int,
    offset: float = 0.0,
    direction: int = 1,
) -> tuple[int, int]:
    """The tick interval a goal may take: software limits intersected with the servo's angle limits.

    Software limits are converted to ticks rounding inward, so every tick in the interval maps (by
    :func:`ticks_to_rad`) to an angle inside ``[joint_min, joint_max]``.

    Parameters
    ----------
    joint_min, joint_max : float
        Software joint limits, rad (may be infinite).
    cw_limit_ticks, ccw_limit_ticks : int
        The servo's CW / CCW angle limit registers (lower / upper tick bound).
    offset, direction
        As in :func:`ticks_to_rad`.

    Returns
    -------
    (int, int)
        Lowest and highest allowed tick.

    Raises
    ------
    ValueError
        If a limit is NaN, the servo is in wheel mode (both angle limits 0), or the intersection is empty.
    """
    d = _check_direction(direction)
    if math.isnan(joint_min) or math.isnan(joint_max) or math.isnan(offset):
        raise ValueError("joint limits and offset must not be NaN")
    if joint_min > joint_max:
        raise ValueError(f"joint_min {joint_min} is above joint_max {joint_max}")
    cw, ccw = int(cw_limit_ticks), int(ccw_limit_ticks)
    if cw == 0 and ccw == 0:
        raise ValueError("servo angle limits are both 0: the servo is in wheel mode, goals have no effect")
    if not 0 <= cw <= ccw <= MAX_TICK:
        raise ValueError(f"servo angle limits must satisfy 0 <= cw <= ccw <= 1023, got cw={cw}, ccw={ccw}")

    def to_tick_float(angle: float) -> float:
        # Clip before dividing so that infinite/huge limits stay finite.
        x = (angle - offset) / RAD_PER_TICK * d + CENTER_TICK
        return min(max(x, -1.0), MAX_TICK + 1.0)

    a, b = to_tick_float(joint_min), to_tick_float(joint_max)
    lo_f, hi_f = min(a, b), max(a, b)
    lo = max(math.ceil(lo_f), cw, 0)
    hi = min(math.floor(hi_f), ccw, MAX_TICK)

    # Floating-point rounding could leave an end tick a hair outside the limits; step inward until
    # ticks_to_rad agrees, so the guarantee holds for the very function readers use.
    def inside(t: int) -> bool:
        angle = d * (t - CENTER_TICK) * RAD_PER_TICK + offset
        return joint_min <= angle <= joint_max

    while lo <= hi and not inside(lo):
        lo += 1
    while hi >= lo and not inside(hi):
        hi -= 1
    if lo > hi:
        raise ValueError(
            f"no allowed goal: software limits [{joint_min}, {joint_max}] rad do not overlap the servo "
            f"angle limits [{cw}, {ccw}] ticks (offset {offset}, direction {d})"
        )
    return lo, hi


def clamp_goal(
    rad: float,
    joint_min: float,
    joint_max: float,
    cw_limit_ticks: int,
    ccw_limit_ticks: int,
    offset: float = 0.0,
    direction: int = 1,
) -> int:
    """Goal position register value for a requested joint angle, never outside any limit.

    Parameters
    ----------
    rad : float
        Requested joint angle, rad; +/-inf and huge values clamp to the nearest limit.
    joint_min, joint_max, cw_limit_ticks, ccw_limit_ticks, offset, direction
        See :func:`goal_tick_range`.

    Returns
    -------
    int
        The nearest tick to ``rad`` inside :func:`goal_tick_range`.

    Raises
    ------
    ValueError
        If ``rad`` is NaN or the limits leave no allowed tick.
    """
    if math.isnan(rad):
        raise ValueError("goal angle is NaN")
    lo, hi = goal_tick_range(joint_min, joint_max, cw_limit_ticks, ccw_limit_ticks, offset, direction)
    return min(max(rad_to_ticks(rad, offset, direction), lo), hi)


# --- speed -------------------------------------------------------------------------------------------


def moving_speed_to_register(rad_s: float | None) -> int:
    """Moving speed register value for a joint speed limit.

    Register 0 means "maximum speed, no speed control", so a finite positive request maps to 1..1023 and
    never to 0; ``None`` or ``inf`` ask for that "no control" mode explicitly.

    Parameters
    ----------
    rad_s : float or None
        Speed magnitude limit, rad/s (> 0), ``inf`` or ``None``. Requests above about 11.9 rad/s (114 rpm)
        clamp to 1023.

    Returns
    -------
    int
        0..1023.

    Raises
    ------
    ValueError
        For 0, a negative value or NaN (a speed limit of 0 cannot be expressed: register 0 is "maximum").
    """
    if rad_s is None or rad_s == math.inf:
        return 0
    if math.isnan(rad_s) or rad_s <= 0.0:
        raise ValueError(f"moving speed must be > 0 rad/s (or None/inf for no speed control), got {rad_s!r}")
    units = round(rad_s / RAD_S_PER_SPEED_UNIT) if rad_s < 1e6 else MAX_SPEED_UNIT
    return min(max(units, 1), MAX_SPEED_UNIT)


def moving_speed_from_register(value: int) -> float:
    """Speed limit in rad/s of a moving speed register value; 0 (no control) gives ``inf``."""
    if not 0 <= value <= MAX_SPEED_UNIT:
        raise ValueError(f"moving speed register must be 0..1023, got {value}")
    return math.inf if value == 0 else value * RAD_S_PER_SPEED_UNIT


def _signed_magnitude(raw: ArrayLike, name: str) -> np.ndarray:
    r = np.asarray(raw)
    if not np.issubdtype(r.dtype, np.integer):
        if not np.all(np.mod(r, 1) == 0):
            raise ValueError(f"{name} register must be integer, got {raw!r}")
        r = r.astype(np.int64)
    if np.any(r < 0) or np.any(r > 2047):
        raise ValueError(f"{name} register must be 0..2047, got {raw!r}")
    magnitude = (r & 0x3FF).astype(float)
    return np.where(r & DIRECTION_BIT, -magnitude, magnitude)


def present_speed_to_rad_s(raw: ArrayLike, direction: int = 1):
    """Signed joint speed, rad/s, from a present speed register value (0..2047, bit 10 = CW).

    Positive means the joint angle is increasing (the mounting direction is applied).
    """
    d = _check_direction(direction)
    return _scalar_or_array(d * _signed_magnitude(raw, "present speed") * RAD_S_PER_SPEED_UNIT, False)


def load_to_fraction(raw: ArrayLike, direction: int = 1):
    """Signed load as a fraction of maximum torque in [-1, 1], from a present load value (0..2047).

    Positive means the servo pushes towards increasing joint angle (the mounting direction is applied).
    """
    d = _check_direction(direction)
    frac = np.clip(_signed_magnitude(raw, "present load") / MAX_LOAD_UNIT, -1.0, 1.0)
    return _scalar_or_array(d * frac, False)


# --- EEPROM settings ---------------------------------------------------------------------------------


def baud_from_register(value: int) -> float:
    """Baud rate in bps of a baud rate register value: ``2_000_000 / (value + 1)``."""
    if not 0 <= value <= 254:
        raise ValueError(f"baud rate register must be 0..254, got {value}")
    return BAUD_BASE_BPS / (value + 1)


def baud_to_register(bps: float, tolerance: float = 0.03) -> int:
    """Baud rate register value for a rate in bps.

    Parameters
    ----------
    bps : float
        Wanted rate, e.g. 1_000_000 (register 1) or 57_600 (register 34).
    tolerance : float
        Largest relative rate error accepted (the e-Manual: UART error under 3 % is tolerated).

    Raises
    ------
    ValueError
        If no register value gives a rate within ``tolerance``.
    """
    if not bps > 0 or math.isinf(bps):
        raise ValueError(f"baud rate must be a positive number of bps, got {bps!r}")
    value = min(max(round(BAUD_BASE_BPS / bps - 1), 0), 254)
    actual = BAUD_BASE_BPS / (value + 1)
    if abs(actual - bps) / bps > tolerance:
        raise ValueError(
            f"{bps} bps cannot be set: the nearest AX-12A rate is {actual:.0f} bps (register {value}), "
            f"off by more than {tolerance:.0%}"
        )
    return value


def return_delay_from_register(value: int) -> float:
    """Return delay in seconds of a return delay register value (2 us units)."""
    if not 0 <= value <= 254:
        raise ValueError(f"return delay register must be 0..254, got {value}")
    return value * RETURN_DELAY_UNIT_S


def return_delay_to_register(seconds: float) -> int:
    """Return delay register value (0..254, 2 us units) for a delay in seconds, rounded to nearest."""
    if math.isnan(seconds) or not 0.0 <= seconds <= 254 * RETURN_DELAY_UNIT_S + 1e-12:
        raise ValueError(f"return delay must be 0..{254 * RETURN_DELAY_UNIT_S * 1e3:.3f} ms, got {seconds!r} s")
    return min(round(seconds / RETURN_DELAY_UNIT_S), 254)


# --- registers ---------------------------------------------------------------------------------------


def u16_bytes(value: int) -> bytes:
    """Little-endian two bytes of a 16-bit register value (control-table word order)."""
    if not 0 <= value <= 0xFFFF:
        raise ValueError(f"16-bit register value must be 0..65535, got {value}")
    return bytes((value & 0xFF, value >> 8))


def u16_from(data: bytes, offset: int = 0) -> int:
    """The little-endian 16-bit value at ``offset`` of ``data``."""
    return data[offset] | (data[offset + 1] << 8)


def goal_bytes(position_ticks: int, moving_speed: int | None = None) -> bytes:
    """Data for a write at GOAL_POSITION: 2 bytes, or 4 with the moving speed register too.

    Both are validated (position 0..1023, speed 0..1023).
    """
    if not 0 <= position_ticks <= MAX_TICK:
        raise ValueError(f"goal position must be 0..1023 ticks, got {position_ticks}")
    data = u16_bytes(position_ticks)
    if moving_speed is not None:
        if not 0 <= moving_speed <= MAX_SPEED_UNIT:
            raise ValueError(f"moving speed register must be 0..1023, got {moving_speed}")
        data += u16_bytes(moving_speed)
    return data


def decode_state(data: bytes) -> tuple[int, int, int]:
    """Split the 6 bytes of READ(36, 6) into raw position, speed and load, checking their ranges.

    A reply that passed its checksum can still be wrong (a collision on the bus can produce a valid
    checksum by chance); values outside the registers' ranges are a second guard.

    Parameters
    ----------
    data : bytes
        Exactly 6 bytes: present position, present speed, present load (little-endian words).

    Returns
    -------
    (int, int, int)
        ``(position_ticks 0..1023, speed_raw 0..2047, load_raw 0..2047)``.

    Raises
    ------
    ValueError
        On a wrong length or an out-of-range value, naming it.
    """
    if len(data) != STATE_LENGTH:
        raise ValueError(f"state data must be {STATE_LENGTH} bytes, got {len(data)}")
    position, speed, load = u16_from(data, 0), u16_from(data, 2), u16_from(data, 4)
    if position > MAX_TICK:
        raise ValueError(f"present position {position} is out of range 0..1023")
    if speed > 2047:
        raise ValueError(f"present speed {speed} is out of range 0..2047")
    if load > 2047:
        raise ValueError(f"present load {load} is out of range 0..2047")
    return position, speed, load


def voltage_from_register(value: int) -> float:
    """Present voltage in volts (register unit 0.1 V)."""
    return value / 10.0
