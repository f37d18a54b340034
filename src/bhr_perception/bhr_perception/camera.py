"""The head camera's frame sources, ROS-free: what ``source`` names, a video file, a device, the simulated view.

The ``camera`` node publishes what these give: :class:`FilePlayer` (a file at its own frame rate, looping
or ending), :class:`DeviceReader` (a reader thread, rate-limited) and :class:`SimulatedView` (the render's
joint angles, from the power-on pose until joint states arrive). :class:`CameraParams` are the node's
parameters. See docs/design.md, "Perception".
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from bhr_driver.params import StartupError, param
from bhr_driver.robot_model import RobotDescription
from bhr_driver.sim.chain import load_sim_config
from bhr_perception.render import SCENES, Frame, Realism, make_renderer

__all__ = [
    "CameraParams",
    "DeviceReader",
    "FilePlayer",
    "SimulatedView",
    "open_capture",
    "parse_source",
    "power_on_pose",
]

SIM = "sim: "
SIM_ONLY = "source:=sim only: "


@dataclass(frozen=True)
class CameraParams:
    """The camera node's parameters (config/camera.yaml)."""

    # `-p source:=0` arrives as an integer: accepted as the device index it means.
    source: Any = param(
        "sim",
        "'sim' (render the simulated head camera), a device index (0) or path (/dev/video0), or a video file",
        dynamic_typing=True,
    )
    scene: str = param("crawl", SIM_ONLY + f"the simulated scene, one of {', '.join(SCENES)}")
    rate_hz: float = param(
        30.0,
        "Frames per second for the simulation and a device; a video file plays at its own rate",
        value_range=(0.5, 240.0),
    )
    loop: bool = param(False, "Video file only: restart at the end instead of exiting")
    wait_subscribers: int = param(
        0,
        "Video file or simulation: publish the first frame only once camera/image_raw has this many subscribers "
        "(a short clip is then not played out before discovery has matched them, and every subscriber sees the "
        "same first frame); a device publishes as it reads",
        value_range=(0, 100),
    )
    frame_id: str = param("head_camera", "header.frame_id of the images")
    joint_states_topic: str = param(
        "sim/joint_states", SIM_ONLY + "ground-truth physical joint angles the render follows"
    )
    publish_truth: bool = param(True, SIM_ONLY + "publish camera/sim/fixation (crawl) or camera/sim/markers (sit)")
    robot_description: str = param("", "Robot description YAML; '' = config/robot.yaml")
    sim_config: str = param("", SIM_ONLY + "sim configuration the power-on pose comes from; '' = config/sim_robot.yaml")
    noise_sigma: float = param(0.0, SIM + "Gaussian sensor noise (grey levels)", value_range=(0.0, 100.0))
    blur_sigma: float = param(0.0, SIM + "Gaussian blur (px)", value_range=(0.0, 20.0))
    flicker: float = param(0.0, SIM + "per-frame brightness gain in [1 - flicker, 1 + flicker]", value_range=(0.0, 0.9))
    jpeg_quality: int = param(0, SIM + "JPEG round trip at this quality; 0 = off", value_range=(0, 100))
    red_distractor: bool = param(False, SIM + "a red box in the scene (not a marker)")
    moving_patches: int = param(0, SIM + "textured patches moving independently of the camera", value_range=(0, 64))
    seed: int = param(0, SIM + "seed of noise, flicker and moving patches", value_range=(0, 2**31 - 1))

    def realism(self) -> Realism:
        """The simulated camera's imperfections."""
        return Realism(
            noise_sigma=self.noise_sigma,
            blur_sigma=self.blur_sigma,
            flicker=self.flicker,
            jpeg_quality=self.jpeg_quality,
            red_distractor=self.red_distractor,
            moving_patches=self.moving_patches,
        )


def parse_source(source: str) -> tuple[str, str | int]:
    """Classify the ``source`` parameter.

    Returns
    -------
    kind : str
        ``'sim'``, ``'device'`` or ``'file'``.
    target : str or int
        ``'sim'``, the device index or path, or the file path.

    Raises
    ------
    StartupError
        If a device path or a video file does not exist.
    """
    text = source.strip()
    if text == "sim":
        return "sim", "sim"
    if text.isdigit():
        return "device", int(text)
    if text.startswith("/dev/"):
        if not Path(text).exists():
            raise StartupError(f"parameter source: camera device {text} does not exist")
        return "device", text
    if not text:
        raise StartupError("parameter source: empty; expected 'sim', a device index or path, or a video file")
    if not Path(text).is_file():
        raise StartupError(f"parameter source: video file {text} not found (expected 'sim', a device or a file)")
    return "file", text


def power_on_pose(robot: RobotDescription, sim_config: str | Path | None = None) -> dict[str, float]:
    """Physical joint angles (rad) at power-on from a sim configuration (default ``config/sim_robot.yaml``).

    Joints the configuration omits are at 0.
    """
    pose = dict.fromkeys(robot.joint_names, 0.0)
    for servo in load_sim_config(sim_config or None).servos:
        if servo.joint in pose:
            pose[servo.joint] = math.radians(servo.initial_deg)
    return pose


def open_capture(target: str | int, kind: str, rate_hz: float) -> cv2.VideoCapture:
    """Open a device (asking for 640 x 480 at ``rate_hz``) or a video file; StartupError if it cannot be."""
    # OpenCV's own warnings about a failed open would only repeat our one clear line.
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
    capture = cv2.VideoCapture(target)
    if not capture.isOpened():
        capture.release()
        what = f"camera device {target}" if kind == "device" else f"video file {target}"
        raise StartupError(f"parameter source: cannot open {what}")
    if kind == "device":
        capture.set(cv2.CAP_PROP_FRAME_WIDTH, 640)
        capture.set(cv2.CAP_PROP_FRAME_HEIGHT, 480)
        capture.set(cv2.CAP_PROP_FPS, rate_hz)
    return capture


