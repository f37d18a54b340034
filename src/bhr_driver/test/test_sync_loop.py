"""The sync loop against two fake servos on a real pty: small cases whose numbers can be checked by hand.

The fake servos (``fake_servos.py``) hold still and answer from a plain control table, so every goal on
the wire and every reading is a number worked out below from the AX-12A's 300 degrees over 1023 ticks.
"""

from __future__ import annotations

import math

import pytest
from fake_servos import Behaviour, PtyChain

from bhr_driver import ax12
from bhr_driver.bus import ServoBus
from bhr_driver.diagnostics import RateMeter, Status
from bhr_driver.protocol import ErrorBit
from bhr_driver.robot_model import JointSpec
from bhr_driver.sync_loop import ChainSettings, CycleResult, CycleSchedule, DriverError, ServoChain
from bhr_driver.transport import SerialTransport

# "a" grows with the ticks, "b" is mounted mirrored; both may move half a radian either way.
JOINTS = (
    JointSpec("a", servo_id=1, offset=0.0, direction=1, min=-0.5, max=0.5),
    JointSpec("b", servo_id=2, offset=0.0, direction=-1, min=-0.5, max=0.5),
)
TICKS_PER_RAD = 1023 / math.radians(300)  # 195.4 ticks per rad


def u16(table, address):
    return table[address] | table[address + 1] << 8


def put_u16(table, address, value):
    table[address : address + 2] = value.to_bytes(2, "little")


@pytest.fixture
def rig(tmp_path):
    """(servo chain, fake servos' control tables, behaviour) on a pty, started."""
    behaviour = Behaviour()
    fake = PtyChain(tmp_path / "ttyBHR", ids=[1, 2], behaviour=behaviour)
    for table in fake.responder.tables.values():
        put_u16(table, ax12.CCW_ANGLE_LIMIT, 1023)  # joint mode: angle limits 0..1023
        put_u16(table, ax12.MAX_TORQUE, 1023)
    # A generous reply deadline: a loaded machine must not turn a slow answer into a missing one here.
    transport = SerialTransport(fake.url, reply_margin_s=0.05)
    transport.open()
    chain = ServoChain(ServoBus(transport), JOINTS, ChainSettings(offline_after=3, reping_period_s=1.0))
    chain.start()
    yield chain, fake.responder.tables, behaviour
    chain.close()
    fake.close()


def test_start_holds_the_present_position_with_torque_on(rig):
    chain, tables, _ = rig
    chain.cycle()  # SYNC_WRITEs get no reply: a cycle's READs show they have been handled
    for table in tables.values():
        assert table[ax12.RETURN_DELAY_TIME] == 0
        assert table[ax12.TORQUE_ENABLE] == 1
        assert u16(table, ax12.GOAL_POSITION) == 512  # where it stood: torque-on never jumps
    assert [(s.cw_limit, s.ccw_limit, s.max_torque) for s in chain.servos] == [(0, 1023, 1023)] * 2


def test_wheel_mode_servo_is_refused_at_start(tmp_path):
    fake = PtyChain(tmp_path / "ttyBHR", ids=[1])  # angle limits both 0: wheel mode
    transport = SerialTransport(fake.url)
    transport.open()
    try:
        with pytest.raises(DriverError, match="wheel mode"):
            ServoChain(ServoBus(transport), JOINTS[:1], ChainSettings()).start()
    finally:
        transport.close()
        fake.close()


def test_software_limits_outside_the_servo_angle_limits_are_refused_before_torque_on(tmp_path):
    # Joint "a" may move -0.5..0.5 rad, i.e. ticks 512 -/+ 97.7 = 414.3..609.7; the servo allows only 700..1023.
    fake = PtyChain(tmp_path / "ttyBHR", ids=[1])
    table = fake.responder.tables[1]
    put_u16(table, ax12.CW_ANGLE_LIMIT, 700)
    put_u16(table, ax12.CCW_ANGLE_LIMIT, 1023)
    transport = SerialTransport(fake.url)
    transport.open()
    try:
        with pytest.raises(
            DriverError, match=r"servo id 1 \(a\): its software limits -28.6..28.6 deg .* 700..1023 ticks"
        ):
            ServoChain(ServoBus(transport), JOINTS[:1], ChainSettings()).start()
        assert table[ax12.TORQUE_ENABLE] == 0
    finally:
        transport.close()
        fake.close()


