"""The camera node as a real process: simulated head camera with ground truth, video files, missing devices."""

from __future__ import annotations

import itertools
import time

import cv2
import numpy as np
import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PointStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image, JointState
from visualization_msgs.msg import ImageMarker

from bhr_driver.node_utils import IMAGE_QOS
from bhr_perception.image_conv import image_to_rgb

pytestmark = pytest.mark.integration


def stamp_of(msg) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def write_video(path, frames: int, fps: float = 30.0, size=(320, 240)) -> list[np.ndarray]:
    """A small MJPG file whose frame i shows the number i; returns the frames as decoded (RGB)."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, size)
    assert writer.isOpened()
    for i in range(frames):
        image = np.full((size[1], size[0], 3), 40, np.uint8)
        cv2.putText(image, str(i), (40, 170), cv2.FONT_HERSHEY_SIMPLEX, 4, (255, 255, 255), 8)
        writer.write(image)
    writer.release()
    capture = cv2.VideoCapture(str(path))
    decoded = []
    while True:
        ok, bgr = capture.read()
        if not ok:
            break
        decoded.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    capture.release()
    assert len(decoded) == frames
    return decoded


def test_sim_crawl_follows_the_joints_in_sim_time_with_truth_on_the_same_stamps(ros_graph):
    # The chain's own clock at 2x real time on /clock; the camera renders at 10 Hz of sim time.
    ros_graph.start(
        "dynamixel_driver",
        {"port": "sim", "publish_clock": True, "real_time_factor": 2.0, "use_sim_time": True, "rate_hz": 50.0},
    )
    images = ros_graph.probe.subscribe("camera/image_raw", Image, IMAGE_QOS)
    fixations = ros_graph.probe.subscribe("camera/sim/fixation", PointStamped)
    ros_graph.start("camera", {"source": "sim", "scene": "crawl", "rate_hz": 10.0, "use_sim_time": True})
    images.wait(3, timeout=40)
    images.clear()
    time.sleep(2.0)
    window = list(images.messages)
    wall = images.receive_times[-1] - images.receive_times[0]
    stamps = [stamp_of(m) for m in window]
    assert all(b > a for a, b in itertools.pairwise(stamps))
    # 10 Hz in sim time at 2x: about 20 images per wall second, 0.1 s of sim time apart.
    assert len(window) / wall == pytest.approx(20.0, rel=0.35)
    assert np.median(np.diff(stamps)) == pytest.approx(0.1, rel=0.2)
    first = window[0]
    assert (first.encoding, first.width, first.height, first.header.frame_id) == ("rgb8", 640, 480, "head_camera")
    assert image_to_rgb(first).std() > 10  # a textured view, not a blank frame

    # Every image has its fixation truth with exactly the same stamp.
    fixations.wait(1, timeout=10, predicate=lambda m: stamp_of(m) >= stamps[-1])
    truth_stamps = {stamp_of(m) for m in fixations.messages}
    assert set(stamps) <= truth_stamps
    at_rest = fixations.messages[-1].point
    assert abs(at_rest.x) < 0.5 and abs(at_rest.y) < 0.5  # the robot has not moved since the first frame

    # Bending the right elbow moves the view to the right (the camera follows sim/joint_states).
    commands = ros_graph.probe.publisher("joint_commands", JointState)
    commands.publish(JointState(name=["r_elbow"], position=[0.4]))
    fixations.wait(1, timeout=15, predicate=lambda m: m.point.x > 3.0)


def test_a_simulated_frame_is_stamped_with_the_time_of_the_pose_it_shows(ros_graph):
    """The joint states here are true 37 ms before the /clock ticks they come with (the simulated time they were
    taken at): each frame carries the stamp of the pose it rendered, not the node clock's tick."""
    clock = ros_graph.probe.publisher("/clock", Clock, wait_subscribers=0)
    poses = ros_graph.probe.publisher("sim/joint_states", JointState, wait_subscribers=0)
    images = ros_graph.probe.subscribe("camera/image_raw", Image, IMAGE_QOS)
    ros_graph.start("camera", {"source": "sim", "scene": "crawl", "rate_hz": 10.0, "use_sim_time": True})
    lag_ns, tick_ns = 37_000_000, 10_000_000
    pose_stamps: set[int] = set()
    t = 1_000 * 1_000_000_000
    deadline = time.monotonic() + 40
    while len(images.messages) < 8:
        assert time.monotonic() < deadline, f"{len(images.messages)} frames in 40 s"
        t += tick_ns
        clock.publish(Clock(clock=Time(sec=t // 1_000_000_000, nanosec=t % 1_000_000_000)))
        pose = t - lag_ns
        pose_stamps.add(pose)
        msg = JointState(name=["r_elbow"], position=[0.2])
        msg.header.stamp = Time(sec=pose // 1_000_000_000, nanosec=pose % 1_000_000_000)
        poses.publish(msg)
        time.sleep(0.005)
    stamps = [m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec for m in images.messages]
    later = stamps[2:]  # the first frames may come before the first pose (the power-on pose, stamped now)
    assert all(s in pose_stamps for s in later), "frames stamped with the node clock, not their pose's time"
    assert all(b > a for a, b in itertools.pairwise(stamps))


def test_sim_sit_publishes_marker_truth_with_the_image_stamps(ros_graph):
    images = ros_graph.probe.subscribe("camera/image_raw", Image, IMAGE_QOS)
    markers = ros_graph.probe.subscribe("camera/sim/markers", ImageMarker, 20)
    # No joint states at all: the power-on pose (arms down) puts both hands low in the view.
    camera = ros_graph.start("camera", {"source": "sim", "scene": "sit", "rate_hz": 15.0, "red_distractor": True})
    images.wait(5, timeout=40)
    last = stamp_of(images.messages[-1])
    markers.wait(2, timeout=10, predicate=lambda m: stamp_of(m) == last)
    by_stamp = {}
    for m in markers.messages:
        by_stamp.setdefault(stamp_of(m), {})[m.ns] = m
    for image in images.messages[-3:]:
        seen = by_stamp[stamp_of(image)]
        assert set(seen) == {"red", "green"}
        for m in seen.values():
            assert m.type == ImageMarker.CIRCLE and 0 <= m.position.x < 640 and 0 <= m.position.y < 480
            assert 20 < m.scale < 120 and m.fill_color.a == pytest.approx(1.0)
    assert by_stamp[last]["red"].position.x > by_stamp[last]["green"].position.x  # right hand on the right
    assert camera.alive()


def test_the_simulated_camera_waits_for_its_subscribers_and_both_see_the_first_frame(ros_graph):
    probe = ros_graph.probe
    first = probe.subscribe("camera/image_raw", Image, IMAGE_QOS)
    camera = ros_graph.start("camera", {"source": "sim", "scene": "sit", "rate_hz": 10.0, "wait_subscribers": 2})
    camera.wait_for_output("once camera/image_raw has 2 subscriber(s)", timeout=60, stream="stderr")
    deadline = time.monotonic() + 30
    while probe.node.count_publishers("camera/image_raw") < 1:
        assert time.monotonic() < deadline, "the camera's publisher was never seen"
        time.sleep(0.05)
    time.sleep(1.0)  # ten frames' time with one subscriber of two
    assert not first.messages, "the camera published before its second subscriber"
    second = probe.subscribe("camera/image_raw", Image, IMAGE_QOS)
    got_first, got_second = first.wait(3, timeout=30), second.wait(3, timeout=30)
    assert stamp_of(got_first[0]) == stamp_of(got_second[0]), "the two subscribers saw different first frames"
    assert camera.alive()


def test_video_file_plays_to_the_end_and_exits_cleanly(ros_graph, tmp_path):
    frames = write_video(tmp_path / "clip.avi", 45)
    images = ros_graph.probe.subscribe("camera/image_raw", Image, IMAGE_QOS)
    # wait_subscribers: the 1.5 s clip starts once the probe has matched (under load discovery took longer than
    # the clip, and every frame went out to nobody).
    camera = ros_graph.start("camera", {"source": str(tmp_path / "clip.avi"), "wait_subscribers": 1})
    assert camera.popen.wait(timeout=40) == 0
    assert "after 45 frames" in camera.stderr()
    got = images.wait(1, timeout=5)
    # Those received are in order, and the last one is the file's last frame (the node waits for the
    # acknowledgements before it exits).
    assert (got[-1].width, got[-1].height, got[-1].encoding) == (320, 240, "rgb8")
    assert np.array_equal(image_to_rgb(got[-1]), frames[-1])
    assert all(b > a for a, b in itertools.pairwise(stamp_of(m) for m in got))


def test_video_file_loops(ros_graph, tmp_path):
    write_video(tmp_path / "short.avi", 10, fps=30.0)
    images = ros_graph.probe.subscribe("camera/image_raw", Image, IMAGE_QOS)
    camera = ros_graph.start("camera", {"source": str(tmp_path / "short.avi"), "loop": True})
    images.wait(25, timeout=40)  # more frames than the file holds
    assert camera.alive()
    assert camera.stop() == 0


@pytest.mark.parametrize(
    ("source", "named"),
    [("/dev/video_bhr_missing", "/dev/video_bhr_missing"), ("9", "camera device 9"), ("missing.avi", "missing.avi")],
)
def test_unopenable_source_is_one_clear_error(ros_graph, source, named):
    camera = ros_graph.start("camera", {"source": source})
    assert camera.popen.wait(timeout=30) == 1
    err = camera.stderr()
    assert named in err and "Traceback" not in err


def test_real_footage_plays_through_the_node(ros_graph, shared_data):
    video = shared_data / "video" / "vtest.avi"
    images = ros_graph.probe.subscribe("camera/image_raw", Image, IMAGE_QOS)
    camera = ros_graph.start("camera", {"source": str(video)})
    got = images.wait(8, timeout=40)
    capture = cv2.VideoCapture(str(video))
    ok, bgr = capture.read()
    capture.release()
    assert ok
    assert (got[0].height, got[0].width) == bgr.shape[:2]
    assert image_to_rgb(got[-1]).std() > 10
    assert camera.alive()
