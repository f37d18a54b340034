"""``ros2 param set`` on running nodes: live parameters change what the node does, read-only ones are refused
with the reason; ``--help`` on every executable prints its parameters and starts nothing.

Sets go through each node's ``/<node>/set_parameters`` service, as ``ros2 param set`` sends them.
"""

from __future__ import annotations

import subprocess
import threading
import time

import cv2
import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Header
from visualization_msgs.msg import ImageMarker

from bhr_driver.node_utils import IMAGE_QOS
from bhr_driver.robot_model import find_config
from bhr_perception.image_conv import numpy_to_image
from bhr_ws.graph import find_executable

pytestmark = pytest.mark.integration

EXECUTABLES = [
    "dynamixel_driver",
    "ax12_sim",
    "camera",
    "egomotion",
    "marker_tracker",
    "recorder",
    "babbler",
    "learner",
    "explorer",
    "imitator",
]


def set_parameter(probe, node: str, name: str, value):
    """The SetParametersResult of one ``ros2 param set /node name value``."""
    request = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
    response = probe.call(SetParameters, f"/{node}/set_parameters", request, timeout=30, resend_s=5.0)
    return response.results[0]


def get_parameter(probe, node: str, name: str):
    response = probe.call(GetParameters, f"/{node}/get_parameters", GetParameters.Request(names=[name]), resend_s=5.0)
    return response.values[0]


def rate_over(collector, seconds: float) -> float:
    """Messages per second received over a fresh window of ``seconds``."""
    collector.clear()
    time.sleep(seconds)
    times = list(collector.receive_times)
    return (len(times) - 1) / (times[-1] - times[0])


def test_driver_rate_hz_is_live_and_its_port_is_read_only(ros_graph):
    ros_graph.start("dynamixel_driver", {"port": "sim", "rate_hz": 50.0})
    probe = ros_graph.probe
    states = probe.subscribe("joint_states", JointState)
    states.wait(10, timeout=30)
    before = rate_over(states, 3.0)

    result = set_parameter(probe, "dynamixel_driver", "rate_hz", 20.0)
    assert result.successful, result.reason
    assert get_parameter(probe, "dynamixel_driver", "rate_hz").double_value == 20.0
    time.sleep(0.5)
    after = rate_over(states, 3.0)
    # The simulated chain's cycle is the driver's own timer: these bands are its commanded 50 and 20 Hz.
    assert 35.0 <= before <= 65.0, f"joint_states at {before:.1f} Hz before the set"
    assert 12.0 <= after <= 28.0, f"joint_states at {after:.1f} Hz after rate_hz:=20.0"

    refused = set_parameter(probe, "dynamixel_driver", "port", "/dev/ttyUSB9")
    assert not refused.successful and "read-only" in refused.reason and "port" in refused.reason
    assert get_parameter(probe, "dynamixel_driver", "port").string_value == "sim"
    out_of_range = set_parameter(probe, "dynamixel_driver", "rate_hz", 5000.0)
    assert not out_of_range.successful and "rate_hz" in out_of_range.reason
    assert get_parameter(probe, "dynamixel_driver", "rate_hz").double_value == 20.0
    ros_graph.check_alive()


def test_sim_fault_rates_are_live_and_its_seed_is_read_only(ros_graph, tmp_path):
    port_file = tmp_path / "ax12_sim.port"
    sim = ros_graph.start("ax12_sim", {"port_file": str(port_file), "publish_clock": False})
    sim.wait_for_output("serving", timeout=30)
    ros_graph.start("dynamixel_driver", {"port": port_file.read_text().strip(), "rate_hz": 50.0})
    probe = ros_graph.probe
    states = probe.subscribe("joint_states", JointState)
    states.wait(10, timeout=30)

    result = set_parameter(probe, "ax12_sim", "drop_rate", 1.0)
    assert result.successful, result.reason
    time.sleep(1.0)
    states.clear()
    time.sleep(1.5)
    assert not states.messages, "joint_states kept coming with every status packet dropped"
    result = set_parameter(probe, "ax12_sim", "drop_rate", 0.0)
    assert result.successful, result.reason
    states.wait(10, timeout=30)  # the offline servos answer their next ping again

    refused = set_parameter(probe, "ax12_sim", "drop_rate", 2.0)
    assert not refused.successful and "drop_rate" in refused.reason
    fixed = set_parameter(probe, "ax12_sim", "seed", 5)
    assert not fixed.successful and "read-only" in fixed.reason
    ros_graph.check_alive()


def red_disc_frames(stop: threading.Event, publish) -> None:
    """A red disc (area about 1250 px) on grey, moving 2 px a frame, at about 10 frames/s."""
    frame = 0
    while not stop.is_set():
        image = np.full((120, 160, 3), 90, np.uint8)
        cv2.circle(image, (70 + 2 * (frame % 10), 60), 20, (220, 20, 20), -1)
        publish(numpy_to_image(image, "rgb8", Header(frame_id="camera")))
        frame += 1
        stop.wait(0.1)


def next_red(markers, count: int = 5) -> list[int]:
    """The actions of the next ``count`` red markers."""
    markers.clear()
    return [m.action for m in markers.wait(count, timeout=30, predicate=lambda m: m.ns == "red")][:count]