def test_goals_on_the_wire_are_clamped_to_the_joint_limits(rig):
    chain, tables, _ = rig
    # a: 1.0 rad is past its 0.5 rad limit -> 512 + 0.5 * 195.4 = 609.7 -> 609 (the nearest tick inside).
    # b: 0.25 rad mirrored -> 512 - 0.25 * 195.4 = 463.2 -> 463.
    rejection, clamped = chain.command(["a", "b"], [1.0, 0.25], [])
    assert rejection is None and clamped == ["a"]
    chain.cycle()
    assert u16(tables[1], ax12.GOAL_POSITION) == 609
    assert u16(tables[2], ax12.GOAL_POSITION) == 463
    assert u16(tables[1], ax12.MOVING_SPEED) == 0  # no velocity, default 0: the servo's own maximum
    assert (math.floor(512 + 0.5 * TICKS_PER_RAD), round(512 - 0.25 * TICKS_PER_RAD)) == (609, 463)
    assert chain.by_name["a"].goals_clamped == 1


def test_a_rejected_command_queues_nothing(rig):
    chain, tables, _ = rig
    rejection, _ = chain.command(["a", "b"], [0.1, math.nan], [])
    assert "non-finite position for ['b']" in rejection
    chain.cycle()
    assert u16(tables[1], ax12.GOAL_POSITION) == 512


def test_a_cycle_reads_positions_velocities_and_efforts(rig):
    chain, tables, _ = rig
    for table in tables.values():
        put_u16(table, ax12.PRESENT_POSITION, 612)  # 100 ticks past centre: 29.33 deg
        put_u16(table, ax12.PRESENT_SPEED, 1024 + 10)  # bit 10 set: 10 units clockwise (tick-decreasing)
        put_u16(table, ax12.PRESENT_LOAD, 512)  # half the maximum torque, counter-clockwise
    names, positions, velocities, efforts = chain.cycle().readings()
    assert names == ["a", "b"]
    assert positions == pytest.approx([math.radians(100 * 300 / 1023), -math.radians(100 * 300 / 1023)])
    speed = 10 * ax12.RAD_S_PER_SPEED_UNIT  # 10 x 0.111 rpm = 0.116 rad/s
    assert velocities == pytest.approx([-speed, speed])
    assert efforts == pytest.approx([512 / 1023, -512 / 1023])


def test_a_silent_servo_is_stale_then_offline_then_back(rig):
    chain, _, behaviour = rig
    behaviour.silent.add(2)
    results = [chain.cycle(now=float(t)) for t in range(3)]
    # Never invented: a joint that did not answer is absent from the cycle's readings.
    assert [r.readings()[0] for r in results] == [["a"]] * 3
    b = chain.by_name["b"]
    assert (b.no_reply, b.consecutive_failures, b.online) == (3, 3, False)
    assert [text for _, text in results[2].events] == [
        "b (id 2) offline: 3 failed reads in a row; re-pinging every 1.0 s"
    ]
    status = chain.health(now=2.0)[2]
    assert (status.name, status.hardware_id, status.level, status.message) == (
        "b",
        f"{chain.bus.transport.url}#id2",
        "error",
        "offline",
    )
    assert status.values["no_reply"] == 3 and status.values["reads_ok"] == 0
    behaviour.silent.clear()
    assert chain.cycle(now=2.5).events == []  # re-pinged only once reping_period_s has passed
    back = chain.cycle(now=3.0)
    assert [text for _, text in back.events] == ["b (id 2) answers again"]
    assert chain.cycle(now=3.1).readings()[0] == ["a", "b"]  # re-initialised, then read
    assert chain.health(now=3.1)[2].level == "ok"