class FilePlayer:
    """A video file played frame by frame, at the file's own rate when it reports a plausible one.

    Parameters
    ----------
    capture : cv2.VideoCapture
        The opened file (released by :meth:`release`).
    rate_hz : float
        The rate used when the file reports none (or one outside 0.5..240 frames/s).
    loop : bool
        Start again at the end instead of ending.
    """

    def __init__(self, capture: cv2.VideoCapture, rate_hz: float, loop: bool) -> None:
        self.capture = capture
        self.loop = loop
        fps = float(capture.get(cv2.CAP_PROP_FPS) or 0.0)
        self.own_rate = math.isfinite(fps) and 0.5 <= fps <= 240.0
        self.rate_hz = fps if self.own_rate else rate_hz
        self.frames = 0

    def next_rgb(self) -> np.ndarray | None:
        """The next frame (RGB), or None at the end of the file (never None when looping a non-empty file)."""
        ok, bgr = self.capture.read()
        if not ok and self.loop and self.frames > 0:
            self.capture.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, bgr = self.capture.read()
        if not ok:
            return None
        self.frames += 1
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def release(self) -> None:
        self.capture.release()


class DeviceReader:
    """A reader thread on a camera device: a read blocks until the next frame, so it never runs in a callback.

    Parameters
    ----------
    capture : cv2.VideoCapture
        The opened device (released by :meth:`release`).
    rate_hz : float
        At most this many frames per second are handed on (a faster device's extra frames are dropped).
    stamp : callable
        Called the moment a read returns; its result is the frame's capture time.
    on_frame : callable
        ``on_frame(rgb, stamp)`` for each frame handed on (from the reader thread).
    on_stall : callable
        ``on_stall(message)`` once after 30 failed reads in a row.
    """

    def __init__(
        self,
        capture: cv2.VideoCapture,
        rate_hz: float,
        stamp: Callable[[], Any],
        on_frame: Callable[[np.ndarray, Any], None],
        on_stall: Callable[[str], None],
        name: str = "camera device",
    ) -> None:
        self.capture = capture
        self._min_period = 0.95 / rate_hz
        self._stamp, self._on_frame, self._on_stall = stamp, on_frame, on_stall
        self._name = name
        self.frames = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="camera-reader", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        last = -math.inf
        failures = 0
        while not self._stop.is_set():
            ok, bgr = self.capture.read()
            captured = self._stamp()
            if not ok:
                failures += 1
                if failures == 30:
                    self._on_stall(f"{self._name} delivers no frames; still trying")
                time.sleep(0.03)
                continue
            failures = 0
            wall = time.monotonic()
            if wall - last < self._min_period:
                continue  # the device runs faster than rate_hz
            last = wall
            self._on_frame(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), captured)
            self.frames += 1

    def release(self) -> None:
        """Stop the thread, then release the device."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.capture.release()


class SimulatedView:
    """The simulated head camera: a renderer and the physical joint angles it renders from.

    Parameters
    ----------
    params : CameraParams
        ``scene``, ``robot_description``, ``sim_config``, the realism knobs and ``seed``.

    Raises
    ------
    StartupError
        For an unknown scene, an unreadable robot description or power-on pose.
    """

    def __init__(self, params: CameraParams) -> None:
        if params.scene not in SCENES:
            raise StartupError(f"parameter scene: {params.scene!r} is not a scene; valid scenes: {', '.join(SCENES)}")
        try:
            robot = RobotDescription.load(params.robot_description or None)
        except (OSError, ValueError) as exc:
            raise StartupError(f"parameter robot_description: {exc}") from exc
        try:
            self.angles = power_on_pose(robot, params.sim_config)
        except (OSError, ValueError) as exc:
            raise StartupError(f"cannot read the power-on pose: {exc}") from exc
        self.scene = params.scene
        self.renderer = make_renderer(params.scene, robot=robot, realism=params.realism(), seed=params.seed)
        self._known = set(robot.joint_names)
        self._warned: set[str] = set()
        self.joint_messages = 0
        #: Stamp (ns) of the newest joint state taken: the time the pose rendered was the robot's (None: the
        #: power-on pose, no joint state yet).
        self.pose_stamp_ns: int | None = None

    def follow(self, names: Iterable[str], positions: Iterable[float], stamp_ns: int | None = None) -> list[str]:
        """Take the finite angles of known joints, true at ``stamp_ns``; returns the unknown names not reported before.

        A message older than the pose already taken is ignored (the pose stays the newest one).
        """
        if stamp_ns is not None and self.pose_stamp_ns is not None and stamp_ns < self.pose_stamp_ns:
            return []
        new_unknown = []
        took = False
        for name, position in zip(names, positions, strict=False):
            if name in self._known:
                if math.isfinite(position):
                    self.angles[name] = float(position)
                    took = True
            elif name not in self._warned:
                self._warned.add(name)
                new_unknown.append(name)
        self.joint_messages += 1
        if took and stamp_ns is not None:
            self.pose_stamp_ns = int(stamp_ns)
        return new_unknown

    def render(self, t: float) -> Frame:
        """The view at ``t`` seconds since the node started (negative times render as 0)."""
        return self.renderer.render(self.angles, t=max(t, 0.0))
