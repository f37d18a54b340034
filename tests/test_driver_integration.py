"""The dynamixel_driver node against the simulated AX-12A chain over a real pty, on loopback DDS.

Each test starts real processes (``ax12_sim``, ``dynamixel_driver``) in its own ROS domain and waits for
messages with deadlines. Where a test must look inside the simulated servos (goals that reached the wire,
torque enable after shutdown) it either serves the chain from this process (the same ``PtyServer`` that
``ax12_sim`` uses) or reads the servos' control tables over the pty once the driver has let go of it.
"""

from __future__ import annotations

import itertools
import math
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from bhr_driver import ax12
from bhr_driver.bus import ServoBus
from bhr_driver.robot_model import RobotDescription, find_config
from bhr_driver.sim.chain import SimChain, load_sim_config
from bhr_driver.sim.ports import PtyServer
from bhr_driver.transport import SerialTransport
from bhr_ws.graph import GraphError

pytestmark = pytest.mark.integration

ROBOT = RobotDescription.load()
NAMES = ROBOT.joint_names


def start_sim(graph, tmp_path: Path, **params) -> str:
    """Start ax12_sim on a pty with a stable symlink; returns the symlink path."""
    link = tmp_path / "ttyBHR0"
    port_file = tmp_path / "ax12_sim.port"
    sim = graph.start("ax12_sim", {"link": str(link), "port_file": str(port_file), **params})
    deadline = time.monotonic() + 20
    while not (port_file.exists() and port_file.read_text().strip()):
        if not sim.alive():
            raise GraphError(f"ax12_sim exited:\n{sim.stderr()}")
        assert time.monotonic() < deadline, "ax12_sim did not write its port file"
        time.sleep(0.05)
    return str(link)


def wait_states(graph, count: int = 1, timeout: float = 30.0):
    states = graph.probe.subscribe("joint_states", JointState)
    states.wait(count, timeout)
    return states


def positions_by_name(msg: JointState) -> dict[str, float]:
    return dict(zip(msg.name, msg.position, strict=True))


def test_states_at_rate_and_commands_reached(ros_graph, tmp_path):
    port = start_sim(ros_graph, tmp_path)
    ros_graph.start("dynamixel_driver", {"port": port, "rate_hz": 50.0})
    states = wait_states(ros_graph)

    # Rate: joint_states at >= 90 % of rate_hz over 3 s, every message complete and stamped in order.
    states.clear()
    time.sleep(3.0)
    window = list(zip(states.messages, states.receive_times, strict=True))
    rate = (len(window) - 1) / (window[-1][1] - window[0][1])
    assert rate >= 0.9 * 50.0, f"joint_states at {rate:.1f} Hz"
    # Over a clean bus every cycle reads every servo (a missed read leaves a joint out, never invents it).
    complete = sum(sorted(m.name) == sorted(NAMES) for m, _ in window)
    assert complete >= 0.95 * len(window)
    stamps = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m, _ in window]
    assert all(b > a for a, b in itertools.pairwise(stamps))

    # Commands: every joint reaches its target within 0.02 rad (about 4 ticks: compliance + rounding).
    targets = [0.6, -0.5, 0.4, -0.3, 0.8, -0.7]
    pub = ros_graph.probe.publisher("joint_commands", JointState)
    pub.publish(JointState(name=NAMES, position=targets))

    latest: dict[str, float] = {}

    def reached(msg: JointState) -> bool:
        # A cycle may leave out a servo whose read failed: judge the latest reading of each joint.
        latest.update(positions_by_name(msg))
        return all(abs(latest.get(n, math.inf) - t) < 0.02 for n, t in zip(NAMES, targets, strict=True))

    states.wait(1, timeout=5.0, predicate=reached)


