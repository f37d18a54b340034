"""Two simulated robots in one ROS domain, under the namespaces /bhr1 and /bhr2, with no cross-talk.

Each robot is ``ax12_sim`` + ``dynamixel_driver`` + a simulated ``camera`` started by
:func:`bhr_ws.robot.start_robot` with its own namespace; only /bhr1's simulation publishes ``/clock`` (the domain's
one time source) and /bhr2 runs on it. A command to one robot moves that robot's joint only, every topic of a
namespace is published by that namespace's nodes alone, and a recorder in /bhr2 records robot 2 alone.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from sensor_msgs.msg import Image, JointState

from bhr_learning.bags import BagReader
from bhr_ws.graph import resolve_name
from bhr_ws.progress import wait_for_subscriptions
from bhr_ws.robot import start_robot
from bhr_ws.testing import needs_executables

pytestmark = [pytest.mark.integration, needs_executables("ax12_sim", "dynamixel_driver", "camera", "recorder")]

ROBOTS = ("/bhr1", "/bhr2")
#: Topics every namespaced robot carries (relative names, as the nodes declare them).
ROBOT_TOPICS = ("joint_states", "sim/joint_states", "camera/image_raw", "diagnostics")
#: ROS-wide topics that belong to no robot.
GLOBAL_TOPICS = {"/clock", "/rosout", "/parameter_events"}


def position(msg: JointState, joint: str) -> float:
    """The joint's position in ``msg``; NaN when the message leaves it out (the driver's read of it failed)."""
    return dict(zip(msg.name, msg.position, strict=True)).get(joint, math.nan)


def readings(collector, joint: str, count: int = 3) -> list[float]:
    """At least ``count`` readings of ``joint`` from the messages ``collector`` receives (cycles without it skipped)."""
    got = collector.wait(count, timeout=15, predicate=lambda m: joint in m.name)
    return [position(m, joint) for m in got]


def test_two_robots_in_one_domain_do_not_hear_each_other(ros_graph, tmp_path):
    probe = ros_graph.probe
    states = {ns: probe.subscribe(resolve_name("joint_states", ns), JointState) for ns in ROBOTS}
    for ns in ROBOTS:
        # The sit scene at a low frame rate: two renderers share the cores with two chains and two drivers.
        start_robot(ros_graph, scene="sit", rate_hz=4.0, namespace=ns, publish_clock=ns == ROBOTS[0])
    for ns in ROBOTS:
        states[ns].wait(5, timeout=60)
    images_before = {ns: probe.wait_for_message(resolve_name("camera/image_raw", ns), Image, 120) for ns in ROBOTS}

    # Nothing of either robot lands in the root namespace, and each namespace's topics come from its own nodes.
    topics = {name for name, _ in probe.node.get_topic_names_and_types()}
    strays = {t for t in topics - GLOBAL_TOPICS if not t.startswith(tuple(f"{ns}/" for ns in ROBOTS))}
    assert not strays, f"topics outside the robots' namespaces: {sorted(strays)}"
    for ns in ROBOTS:
        for topic in ROBOT_TOPICS:
            publishers = probe.node.get_publishers_info_by_topic(resolve_name(topic, ns))
            assert publishers, f"nobody publishes {resolve_name(topic, ns)}"
            assert {p.node_namespace for p in publishers} == {ns}, (
                topic,
                [(p.node_namespace, p.node_name) for p in publishers],
            )
    clock_publishers = probe.node.get_publishers_info_by_topic("/clock")
    assert [(p.node_namespace, p.node_name) for p in clock_publishers] == [("/bhr1", "ax12_sim")]
    # Private names follow the node's namespace too.
    services = {name for name, _ in probe.node.get_service_names_and_types()}
    assert {"/bhr1/ax12_sim/vanish", "/bhr2/ax12_sim/vanish"} <= services

    # A recorder in /bhr2 records robot 2's joint_states (its relative name resolves in its namespace).
    bag = tmp_path / "bhr2_bag"
    recorder = ros_graph.start("recorder", {"output": str(bag), "topics": ["joint_states"]}, namespace="/bhr2")
    wait_for_subscriptions(ros_graph, recorder, "recorder", ["joint_states"], 60, namespace="/bhr2")

    # Robot 1 bends its right elbow; robot 2, commanded nothing, holds its power-on pose.
    for ns in ROBOTS:
        states[ns].clear()
    command = probe.publisher(resolve_name("joint_commands", ROBOTS[0]), JointState)
    command.publish(JointState(name=["r_elbow"], position=[0.5]))
    states["/bhr1"].wait(1, timeout=15, predicate=lambda m: abs(position(m, "r_elbow") - 0.5) < 0.02)
    still = readings(states["/bhr2"], "r_elbow")
    assert all(abs(p) < 0.006 for p in still), still

    # ... and the other way round: robot 2's left elbow moves, robot 1's stays where it was (0).
    states["/bhr1"].clear()
    other = probe.publisher(resolve_name("joint_commands", ROBOTS[1]), JointState)
    other.publish(JointState(name=["l_elbow"], position=[-0.4]))
    states["/bhr2"].wait(1, timeout=15, predicate=lambda m: abs(position(m, "l_elbow") + 0.4) < 0.02)
    held_left, held_right = readings(states["/bhr1"], "l_elbow"), readings(states["/bhr1"], "r_elbow")
    assert all(abs(p) < 0.006 for p in held_left), held_left
    assert all(abs(p - 0.5) < 0.02 for p in held_right), held_right

    # A second of robot 2 at its new pose before the recorder stops: the recorder hears it as the probe does.
    states["/bhr2"].clear()
    moved = readings(states["/bhr2"], "l_elbow", count=50)
    assert all(abs(p + 0.4) < 0.02 for p in moved[-10:]), moved

    # The recording holds robot 2 alone: its left elbow's move, never robot 1's right elbow.
    assert recorder.stop(timeout=30) == 0
    with BagReader(bag) as reader:
        assert set(reader.topics) == {"/bhr2/joint_states"}
        recorded = [msg for _, msg in reader.decoded(["/bhr2/joint_states"])]
    right = [p for m in recorded for n, p in zip(m.name, m.position, strict=True) if n == "r_elbow"]
    left = [p for m in recorded for n, p in zip(m.name, m.position, strict=True) if n == "l_elbow"]
    assert right and max(abs(p) for p in right) < 0.006
    # (Its last messages may still be on their way when the recorder stops: the move shows, not its end.)
    assert min(left) < -0.2

    # Each camera renders its own robot: both views changed (each robot moved an arm), and differently.
    images_after = {}
    for ns in ROBOTS:
        stamp = images_before[ns].header.stamp
        images_after[ns] = probe.wait_for_message(
            resolve_name("camera/image_raw", ns),
            Image,
            90,
            predicate=lambda m, s=stamp: (
                (m.header.stamp.sec, m.header.stamp.nanosec) > (s.sec, s.nanosec + 500_000_000)
            ),
        )
    pixels = {
        ns: (np.frombuffer(images_before[ns].data, np.uint8), np.frombuffer(images_after[ns].data, np.uint8))
        for ns in ROBOTS
    }
    for ns, (before, after) in pixels.items():
        assert not np.array_equal(before, after), f"{ns}'s camera did not see its arm move"
    assert not np.array_equal(pixels["/bhr1"][1], pixels["/bhr2"][1])
    ros_graph.check_alive()
    # One /clock in the domain: the simulation that publishes it found no other (it looks every 2 s).
    sims = {c.name: c for c in ros_graph.children}
    assert "publish_clock:=false" not in sims["bhr1_ax12_sim"].stderr()


def test_a_second_clock_in_the_domain_is_reported(ros_graph, tmp_path):
    """Two simulations both publishing /clock: each says so once, naming the fix."""
    sims = [
        ros_graph.start(
            "ax12_sim", {"port_file": str(tmp_path / f"{ns[1:]}.port"), "publish_clock": True}, namespace=ns
        )
        for ns in ROBOTS
    ]
    for sim in sims:
        sim.wait_for_output("publish_clock:=false", timeout=30, stream="stderr")
    assert all(sim.alive() for sim in sims)