def test_a_garbled_answer_to_the_re_ping_keeps_the_servo_offline_and_the_loop_running(rig):
    chain, _, behaviour = rig
    behaviour.silent.add(2)
    for t in range(3):
        chain.cycle(now=float(t))
    assert not chain.by_name["b"].online
    # The servo answers again, but its reply is garbled (what a late reply of an earlier read looks like).
    behaviour.silent.clear()
    behaviour.bad_checksum.add(2)
    garbled = chain.cycle(now=3.0)
    assert [level for level, _ in garbled.events] == ["warn"]
    assert "b re-ping" in garbled.events[0][1] and "still offline" in garbled.events[0][1]
    assert not chain.by_name["b"].online and garbled.readings()[0] == ["a"]
    behaviour.bad_checksum.clear()
    assert [text for _, text in chain.cycle(now=4.0).events] == ["b (id 2) answers again"]


def test_a_new_error_bit_is_reported_once_and_in_the_diagnostics(rig):
    chain, _, behaviour = rig
    behaviour.error[1] = int(ErrorBit.OVERHEATING)
    first, second = chain.cycle(), chain.cycle()
    assert [level for level, _ in first.events] == ["warn"] and first.events[0][1] == "a (id 1) reports ['overheating']"
    assert second.events == []
    status = chain.health()[1]
    assert (status.level, status.message) == ("warn", "overheating")


def test_bus_status_counts_cycles_per_second(rig):
    chain, _, _ = rig
    for t in (10.0, 10.1, 10.2, 10.3):
        chain.cycle(now=t)
    bus = chain.health(now=10.3)[0]
    assert (bus.name, bus.level, bus.message) == ("bus", "ok", "10.0 cycles/s")
    assert bus.values["cycles"] == 4 and bus.values["rate_hz"] == 10.0


def test_rate_meter_forgets_what_left_its_window():
    meter = RateMeter(window_s=1.0)
    assert meter.rate(0.0) == 0.0
    for t in (0.0, 0.5, 1.0, 1.25, 1.5):
        meter.tick(t)
    # At 1.5 s only 0.5 .. 1.5 remain: 4 events, 3 intervals over 1 s.
    assert meter.rate(1.5) == pytest.approx(3.0)


def test_status_levels_are_checked():
    with pytest.raises(ValueError, match="ok, warn, error, stale"):
        Status("bus", "x", "fine", "")


def test_empty_cycle_has_no_readings():
    assert CycleResult().readings() == ([], [], [], [])


# -- the cycle schedule -----------------------------------------------------------------------------------
MS = 1_000_000


def test_a_schedule_on_time_runs_one_cycle_per_tick_despite_jitter():
    schedule = CycleSchedule(20 * MS)
    ticks = [0, 20, 41, 59, 80, 102, 119, 140]  # ms: a timer a millisecond or two either side of its phase
    assert [schedule.due(t * MS) for t in ticks] == [1] * 8
    assert schedule.caught_up == schedule.skipped == 0


def test_a_late_tick_runs_the_cycles_it_missed():
    schedule = CycleSchedule(20 * MS)
    # A stall of 50 ms after the tick at 20: rcl drops the ticks due at 40 and 60 and fires at 70, then at 80.
    runs = [schedule.due(t * MS) for t in (0, 20, 70, 80, 100)]
    assert runs == [1, 1, 3, 0, 1]  # 40, 60 and 80 caught up at 70; the tick at 80 finds 80 done
    assert sum(runs) == 100 // 20 + 1 and schedule.caught_up == 2 and schedule.skipped == 0


def test_a_long_stall_catches_up_at_most_max_and_counts_the_rest():
    schedule = CycleSchedule(20 * MS, max_catch_up=3)
    assert schedule.due(0) == 1
    assert schedule.due(200 * MS) == 3  # 10 cycles due (20..200): 3 run, 7 skipped
    assert schedule.skipped == 7 and schedule.due(220 * MS) == 1


def test_a_clock_that_goes_back_starts_the_schedule_again_and_a_new_rate_applies_from_the_next_cycle():
    schedule = CycleSchedule(20 * MS)
    assert [schedule.due(t * MS) for t in (1000, 1020)] == [1, 1]
    assert schedule.due(5 * MS) == 1 and schedule.due(25 * MS) == 1  # a restarted simulation at 5 ms
    schedule.set_period(10 * MS)  # 100 Hz: the next cycle at 35 ms, not 45
    assert [schedule.due(t * MS) for t in (35, 45, 55)] == [1, 1, 1]
    with pytest.raises(ValueError):
        CycleSchedule(0)