def test_goals_on_the_wire_never_leave_the_limits(ros_graph, tmp_path):
    """10,000 random commands (in range, far out of range, huge): no goal outside the limits reaches a servo."""
    chain = SimChain(load_sim_config(None))
    server = PtyServer(chain)
    try:
        ros_graph.start("dynamixel_driver", {"port": server.path, "rate_hz": 200.0})
        wait_states(ros_graph)
        pub = ros_graph.probe.publisher("joint_commands", JointState)
        rng = np.random.default_rng(7)
        for i in range(10_000):
            scale = rng.choice([1.0, 3.0, 1e6])
            targets = (rng.uniform(-1, 1, len(NAMES)) * scale * 2.0).tolist()
            pub.publish(JointState(name=NAMES, position=targets))
            if i % 50 == 0:
                time.sleep(0.01)  # let the driver's cycles interleave with the stream of commands
        time.sleep(0.5)
        ros_graph.check_alive()
    finally:
        server.close()
    total = 0
    for joint in ROBOT.joints:
        record = chain.servo(joint.servo_id).goals
        lo, hi = ax12.goal_tick_range(joint.min, joint.max, 0, 1023, joint.offset, joint.direction)
        total += record.count
        assert lo <= record.min and record.max <= hi, (
            f"{joint.name}: goals {record.min}..{record.max}, allowed {lo}..{hi}"
        )
        # The stream did push every joint to both of its limits.
        assert record.min == lo and record.max == hi
    # Commands arrive faster than the bus cycles (the subscription keeps the latest), so far fewer goals
    # than commands reach the wire; enough did to see every joint pushed to both limits.
    assert total >= 6 * 20


def test_faulty_bus_keeps_publishing_and_never_publishes_corrupt_values(ros_graph, tmp_path):
    port = start_sim(ros_graph, tmp_path, drop_rate=0.05, corrupt_rate=0.05, seed=3)
    ros_graph.start("dynamixel_driver", {"port": port, "rate_hz": 50.0})
    states = wait_states(ros_graph)
    diagnostics = ros_graph.probe.subscribe("diagnostics", DiagnosticArray)
    states.clear()
    time.sleep(4.0)
    messages = list(states.messages)
    assert len(messages) >= 0.8 * 50 * 4, f"only {len(messages)} joint_states in 4 s"
    # The servos hold their power-on pose (0 rad), so any value a corrupted reply slipped through would show.
    published = [p for m in messages for p in m.position]
    assert published and all(p == 0.0 for p in published), f"unexpected positions {set(published) - {0.0}}"
    # ... and the faults did happen: some cycles lacked some joints, and diagnostics counted them.
    assert sum(len(m.name) for m in messages) < 6 * len(messages)
    diag = diagnostics.wait(1, timeout=5.0)[-1]
    counts = {s.name: {kv.key: kv.value for kv in s.values} for s in diag.status}
    failures = sum(int(v.get("no_reply", 0)) + int(v.get("corrupt", 0)) for v in counts.values())
    assert failures > 0


def test_port_vanishes_and_driving_resumes_within_2_s(ros_graph, tmp_path):
    port = start_sim(ros_graph, tmp_path, vanish_duration_s=1.0)
    driver = ros_graph.start("dynamixel_driver", {"port": port, "rate_hz": 50.0})
    states = wait_states(ros_graph)
    response = ros_graph.probe.call(Trigger, "/ax12_sim/vanish", Trigger.Request())
    assert response.success, response.message
    returned_at = time.monotonic() + 1.0
    # joint_states stop while the port is gone ...
    time.sleep(0.5)
    gap_start = len(states.messages)
    time.sleep(0.3)
    assert len(states.messages) - gap_start <= 1
    # ... and come back, with commands obeyed again, within 2 s of the port's return.
    first_back = states.wait(gap_start + 1, timeout=10.0)[gap_start]
    back_at = states.receive_times[gap_start]
    assert back_at - returned_at < 2.0, f"driving again {back_at - returned_at:.2f} s after the port returned"
    assert sorted(first_back.name) == sorted(NAMES)
    pub = ros_graph.probe.publisher("joint_commands", JointState)
    pub.publish(JointState(name=["r_elbow"], position=[0.5]))
    states.wait(1, timeout=5.0, predicate=lambda m: abs(positions_by_name(m).get("r_elbow", 0.0) - 0.5) < 0.02)
    assert driver.alive()
    assert "lost" in driver.stderr() + driver.stdout()


