"""Perception nodes in a real graph: simulated driver -> simulated camera -> egomotion / marker_tracker.

``dynamixel_driver port:=sim`` publishes the ground-truth joint angles (``sim/joint_states``) that the
``camera source:=sim`` renders from; its ``publish_truth`` topics carry the renderer's exact answers with
the image stamps. Outputs are matched to images (and truth) by stamp, never by arrival order. Arms are
moved through ``joint_commands`` as any learning node would.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from geometry_msgs.msg import PointStamped, Vector3Stamped
from sensor_msgs.msg import Image, JointState
from std_srvs.srv import Trigger
from visualization_msgs.msg import ImageMarker

from bhr_driver.node_utils import IMAGE_QOS
from bhr_ws.graph import GraphError

pytestmark = pytest.mark.integration

JOINTS = ["r_shoulder_pitch", "l_shoulder_pitch", "r_shoulder_roll", "l_shoulder_roll", "r_elbow", "l_elbow"]
RATE_HZ = 10.0  # camera rate: enough frames, little load on a shared machine


def key(msg) -> tuple[int, int]:
    return msg.header.stamp.sec, msg.header.stamp.nanosec


def seconds(msg) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


# Joint speed of the test's moves: slow enough that the view shifts a few px per frame at RATE_HZ (at the
# servos' full speed a frame could jump tens of px, which is not what babbling does).
MOVE_SPEED_RAD_S = 0.5


def command(publisher, **angles: float) -> None:
    msg = JointState(
        name=list(angles), position=[float(v) for v in angles.values()], velocity=[MOVE_SPEED_RAD_S] * len(angles)
    )
    publisher.publish(msg)


def wait_until(predicate, timeout: float, what: str, graph) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        graph.check_alive()
        if time.monotonic() > deadline:
            raise GraphError(f"{what} within {timeout} s")
        time.sleep(0.05)


def start_sim_camera(graph, scene: str) -> None:
    graph.start("dynamixel_driver", {"port": "sim"})
    graph.start("camera", {"source": "sim", "scene": scene, "rate_hz": RATE_HZ, "publish_truth": True})


def test_fixation_has_the_image_stamps_follows_the_truth_and_resets(ros_graph):
    start_sim_camera(ros_graph, "crawl")
    ros_graph.start("egomotion")
    probe = ros_graph.probe
    images = probe.subscribe("camera/image_raw", Image, IMAGE_QOS)
    fixations = probe.subscribe("egomotion/fixation", PointStamped)
    rotations = probe.subscribe("egomotion/rotation", Vector3Stamped)
    truth = probe.subscribe("camera/sim/fixation", PointStamped)
    image_keys: set[tuple[int, int]] = set()

    def matched() -> list[PointStamped]:
        image_keys.update(key(m) for m in list(images.messages))
        return [m for m in list(fixations.messages) if key(m) in image_keys]

    wait_until(lambda: len(matched()) >= 10, 60, "no 10 fixations with the stamps of received images", ros_graph)
    # Every fixation stamped inside the window of received images is the stamp of one of them.
    first, last = min(image_keys), max(image_keys)
    inside = [m for m in list(fixations.messages) if first <= key(m) <= last]
    assert all(key(m) in image_keys for m in inside), "a fixation carries a stamp no image had"
    # The image rotation too: one per frame, with the image's stamp; only z (in-plane) is estimated.
    rotations.wait(10, 30)
    inside = [m for m in list(rotations.messages) if first <= key(m) <= last]
    assert inside and all(key(m) in image_keys for m in inside), "a rotation carries a stamp no image had"
    assert all(m.vector.x == 0.0 and m.vector.y == 0.0 for m in list(rotations.messages))

    # Babble: the arms move, the view shifts, the fixation follows the renderer's truth.
    joints = probe.publisher("joint_commands", JointState)
    command(joints, r_shoulder_pitch=0.3, l_shoulder_pitch=-0.2, r_shoulder_roll=0.25, r_elbow=0.3)
    truth_by_key = {}

    def moved_and_settled() -> bool:
        truth_by_key.update({key(m): m for m in list(truth.messages)})
        recent = [truth_by_key[k] for k in sorted(truth_by_key)[-4:]]
        if len(recent) < 4 or np.hypot(recent[-1].point.x, recent[-1].point.y) < 5.0:
            return False
        return np.ptp([m.point.x for m in recent]) < 0.05 and np.ptp([m.point.y for m in recent]) < 0.05

    wait_until(moved_and_settled, 60, "the view did not move and settle", ros_graph)
    pairs = [(f, truth_by_key[key(f)]) for f in list(fixations.messages)[-10:] if key(f) in truth_by_key]
    assert pairs, "no fixation shares a stamp with the truth"
    for f, t in pairs:
        # Egomotion started from the camera's power-on view, as the truth did (the arms had not moved).
        assert np.hypot(f.point.x - t.point.x, f.point.y - t.point.y) < 5.0, (f.point, t.point)
    # The move rolls the torso, so the view turns (the renderer's camera: about -0.2 rad about its axis).
    turned = list(rotations.messages)[-1].vector.z
    assert turned < -0.02, f"image rotation {turned} rad after the move"

    # ~/reset re-centres the fixation; the robot holds still, so it stays at (0, 0).
    response = probe.call(Trigger, "/egomotion/reset", Trigger.Request())
    assert response.success, response.message
    after = time.time() + 0.3
    fixations.wait(3, 30, predicate=lambda m: seconds(m) > after)
    recentred = [m for m in list(fixations.messages) if seconds(m) > after]
    assert all(np.hypot(m.point.x, m.point.y) < 1.0 for m in recentred), [m.point for m in recentred]
    rotations.wait(3, 30, predicate=lambda m: seconds(m) > after)
    unturned = [m.vector.z for m in list(rotations.messages) if seconds(m) > after]
    assert all(abs(z) < 0.01 for z in unturned), unturned


def test_markers_have_the_image_stamps_match_the_truth_and_lost_ones_are_removed(ros_graph):
    start_sim_camera(ros_graph, "sit")
    ros_graph.start("marker_tracker")
    probe = ros_graph.probe
    images = probe.subscribe("camera/image_raw", Image, IMAGE_QOS)
    markers = probe.subscribe("markers", ImageMarker, 50)
    truth = probe.subscribe("camera/sim/markers", ImageMarker, 50)
    joints = probe.publisher("joint_commands", JointState)

    # Both hands up in front of the camera, fully visible.
    command(joints, r_shoulder_pitch=1.5, l_shoulder_pitch=1.5)

    def visible_truth(colour: str) -> dict:
        return {key(m): m for m in list(truth.messages) if m.ns == colour and m.fill_color.a > 0.99}

    def settled(colour: str) -> bool:
        recent = [visible_truth(colour)[k] for k in sorted(visible_truth(colour))[-4:]]
        return len(recent) == 4 and np.ptp([m.position.y for m in recent]) < 0.05 and recent[-1].position.y < 200

    wait_until(lambda: settled("red") and settled("green"), 60, "the hands did not come up and settle", ros_graph)
    markers.wait(8, 30, predicate=lambda m: key(m) in visible_truth("red") and m.ns == "red")
    image_keys = {key(m) for m in list(images.messages)}
    by_stamp: dict[tuple[int, int], list[ImageMarker]] = {}
    for m in list(markers.messages):
        by_stamp.setdefault(key(m), []).append(m)
    # One message per colour per frame, all stamped like an image (the first and last frames seen may be
    # cut by the subscription's start or by this check's moment).
    common = [k for k in by_stamp if k in image_keys and min(by_stamp) < k < max(by_stamp)]
    assert len(common) >= 5
    assert all(sorted(m.ns for m in by_stamp[k]) == ["green", "red"] for k in common)
    assert all(k in image_keys for k in by_stamp if min(image_keys) <= k <= max(image_keys))
    for colour in ("red", "green"):
        reference = visible_truth(colour)
        found = [m for m in list(markers.messages) if m.ns == colour and key(m) in reference]
        assert found
        for m in found:
            t = reference[key(m)]
            assert m.action == ImageMarker.ADD and m.type == ImageMarker.CIRCLE and m.id == 0
            assert np.hypot(m.position.x - t.position.x, m.position.y - t.position.y) < 1.5
            assert m.scale == pytest.approx(t.scale, rel=0.1)

    # The right hand swings out of view: its marker is removed, frame after frame, never guessed.
    command(joints, r_shoulder_roll=1.5)
    markers.wait(5, 60, predicate=lambda m: m.ns == "red" and m.action == ImageMarker.REMOVE)
    truth_keys_red = {key(m) for m in list(truth.messages) if m.ns == "red"}
    removed = [m for m in list(markers.messages) if m.ns == "red" and m.action == ImageMarker.REMOVE]
    assert any(key(m) not in truth_keys_red for m in removed)
    assert all(m.header.stamp.sec or m.header.stamp.nanosec for m in removed)


def test_a_bad_marker_parameter_names_itself(ros_graph):
    tracker = ros_graph.start("marker_tracker", {"green.hsv_ranges": [40, 100, 60, 85, 255]})
    assert tracker.popen.wait(timeout=30) == 1
    err = tracker.stderr()
    assert "green.hsv_ranges" in err and "6 integers" in err and "Traceback" not in err


def test_a_bad_estimator_names_the_valid_ones(ros_graph):
    egomotion = ros_graph.start("egomotion", {"estimator": "kalman"})
    assert egomotion.popen.wait(timeout=30) == 1
    err = egomotion.stderr()
    assert "estimator" in err and "ransac, lmeds, lstsq, homography" in err and "Traceback" not in err
