"""ServoChain (the driver's ROS-free core) against the simulated chain through the in-process port.

Start-up, the cycle, a servo that falls silent and comes back, the overload alarm and its recovery,
and goal clamping, all through real Protocol 1.0 bytes (``bhrsim://``) but without ROS.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from itertools import count

import pytest

from bhr_driver import sim
from bhr_driver.bus import CorruptReply, ServoBus
from bhr_driver.robot_model import RobotDescription
from bhr_driver.sim.chain import FaultConfig, SimChain, load_sim_config
from bhr_driver.sync_loop import ChainSettings, DriverError, ServoChain
from bhr_driver.transport import SerialTransport

ROBOT = RobotDescription.load()
_names = count()


def make_chain(sim_config=None, settings=None, robot=ROBOT):
    """A ServoChain on a fresh in-process simulated chain; returns (servo_chain, sim_chain)."""
    sim_chain = SimChain(sim_config or load_sim_config(None))
    name = f"test-chain-{next(_names)}"
    sim.register_chain(name, sim_chain)
    transport = SerialTransport(f"bhrsim://{name}")
    transport.open()
    return ServoChain(ServoBus(transport), robot.joints, settings or ChainSettings()), sim_chain


def run_cycles(chain, seconds, period=0.005):
    events, fresh = [], []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        result = chain.cycle()
        events += result.events
        fresh.append({s.joint.name for s in result.fresh})
        time.sleep(period)
    return events, fresh


def test_start_configures_every_servo_and_switches_torque_on():
    chain, sim_chain = make_chain()
    chain.start()
    for joint in ROBOT.joints:
        servo = sim_chain.servo(joint.servo_id)
        assert servo.get(24) == 1, f"{joint.name}: torque enable"
        assert servo.get(5) == 0, f"{joint.name}: return delay"
    result = chain.cycle()
    assert {s.joint.name for s in result.fresh} == set(ROBOT.joint_names)
    assert all(s.position == 0.0 for s in result.fresh)


def test_a_late_reply_from_another_servo_at_start_is_one_failed_ping():
    """A loaded host answers id 2's ping after its deadline: id 3's ping reads it (WrongId) and asks again."""
    chain, _ = make_chain()
    real_ping, late = chain.bus.ping, [True]

    def ping(servo_id):
        if servo_id == 3 and late:
            late.pop()
            raise CorruptReply(3, "servo 3: WrongId: status packet from id 2, expected id 3")
        return real_ping(servo_id)

    chain.bus.ping = ping
    chain.start()
    assert not late, "the late reply was never simulated"
    assert {s.joint.name for s in chain.cycle().fresh} == set(ROBOT.joint_names)


def test_missing_servo_at_start_lists_it():
    config = load_sim_config(None)
    config = replace(config, servos=tuple(s for s in config.servos if s.id != 4))
    chain, _ = make_chain(config)
    with pytest.raises(DriverError, match=r"\[4\].*l_shoulder_roll"):
        chain.start()


def test_commands_move_the_joints_and_are_clamped():
    chain, sim_chain = make_chain()
    chain.start()
    rejection, clamped = chain.command(["r_elbow", "l_elbow"], [0.5, 9.0], [])
    assert rejection is None and clamped == ["l_elbow"]
    run_cycles(chain, 1.0)
    truth = sim_chain.physical_joint_positions()
    assert truth["r_elbow"] == pytest.approx(0.5, abs=0.01)
    assert truth["l_elbow"] == pytest.approx(ROBOT.joint("l_elbow").max, abs=0.01)


@pytest.mark.parametrize(
    ("names", "positions", "velocities", "why"),
    [
        (["r_elbow"], [0.1, 0.2], [], "1 names but 2 positions"),
        (["r_elbow"], [0.1], [1.0, 2.0], "1 names but 2 velocities"),
        (["tail"], [0.1], [], "unknown joint name"),
        (["r_elbow", "r_elbow"], [0.1, 0.2], [], "more than once"),
        (["r_elbow"], [math.inf], [], "non-finite position"),
        (["r_elbow"], [0.1], [math.nan], "non-finite velocity"),
    ],
)
def test_bad_commands_are_rejected_whole(names, positions, velocities, why):
    chain, _ = make_chain()
    chain.start()
    rejection, _ = chain.command(names, positions, velocities)
    assert rejection is not None and why in rejection


def test_silent_servo_goes_offline_and_comes_back():
    settings = ChainSettings(offline_after=5, reping_period_s=0.1)
    chain, sim_chain = make_chain(settings=settings)
    chain.start()
    sim_chain.faults = FaultConfig(silent_ids=frozenset({3}))
    events, fresh = run_cycles(chain, 0.5)
    assert any("r_shoulder_roll (id 3) offline" in text for _, text in events)
    assert "r_shoulder_roll" not in fresh[-1] and len(fresh[-1]) == 5
    # Stale, never invented: while silent, the joint is absent from the cycle's fresh set.
    sim_chain.faults = FaultConfig()
    events, fresh = run_cycles(chain, 0.5)
    assert any("answers again" in text for _, text in events)
    assert fresh[-1] == set(ROBOT.joint_names)


def test_overload_at_a_stop_backs_off_and_restores_torque(tmp_path):
    # A world where the right elbow meets its stop (20 deg) well inside the software limit (90 deg).
    config = load_sim_config(None)
    servos = tuple(replace(s, stops_deg=(-20.0, 20.0)) if s.joint == "r_elbow" else s for s in config.servos)
    settings = ChainSettings(overload_recovery_s=0.2)
    chain, sim_chain = make_chain(replace(config, servos=servos, overload_trip_s=0.2), settings)
    chain.start()
    chain.command(["r_elbow"], [1.2], [])
    events, _ = run_cycles(chain, 1.5)
    texts = [text for _, text in events]
    assert any("overload" in t for t in texts), texts
    assert any("torque limit restored" in t for t in texts), texts
    elbow = chain.by_name["r_elbow"]
    assert elbow.overloads >= 1
    servo = sim_chain.servo(5)
    # Backed off: the goal is where the joint stopped, the torque limit is back, the alarm is gone.
    assert servo.get(34, 2) == servo.get(14, 2)
    assert abs(servo.get(30, 2) - servo.get(36, 2)) <= 3
    assert math.degrees(sim_chain.physical_joint_positions()["r_elbow"]) == pytest.approx(20.0, abs=1.0)


def test_port_loss_is_reported_and_recovered():
    chain, sim_chain = make_chain()
    chain.start()
    sim_chain.vanish(0.3)
    events, fresh = run_cycles(chain, 1.5, period=0.01)
    texts = [text for _, text in events]
    assert any("lost" in t for t in texts) and any("is back" in t for t in texts), texts
    assert fresh[-1] == set(ROBOT.joint_names)
    assert chain.port_losses == 1
