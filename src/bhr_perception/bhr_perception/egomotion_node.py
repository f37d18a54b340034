"""The ``egomotion`` node: the head camera's egomotion for stage 1 (``egomotion/fixation``, ``egomotion/rotation``).

Subscribes ``camera/image_raw`` (RELIABLE, depth 5, as the camera publishes it) and publishes per image, both
with the image's own header (same stamp, so consumers pair them with the joint states of the capture time):

- ``egomotion/fixation`` (geometry_msgs/PointStamped): x, y = the fixation point in pixels relative to where
  it started (x right, y down), z = 0;
- ``egomotion/rotation`` (geometry_msgs/Vector3Stamped): z = the accumulated in-plane rotation of the view
  in rad (x-axis towards y-axis, :attr:`~bhr_perception.egomotion.EgomotionTracker.rotation`); x = y = 0,
  the rotations about the image axes are not estimated.

A skipped frame (no texture, too few inliers, a degenerate fit) still publishes, with the fixation and
rotation where they were; skips are counted, logged at most every ``skip_log_period_s`` and reported on
``diagnostics``. ``~/reset`` (std_srvs/Trigger) re-centres the fixation at (0, 0) and the rotation at 0.
The parameters are live but ``skip_log_period_s``: ``ros2 param set`` changes the estimator and tracker settings
for the next frame (checked as at start-up; the fixation, rotation and features carry on) and the diagnostics
period.
The science is in :mod:`bhr_perception.egomotion`; this module converts messages and parameters at the edges.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

from geometry_msgs.msg import PointStamped, Vector3Stamped
from rclpy.node import Node
from sensor_msgs.msg import Image
from std_srvs.srv import Trigger

from bhr_driver.diagnostics import Status
from bhr_driver.node_utils import (
    IMAGE_QOS,
    DiagnosticsPublisher,
    LiveParameters,
    StartupError,
    declare_parameters,
    run_node,
)
from bhr_driver.params import param
from bhr_perception.egomotion import ESTIMATORS, EgomotionTracker
from bhr_perception.image_conv import ImageConversionError, image_to_gray


@dataclass(frozen=True)
class EgomotionParams:
    """The egomotion node's parameters (config/egomotion.yaml)."""

    estimator: str = param(
        "ransac",
        "Global motion fit: ransac (robust affine, default), lmeds, lstsq (the study's pseudo-inverse "
        "affine, no outlier rejection) or homography (pure head rotation)",
        choices=ESTIMATORS,
        live=True,
    )
    max_corners: int = param(200, "Most features tracked at once", value_range=(4, 10000), live=True)
    quality_level: float = param(
        0.01, "Shi-Tomasi quality relative to the best corner", value_range=(1e-6, 1.0), live=True
    )
    min_distance: float = param(8.0, "Minimum feature spacing (px)", value_range=(0.0, 1000.0), live=True)
    block_size: int = param(7, "Shi-Tomasi neighbourhood (px)", value_range=(3, 99), live=True)
    win_size: int = param(21, "Lucas-Kanade window side per pyramid level (px)", value_range=(5, 201), live=True)
    max_level: int = param(3, "Lucas-Kanade pyramid levels above the full image", value_range=(0, 8), live=True)
    fb_threshold_px: float = param(
        1.0, "Largest forward-backward round-trip error of a track (px)", value_range=(0.0, 100.0), live=True
    )
    min_features: int = param(
        100, "Re-detect features when fewer survive (<= max_corners)", value_range=(0, 10000), live=True
    )
    min_inliers: int = param(
        20, "A frame whose fit has fewer inliers is skipped (<= max_corners)", value_range=(4, 10000), live=True
    )
    ransac_threshold_px: float = param(
        3.0, "RANSAC reprojection threshold (ransac, homography; px)", value_range=(0.001, 100.0), live=True
    )
    refine_threshold_px: float = param(
        0.5,
        "ransac/homography: refit the tracks within this distance of the model (px); 0 = off",
        value_range=(0.0, 100.0),
        live=True,
    )
    max_consecutive_skips: int = param(
        5,
        "Skipped frames in a row before tracking restarts from the current frame",
        value_range=(0, 1_000_000),
        live=True,
    )
    grid_cols: int = param(4, "Feature detection grid: columns", value_range=(1, 64), live=True)
    grid_rows: int = param(3, "Feature detection grid: rows", value_range=(1, 64), live=True)
    # Read-only: rclpy refuses a log call site whose throttle period changes between calls.
    skip_log_period_s: float = param(5.0, "Skipped frames are logged at most this often (s)", value_range=(0.1, 3600.0))
    diagnostics_period_s: float = param(
        1.0, "Period of the diagnostics message (s)", value_range=(0.1, 60.0), live=True
    )

    def tracker_settings(self) -> dict:
        """The keyword arguments of :class:`EgomotionTracker` (everything but the estimator and the node's own)."""
        own = {"estimator", "skip_log_period_s", "diagnostics_period_s"}
        return {k: v for k, v in dataclasses.asdict(self).items() if k not in own}


