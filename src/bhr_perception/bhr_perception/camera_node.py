"""The ``camera`` node: the head camera on ``camera/image_raw``, from a USB device, a video file or the simulation.

First stage of perception: egomotion (stage 1) and the marker tracker (stages 2, 3) subscribe to its images.

Sources (parameter ``source``)
    ``sim`` (default)
        Renders the simulated head camera (:mod:`bhr_perception.render`, scene ``crawl`` or ``sit``) on a
        timer of the node clock at ``rate_hz``, from the ground-truth physical joint angles on
        ``joint_states_topic`` (``sim/joint_states``, published by ``ax12_sim`` or ``dynamixel_driver
        port:=sim``). Until the first message arrives it renders the power-on pose of
        ``config/sim_robot.yaml`` (``initial_deg``; joints it does not list at 0). With ``publish_truth`` it
        also publishes the ground truth with the image's stamp: ``camera/sim/fixation`` (crawl) and
        ``camera/sim/markers`` (sit). The fixation truth is anchored at the node's first frame.
    a device: an index (``0``) or a path (``/dev/video0``)
        Frames are read by a reader thread (a device read blocks until the next frame) and published as
        they arrive, at most ``rate_hz`` per second (the rate is also requested from the driver, with
        640 x 480). Stamp = the time the read returned.
    a video file path
        Played at the file's own frame rate (the recorded timing is part of the data; ``rate_hz`` is used
        only when the file reports none), one frame per timer tick. At the end it restarts with
        ``loop:=true``; otherwise it logs the frame count and the node exits with status 0.

Images are ``rgb8`` whatever the source, at the source's size (the simulation: 640 x 480),
``header.frame_id = frame_id``, ``header.stamp`` = capture time on the node clock (sim time under
``use_sim_time``). QoS: :func:`image_qos` (reliable, keep last 5, volatile); subscribers should use the same
profile (a best-effort subscriber also matches, it just may drop frames).

Truth messages: ``camera/sim/fixation`` is a ``geometry_msgs/PointStamped`` (x, y = true fixation point in px
relative to the image centre at the first frame, z = 0); ``camera/sim/markers`` carries one
``visualization_msgs/ImageMarker`` per visible marker per frame (ns = ``red`` / ``green``, type CIRCLE,
position = centroid of its visible pixels in px, ``scale`` = apparent diameter ``2 f R / Z`` in px -- the
field ImageMarker defines as a circle's diameter --, ``fill_color.a`` = visible fraction 0..1).
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import rclpy
from geometry_msgs.msg import PointStamped
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import ImageMarker

from bhr_driver.node_utils import StartupError, descriptor, run_node
from bhr_driver.robot_model import RobotDescription
from bhr_perception.image_conv import numpy_to_image
from bhr_perception.render import MARKER_COLOURS, SCENES, Frame, Realism, make_renderer

__all__ = ["CameraNode", "image_qos", "main", "parse_source", "power_on_pose"]

IMAGE_QOS_DEPTH = 5


def image_qos() -> QoSProfile:
    """The QoS of ``camera/image_raw``: reliable, keep last 5, volatile."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=IMAGE_QOS_DEPTH,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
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


def power_on_pose(robot: RobotDescription) -> dict[str, float]:
    """Physical joint angles (rad) at power-on from ``config/sim_robot.yaml``; joints it omits at 0."""
    from bhr_driver.sim.chain import load_sim_config

    pose = dict.fromkeys(robot.joint_names, 0.0)
    for servo in load_sim_config(None).servos:
        if servo.joint in pose:
            pose[servo.joint] = math.radians(servo.initial_deg)
    return pose