def test_sigterm_switches_torque_off(ros_graph, tmp_path):
    port = start_sim(ros_graph, tmp_path)
    driver = ros_graph.start("dynamixel_driver", {"port": port})
    wait_states(ros_graph)
    assert driver.stop(sig=signal.SIGTERM) == 0
    assert "Traceback" not in driver.stderr()
    transport = SerialTransport(port, adapter_latency_s=0.02)
    transport.open()
    try:
        bus = ServoBus(transport)
        for joint in ROBOT.joints:
            assert bus.read(joint.servo_id, ax12.TORQUE_ENABLE, 1).params[0] == 0, joint.name
    finally:
        transport.close()


def test_missing_servo_is_a_clear_error(ros_graph, tmp_path):
    robot = yaml.safe_load(find_config("robot.yaml").read_text())
    robot["robot"]["joints"].append({"name": "head_pan", "id": 9, "min": -1.0, "max": 1.0})
    robot_file = tmp_path / "robot_with_head.yaml"
    robot_file.write_text(yaml.safe_dump(robot))
    port = start_sim(ros_graph, tmp_path)
    driver = ros_graph.start("dynamixel_driver", {"port": port, "robot_description": str(robot_file)})
    assert driver.popen.wait(timeout=30) == 1
    assert "no reply from servo id(s) [9]" in driver.stderr()
    assert "Traceback" not in driver.stderr()


def test_bad_commands_are_rejected_with_a_warning_naming_them(ros_graph, tmp_path):
    port = start_sim(ros_graph, tmp_path)
    driver = ros_graph.start("dynamixel_driver", {"port": port})
    states = wait_states(ros_graph)
    pub = ros_graph.probe.publisher("joint_commands", JointState)
    pub.publish(JointState(name=["r_elbow", "tail"], position=[0.5, 0.1]))
    pub.publish(JointState(name=["l_elbow"], position=[math.nan]))
    pub.publish(JointState(name=["r_shoulder_roll", "l_elbow"], position=[0.3]))
    deadline = time.monotonic() + 10
    while not all(s in driver.stderr() + driver.stdout() for s in ("'tail'", "['l_elbow']", "2 names but 1")):
        assert time.monotonic() < deadline, driver.stderr()
        time.sleep(0.05)
    states.clear()
    latest = states.wait(10, timeout=5.0)[-1]
    assert all(p == 0.0 for p in latest.position), "a rejected command moved a joint"


def test_in_process_sim_publishes_states_and_clock(ros_graph):
    ros_graph.start("dynamixel_driver", {"port": "sim", "publish_clock": True, "real_time_factor": 2.0})
    wait_states(ros_graph)
    clocks = ros_graph.probe.subscribe("/clock", Clock)
    got = clocks.wait(20, timeout=10.0)
    sim_s = [c.clock.sec + 1e-9 * c.clock.nanosec for c in got]
    wall_s = clocks.receive_times[: len(sim_s)]
    # Sim time runs at the real-time factor against the wall clock.
    ratio = (sim_s[-1] - sim_s[0]) / (wall_s[len(sim_s) - 1] - wall_s[0])
    assert 1.5 < ratio < 2.5