class EgomotionNode(Node):
    """ROS edge of :class:`~bhr_perception.egomotion.EgomotionTracker`."""

    def __init__(self) -> None:
        super().__init__("egomotion")
        params = declare_parameters(self, EgomotionParams)
        estimator = params.estimator
        self._skip_log_period = params.skip_log_period_s
        diag_period = params.diagnostics_period_s
        try:
            self.tracker = EgomotionTracker(estimator, **params.tracker_settings())
        except ValueError as exc:
            raise StartupError(f"invalid egomotion parameters: {exc}") from exc

        self._fixation_pub = self.create_publisher(PointStamped, "egomotion/fixation", 10)
        self._rotation_pub = self.create_publisher(Vector3Stamped, "egomotion/rotation", 10)
        self.create_subscription(Image, "camera/image_raw", self._on_image, IMAGE_QOS)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.diagnostics = DiagnosticsPublisher(self, diag_period, self._health)
        self._bad_images = 0
        self._busy_s = 0.0
        self._last_inliers = 0
        self.params = LiveParameters(self, params, self._apply_params)
        self.get_logger().info(f"egomotion with the {estimator} estimator on camera/image_raw")

    def _apply_params(self, new: EgomotionParams, _other: dict) -> None:
        """A ``ros2 param set``: the tracker's estimator and settings, the diagnostics period."""
        self.tracker.reconfigure(new.estimator, **new.tracker_settings())
        self.diagnostics.timer.timer_period_ns = round(1e9 / new.diagnostics_period_s)

    def _on_image(self, msg: Image) -> None:
        start = time.perf_counter()
        try:
            gray = image_to_gray(msg)
        except ImageConversionError as exc:
            self._bad_images += 1
            self.get_logger().error(f"camera/image_raw: {exc}; frame ignored", throttle_duration_sec=5.0)
            return
        try:
            step = self.tracker.update(gray)
        except ValueError as exc:
            # The frame size changed (a camera restarted at another resolution): start again from here.
            self.get_logger().error(f"{exc}; tracking restarts, fixation and rotation re-centred")
            self.tracker.reset()
            step = self.tracker.update(gray)
        self._last_inliers = step.inliers
        if step.skipped:
            self.get_logger().warning(
                f"frame skipped ({step.reason}); {self.tracker.counters.skipped} of "
                f"{self.tracker.counters.frames} so far; the fixation stays put",
                throttle_duration_sec=self._skip_log_period,
            )
        out = PointStamped()
        out.header = msg.header
        out.point.x, out.point.y = self.tracker.fixation
        self._fixation_pub.publish(out)
        rotation = Vector3Stamped()
        rotation.header = msg.header
        rotation.vector.z = self.tracker.rotation
        self._rotation_pub.publish(rotation)
        self._busy_s += time.perf_counter() - start

    def _on_reset(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        (x, y), theta = self.tracker.fixation, self.tracker.rotation
        self.tracker.recentre()
        response.success = True
        response.message = (
            f"fixation re-centred at (0, 0) (was ({x:.2f}, {y:.2f})), rotation at 0 (was {theta:.4f} rad)"
        )
        self.get_logger().info(response.message)
        return response

    def _health(self) -> list[Status]:
        counters = self.tracker.counters
        if counters.frames == 0:
            level, message = "stale", "no image yet"
        elif counters.skipped > 0.1 * counters.frames:
            level, message = "warn", f"{counters.skipped} of {counters.frames} skipped"
        else:
            level, message = "ok", f"{counters.frames} frames"
        values = {
            "estimator": self.tracker.estimator,
            "frames": counters.frames,
            "applied": counters.applied,
            "skipped": counters.skipped,
            "redetections": counters.redetections,
            "bad_images": self._bad_images,
            "last_inliers": self._last_inliers,
            "mean_ms_per_frame": round(1000.0 * self._busy_s / max(counters.frames, 1), 2),
            "fixation_x": round(self.tracker.fixation[0], 3),
            "fixation_y": round(self.tracker.fixation[1], 3),
            "rotation_rad": round(self.tracker.rotation, 5),
        }
        values.update({f"skipped: {reason}": n for reason, n in counters.skip_reasons.items()})
        return [Status("tracker", "camera/image_raw", level, message, values)]


def main(args: list[str] | None = None) -> None:
    """Run the egomotion node until SIGINT/SIGTERM."""
    # Single-threaded (docs/design.md): one frame's work takes a few ms, so the reset service and
    # the parameter services still get most of every frame period.
    run_node(EgomotionNode, args=args, params=EgomotionParams)


if __name__ == "__main__":
    main()
