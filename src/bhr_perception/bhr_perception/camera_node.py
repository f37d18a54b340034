"""The ``camera`` node: the head camera on ``camera/image_raw``, from a USB device, a video file or the simulation.

First stage of perception: egomotion (stage 1) and the marker tracker (stages 2, 3) subscribe to its images
(``rgb8``, :data:`~bhr_driver.node_utils.IMAGE_QOS`), stamped with the time the view shows: a device's or
file's frame when it is captured, on the node clock; a simulated frame with the stamp of the joint state whose
pose it renders (when that is newer than the last frame's). With
``source:=sim`` and ``publish_truth`` it also publishes the render's ground truth on ``camera/sim/fixation``
(crawl) or ``camera/sim/markers`` (sit). The sources are in :mod:`bhr_perception.camera`; this module
converts messages and parameters at the edges. See docs/design.md, "Perception".
"""

from __future__ import annotations

import numpy as np
import rclpy
from geometry_msgs.msg import PointStamped
from rclpy.node import Node
from rclpy.time import Time
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import ImageMarker

from bhr_driver.node_utils import IMAGE_QOS, declare_parameters, run_node
from bhr_perception.camera import (
    CameraParams,
    DeviceReader,
    FilePlayer,
    SimulatedView,
    open_capture,
    parse_source,
)
from bhr_perception.image_conv import numpy_to_image
from bhr_perception.render import MARKER_COLOURS, Frame

__all__ = ["CameraNode", "main"]