def test_marker_tracker_hsv_ranges_and_gates_change_what_it_detects(ros_graph):
    ros_graph.start("marker_tracker", {"distractor_memory_frames": 0})
    probe = ros_graph.probe
    markers = probe.subscribe("markers", ImageMarker, 50)
    images = probe.publisher("camera/image_raw", type(numpy_to_image(np.zeros((2, 2, 3), np.uint8))), IMAGE_QOS)
    stop = threading.Event()
    thread = threading.Thread(target=red_disc_frames, args=(stop, images.publish), daemon=True)
    thread.start()
    try:
        markers.wait(1, timeout=30, predicate=lambda m: m.ns == "red" and m.action == ImageMarker.ADD)
        assert next_red(markers)[-3:] == [ImageMarker.ADD] * 3

        # A hue box far from red: the disc is no longer a red marker.
        result = set_parameter(probe, "marker_tracker", "red.hsv_ranges", [100, 120, 70, 110, 255, 255])
        assert result.successful, result.reason
        assert next_red(markers) == [ImageMarker.REMOVE] * 5

        bad = set_parameter(probe, "marker_tracker", "red.hsv_ranges", [0, 120, 70, 10, 255])
        assert not bad.successful and "red.hsv_ranges" in bad.reason

        result = set_parameter(probe, "marker_tracker", "red.hsv_ranges", [0, 120, 70, 10, 255, 255])
        assert result.successful, result.reason
        assert next_red(markers, 10)[-3:] == [ImageMarker.ADD] * 3

        # An area gate above the disc's area: found no more.
        result = set_parameter(probe, "marker_tracker", "min_area_px", 3000)
        assert result.successful, result.reason
        assert next_red(markers) == [ImageMarker.REMOVE] * 5

        crossed = set_parameter(probe, "marker_tracker", "max_area_px", 100)
        assert not crossed.successful and "min_area_px" in crossed.reason
        fixed = set_parameter(probe, "marker_tracker", "colors", ["red"])
        assert not fixed.successful and "read-only" in fixed.reason
    finally:
        stop.set()
        thread.join(timeout=5)
    ros_graph.check_alive()


def test_egomotion_estimator_is_live_and_checked_as_at_start(ros_graph):
    ros_graph.start("egomotion", {"diagnostics_period_s": 0.2})
    probe = ros_graph.probe
    diagnostics = probe.subscribe("diagnostics", DiagnosticArray)

    def estimator(msg) -> str | None:
        for status in msg.status:
            for kv in status.values:
                if status.name == "egomotion: tracker" and kv.key == "estimator":
                    return kv.value
        return None

    diagnostics.wait(1, timeout=30, predicate=lambda m: estimator(m) == "ransac")
    result = set_parameter(probe, "egomotion", "estimator", "lmeds")
    assert result.successful, result.reason
    diagnostics.wait(1, timeout=30, predicate=lambda m: estimator(m) == "lmeds")

    unknown = set_parameter(probe, "egomotion", "estimator", "magic")
    assert not unknown.successful and "ransac" in unknown.reason
    above = set_parameter(probe, "egomotion", "min_inliers", 500)  # more than max_corners (200)
    assert not above.successful and "min_inliers" in above.reason
    fixed = set_parameter(probe, "egomotion", "skip_log_period_s", 1.0)
    assert not fixed.successful and "read-only" in fixed.reason
    assert get_parameter(probe, "egomotion", "estimator").string_value == "lmeds"
    ros_graph.check_alive()


def test_help_on_every_executable_lists_its_parameters_and_starts_nothing(ros_graph):
    """Each ``<exe> --help`` exits 0 with its usage and every parameter of config/<exe>.yaml; no node joins the
    graph and ROS never starts (no log file in the graph's ROS_LOG_DIR)."""
    logs_before = {p for p in ros_graph.log_dir.rglob("*") if p.is_file()}
    probe = ros_graph.probe
    children = {
        exe: subprocess.Popen(
            [find_executable(exe), "--help"],
            cwd=ros_graph.work_dir,
            env=ros_graph.env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for exe in EXECUTABLES
    }
    seen: set[str] = set()
    deadline = time.monotonic() + 120
    while any(c.poll() is None for c in children.values()) and time.monotonic() < deadline:
        seen |= set(probe.node.get_node_names())
        time.sleep(0.05)
    outputs = {exe: child.communicate(timeout=30) for exe, child in children.items()}
    for exe, (out, err) in outputs.items():
        assert children[exe].returncode == 0, f"{exe} --help: {err}"
        lines = out.splitlines()
        assert lines[0] == f"usage: {exe} [--ros-args -p name:=value ...]"
        config = yaml.safe_load(find_config(f"{exe}.yaml").read_text())[exe]["ros__parameters"]
        for name in config:
            listed = [line for line in lines if line.startswith(f"  {name} (")]
            assert listed, f"{exe} --help does not list {name}"
            assert listed[0].endswith(("(live)", "(read-only)")), listed[0]
    assert not seen & set(EXECUTABLES), f"nodes in the graph during --help: {seen & set(EXECUTABLES)}"
    assert {p for p in ros_graph.log_dir.rglob("*") if p.is_file()} == logs_before
    assert not list(ros_graph.work_dir.glob("rosbag2_*"))


def test_a_stray_plain_argument_is_one_clear_error(ros_graph):
    done = subprocess.run(
        [find_executable("dynamixel_driver"), "rate_hz:=20.0"],
        env=ros_graph.env,
        cwd=ros_graph.work_dir,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2
    err = done.stderr.strip().splitlines()
    assert len(err) == 1 and "rate_hz:=20.0" in err[0] and "--ros-args" in err[0]
