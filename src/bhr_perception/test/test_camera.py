"""The camera's frame sources without ROS: source names, a video file, a device reader, the simulated view."""

from __future__ import annotations

import math
import threading
import time

import cv2
import numpy as np
import pytest

from bhr_driver.params import StartupError, param_specs
from bhr_driver.robot_model import RobotDescription
from bhr_perception import camera
from bhr_perception.camera import CameraParams, FilePlayer, SimulatedView
from bhr_perception.render import Realism


def write_video(path, frames=3, fps=12.0):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (32, 24))
    for i in range(frames):
        writer.write(np.full((24, 32, 3), (10 * i, 0, 200), np.uint8))  # BGR: red-ish, brighter blue each frame
    writer.release()
    return path


def test_source_names(tmp_path):
    video = write_video(tmp_path / "v.avi")
    assert camera.parse_source(" sim ") == ("sim", "sim")
    assert camera.parse_source("0") == ("device", 0)
    assert camera.parse_source(str(video)) == ("file", str(video))
    for bad, why in (("", "empty"), ("/dev/video99", "does not exist"), ("none.avi", "not found")):
        with pytest.raises(StartupError, match=f"parameter source: .*{why}"):
            camera.parse_source(bad)


def test_a_file_plays_at_its_own_rate_in_rgb_and_ends(tmp_path):
    player = FilePlayer(
        camera.open_capture(str(write_video(tmp_path / "v.avi")), "file", 30.0), rate_hz=30.0, loop=False
    )
    assert player.own_rate and player.rate_hz == pytest.approx(12.0)
    frames = [player.next_rgb() for _ in range(4)]
    assert [f is None for f in frames] == [False, False, False, True]
    assert frames[0][0, 0, 0] > 150 > frames[0][0, 0, 2]  # red first: converted from the file's BGR
    assert player.frames == 3
    player.release()


def test_a_looping_file_starts_again(tmp_path):
    player = FilePlayer(
        camera.open_capture(str(write_video(tmp_path / "v.avi", frames=2)), "file", 30.0), 30.0, loop=True
    )
    assert all(player.next_rgb() is not None for _ in range(5))
    assert player.frames == 5
    player.release()


def test_an_unopenable_file_is_one_clear_error(tmp_path):
    junk = tmp_path / "junk.avi"
    junk.write_bytes(b"not a video")
    with pytest.raises(StartupError, match="parameter source: cannot open video file"):
        camera.open_capture(str(junk), "file", 30.0)


class FakeDevice:
    """A capture whose reads fail ``failures`` times, then return a frame every ``period`` s."""

    def __init__(self, failures=0, period=0.001):
        self.failures, self.period = failures, period
        self.released = False

    def read(self):
        time.sleep(self.period)
        if self.failures:
            self.failures -= 1
            return False, None
        return True, np.zeros((4, 4, 3), np.uint8)

    def release(self):
        self.released = True


def test_a_device_faster_than_the_rate_is_thinned_and_a_stall_reported_once():
    got, stalls, done = [], [], threading.Event()

    def on_frame(rgb, stamp):
        got.append(stamp)
        if len(got) == 3:
            done.set()

    device = FakeDevice(failures=31)
    reader = camera.DeviceReader(
        device, 20.0, stamp=time.monotonic, on_frame=on_frame, on_stall=stalls.append, name="dev"
    )
    assert done.wait(10.0)
    reader.release()
    assert stalls == ["dev delivers no frames; still trying"]
    # 1 kHz of frames handed on at most 20 per second: at least 0.95 / 20 s apart.
    assert min(np.diff(got[:3])) >= 0.95 / 20 - 1e-3
    assert device.released


def test_params_defaults_and_realism():
    params = CameraParams()
    assert params.realism() == Realism()
    assert CameraParams(noise_sigma=2.0, moving_patches=3).realism() == Realism(noise_sigma=2.0, moving_patches=3)
    source = param_specs(CameraParams)[0]
    assert source.name == "source" and source.info.dynamic_typing


def test_the_simulated_view_follows_known_finite_joints():
    view = SimulatedView(CameraParams())
    start = dict(view.angles)
    assert start == camera.power_on_pose(RobotDescription.load())  # until the first joint states
    assert view.follow(["r_elbow", "tail", "l_elbow"], [0.3, 1.0, math.nan]) == ["tail"]
    assert view.follow(["tail"], [2.0]) == []  # reported once
    assert view.angles["r_elbow"] == 0.3 and view.angles["l_elbow"] == start["l_elbow"]
    assert view.joint_messages == 2
    assert view.render(-1.0).image.shape == (480, 640, 3)


def test_the_simulated_view_keeps_the_time_its_pose_was_true():
    view = SimulatedView(CameraParams())
    assert view.pose_stamp_ns is None  # the power-on pose: no time to give
    view.follow(["r_elbow"], [0.3], 2_000)
    assert view.pose_stamp_ns == 2_000
    view.follow(["r_elbow"], [0.1], 1_000)  # older than the pose taken (delivered out of order): ignored
    assert view.angles["r_elbow"] == 0.3 and view.pose_stamp_ns == 2_000
    view.follow(["tail"], [0.2], 3_000)  # nothing known in it: the pose, and its time, stand
    assert view.pose_stamp_ns == 2_000
    view.follow(["r_elbow"], [0.5], 3_000)
    assert view.angles["r_elbow"] == 0.5 and view.pose_stamp_ns == 3_000


def test_the_power_on_pose_comes_from_the_sim_config_parameter(tmp_path):
    import yaml

    from bhr_driver.robot_model import find_config

    world = yaml.safe_load(find_config("sim_robot.yaml").read_text())
    for servo in world["sim"]["servos"]:
        if servo["joint"] == "r_elbow":
            servo["initial_deg"] = 30.0
    path = tmp_path / "sim_robot.yaml"
    path.write_text(yaml.safe_dump(world))
    view = SimulatedView(CameraParams(sim_config=str(path)))
    assert view.angles["r_elbow"] == pytest.approx(math.radians(30.0))
    assert view.angles["l_elbow"] == 0.0
    with pytest.raises(StartupError, match="power-on pose"):
        SimulatedView(CameraParams(sim_config=str(tmp_path / "missing.yaml")))


def test_an_unknown_scene_lists_the_valid_ones():
    with pytest.raises(StartupError, match="valid scenes: crawl, sit"):
        SimulatedView(CameraParams(scene="moon"))
