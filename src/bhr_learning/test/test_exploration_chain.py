"""Limit discovery through the simulated servo chain, without ROS.

The driver's ROS-free core (:class:`bhr_driver.sync_loop.ServoChain`) talks Protocol 1.0 over ``bhrsim://``
to the simulated AX-12A chain of ``config/sim_robot.yaml`` on a :class:`ManualClock` (20 ms bus cycles, a
command every 50 ms, the back-off sent in the cycle that saw the stop), exactly the loop the ``explorer`` and
``dynamixel_driver`` nodes run over DDS. The world's stops come from the sim file; the explorer only sees
positions and loads.

Tolerance: learned limits within 2 degrees of the simulated stops (measured: within 0.2 degree, the position
register's resolution of 0.29 degree).
"""

from __future__ import annotations

import math
from itertools import count

import pytest

from bhr_driver import ax12, sim
from bhr_driver.bus import ServoBus
from bhr_driver.robot_model import RobotDescription
from bhr_driver.sim.chain import ManualClock, SimChain, load_sim_config
from bhr_driver.sync_loop import ChainSettings, ServoChain
from bhr_driver.transport import SerialTransport
from bhr_learning.stage2.exploration import Exploration, ExplorationConfig
from bhr_learning.stage2.limits import LearnedLimits

ROBOT = RobotDescription.load()
NAMES = ROBOT.joint_names
TOLERANCE_DEG = 2.0
CYCLE_S = 0.02
CONTROL_S = 0.05
_names = count()


def run_exploration(config: ExplorationConfig):
    clock = ManualClock()
    world = load_sim_config(None)
    sim_chain = SimChain(world, clock=clock)
    name = f"explore-{next(_names)}"
    sim.register_chain(name, sim_chain)
    transport = SerialTransport(f"bhrsim://{name}")
    transport.open()
    chain = ServoChain(ServoBus(transport), ROBOT.joints, ChainSettings())
    chain.start()
    try:
        first = {s.joint.name: s.position for s in chain.cycle(now=clock.t).fresh}
        limits = LearnedLimits.from_software(NAMES, [j.min for j in ROBOT.joints], [j.max for j in ROBOT.joints])
        run = Exploration(limits, [first[n] for n in NAMES], clock.t, config)
        goals: list[tuple[float, dict[str, float]]] = []  # the goal registers after each cycle
        # The longest time each simulated servo pushed hard (|load| >= 0.8), and at its full torque limit (what
        # the overload alarm counts).
        high_load_s = dict.fromkeys(NAMES, 0.0)
        saturated_s = dict.fromkeys(NAMES, 0.0)
        pushing = dict.fromkeys(NAMES, 0.0)
        saturated = dict.fromkeys(NAMES, 0.0)
        next_command = clock.t
        while not run.finished(clock.t):
            if clock.t >= next_command - 1e-9:
                chain.command(NAMES, run.command(clock.t).tolist(), [])
                next_command += CONTROL_S
            clock.advance(CYCLE_S)
            result = chain.cycle(now=clock.t)
            state = {s.joint.name: (s.position, s.effort) for s in result.fresh}
            position = [state.get(n, (math.nan, math.nan))[0] for n in NAMES]
            effort = [state.get(n, (math.nan, math.nan))[1] for n in NAMES]
            if run.observe(clock.t, position, effort):
                chain.command(NAMES, run.command(clock.t).tolist(), [])
            wire = {}
            for joint in ROBOT.joints:
                servo = sim_chain.servo(joint.servo_id)
                wire[joint.name] = ax12.ticks_to_rad(servo.goals.last, joint.offset, joint.direction)
                pushing[joint.name] = pushing[joint.name] + CYCLE_S if abs(servo.load) >= 0.8 else 0.0
                high_load_s[joint.name] = max(high_load_s[joint.name], pushing[joint.name])
                saturated[joint.name] = saturated[joint.name] + CYCLE_S if abs(servo.load) >= 0.999 else 0.0
                saturated_s[joint.name] = max(saturated_s[joint.name], saturated[joint.name])
            goals.append((clock.t, wire))
        return run, chain, world, goals, high_load_s, saturated_s
    finally:
        chain.close()
        sim.unregister_chain(name)


@pytest.fixture(scope="module")
def explored():
    return run_exploration(ExplorationConfig(poses=14, seed=2))


def test_learned_limits_match_the_simulated_stops(explored):
    run, _, world, _, _, _ = explored
    stops = {s.joint: s.stops_deg for s in world.servos}
    report = []
    for joint in run.limits.joints:
        lo, hi = stops[joint.name]
        for side, stop, learned, software in (
            ("min", lo, joint.min, joint.software[0]),
            ("max", hi, joint.max, joint.software[1]),
        ):
            inside = math.radians(stop) > software if side == "min" else math.radians(stop) < software
            report.append(f"{joint.name} {side}: stop {stop:+.1f}, learned {math.degrees(learned):+.2f} deg")
            if inside:
                # The body blocks before the software limit: found by the load, within the tolerance.
                assert joint.source(side) == "stop", report[-1]
                assert abs(math.degrees(learned) - stop) <= TOLERANCE_DEG, report[-1]
            else:
                # Beyond the software limit: unreachable, the side stays the software limit.
                assert joint.source(side) == "software" and learned == software, report[-1]
    print("\n".join(report))
    assert sum(j.source(s) == "stop" for j in run.limits.joints for s in ("min", "max")) == 4


def test_no_goal_beyond_a_learned_limit_after_its_discovery(explored):
    run, _, _, goals, _, _ = explored
    found = {(e.joint, e.side): e.evidence for e in run.events if e.kind == "stop"}
    assert found, "no stop was found"
    half_tick = math.radians(300.0 / 1023.0) / 2
    for (joint, side), evidence in found.items():
        limit = run.limits.joint(joint).min if side == "min" else run.limits.joint(joint).max
        later = [wire[joint] for t, wire in goals if t > evidence.time_s + CYCLE_S]
        assert later, f"nothing on the wire after the {joint} {side} stop"
        worst = min(later) if side == "min" else max(later)
        # The goals keep the back-off margin from the learned limit (less half a tick of rounding).
        if side == "min":
            assert worst >= limit + run.config.backoff_margin - half_tick, (joint, side, worst, limit)
        else:
            assert worst <= limit - run.config.backoff_margin + half_tick, (joint, side, worst, limit)


def test_no_push_outlasts_max_push_and_the_overload_alarm_never_trips(explored):
    run, chain, world, _, high_load_s, saturated_s = explored
    assert all(servo.overloads == 0 for servo in chain.servos), {s.joint.name: s.overloads for s in chain.servos}
    max_push = run.config.detector.max_push_s
    print(f"longest push at |load| >= 0.8: {high_load_s}; at full torque: {saturated_s}")
    assert max(high_load_s.values()) <= max_push, high_load_s
    assert max(saturated_s.values()) <= max_push, saturated_s
    assert max_push < world.overload_trip_s
    assert all(e.kind == "stop" for e in run.events), run.events