class CameraNode(Node):
    """ROS edge of the head camera: parameters, a frame source, ``camera/image_raw`` (+ sim truth) out."""

    def __init__(self) -> None:
        super().__init__("camera")
        p = self.declare_parameter
        source_descriptor = descriptor(
            "'sim' (render the simulated head camera), a device index (0) or path (/dev/video0), or a video file"
        )
        # `-p source:=0` arrives as an integer: accept it as the device index it means.
        source_descriptor.dynamic_typing = True
        source = str(p("source", "sim", source_descriptor).value)
        scene = p(
            "scene", "crawl", descriptor(f"source:=sim only: the simulated scene, one of {', '.join(SCENES)}")
        ).value
        rate_hz = p(
            "rate_hz",
            30.0,
            descriptor(
                "Frames per second for the simulation and a device; a video file plays at its own rate",
                float_range=(0.5, 240.0),
            ),
        ).value
        self._loop = p("loop", False, descriptor("Video file only: restart at the end instead of exiting")).value
        self._frame_id = p("frame_id", "head_camera", descriptor("header.frame_id of the images")).value
        joint_topic = p(
            "joint_states_topic",
            "sim/joint_states",
            descriptor("source:=sim only: ground-truth physical joint angles the render follows"),
        ).value
        publish_truth = p(
            "publish_truth",
            True,
            descriptor("source:=sim only: publish camera/sim/fixation (crawl) or camera/sim/markers (sit)"),
        ).value
        robot_file = p("robot_description", "", descriptor("Robot description YAML; '' = config/robot.yaml")).value
        realism = dict(
            noise_sigma=p(
                "noise_sigma", 0.0, descriptor("sim: Gaussian sensor noise (grey levels)", float_range=(0.0, 100.0))
            ).value,
            blur_sigma=p("blur_sigma", 0.0, descriptor("sim: Gaussian blur (px)", float_range=(0.0, 20.0))).value,
            flicker=p(
                "flicker",
                0.0,
                descriptor("sim: per-frame brightness gain in [1 - flicker, 1 + flicker]", float_range=(0.0, 0.9)),
            ).value,
            jpeg_quality=p(
                "jpeg_quality", 0, descriptor("sim: JPEG round trip at this quality; 0 = off", int_range=(0, 100))
            ).value,
            red_distractor=p("red_distractor", False, descriptor("sim: a red box in the scene (not a marker)")).value,
            moving_patches=p(
                "moving_patches",
                0,
                descriptor("sim: textured patches moving independently of the camera", int_range=(0, 64)),
            ).value,
        )
        seed = p(
            "seed", 0, descriptor("sim: seed of noise, flicker and moving patches", int_range=(0, 2**31 - 1))
        ).value

        self._image_pub = self.create_publisher(Image, "camera/image_raw", image_qos())
        self._frames = 0
        self._capture: cv2.VideoCapture | None = None
        self._reader: threading.Thread | None = None
        self._stop = threading.Event()
        kind, target = parse_source(source)
        self._kind = kind
        if kind == "sim":
            self._start_sim(scene, rate_hz, joint_topic, publish_truth, robot_file, Realism(**realism), seed)
        else:
            if publish_truth:
                self.get_logger().debug("publish_truth applies to source:=sim only")
            self._capture = _open_capture(target, kind, rate_hz)
            if kind == "device":
                self._start_device(target, rate_hz)
            else:
                self._start_file(str(target), rate_hz)

    def _publish_image(self, rgb: np.ndarray, stamp) -> None:
        self._image_pub.publish(numpy_to_image(rgb, "rgb8", Header(stamp=stamp, frame_id=self._frame_id)))

    # --- simulation -----------------------------------------------------------------------------------------
    def _start_sim(
        self,
        scene: str,
        rate_hz: float,
        joint_topic: str,
        publish_truth: bool,
        robot_file: str,
        realism: Realism,
        seed: int,
    ) -> None:
        if scene not in SCENES:
            raise StartupError(f"parameter scene: {scene!r} is not a scene; valid scenes: {', '.join(SCENES)}")
        try:
            robot = RobotDescription.load(robot_file or None)
        except (OSError, ValueError) as exc:
            raise StartupError(f"parameter robot_description: {exc}") from exc
        try:
            self._angles = power_on_pose(robot)
        except (OSError, ValueError) as exc:
            raise StartupError(f"cannot read the power-on pose: {exc}") from exc
        self._renderer = make_renderer(scene, robot=robot, realism=realism, seed=seed)
        self._scene = scene
        self._known_joints = set(robot.joint_names)
        self._warned_unknown: set[str] = set()
        self._joint_messages = 0
        self._fixation_pub = self._markers_pub = None
        if publish_truth and scene == "crawl":
            self._fixation_pub = self.create_publisher(PointStamped, "camera/sim/fixation", 10)
        if publish_truth and scene == "sit":
            self._markers_pub = self.create_publisher(ImageMarker, "camera/sim/markers", 20)
        self.create_subscription(JointState, joint_topic, self._on_joint_states, 10)
        self._start_time = self.get_clock().now()
        self.create_timer(1.0 / rate_hz, self._on_sim_tick)
        self.get_logger().info(
            f"rendering the {scene} scene at {rate_hz:g} Hz from {self.resolve_topic_name(joint_topic)} "
            f"(power-on pose until the first message)"
        )

    def _on_joint_states(self, msg: JointState) -> None:
        for name, position in zip(msg.name, msg.position, strict=False):
            if name in self._known_joints:
                if math.isfinite(position):
                    self._angles[name] = float(position)
            elif name not in self._warned_unknown:
                self._warned_unknown.add(name)
                self.get_logger().warning(f"joint {name!r} on joint states is not in the robot description; ignored")
        self._joint_messages += 1

    def _on_sim_tick(self) -> None:
        now = self.get_clock().now()
        t = (now - self._start_time).nanoseconds * 1e-9
        frame = self._renderer.render(self._angles, t=max(t, 0.0))
        stamp = now.to_msg()
        self._publish_image(frame.image, stamp)
        self._frames += 1
        self._publish_truth(frame, stamp)

    def _publish_truth(self, frame: Frame, stamp) -> None:
        if self._fixation_pub is not None and frame.fixation is not None:
            msg = PointStamped()
            msg.header.stamp = stamp
            msg.header.frame_id = self._frame_id
            msg.point.x, msg.point.y = float(frame.fixation[0]), float(frame.fixation[1])
            self._fixation_pub.publish(msg)
        if self._markers_pub is not None:
            for index, (colour, truth) in enumerate(frame.markers.items()):
                if truth is None:
                    continue
                rgb = MARKER_COLOURS[colour][1]
                msg = ImageMarker()
                msg.header.stamp = stamp
                msg.header.frame_id = self._frame_id
                msg.ns = colour
                msg.id = index
                msg.type = ImageMarker.CIRCLE
                msg.action = ImageMarker.ADD
                msg.position.x, msg.position.y = float(truth.x), float(truth.y)
                msg.scale = float(truth.size)
                msg.filled = 1
                msg.fill_color = ColorRGBA(r=rgb[0] / 255, g=rgb[1] / 255, b=rgb[2] / 255, a=float(truth.visible))
                msg.outline_color = ColorRGBA(r=rgb[0] / 255, g=rgb[1] / 255, b=rgb[2] / 255, a=1.0)
                self._markers_pub.publish(msg)

    # --- video file -----------------------------------------------------------------------------------------
    def _start_file(self, path: str, rate_hz: float) -> None:
        fps = float(self._capture.get(cv2.CAP_PROP_FPS) or 0.0)
        own_rate = math.isfinite(fps) and 0.5 <= fps <= 240.0
        rate = fps if own_rate else rate_hz
        self._path = path
        self._ending = False
        self.create_timer(1.0 / rate, self._on_file_tick)
        how = "its own rate" if own_rate else "rate_hz (the file reports no frame rate)"
        self.get_logger().info(f"playing {path} at {rate:g} frames/s ({how}){', looping' if self._loop else ''}")

    def _on_file_tick(self) -> None:
        if self._ending:
            return
        ok, bgr = self._capture.read()
        if not ok and self._loop and self._frames > 0:
            self._capture.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, bgr = self._capture.read()
        if not ok:
            self._ending = True
            self.get_logger().info(f"end of video file {self._path} after {self._frames} frames; stopping")
            # Let reliable subscribers receive the last frames before the process goes away.
            self._image_pub.wait_for_all_acked(rclpy.duration.Duration(seconds=2.0))
            rclpy.try_shutdown(context=self.context)
            return
        stamp = self.get_clock().now().to_msg()
        self._publish_image(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), stamp)
        self._frames += 1

    # --- device ---------------------------------------------------------------------------------------------
    def _start_device(self, device: str | int, rate_hz: float) -> None:
        self._device = device
        self._min_period = 0.95 / rate_hz
        self._reader = threading.Thread(target=self._read_device, name="camera-reader", daemon=True)
        self._reader.start()
        self.get_logger().info(f"reading camera device {device} at up to {rate_hz:g} frames/s")

    def _read_device(self) -> None:
        """Reader thread: a device read blocks until the next frame, so it never runs in a callback."""
        last = -math.inf
        failures = 0
        while not self._stop.is_set():
            ok, bgr = self._capture.read()
            captured = self.get_clock().now()
            if not ok:
                failures += 1
                if failures == 30:
                    self.get_logger().error(f"camera device {self._device} delivers no frames; still trying")
                time.sleep(0.03)
                continue
            failures = 0
            wall = time.monotonic()
            if wall - last < self._min_period:
                continue  # the device runs faster than rate_hz
            last = wall
            self._publish_image(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), captured.to_msg())
            self._frames += 1

    def release(self) -> None:
        """Stop the reader thread and release the device or file (called once, before the node is destroyed)."""
        self._stop.set()
        if self._reader is not None:
            self._reader.join(timeout=2.0)
        if self._capture is not None:
            self._capture.release()


def _open_capture(target: str | int, kind: str, rate_hz: float) -> cv2.VideoCapture:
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


def main(args: list[str] | None = None) -> None:
    """Run the camera until SIGINT/SIGTERM (or the end of a video file without ``loop``)."""
    # Single-threaded: MultiThreadedExecutor busy-spins on ROS-time timers under use_sim_time (docs/design.md);
    # a device is read in its own thread instead.
    run_node(CameraNode, args=args, cleanup=lambda node: node.release())


if __name__ == "__main__":
    main()
