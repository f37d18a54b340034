"""AX-12A control table constants and raw <-> SI conversions."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bhr_driver import ax12


def test_control_table_addresses():
    assert (ax12.MODEL_NUMBER, ax12.FIRMWARE_VERSION, ax12.ID, ax12.BAUD_RATE) == (0, 2, 3, 4)
    assert (ax12.RETURN_DELAY_TIME, ax12.CW_ANGLE_LIMIT, ax12.CCW_ANGLE_LIMIT) == (5, 6, 8)
    assert (ax12.TEMPERATURE_LIMIT, ax12.MIN_VOLTAGE_LIMIT, ax12.MAX_VOLTAGE_LIMIT) == (11, 12, 13)
    assert (ax12.MAX_TORQUE, ax12.STATUS_RETURN_LEVEL, ax12.ALARM_LED, ax12.ALARM_SHUTDOWN) == (14, 16, 17, 18)
    assert (ax12.TORQUE_ENABLE, ax12.LED, ax12.CW_COMPLIANCE_MARGIN, ax12.CCW_COMPLIANCE_MARGIN) == (
        24,
        25,
        26,
        27,
    )
    assert (ax12.CW_COMPLIANCE_SLOPE, ax12.CCW_COMPLIANCE_SLOPE, ax12.GOAL_POSITION) == (28, 29, 30)
    assert (ax12.MOVING_SPEED, ax12.TORQUE_LIMIT, ax12.PRESENT_POSITION, ax12.PRESENT_SPEED) == (32, 34, 36, 38)
    assert (ax12.PRESENT_LOAD, ax12.PRESENT_VOLTAGE, ax12.PRESENT_TEMPERATURE) == (40, 42, 43)
    assert (ax12.REGISTERED, ax12.MOVING, ax12.LOCK, ax12.PUNCH) == (44, 46, 47, 48)
    assert ax12.MODEL_NUMBER_AX12A == 12


# --- position ----------------------------------------------------------------------------------------


def test_ticks_to_rad_reference_points():
    assert ax12.ticks_to_rad(512) == 0.0
    assert ax12.ticks_to_rad(1023) == pytest.approx(math.radians(150) * 511 / 511.5)
    assert ax12.ticks_to_rad(0) == pytest.approx(-math.radians(300) * 512 / 1023)
    assert ax12.ticks_to_rad(612, offset=0.1, direction=-1) == pytest.approx(-100 * ax12.RAD_PER_TICK + 0.1)
    np.testing.assert_allclose(ax12.ticks_to_rad(np.array([512, 513])), [0.0, ax12.RAD_PER_TICK])


def test_rad_to_ticks_rounds_and_clamps():
    assert ax12.rad_to_ticks(0.0) == 512
    assert ax12.rad_to_ticks(0.6 * ax12.RAD_PER_TICK) == 513
    assert ax12.rad_to_ticks(10.0) == 1023
    assert ax12.rad_to_ticks(-math.inf) == 0
    assert ax12.rad_to_ticks(1e300, direction=-1) == 0
    assert ax12.rad_to_ticks(0.5, offset=0.5, direction=-1) == 512
    np.testing.assert_array_equal(ax12.rad_to_ticks(np.array([-9.0, 0.0, 9.0])), [0, 512, 1023])
    with pytest.raises(ValueError, match="NaN"):
        ax12.rad_to_ticks(math.nan)
    with pytest.raises(ValueError, match="direction"):
        ax12.rad_to_ticks(0.0, direction=0)


@given(st.integers(0, 1023), st.floats(-1, 1), st.sampled_from([1, -1]))
def test_ticks_round_trip(ticks, offset, direction):
    assert ax12.rad_to_ticks(ax12.ticks_to_rad(ticks, offset, direction), offset, direction) == ticks


@given(st.floats(-2.5, 2.5), st.floats(-1, 1), st.sampled_from([1, -1]))
def test_rad_round_trip_within_half_a_tick(rel, offset, direction):
    rad = offset + rel  # inside the servo's +/-2.6 rad around the offset
    back = ax12.ticks_to_rad(ax12.rad_to_ticks(rad, offset, direction), offset, direction)
    assert abs(back - rad) <= ax12.RAD_PER_TICK / 2 + 1e-12


goals = st.one_of(
    st.floats(-4, 4),
    st.floats(allow_nan=False),  # huge, negative and +/-inf included
    st.sampled_from([math.inf, -math.inf, 1e308, -1e308]),
)


@settings(max_examples=10_000, deadline=None)
@given(
    goal=goals,
    limits=st.tuples(st.floats(-3, 3), st.floats(-3, 3)).map(sorted),
    servo=st.tuples(st.integers(0, 1023), st.integers(0, 1023)).map(sorted),
    offset=st.floats(-1, 1),
    direction=st.sampled_from([1, -1]),
)
def test_clamp_goal_never_leaves_the_limits(goal, limits, servo, offset, direction):
    (joint_min, joint_max), (cw, ccw) = limits, servo
    try:
        lo, hi = ax12.goal_tick_range(joint_min, joint_max, cw, ccw, offset, direction)
    except ValueError:
        # No tick satisfies both limit sets (or wheel mode): clamp_goal must refuse too.
        with pytest.raises(ValueError):
            ax12.clamp_goal(goal, joint_min, joint_max, cw, ccw, offset, direction)
        return
    ticks = ax12.clamp_goal(goal, joint_min, joint_max, cw, ccw, offset, direction)
    assert isinstance(ticks, int)
    assert cw <= ticks <= ccw and 0 <= ticks <= 1023 and lo <= ticks <= hi
    assert joint_min <= ax12.ticks_to_rad(ticks, offset, direction) <= joint_max
    # Inside the range the goal is merely rounded: within half a tick of the request.
    if ax12.ticks_to_rad(lo, offset, direction) <= goal <= ax12.ticks_to_rad(hi, offset, direction) or (
        ax12.ticks_to_rad(hi, offset, direction) <= goal <= ax12.ticks_to_rad(lo, offset, direction)
    ):
        assert abs(ax12.ticks_to_rad(ticks, offset, direction) - goal) <= ax12.RAD_PER_TICK / 2 + 1e-9


def test_clamp_goal_rounds_inward_with_mirrored_servo():
    # The limit sits 0.3 tick past 612: rounding to nearest would give 612 (outside), inward gives 611.
    limit = 100.3 * ax12.RAD_PER_TICK
    assert ax12.clamp_goal(math.inf, -limit, limit, 0, 1023, 0.0, 1) == 612
    assert ax12.clamp_goal(10.0, -limit, limit, 0, 1023, 0.0, -1) == 412
    assert ax12.clamp_goal(-10.0, -limit, limit, 0, 1023, 0.0, -1) == 612
    limit = 100.7 * ax12.RAD_PER_TICK
    assert ax12.clamp_goal(limit, -limit, limit, 0, 1023, 0.0, 1) == 612
    # Servo angle limits tighter than the software ones win.
    assert ax12.clamp_goal(1.0, -1.5, 1.5, 400, 600, 0.0, 1) == 600
    assert ax12.clamp_goal(1.0, -1.5, 1.5, 400, 600, 0.0, -1) == 400


def test_clamp_goal_refuses():
    with pytest.raises(ValueError, match="NaN"):
        ax12.clamp_goal(math.nan, -1, 1, 0, 1023)
    with pytest.raises(ValueError, match="wheel mode"):
        ax12.clamp_goal(0.0, -1, 1, 0, 0)
    with pytest.raises(ValueError, match="do not overlap"):
        ax12.clamp_goal(0.0, 0.5, 1.0, 0, 512)
    with pytest.raises(ValueError, match="above"):
        ax12.clamp_goal(0.0, 1.0, -1.0, 0, 1023)


# --- speed and load ----------------------------------------------------------------------------------


def test_moving_speed_register():
    rpm = 30.0
    assert ax12.moving_speed_to_register(rpm * 2 * math.pi / 60) == round(rpm / 0.111)
    assert ax12.moving_speed_to_register(1e-9) == 1  # never 0: that would mean "full speed"
    assert ax12.moving_speed_to_register(100.0) == 1023
    assert ax12.moving_speed_to_register(1e300) == 1023
    assert ax12.moving_speed_to_register(None) == 0
    assert ax12.moving_speed_to_register(math.inf) == 0
    for bad in (0.0, -1.0, math.nan):
        with pytest.raises(ValueError, match="> 0"):
            ax12.moving_speed_to_register(bad)
    assert ax12.moving_speed_from_register(0) == math.inf
    assert ax12.moving_speed_from_register(1023) == pytest.approx(1023 * 0.111 * 2 * math.pi / 60)


@given(st.floats(1e-6, 1e6))
def test_positive_speed_never_maps_to_zero(rad_s):
    assert 1 <= ax12.moving_speed_to_register(rad_s) <= 1023


def test_present_speed_signs():
    unit = ax12.RAD_S_PER_SPEED_UNIT
    assert ax12.present_speed_to_rad_s(100) == pytest.approx(100 * unit)
    assert ax12.present_speed_to_rad_s(1024 + 100) == pytest.approx(-100 * unit)
    assert ax12.present_speed_to_rad_s(1024 + 100, direction=-1) == pytest.approx(100 * unit)
    assert ax12.present_speed_to_rad_s(1024) == 0.0
    np.testing.assert_allclose(ax12.present_speed_to_rad_s(np.array([1, 1025])), [unit, -unit])
    with pytest.raises(ValueError, match=r"0\.\.2047"):
        ax12.present_speed_to_rad_s(2048)


def test_load_fraction_signs():
    assert ax12.load_to_fraction(1023) == 1.0
    assert ax12.load_to_fraction(2047) == -1.0
    assert ax12.load_to_fraction(1024 + 512, direction=-1) == pytest.approx(512 / 1023)
    assert ax12.load_to_fraction(0) == 0.0
    with pytest.raises(ValueError, match=r"0\.\.2047"):
        ax12.load_to_fraction(-1)


# --- EEPROM settings and registers -------------------------------------------------------------------


def test_baud_rate_register():
    assert ax12.baud_from_register(1) == 1_000_000
    assert ax12.baud_from_register(34) == pytest.approx(57_142.86, rel=1e-4)
    assert ax12.baud_to_register(1_000_000) == 1
    assert ax12.baud_to_register(57_600) == 34
    assert ax12.baud_to_register(2_000_000) == 0
    with pytest.raises(ValueError, match="cannot be set"):
        ax12.baud_to_register(1_500_000)
    with pytest.raises(ValueError, match=r"0\.\.254"):
        ax12.baud_from_register(255)


def test_return_delay_register():
    assert ax12.return_delay_from_register(250) == pytest.approx(0.0005)
    assert ax12.return_delay_to_register(0.0005) == 250
    assert ax12.return_delay_to_register(0.0) == 0
    assert ax12.return_delay_to_register(3e-6) in (1, 2)
    with pytest.raises(ValueError, match="return delay"):
        ax12.return_delay_to_register(0.001)


def test_words_and_goal_bytes():
    assert ax12.u16_bytes(0x0220) == b"\x20\x02"
    assert ax12.u16_from(b"\x00\x20\x02", 1) == 0x0220
    assert ax12.goal_bytes(512) == b"\x00\x02"
    assert ax12.goal_bytes(512, 0x150) == b"\x00\x02\x50\x01"
    with pytest.raises(ValueError, match="goal position"):
        ax12.goal_bytes(1024)


def test_decode_state():
    assert ax12.decode_state(bytes((0x00, 0x02, 0x10, 0x04, 0xFF, 0x07))) == (512, 1040, 2047)
    with pytest.raises(ValueError, match="present position 1024"):
        ax12.decode_state(bytes((0x00, 0x04, 0, 0, 0, 0)))
    with pytest.raises(ValueError, match="present speed 2048"):
        ax12.decode_state(bytes((0, 0, 0x00, 0x08, 0, 0)))
    with pytest.raises(ValueError, match="present load 65535"):
        ax12.decode_state(bytes((0, 0, 0, 0, 0xFF, 0xFF)))
    with pytest.raises(ValueError, match="6 bytes"):
        ax12.decode_state(b"\x00")
