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
``colors`` must be given its ``<colour>.hsv_ranges``. The HSV ranges and every gate are live: ``ros2 param set``
applies them from the next frame (checked as at start-up; each marker's track carries on). ``colors`` is
read-only (the set of markers is fixed at start-up).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from builtin_interfaces.msg import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import ImageMarker

from bhr_driver.node_utils import IMAGE_QOS, LiveParameters, StartupError, declare_parameters, descriptor, run_node
from bhr_driver.params import ParameterRefusedError, param
from bhr_perception.image_conv import ImageConversionError, image_to_rgb
from bhr_perception.markers import DEFAULT_COLORS, ColorSpec, Detection, MarkerTracker

# Outline colours for viewers (rqt_image_overlay and the like); unknown colour names draw white.
_DISPLAY = {"red": (1.0, 0.0, 0.0), "green": (0.0, 1.0, 0.0), "blue": (0.0, 0.0, 1.0), "yellow": (1.0, 1.0, 0.0)}
_HSV_TEXT = "HSV boxes of the colour, 6 integers each: h s v low, h s v high (H 0..180, S and V 0..255)"


@dataclass(frozen=True)
class MarkerTrackerParams:
    """The tracker's parameters (config/marker_tracker.yaml), but for the per-colour ``<name>.hsv_ranges``."""

    colors: list = param(
        list(DEFAULT_COLORS), "Marker colour names; each needs <name>.hsv_ranges (red and green have defaults)"
    )
    min_area_px: int = param(60, "Smallest blob area counted as a marker (px)", value_range=(1, 10_000_000), live=True)
    max_area_px: int = param(6000, "Largest blob area counted as a marker (px)", value_range=(1, 10_000_000), live=True)
    max_jump_px: float = param(
        80.0, "Largest centroid move between consecutive frames (px)", value_range=(0.1, 10000.0), live=True
    )
    max_size_change: float = param(
        0.35, "Largest relative size change between consecutive frames", value_range=(0.01, 100.0), live=True
    )
    min_roundness: float = param(
        0.3, "Least area / smallest-enclosing-circle area of a candidate", value_range=(0.0, 1.0), live=True
    )
    start_roundness: float = param(
        0.6, "Least roundness of the blob that starts a new track", value_range=(0.0, 1.0), live=True
    )
    open_px: int = param(3, "Morphological open kernel side (px; 0 or 1 = off)", value_range=(0, 99), live=True)
    close_px: int = param(5, "Morphological close kernel side (px; 0 or 1 = off)", value_range=(0, 99), live=True)
    distractor_memory_frames: int = param(
        300, "Frames a static same-colour distractor stays excluded; 0 = off", value_range=(0, 1_000_000), live=True
    )

    def __post_init__(self) -> None:
        names = self.colors
        if not names or len(set(names)) != len(names) or any(not n or "." in n for n in names):
            raise StartupError(f"parameter colors: expected distinct non-empty names without '.', got {names}")

    def tracker_settings(self) -> dict:
        """The keyword arguments of :class:`MarkerTracker` besides the colours."""
        return {k: v for k, v in dataclasses.asdict(self).items() if k != "colors"}


class MarkerTrackerNode(Node):
    """ROS edge of :class:`~bhr_perception.markers.MarkerTracker`."""

    def __init__(self) -> None:
        super().__init__("marker_tracker")
        params = declare_parameters(self, MarkerTrackerParams)
        names = list(params.colors)
        colors = {name: self._declare_colour(name) for name in names}
        try:
            self.tracker = MarkerTracker(colors, **params.tracker_settings())
        except ValueError as exc:
            raise StartupError(f"invalid marker_tracker parameters: {exc}") from exc
        self._names = names
        self._colors = colors
        self._markers_pub = self.create_publisher(ImageMarker, "markers", 10)
        self.create_subscription(Image, "camera/image_raw", self._on_image, IMAGE_QOS)
        self._bad_images = 0
        self.params = LiveParameters(self, params, self._apply_params)
        self.get_logger().info(f"tracking {', '.join(names)} markers on camera/image_raw")

    def _apply_params(self, new: MarkerTrackerParams, other: dict) -> None:
        """A ``ros2 param set`` of the gates or of ``<colour>.hsv_ranges``, checked before anything changes."""
        colors = dict(self._colors)
        for key, value in other.items():
            name = key.removesuffix(".hsv_ranges")
            if name not in colors or not key.endswith(".hsv_ranges"):
                raise ParameterRefusedError(f"parameter {key}: not applied by this node")
            try:
                colors[name] = ColorSpec.from_flat(list(value))
            except (TypeError, ValueError) as exc:
                raise ParameterRefusedError(f"parameter {key}: {exc}") from exc
        self.tracker.reconfigure(colors, **new.tracker_settings())
        self._colors = colors

    def _declare_colour(self, name: str) -> ColorSpec:
        """Declare ``<name>.hsv_ranges`` (a name only known at start-up, so not a dataclass field)."""
        key = f"{name}.hsv_ranges"
        if name in DEFAULT_COLORS:
            value = self.declare_parameter(key, DEFAULT_COLORS[name].flat(), descriptor(_HSV_TEXT)).value
        else:
            value = self.declare_parameter(key, Parameter.Type.INTEGER_ARRAY, descriptor(_HSV_TEXT)).value
            if value is None:
                raise StartupError(f"parameter {key}: required for colour {name!r} (no built-in range)")
        try:
            return ColorSpec.from_flat(list(value))
        except (TypeError, ValueError) as exc:
            raise StartupError(f"parameter {key}: {exc}") from exc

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


def _colour_help() -> list[str]:
    """``--help`` lines of the per-colour parameters, declared outside the dataclass."""
    lines = []
    for name, spec in DEFAULT_COLORS.items():
        lines.append(f"  {name}.hsv_ranges (integer array, default {spec.flat()}) (live)")
        lines.append(f"      {_HSV_TEXT}")
    lines.append("  <colour>.hsv_ranges (integer array, required for any other colour in colors) (live)")
    return lines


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
    run_node(MarkerTrackerNode, args=args, params=MarkerTrackerParams, notes=_colour_help())


if __name__ == "__main__":
    main()
