"""The simulated head camera: renders what the robot sees, with exact ground truth, ROS-free.

The ``camera`` node (``source:=sim``) publishes these frames; the egomotion and marker tests render them
directly. Geometry comes from :mod:`bhr_perception.scene`, textures from :mod:`bhr_perception.textures`,
shapes from :mod:`bhr_perception.drawing`. ``crawl`` (stage 1): a textured floor and photo-papered wall; the
truth is the fixation point (where the world point at the image centre at the last reset projects now,
relative to the image centre). ``sit`` (stages 2, 3): arms as capsules over a table, drawn far to near, and a
marker disc per hand; the truth per marker is the centroid of its visible pixels, its apparent diameter
``2 f R / Z`` (``R = robot hand_marker_radius``) and its visible fraction.

Markers (RGB fill / rim, the rim the outer 28 % of the radius): red on the right hand (255, 28, 28) /
(200, 18, 18), green on the left (28, 210, 28) / (18, 160, 18). The tracker's HSV ranges (OpenCV, H 0..180):
red ``H <= 10 or H >= 170, S >= 120, V >= 80``, green ``45 <= H <= 75, S >= 110, V >= 60``.
Realism knobs (:class:`Realism`, off by default: blur, flicker, noise, JPEG, in a camera's order) never change
the truth; frame ``n`` draws from ``numpy.random.default_rng([seed, n, round(t * 1e6)])``, so the same seed
and calls give identical images. See docs/design.md, "Perception".
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass

import cv2
import numpy as np

from bhr_driver.robot_model import RobotDescription
from bhr_perception.drawing import (
    ONE,
    SHIFT,
    Drawer,
    Plane,
    capsule_drawer,
    disc_drawer,
    draw_plane,
    make_patches,
    paint_box,
    paste_patches,
    pixel_point,
)
from bhr_perception.scene import (
    CrawlGeometry,
    SitGeometry,
    crawl_camera_pose,
    full_angles,
    sit_camera,
)
from bhr_perception.textures import crawl_floor_tiles, crawl_wall_mosaic, sit_table_texture, sit_wall_texture

__all__ = [
    "MARKER_COLOURS",
    "SCENES",
    "CrawlRenderer",
    "Frame",
    "MarkerTruth",
    "Realism",
    "SitRenderer",
    "benchmark_fps",
    "make_renderer",
]

SCENES = ("crawl", "sit")
# colour name -> (arm side, centre fill RGB, rim RGB)
MARKER_COLOURS: dict[str, tuple[str, tuple[int, int, int], tuple[int, int, int]]] = {
    "red": ("right", (255, 28, 28), (200, 18, 18)),
    "green": ("left", (28, 210, 28), (18, 160, 18)),
}
_BACKGROUND = (92, 92, 100)  # beyond the planes (a view past the wall's edge)
_NEAR = 0.03  # m: nothing nearer than this to the camera is drawn
_MAX_COORD = 1.0e5  # px: beyond this a drawing primitive is off any image (and int32-safe after the shift)


# --- public data -------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Realism:
    """Camera imperfections, all off by default.

    Attributes
    ----------
    noise_sigma : float
        Gaussian sensor noise, grey levels (per pixel and channel).
    blur_sigma : float
        Gaussian blur, px.
    flicker : float
        Per-frame brightness gain drawn uniformly in ``[1 - flicker, 1 + flicker]``.
    jpeg_quality : int
        0 = none, else a JPEG round trip at this quality (1..100).
    red_distractor : bool
        A red box fixed in the scene (not a marker).
    moving_patches : int
        Textured patches that move over the image independently of the camera (behind the arms).
    """

    noise_sigma: float = 0.0
    blur_sigma: float = 0.0
    flicker: float = 0.0
    jpeg_quality: int = 0
    red_distractor: bool = False
    moving_patches: int = 0

    def __post_init__(self) -> None:
        checks = [
            ("noise_sigma", self.noise_sigma >= 0 and math.isfinite(self.noise_sigma), ">= 0"),
            ("blur_sigma", self.blur_sigma >= 0 and math.isfinite(self.blur_sigma), ">= 0"),
            ("flicker", 0 <= self.flicker < 1, "in [0, 1)"),
            ("jpeg_quality", 0 <= self.jpeg_quality <= 100, "0 (off) or 1..100"),
            ("moving_patches", 0 <= self.moving_patches <= 64, "in 0..64"),
        ]
        for name, ok, expected in checks:
            if not ok:
                raise ValueError(f"Realism.{name} must be {expected}, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class MarkerTruth:
    """Ground truth of one hand marker in one frame.

    Attributes
    ----------
    x, y : float
        Centroid of the visible marker pixels, px (x right, y down, image coordinates).
    size : float
        Apparent diameter in px, ``2 f R / Z`` (the definition the tracker reports), whatever is occluded.
    visible : float
        Visible fraction of the disc, 0..1.
    """

    x: float
    y: float
    size: float
    visible: float


@dataclass
class Frame:
    """One rendered frame and its ground truth.

    Attributes
    ----------
    image : numpy.ndarray
        (480, 640, 3) uint8 RGB.
    fixation : tuple of float or None
        Crawl scene: the true fixation point, px relative to the image centre at the last reset (where the
        world point that was at the image centre then projects now, minus (cx, cy)); ``(nan, nan)`` if that
        point is behind the camera; None for the sit scene.
    markers : dict
        Sit scene: ``'red'`` (right hand) and ``'green'`` (left hand) -> :class:`MarkerTruth`, or None when
        out of view or fully occluded; ``{}`` for the crawl scene.
    camera_pose : tuple of numpy.ndarray
        World -> camera ``(R (3, 3), t (3,))`` with ``p_cam = R p_world + t``.
    """

    image: np.ndarray
    fixation: tuple[float, float] | None
    markers: dict[str, MarkerTruth | None]
    camera_pose: tuple[np.ndarray, np.ndarray]


# --- realism -------------------------------------------------------------------------------------------------
def _frame_rng(seed: int, index: int, t: float) -> np.random.Generator:
    return np.random.default_rng([seed, index, round(t * 1e6) % (1 << 63)])


def _apply_realism(image: np.ndarray, realism: Realism, rng: np.random.Generator) -> np.ndarray:
    if realism.blur_sigma > 0:
        image = cv2.GaussianBlur(image, (0, 0), realism.blur_sigma)
    gain = 1.0 + rng.uniform(-realism.flicker, realism.flicker) if realism.flicker > 0 else 1.0
    if realism.noise_sigma > 0:
        # OpenCV's generator (seeded from the frame's) is 3x faster than numpy's for a whole frame.
        noise = np.empty(image.shape, np.float32)
        cv2.setRNGSeed(int(rng.integers(1, 2**31 - 1)))
        cv2.randn(noise, 0.0, float(realism.noise_sigma))
        noisy = image.astype(np.float32)
        if gain != 1.0:
            noisy *= np.float32(gain)
        noisy += noise
        image = np.clip(noisy, 0, 255, out=noisy).astype(np.uint8)
    elif gain != 1.0:
        image = cv2.convertScaleAbs(image, alpha=gain)
    if realism.jpeg_quality > 0:
        ok, encoded = cv2.imencode(
            ".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, realism.jpeg_quality]
        )
        if not ok:
            raise RuntimeError("JPEG encoding of the rendered frame failed")
        image = cv2.cvtColor(cv2.imdecode(encoded, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    return image


# --- renderers -----------------------------------------------------------------------------------------------
class _RendererBase:
    scene = ""

    def __init__(self, robot: RobotDescription | None, realism: Realism, seed: int) -> None:
        if not isinstance(realism, Realism):
            raise TypeError(f"realism must be a Realism, got {type(realism).__name__}")
        if int(seed) < 0:
            raise ValueError(f"seed must be >= 0, got {seed}")
        self.robot = robot if robot is not None else RobotDescription.load()
        self.realism = realism
        self.seed = int(seed)
        self.frames_rendered = 0
        cam = self.robot.camera
        self.width, self.height = cam.width, cam.height
        self._mask = np.zeros((self.height, self.width), np.uint8)
        self._patches = make_patches(self.scene, realism.moving_patches, self.seed, self.width, self.height)

    def _finish(self, image: np.ndarray, t: float) -> np.ndarray:
        rng = _frame_rng(self.seed, self.frames_rendered, t)
        self.frames_rendered += 1
        image = _apply_realism(image, self.realism, rng)
        if image.shape != (self.height, self.width, 3) or image.dtype != np.uint8:
            raise AssertionError(f"renderer produced {image.shape} {image.dtype}")
        return image


class CrawlRenderer(_RendererBase):
    """Head camera view while crawling (stage 1): floor and wall, truth = fixation point.

    Parameters
    ----------
    robot : RobotDescription, optional
        Default: ``config/robot.yaml``.
    realism : Realism
        Camera imperfections (off by default).
    seed : int
        Seeds noise, flicker and the moving patches.
    geometry : CrawlGeometry, optional
        Body proportions and the room (see :mod:`bhr_perception.scene`); default ``CrawlGeometry()``.
    """

    scene = "crawl"

    def __init__(
        self,
        robot: RobotDescription | None = None,
        realism: Realism = Realism(),
        seed: int = 0,
        geometry: CrawlGeometry | None = None,
    ) -> None:
        super().__init__(robot, realism, seed)
        self.geometry = geometry = geometry or CrawlGeometry()
        self.k = self.robot.camera.matrix
        g = geometry
        half = g.wall_width / 2.0
        wall_tex = crawl_wall_mosaic()
        self.wall = Plane.spanning(wall_tex, (g.wall_x, half, g.wall_height), (0, -1, 0), (0, 0, -1), g.wall_width,
                                    (-1, 0, 0))  # fmt: skip
        if wall_tex.shape[0] * self.wall.texel < g.wall_height - 1e-9:
            raise ValueError("wall texture aspect does not cover wall_height")
        floor_tex = crawl_floor_tiles()
        # The floor texture spans the wall's width; its rows run from the wall line towards the robot.
        self.floor = Plane.spanning(floor_tex, (g.wall_x, half, 0.0), (0, -1, 0), (-1, 0, 0), g.wall_width,
                                     (0, 0, 1))  # fmt: skip
        if realism.red_distractor:
            box = paint_box(self.wall.texture, self.wall, np.array([g.wall_x, 0.32, 0.16]),
                             np.array([g.wall_x, 0.22, 0.06]))  # fmt: skip
            self.wall = Plane(box, self.wall.origin, self.wall.e_col, self.wall.e_row, self.wall.texel,
                               self.wall.normal)  # fmt: skip
        self._anchor: np.ndarray | None = None
        self._anchor_pending = True

    def camera_pose(self, angles: Mapping[str, float]) -> tuple[np.ndarray, np.ndarray]:
        """World -> camera ``(R, t)`` for the given physical joint angles (missing joints: 0 rad)."""
        return crawl_camera_pose(self.robot, full_angles(self.robot, angles), self.geometry)

    def reset_fixation(self, angles: Mapping[str, float] | None = None) -> None:
        """Re-anchor the fixation truth at the image centre of the pose ``angles`` (None: the next render)."""
        if angles is None:
            self._anchor_pending = True
            return
        self._anchor = self._centre_point(*self.camera_pose(angles))
        self._anchor_pending = False

    def _centre_point(self, rotation: np.ndarray, t: np.ndarray) -> np.ndarray:
        """The world point seen at the principal point: the nearest plane hit, else 10 m along the ray."""
        centre = -rotation.T @ t
        direction = rotation.T @ np.array([0.0, 0.0, 1.0])
        hits = [s for s in (self.wall.intersect(centre, direction), self.floor.intersect(centre, direction)) if s]
        return centre + (min(hits) if hits else 10.0) * direction

    def fixation(self, rotation: np.ndarray, t: np.ndarray) -> tuple[float, float]:
        """Where the anchored world point projects with camera pose ``(R, t)``, relative to (cx, cy)."""
        if self._anchor is None:
            raise RuntimeError("no fixation anchor yet: render a frame or call reset_fixation(angles) first")
        p = rotation @ self._anchor + t
        if p[2] <= 1e-9:
            return (math.nan, math.nan)
        return (float(self.k[0, 0] * p[0] / p[2]), float(self.k[1, 1] * p[1] / p[2]))

    def render(self, angles: Mapping[str, float], t: float = 0.0) -> Frame:
        """Render the view for physical joint angles (rad by joint name; missing: 0) at time ``t`` (s)."""
        rotation, translation = self.camera_pose(angles)
        if self._anchor_pending:
            self._anchor = self._centre_point(rotation, translation)
            self._anchor_pending = False
        image = np.empty((self.height, self.width, 3), np.uint8)
        image[:] = _BACKGROUND
        draw_plane(image, self._mask, self.wall, self.k, rotation, translation)
        draw_plane(image, self._mask, self.floor, self.k, rotation, translation)
        paste_patches(image, self._patches, t)
        image = self._finish(image, t)
        return Frame(image, self.fixation(rotation, translation), {}, (rotation, translation))


@dataclass
class _Item:
    """One drawable of the sit scene: painted far to near by ``depth`` (ties in ``order``).

    ``draw(image, value, use_colour)`` paints it in its own colours, or in ``value`` on a truth mask.
    """

    depth: float
    order: int
    draw: Drawer
    marker: str | None = None


class SitRenderer(_RendererBase):
    """Head camera view while sitting (stages 2, 3): arms and hand markers, truth = markers.

    Parameters
    ----------
    robot : RobotDescription, optional
        Default: ``config/robot.yaml``.
    realism : Realism
        Camera imperfections (off by default).
    seed : int
        Seeds noise, flicker and the moving patches.
    geometry : SitGeometry, optional
        Camera mount and background (see :mod:`bhr_perception.scene`); default ``SitGeometry()``.
    upper_arm_radius, forearm_radius : float
        Half-widths of the drawn arm segments (m).
    """

    scene = "sit"

    def __init__(
        self,
        robot: RobotDescription | None = None,
        realism: Realism = Realism(),
        seed: int = 0,
        geometry: SitGeometry | None = None,
        upper_arm_radius: float = 0.011,
        forearm_radius: float = 0.009,
    ) -> None:
        super().__init__(robot, realism, seed)
        self.geometry = geometry = geometry or SitGeometry()
        self.camera = sit_camera(self.robot, geometry)
        self.k = self.camera.matrix
        self.rotation, self.translation = self.camera.torso_to_camera()
        self.upper_arm_radius = upper_arm_radius
        self.forearm_radius = forearm_radius
        g = geometry
        half = g.width / 2.0
        back = -0.3
        table = Plane.spanning(sit_table_texture(), (g.table_front, half, g.table_z), (0, -1, 0), (-1, 0, 0), g.width,
                                (0, 0, 1))  # fmt: skip
        wall_tex = sit_wall_texture()
        rows = round(g.wall_height / (g.width / wall_tex.shape[1]))
        if rows > wall_tex.shape[0]:
            raise ValueError("sit wall texture does not cover wall_height")
        # Cropped to the wall's height, so that no wall shows below the table's edge.
        wall = Plane.spanning(wall_tex[:rows].copy(), (g.table_front, half, g.table_z + g.wall_height), (0, -1, 0),
                               (0, 0, -1), g.width, (-1, 0, 0))  # fmt: skip
        if table.texture.shape[0] * table.texel < g.table_front - back:
            raise ValueError("table texture does not reach back under the robot")
        if realism.red_distractor:
            box = paint_box(
                table.texture, table, np.array([0.17, -0.15, g.table_z]), np.array([0.12, -0.22, g.table_z])
            )
            table = Plane(box, table.origin, table.e_col, table.e_row, table.texel, table.normal)
        # The torso does not move while sitting: the background is drawn once.
        background = np.empty((self.height, self.width, 3), np.uint8)
        background[:] = _BACKGROUND
        draw_plane(background, self._mask, wall, self.k, self.rotation, self.translation)
        draw_plane(background, self._mask, table, self.k, self.rotation, self.translation)
        self._background = background
        self._full_disc_cache: dict[tuple[int, int, int], int] = {}

    @property
    def camera_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Torso (= world) -> camera ``(R, t)``."""
        return self.rotation, self.translation

    def reset_fixation(self, angles: Mapping[str, float] | None = None) -> None:
        """No fixation truth in the sit scene; accepted so both renderers share one interface."""

    def _to_camera(self, p: np.ndarray) -> np.ndarray:
        return self.rotation @ p + self.translation

    def _project(self, p_cam: np.ndarray) -> tuple[float, float]:
        return (
            float(self.k[0, 0] * p_cam[0] / p_cam[2] + self.k[0, 2]),
            float(self.k[1, 1] * p_cam[1] / p_cam[2] + self.k[1, 2]),
        )

    def _segment_item(self, a: np.ndarray, b: np.ndarray, radius: float, colour: tuple[int, int, int], order: int):
        if a[2] < _NEAR and b[2] < _NEAR:
            return None
        # Clip the part in front of the near plane.
        if a[2] < _NEAR:
            a = b + (a - b) * (b[2] - _NEAR) / (b[2] - a[2])
        elif b[2] < _NEAR:
            b = a + (b - a) * (a[2] - _NEAR) / (a[2] - b[2])
        f = float(self.k[0, 0])
        (ua, va), (ub, vb) = self._project(a), self._project(b)
        ra, rb = f * radius / a[2], f * radius / b[2]
        if max(abs(ua), abs(va), abs(ub), abs(vb), ra, rb) > _MAX_COORD:
            return None
        # Nearer is lit a little more, so overlapping segments stay distinguishable.
        shade = float(np.clip(0.55 + 0.12 / (0.5 * (a[2] + b[2])), 0.6, 1.3))
        lit = tuple(int(min(255, c * shade)) for c in colour)

        return _Item(0.5 * float(a[2] + b[2]), order, capsule_drawer((ua, va, ra), (ub, vb, rb), lit))

    def _marker_geometry(self, hand_cam: np.ndarray) -> tuple[float, float, float] | None:
        if hand_cam[2] < _NEAR:
            return None
        u, v = self._project(hand_cam)
        r = float(self.k[0, 0]) * self.robot.hand_marker_radius / float(hand_cam[2])
        if max(abs(u), abs(v), r) > _MAX_COORD:
            return None
        return u, v, r

    def render(self, angles: Mapping[str, float], t: float = 0.0) -> Frame:
        """Render the arms for physical joint angles (rad by joint name; missing: 0) at time ``t`` (s)."""
        q = full_angles(self.robot, angles)
        items: list[_Item] = []
        discs: dict[str, tuple[float, float, float, float]] = {}  # colour -> (u, v, r, Z)
        order = 0
        for colour, (side, fill, rim) in MARKER_COLOURS.items():
            shoulder, elbow, hand = (self._to_camera(p) for p in self.robot.arm_points(side, q))
            upper = self._segment_item(shoulder, elbow, self.upper_arm_radius, (64, 72, 96), order)
            fore = self._segment_item(elbow, hand, self.forearm_radius, (96, 104, 128), order + 1)
            items += [i for i in (upper, fore) if i is not None]
            geometry = self._marker_geometry(hand)
            if geometry is not None:
                u, v, r = geometry
                discs[colour] = (u, v, r, float(hand[2]))
                depth = float(hand[2]) if fore is None else min(float(hand[2]), fore.depth)
                # Drawn just after (in front of) its own forearm.
                items.append(_Item(depth - 1e-9, order + 2, disc_drawer(u, v, r, fill, rim), colour))
            order += 3
        items.sort(key=lambda i: (-i.depth, i.order))

        image = self._background.copy()
        paste_patches(image, self._patches, t)
        for item in items:
            item.draw(image, 0, True)
        markers = {colour: self._marker_truth(colour, items, discs.get(colour)) for colour in MARKER_COLOURS}
        image = self._finish(image, t)
        return Frame(image, None, markers, (self.rotation, self.translation))

    def _marker_truth(
        self, colour: str, items: list[_Item], disc: tuple[float, float, float, float] | None
    ) -> MarkerTruth | None:
        if disc is None:
            return None
        u, v, r, _z = disc
        size = 2.0 * r
        index = next(i for i, item in enumerate(items) if item.marker == colour)
        mask = self._mask
        mask[:] = 0
        items[index].draw(mask, 255, False)
        before = int(cv2.countNonZero(mask))
        if before == 0:
            return None
        for item in items[index + 1 :]:
            item.draw(mask, 0, False)
        after = int(cv2.countNonZero(mask))
        if after == 0:
            return None
        inside = r <= u <= self.width - 1 - r and r <= v <= self.height - 1 - r
        if after == before and inside:
            # Fully visible: the exact projected centre (the drawn disc's pixel centroid agrees within ~0.1 px).
            return MarkerTruth(u, v, size, 1.0)
        moments = cv2.moments(mask, binaryImage=True)
        full = self._full_disc_pixels(u, v, r)
        return MarkerTruth(
            float(moments["m10"] / moments["m00"]), float(moments["m01"] / moments["m00"]), size, min(after / full, 1.0)
        )

    def _full_disc_pixels(self, u: float, v: float, r: float) -> int:
        """Pixel count of the whole disc as drawn (unclipped by the image border)."""
        key = (round((u % 1.0) * ONE), round((v % 1.0) * ONE), round(r * ONE))
        if key not in self._full_disc_cache:
            side = math.ceil(r) * 2 + 5
            canvas = np.zeros((side, side), np.uint8)
            cx = side // 2 + key[0] / ONE
            cv2.circle(canvas, pixel_point(cx, side // 2 + key[1] / ONE), key[2], 255, -1, cv2.LINE_8, SHIFT)
            if len(self._full_disc_cache) > 4096:
                self._full_disc_cache.clear()
            self._full_disc_cache[key] = max(int(cv2.countNonZero(canvas)), 1)
        return self._full_disc_cache[key]


def make_renderer(scene: str, **kwargs) -> CrawlRenderer | SitRenderer:
    """A renderer by scene name: ``'crawl'`` (stage 1) or ``'sit'`` (stages 2, 3).

    Raises
    ------
    ValueError
        For any other name; the message lists the valid ones.
    """
    if scene == "crawl":
        return CrawlRenderer(**kwargs)
    if scene == "sit":
        return SitRenderer(**kwargs)
    raise ValueError(f"unknown scene {scene!r}; valid scenes: {', '.join(SCENES)}")


def benchmark_fps(scene: str = "crawl", frames: int = 200, realism: Realism = Realism(), seed: int = 0) -> float:
    """Rendered frames per second on one core (OpenCV limited to one thread) over a smooth sweep of all joints.

    Parameters
    ----------
    scene : str
        ``'crawl'`` or ``'sit'``.
    frames : int
        Frames to time (after one warm-up frame that builds the textures).
    realism : Realism
        Knobs to include in the timing.
    seed : int
        Renderer seed.

    Returns
    -------
    float
        Frames per second.
    """
    renderer = make_renderer(scene, realism=realism, seed=seed)
    names = renderer.robot.joint_names
    base = {"crawl": 0.0, "sit": 0.9}[scene]

    def pose(i: int) -> dict[str, float]:
        return {n: base * (j < 2) + 0.3 * math.sin(0.05 * i * (1 + 0.3 * j)) for j, n in enumerate(names)}

    renderer.render(pose(0))
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        start = time.perf_counter()
        for i in range(frames):
            renderer.render(pose(i), t=i / 30.0)
        return frames / (time.perf_counter() - start)
    finally:
        cv2.setNumThreads(threads)