def test_the_robot_in_a_world_reads_its_rewired_mirrored_servo(ros_graph, tmp_path):
    """start_robot in a world (bhr_ws.worlds): the driver, with the belief's joint table, reads what the world
    wired; the camera renders the world's build from its power-on pose."""
    from sensor_msgs.msg import Image

    from bhr_ws.robot import start_robot
    from bhr_ws.worlds import world_from_overlay

    # Servo 1 (the belief's r_shoulder_pitch) turns the left elbow, mounted mirrored, at 15 deg at power-on.
    servos = {1: {"joint": "l_elbow", "mirrored": True, "initial_deg": 15.0}, 6: {"joint": "r_shoulder_pitch"}}
    build = {"camera": {"tilt_deg": 28.0}}
    world = world_from_overlay({"world": {"name": "rewired", "servos": servos, "build": build}})
    truth = ros_graph.probe.subscribe("sim/joint_states", JointState)
    images = ros_graph.probe.subscribe("camera/image_raw", Image)
    start_robot(ros_graph, scene="crawl", world=world, world_dir=tmp_path / "world")
    read = positions_by_name(wait_states(ros_graph).messages[-1])
    physical = positions_by_name(truth.wait(1, 30)[-1])
    assert math.degrees(read["r_shoulder_pitch"]) == pytest.approx(-15.0, abs=0.3)
    assert math.degrees(physical["l_elbow"]) == pytest.approx(15.0, abs=0.3)  # held at the tick it read
    assert read["l_elbow"] == pytest.approx(0.0, abs=0.006)
    assert images.wait(1, 30)[0].width == 640
    assert (tmp_path / "world" / "world.yaml").is_file()


def test_simulated_readings_and_frames_are_stamped_when_they_were_true(ros_graph, tmp_path):
    """Under sim time the readings carry the simulated time they were taken at.

    The node clock is the last /clock processed (published every 10 ms of wall time, 20 ms simulated at twice
    real time, and later still when the process is busy); stamped with it, the readings were a median 30 ms early
    in the stage-1 graph. Here one joint swings at 1.5 rad/s and each reading is compared with the simulation's
    own truth (``sim/joint_states``, stamped by the simulated clock) at its stamp.
    """
    truth = ros_graph.probe.subscribe("sim/joint_states", JointState, qos=200)
    from bhr_ws.robot import start_robot

    start_robot(ros_graph, scene="crawl", rtf=2.0, rate_hz=12.0)
    states = wait_states(ros_graph)
    pub = ros_graph.probe.publisher("joint_commands", JointState)
    time.sleep(1.5)  # the driver's estimate of the simulated time needs a second of /clock
    states.clear()
    truth.clear()
    for target in (0.5, -0.5) * 4:
        pub.publish(JointState(name=["r_elbow"], position=[target], velocity=[1.5]))
        time.sleep(0.6)

    def series(messages):
        stamps = np.array([m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec for m in messages])
        angle = np.array([positions_by_name(m).get("r_elbow", math.nan) for m in messages])
        keep = np.isfinite(angle)
        return stamps[keep], angle[keep]

    t_read, read = series(list(states.messages))
    t_true, true = series(list(truth.messages))
    inside = (t_read > t_true[0] + 100_000_000) & (t_read < t_true[-1] - 100_000_000)
    moving = np.abs(np.gradient(np.interp(t_read, t_true, true), t_read * 1e-9)) > 0.5
    use = inside & moving
    assert use.sum() >= 50, f"only {use.sum()} readings while the joint moved"
    shifts_ms = np.arange(-60, 61, 2)
    rms = [np.sqrt(np.mean((read[use] - np.interp(t_read[use] + s * 1e6, t_true, true)) ** 2)) for s in shifts_ms]
    best = shifts_ms[int(np.argmin(rms))]
    at_stamp = rms[list(shifts_ms).index(0)]
    # Measured here: the truth 2 ms before the stamps (the reply comes after the read), 4 mrad off at the stamps;
    # stamped with the node clock, 10 ms after them and 15-17 mrad off.
    assert -8 <= best <= 6, f"readings match the truth {best} ms after their stamps (RMS {min(rms):.4f} rad)"
    assert at_stamp < 0.009, f"readings {at_stamp:.4f} rad RMS off the truth at their stamps"