class CameraNode(Node):
    """ROS edge of the head camera: parameters, a frame source, ``camera/image_raw`` (+ sim truth) out."""

    def __init__(self) -> None:
        super().__init__("camera")
        params = declare_parameters(self, CameraParams)
        self._frame_id = params.frame_id
        self._image_pub = self.create_publisher(Image, "camera/image_raw", IMAGE_QOS)
        self._source: FilePlayer | DeviceReader | None = None
        self._wait_subscribers = params.wait_subscribers
        kind, target = parse_source(str(params.source))
        if kind == "sim":
            self._start_sim(params)
            return
        if params.publish_truth:
            self.get_logger().debug("publish_truth applies to source:=sim only")
        capture = open_capture(target, kind, params.rate_hz)
        if kind == "device":
            self._source = DeviceReader(
                capture,
                params.rate_hz,
                stamp=self.get_clock().now,
                on_frame=lambda rgb, captured: self._publish_image(rgb, captured.to_msg()),
                on_stall=self.get_logger().error,
                name=f"camera device {target}",
            )
            self.get_logger().info(f"reading camera device {target} at up to {params.rate_hz:g} frames/s")
        else:
            self._start_file(str(target), FilePlayer(capture, params.rate_hz, params.loop))

    def _publish_image(self, rgb: np.ndarray, stamp) -> None:
        self._image_pub.publish(numpy_to_image(rgb, "rgb8", Header(stamp=stamp, frame_id=self._frame_id)))

    # --- simulation -----------------------------------------------------------------------------------------
    def _start_sim(self, params: CameraParams) -> None:
        self._view = SimulatedView(params)
        self._fixation_pub = self._markers_pub = None
        if params.publish_truth and params.scene == "crawl":
            self._fixation_pub = self.create_publisher(PointStamped, "camera/sim/fixation", 10)
        if params.publish_truth and params.scene == "sit":
            self._markers_pub = self.create_publisher(ImageMarker, "camera/sim/markers", 20)
        topic = params.joint_states_topic
        self.create_subscription(JointState, topic, self._on_joint_states, 10)
        self._start_time = self.get_clock().now()
        self._last_stamp_ns = -1
        self._sim_time = bool(self.get_parameter("use_sim_time").value)
        self.create_timer(1.0 / params.rate_hz, self._on_sim_tick)
        self.get_logger().info(
            f"rendering the {params.scene} scene at {params.rate_hz:g} Hz from {self.resolve_topic_name(topic)} "
            f"(power-on pose until the first message){self._waiting_note()}"
        )

    def _waiting_note(self) -> str:
        n = self._wait_subscribers
        return f", once camera/image_raw has {n} subscriber(s)" if n else ""

    def _still_waiting(self) -> bool:
        """True until camera/image_raw has ``wait_subscribers`` subscribers (then never again)."""
        if self._wait_subscribers:
            if self._image_pub.get_subscription_count() < self._wait_subscribers:
                return True
            self._wait_subscribers = 0  # matched: publish on, whoever comes and goes
        return False

    def _on_joint_states(self, msg: JointState) -> None:
        # The pose's stamp is on the simulation's time base: it stamps frames only when this node runs on it too.
        stamp_ns = Time.from_msg(msg.header.stamp).nanoseconds if self._sim_time else 0
        for name in self._view.follow(msg.name, msg.position, stamp_ns or None):
            self.get_logger().warning(f"joint {name!r} on joint states is not in the robot description; ignored")

    def _on_sim_tick(self) -> None:
        if self._still_waiting():
            return
        now = self.get_clock().now()
        # Stamped with the time the rendered pose was the robot's (the exposure of a real camera), where the node
        # clock, the last /clock processed, can be tens of ms past it on a busy machine. With no new pose since
        # the last frame (none yet, or the joint states stalled) the pose stands and the frame is stamped now.
        pose_ns = self._view.pose_stamp_ns
        fresh = pose_ns is not None and pose_ns > self._last_stamp_ns
        stamp_ns = pose_ns if fresh else now.nanoseconds
        if stamp_ns <= self._last_stamp_ns:
            return  # the node clock is behind the last pose's stamp: this tick has nothing newer to show
        self._last_stamp_ns = stamp_ns
        frame = self._view.render((now - self._start_time).nanoseconds * 1e-9)
        stamp = Time(nanoseconds=stamp_ns, clock_type=now.clock_type).to_msg()
        self._publish_image(frame.image, stamp)
        self._publish_truth(frame, stamp)

    def _publish_truth(self, frame: Frame, stamp) -> None:
        header = Header(stamp=stamp, frame_id=self._frame_id)
        if self._fixation_pub is not None and frame.fixation is not None:
            msg = PointStamped(header=header)
            msg.point.x, msg.point.y = float(frame.fixation[0]), float(frame.fixation[1])
            self._fixation_pub.publish(msg)
        if self._markers_pub is None:
            return
        for index, (colour, truth) in enumerate(frame.markers.items()):
            if truth is None:
                continue
            r, g, b = (c / 255 for c in MARKER_COLOURS[colour][1])
            msg = ImageMarker(header=header, ns=colour, id=index, type=ImageMarker.CIRCLE, action=ImageMarker.ADD)
            msg.position.x, msg.position.y = float(truth.x), float(truth.y)
            msg.scale = float(truth.size)
            msg.filled = 1
            msg.fill_color = ColorRGBA(r=r, g=g, b=b, a=float(truth.visible))
            msg.outline_color = ColorRGBA(r=r, g=g, b=b, a=1.0)
            self._markers_pub.publish(msg)

    # --- video file -----------------------------------------------------------------------------------------
    def _start_file(self, path: str, player: FilePlayer) -> None:
        self._source = player
        self._path = path
        self._ending = False
        self.create_timer(1.0 / player.rate_hz, self._on_file_tick)
        how = "its own rate" if player.own_rate else "rate_hz (the file reports no frame rate)"
        looping = ", looping" if player.loop else ""
        self.get_logger().info(f"playing {path} at {player.rate_hz:g} frames/s ({how}){looping}{self._waiting_note()}")

    def _on_file_tick(self) -> None:
        if self._ending:
            return
        if self._still_waiting():
            return
        rgb = self._source.next_rgb()
        if rgb is None:
            self._ending = True
            self.get_logger().info(f"end of video file {self._path} after {self._source.frames} frames; stopping")
            # Let reliable subscribers receive the last frames before the process goes away.
            self._image_pub.wait_for_all_acked(rclpy.duration.Duration(seconds=2.0))
            rclpy.try_shutdown(context=self.context)
            return
        self._publish_image(rgb, self.get_clock().now().to_msg())

    def release(self) -> None:
        """Stop the reader thread and release the device or file (called once, before the node is destroyed)."""
        if self._source is not None:
            self._source.release()


def main(args: list[str] | None = None) -> None:
    """Run the camera until SIGINT/SIGTERM (or the end of a video file without ``loop``)."""
    # Single-threaded: MultiThreadedExecutor busy-spins on ROS-time timers under use_sim_time (docs/design.md);
    # a device is read in its own thread instead.
    run_node(CameraNode, args=args, cleanup=lambda node: node.release(), params=CameraParams)


if __name__ == "__main__":
    main()
