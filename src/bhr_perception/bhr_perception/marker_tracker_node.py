"""The ``marker_tracker`` node: the hand markers in the head camera image for stages 2 and 3, on ``markers``.

Subscribes ``camera/image_raw`` and publishes visualization_msgs/ImageMarker on ``markers``, per frame and
per colour in ``colors``, all with the image's own header (same stamp):

- a found marker: ``ns`` = colour name, ``id`` 0, ``type`` CIRCLE, ``action`` ADD, ``position`` = centroid
  (px, z = 0), ``scale`` = size, the equivalent diameter ``2 sqrt(area / pi)`` in px (the visible pixels
  only: it shrinks when the marker is partly hidden, see :mod:`bhr_perception.markers`);
- a lost marker: one ImageMarker with ``action`` REMOVE for that ``ns`` (and id 0). Lost markers are
  **reported, not guessed**: no position is predicted or held over.

Parameters: ``colors`` (names), ``<colour>.hsv_ranges`` (6 integers per HSV box: h s v low, h s v high,
OpenCV scale H 0..180; red wraps at 0/180 and so needs two boxes), the blob gates and the tracking gates
(config/marker_tracker.yaml). ``red`` and ``green`` have built-in ranges; any other colour named in
``colors`` must be given its ``<colour>.hsv_ranges``.
"""

from __future__ import annotations

from builtin_interfaces.msg import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import ImageMarker

from bhr_driver.node_utils import StartupError, descriptor, run_node
from bhr_perception.image_conv import ImageConversionError, image_to_rgb
from bhr_perception.markers import DEFAULT_COLORS, ColorSpec, Detection, MarkerTracker

# Same as the camera's publisher (RELIABLE, depth 5).
IMAGE_QOS = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)

# Outline colours for viewers (rqt_image_overlay and the like); unknown colour names draw white.
_DISPLAY = {"red": (1.0, 0.0, 0.0), "green": (0.0, 1.0, 0.0), "blue": (0.0, 0.0, 1.0), "yellow": (1.0, 1.0, 0.0)}


class MarkerTrackerNode(Node):
    """ROS edge of :class:`~bhr_perception.markers.MarkerTracker`."""

    def __init__(self) -> None:
        super().__init__("marker_tracker")
        p = self.declare_parameter
        names = list(
            p(
                "colors",
                list(DEFAULT_COLORS),
                descriptor("Marker colour names; each needs <name>.hsv_ranges (red and green have defaults)"),
            ).value
        )
        if not names or len(set(names)) != len(names) or any(not n or "." in n for n in names):
            raise StartupError(f"parameter colors: expected distinct non-empty names without '.', got {names}")
        colors: dict[str, ColorSpec] = {}
        for name in names:
            key = f"{name}.hsv_ranges"
            text = "HSV boxes of the colour, 6 integers each: h s v low, h s v high (H 0..180, S and V 0..255)"
            if name in DEFAULT_COLORS:
                value = p(key, DEFAULT_COLORS[name].flat(), descriptor(text)).value
            else:
                value = p(key, Parameter.Type.INTEGER_ARRAY, descriptor(text)).value
                if value is None:
                    raise StartupError(f"parameter {key}: required for colour {name!r} (no built-in range)")
            try:
                colors[name] = ColorSpec.from_flat(list(value))
            except (TypeError, ValueError) as exc:
                raise StartupError(f"parameter {key}: {exc}") from exc
        settings = {
            "min_area_px": p(
                "min_area_px", 60, descriptor("Smallest blob area counted as a marker (px)", int_range=(1, 10_000_000))
            ).value,
            "max_area_px": p(
                "max_area_px", 6000, descriptor("Largest blob area counted as a marker (px)", int_range=(1, 10_000_000))
            ).value,
            "max_jump_px": p(
                "max_jump_px",
                80.0,
                descriptor("Largest centroid move between consecutive frames (px)", float_range=(0.1, 10000.0)),
            ).value,
            "max_size_change": p(
                "max_size_change",
                0.35,
                descriptor("Largest relative size change between consecutive frames", float_range=(0.01, 100.0)),
            ).value,
            "min_roundness": p(
                "min_roundness",
                0.3,
                descriptor("Least area / smallest-enclosing-circle area of a candidate", float_range=(0.0, 1.0)),
            ).value,
            "start_roundness": p(
                "start_roundness",
                0.6,
                descriptor("Least roundness of the blob that starts a new track", float_range=(0.0, 1.0)),
            ).value,
            "open_px": p(
                "open_px", 3, descriptor("Morphological open kernel side (px; 0 or 1 = off)", int_range=(0, 99))
            ).value,
            "close_px": p(
                "close_px", 5, descriptor("Morphological close kernel side (px; 0 or 1 = off)", int_range=(0, 99))
            ).value,
            "distractor_memory_frames": p(
                "distractor_memory_frames",
                300,
                descriptor("Frames a static same-colour distractor stays excluded; 0 = off", int_range=(0, 1_000_000)),
            ).value,
        }
        try:
            self.tracker = MarkerTracker(colors, **settings)
        except ValueError as exc:
            raise StartupError(f"invalid marker_tracker parameters: {exc}") from exc
        self._names = names
        self._markers_pub = self.create_publisher(ImageMarker, "markers", 10)
        self.create_subscription(Image, "camera/image_raw", self._on_image, IMAGE_QOS)
        self._bad_images = 0
        self.get_logger().info(f"tracking {', '.join(names)} markers on camera/image_raw")

    def _on_image(self, msg: Image) -> None:
        try:
            rgb = image_to_rgb(msg)
        except ImageConversionError as exc:
            self._bad_images += 1
            self.get_logger().error(f"camera/image_raw: {exc}; frame ignored", throttle_duration_sec=5.0)
            return
        found = self.tracker.update(rgb)
        for name in self._names:
            self._markers_pub.publish(_image_marker(msg, name, found[name]))


def _image_marker(image: Image, name: str, detection: Detection | None) -> ImageMarker:
    marker = ImageMarker()
    marker.header = image.header
    marker.ns = name
    marker.id = 0
    marker.type = ImageMarker.CIRCLE
    if detection is None:
        marker.action = ImageMarker.REMOVE
        return marker
    marker.action = ImageMarker.ADD
    marker.position.x, marker.position.y = detection.x, detection.y
    marker.scale = float(detection.size)
    r, g, b = _DISPLAY.get(name, (1.0, 1.0, 1.0))
    marker.outline_color = ColorRGBA(r=r, g=g, b=b, a=1.0)
    marker.lifetime = Duration(sec=0, nanosec=0)
    return marker


def main(args: list[str] | None = None) -> None:
    """Run the marker tracker until SIGINT/SIGTERM."""
    run_node(MarkerTrackerNode, args=args)


if __name__ == "__main__":
    main()
