"""The simulated head camera: renders what the robot sees, with exact ground truth, ROS-free.

The ``camera`` node (``source:=sim``) publishes these frames on ``camera/image_raw``; the egomotion and marker
tests render them directly. Two scenes (geometry in :mod:`bhr_perception.scene`):

``crawl`` (stage 1)
    The robot on hands and knees on a brick / gravel floor facing a wall papered with real photographs
    (scikit-image's astronaut, coffee, rocket, chelsea, camera, grass). Planes are drawn by
    ``cv2.warpPerspective`` of their textures with the plane -> image homography, clipped to each plane's
    visible convex polygon (front side, texture bounds; the floor ends at the wall line). The truth is the
    fixation point: where the world point that was at the image centre at the last reset projects now,
    relative to the image centre, computed from the geometry (not estimated).
``sit`` (stages 2, 3)
    The robot sitting with its arms in front of the camera over a table (tinted brick) and a wall (the
    rocket photograph, chosen because it holds no saturated red or green). Upper arms and forearms are
    capsules projected from the arm FK (width shrinking with depth); each hand carries a marker disc of
    radius ``f R / Z`` (``R = robot hand_marker_radius``) at the projected hand centre. Items are drawn far
    to near, so a nearer arm or marker occludes a farther one; a hand's own forearm never hides its marker
    (the marker is a ball at the tip of the hand). The truth per marker is the centroid of its visible
    pixels, its apparent diameter ``2 f R / Z`` and its visible fraction (occlusion and the image border).

Marker colours (RGB; for the marker tracker's HSV ranges):

======  ========================  ==============  =====================================================
marker  hand                      fill (centre)   rim (outer 28 % of the radius)
======  ========================  ==============  =====================================================
red     right                     (255, 28, 28)   (200, 18, 18)
green   left                      (28, 210, 28)   (18, 160, 18)
======  ========================  ==============  =====================================================

In OpenCV HSV (H 0..180) that is red H 0, S 227-232, V 200-255 and green H 60, S 220-227, V 160-210. With
every realism knob on at moderate values (noise 6, blur 1.5, flicker 0.2, JPEG 60) the discs stay inside
red ``H <= 10 or H >= 170, S >= 120, V >= 80`` and green ``45 <= H <= 75, S >= 110, V >= 60``; the sit
background has no pixel in those ranges. The red distractor (``Realism.red_distractor``) is a flat box of
the same red on the table (sit) or the wall (crawl); it is scenery, never in the truth.

Realism knobs (:class:`Realism`, all off by default) are applied to the finished image in the order of a
camera: blur (optics), flicker (exposure gain), noise (sensor), JPEG (transport); they never change the
truth. Random draws of frame ``n`` (the n-th ``render`` call of a renderer) come from
``numpy.random.default_rng([seed, n, round(t * 1e6)])``: the same seed and the same sequence of calls give
identical images.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import cv2
import numpy as np

from bhr_driver.robot_model import RobotDescription
from bhr_perception.scene import (
    CrawlGeometry,
    SitGeometry,
    crawl_camera_pose,
    full_angles,
    sit_camera,
)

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
_RIM_FRACTION = 0.28
_RED_BOX = (220, 22, 22)
_BACKGROUND = (92, 92, 100)  # beyond the planes (a view past the wall's edge)
_NEAR = 0.03  # m: nothing nearer than this to the camera is drawn
_SHIFT = 4  # OpenCV drawing sub-pixel bits
_ONE = 1 << _SHIFT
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


# --- textures ------------------------------------------------------------------------------------------------
def _photo(name: str) -> np.ndarray:
    from skimage import data

    image = getattr(data, name)()
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    return np.ascontiguousarray(image[..., :3])


def _tint(grey_rgb: np.ndarray, gains: tuple[float, float, float]) -> np.ndarray:
    return np.clip(grey_rgb.astype(np.float32) * np.array(gains, np.float32), 0, 255).astype(np.uint8)


@functools.cache
def _wall_mosaic() -> np.ndarray:
    """4 x 8 tiles of 300 px from eight real photographs; neighbours differ (shifted per row, mirrored)."""
    names = ["astronaut", "coffee", "rocket", "chelsea", "camera", "grass", "gravel", "brick"]
    tints = {"camera": (1.0, 0.95, 0.85), "grass": (0.75, 1.0, 0.6), "gravel": (0.9, 0.9, 1.0), "brick": (1, 0.8, 0.7)}
    tiles = []
    for name in names:
        photo = _photo(name)
        if name in tints:
            photo = _tint(photo, tints[name])
        tiles.append(cv2.resize(photo, (300, 300), interpolation=cv2.INTER_AREA))
    rows = []
    for r in range(4):
        row = []
        for c in range(8):
            tile = tiles[(c + 3 * r) % 8]
            if (r + c // 4) % 2:
                tile = tile[:, ::-1]
            row.append(tile)
        rows.append(np.concatenate(row, axis=1))
    return np.ascontiguousarray(np.concatenate(rows, axis=0))


@functools.cache
def _floor_tiles() -> np.ndarray:
    """Brick and gravel in a checkerboard of 360 px tiles (warm tint), 5 x 2 tiles."""
    brick = cv2.resize(_tint(_photo("brick"), (1.0, 0.82, 0.68)), (360, 360), interpolation=cv2.INTER_AREA)
    gravel = cv2.resize(_tint(_photo("gravel"), (0.95, 0.9, 0.8)), (360, 360), interpolation=cv2.INTER_AREA)
    rows = []
    for r in range(2):
        rows.append(np.concatenate([(brick, gravel)[(r + c) % 2][:, :: 1 - 2 * (c % 2)] for c in range(5)], axis=1))
    return np.ascontiguousarray(np.concatenate(rows, axis=0))


@functools.cache
def _table_texture() -> np.ndarray:
    # Tinted only slightly: low saturation keeps the table out of the markers' colour ranges.
    gravel = _tint(_photo("gravel"), (1.0, 0.94, 0.84))
    return np.ascontiguousarray(np.concatenate([gravel, gravel[:, ::-1]], axis=1))


@functools.cache
def _sit_wall_texture() -> np.ndarray:
    rocket = _photo("rocket")
    row = np.concatenate([rocket, rocket[:, ::-1]], axis=1)
    return np.ascontiguousarray(np.concatenate([row, row], axis=0))


def _patch_sources(scene: str) -> list[np.ndarray]:
    if scene == "sit":
        return [_tint(_photo("camera"), (0.85, 0.9, 1.0)), _tint(_photo("brick"), (0.9, 0.9, 0.9))]
    return [_photo("rocket"), _photo("chelsea"), _photo("astronaut")]


# --- planes --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Plane:
    """A textured rectangle: texel (a, b) sits at ``origin + a * texel * e_col + b * texel * e_row``."""

    texture: np.ndarray
    origin: np.ndarray
    e_col: np.ndarray
    e_row: np.ndarray
    texel: float
    normal: np.ndarray  # towards the side the plane is seen from

    @classmethod
    def spanning(cls, texture: np.ndarray, origin, e_col, e_row, extent_col: float, normal) -> _Plane:
        texel = extent_col / texture.shape[1]
        return cls(
            texture,
            np.asarray(origin, float),
            np.asarray(e_col, float),
            np.asarray(e_row, float),
            texel,
            np.asarray(normal, float),
        )

    def point(self, a: float, b: float) -> np.ndarray:
        return self.origin + self.texel * (a * self.e_col + b * self.e_row)

    def contains(self, p: np.ndarray) -> bool:
        rel = p - self.origin
        a = float(rel @ self.e_col) / self.texel
        b = float(rel @ self.e_row) / self.texel
        h, w = self.texture.shape[:2]
        return -0.5 <= a <= w - 0.5 and -0.5 <= b <= h - 0.5

    def intersect(self, centre: np.ndarray, direction: np.ndarray) -> float | None:
        """Ray parameter of the hit from the plane's front side, None if it misses the rectangle."""
        towards = float(direction @ self.normal)
        height = float((centre - self.origin) @ self.normal)
        if towards >= 0 or height <= 0:
            return None
        s = -height / towards
        return s if self.contains(centre + s * direction) else None


def _clip_polygon(poly: list[tuple[float, float]], line: np.ndarray) -> list[tuple[float, float]]:
    """Sutherland-Hodgman: keep the part of ``poly`` with ``line . (x, y, 1) >= 0``."""
    out: list[tuple[float, float]] = []
    n = len(poly)
    for i in range(n):
        p, q = poly[i], poly[(i + 1) % n]
        fp = line[0] * p[0] + line[1] * p[1] + line[2]
        fq = line[0] * q[0] + line[1] * q[1] + line[2]
        if fp >= 0:
            out.append(p)
        if (fp >= 0) != (fq >= 0):
            s = fp / (fp - fq)
            out.append((p[0] + s * (q[0] - p[0]), p[1] + s * (q[1] - p[1])))
    return out


def _draw_plane(
    image: np.ndarray, mask_scratch: np.ndarray, plane: _Plane, k: np.ndarray, rotation: np.ndarray, t: np.ndarray
) -> None:
    """Warp ``plane`` into ``image`` where it is visible (painter's order: call far planes first)."""
    centre = -rotation.T @ t
    if float((centre - plane.origin) @ plane.normal) <= 0:
        return  # the camera is behind the plane
    height, width = image.shape[:2]
    # Plane texel -> image pixel homography, then its inverse (image -> texel) for the warp.
    col = rotation @ plane.e_col * plane.texel
    row = rotation @ plane.e_row * plane.texel
    off = rotation @ plane.origin + t
    h_plane = k @ np.column_stack([col, row, off])
    h_inv = np.linalg.inv(h_plane)
    # Rays d = R^T K^-1 p hit the plane from the front where d . normal < 0: a half-plane in the image.
    front = -(plane.normal @ rotation.T @ np.linalg.inv(k))
    # In that half-plane the homogeneous w of h_inv has one sign (both vanish on the plane's horizon).
    sign = 1.0 if float(h_inv[2] @ front) > 0 else -1.0
    g = sign * h_inv
    tex_h, tex_w = plane.texture.shape[:2]
    lines = [front, g[0] + 0.5 * g[2], (tex_w - 0.5) * g[2] - g[0], g[1] + 0.5 * g[2], (tex_h - 0.5) * g[2] - g[1]]
    poly = [(-0.5, -0.5), (width - 0.5, -0.5), (width - 0.5, height - 0.5), (-0.5, height - 0.5)]
    for line in lines:
        poly = _clip_polygon(poly, line / max(float(np.abs(line[:2]).max()), 1e-12))
        if len(poly) < 3:
            return
    pts = np.array(poly)
    x0 = max(math.floor(pts[:, 0].min()), 0)
    y0 = max(math.floor(pts[:, 1].min()), 0)
    x1 = min(math.ceil(pts[:, 0].max()) + 1, width)
    y1 = min(math.ceil(pts[:, 1].max()) + 1, height)
    if x1 <= x0 or y1 <= y0:
        return
    roi_mask = mask_scratch[y0:y1, x0:x1]
    roi_mask[:] = 0
    shifted = np.round((pts - [x0, y0]) * _ONE).astype(np.int32)
    cv2.fillConvexPoly(roi_mask, shifted, 255, cv2.LINE_8, _SHIFT)
    to_image = np.array([[1.0, 0.0, x0], [0.0, 1.0, y0], [0.0, 0.0, 1.0]])
    warped = cv2.warpPerspective(
        plane.texture,
        h_inv @ to_image,
        (x1 - x0, y1 - y0),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REPLICATE,
    )
    cv2.copyTo(warped, roi_mask, image[y0:y1, x0:x1])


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


@dataclass(frozen=True)
class _Patch:
    texture: np.ndarray
    centre: tuple[float, float]
    amplitude: tuple[float, float]
    omega: tuple[float, float]
    phase: tuple[float, float]

    def top_left(self, t: float) -> tuple[int, int]:
        h, w = self.texture.shape[:2]
        x = self.centre[0] + self.amplitude[0] * math.sin(self.omega[0] * t + self.phase[0]) - w / 2
        y = self.centre[1] + self.amplitude[1] * math.sin(self.omega[1] * t + self.phase[1]) - h / 2
        return round(x), round(y)


def _make_patches(scene: str, count: int, seed: int, width: int, height: int) -> list[_Patch]:
    rng = np.random.default_rng([seed, 0x9A7C])
    sources = _patch_sources(scene)
    patches = []
    for i in range(count):
        src = sources[i % len(sources)]
        size = int(rng.integers(48, 96))
        y = int(rng.integers(0, src.shape[0] - size))
        x = int(rng.integers(0, src.shape[1] - size))
        patches.append(
            _Patch(
                np.ascontiguousarray(src[y : y + size, x : x + size]),
                (float(rng.uniform(0.25, 0.75) * width), float(rng.uniform(0.25, 0.75) * height)),
                (float(rng.uniform(60, 0.3 * width)), float(rng.uniform(40, 0.3 * height))),
                (float(rng.uniform(0.8, 2.5)), float(rng.uniform(0.8, 2.5))),
                (float(rng.uniform(0, 2 * math.pi)), float(rng.uniform(0, 2 * math.pi))),
            )
        )
    return patches


def _paste_patches(image: np.ndarray, patches: list[_Patch], t: float) -> None:
    height, width = image.shape[:2]
    for patch in patches:
        x, y = patch.top_left(t)
        ph, pw = patch.texture.shape[:2]
        xa, ya, xb, yb = max(x, 0), max(y, 0), min(x + pw, width), min(y + ph, height)
        if xa < xb and ya < yb:
            image[ya:yb, xa:xb] = patch.texture[ya - y : yb - y, xa - x : xb - x]


def _paint_box(texture: np.ndarray, plane: _Plane, corner_a: np.ndarray, corner_b: np.ndarray) -> np.ndarray:
    """A copy of ``texture`` with a red box between two plane points (painted flat on the plane)."""
    out = texture.copy()
    coords = []
    for corner in (corner_a, corner_b):
        rel = corner - plane.origin
        coords.append((float(rel @ plane.e_col) / plane.texel, float(rel @ plane.e_row) / plane.texel))
    (a0, b0), (a1, b1) = coords
    cv2.rectangle(out, (int(min(a0, a1)), int(min(b0, b1))), (int(max(a0, a1)), int(max(b0, b1))), _RED_BOX, -1)
    return out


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
        self._patches = _make_patches(self.scene, realism.moving_patches, self.seed, self.width, self.height)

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
        wall_tex = _wall_mosaic()
        self.wall = _Plane.spanning(wall_tex, (g.wall_x, half, g.wall_height), (0, -1, 0), (0, 0, -1), g.wall_width,
                                    (-1, 0, 0))  # fmt: skip
        if wall_tex.shape[0] * self.wall.texel < g.wall_height - 1e-9:
            raise ValueError("wall texture aspect does not cover wall_height")
        floor_tex = _floor_tiles()
        # The floor texture spans the wall's width; its rows run from the wall line towards the robot.
        self.floor = _Plane.spanning(floor_tex, (g.wall_x, half, 0.0), (0, -1, 0), (-1, 0, 0), g.wall_width,
                                     (0, 0, 1))  # fmt: skip
        if realism.red_distractor:
            box = _paint_box(self.wall.texture, self.wall, np.array([g.wall_x, 0.32, 0.16]),
                             np.array([g.wall_x, 0.22, 0.06]))  # fmt: skip
            self.wall = _Plane(box, self.wall.origin, self.wall.e_col, self.wall.e_row, self.wall.texel,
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
        _draw_plane(image, self._mask, self.wall, self.k, rotation, translation)
        _draw_plane(image, self._mask, self.floor, self.k, rotation, translation)
        _paste_patches(image, self._patches, t)
        image = self._finish(image, t)
        return Frame(image, self.fixation(rotation, translation), {}, (rotation, translation))


@dataclass
class _Item:
    """One drawable of the sit scene: painted far to near by ``depth`` (ties in ``order``).

    ``draw(image, value, use_colour)`` paints it in its own colours, or in ``value`` on a truth mask.
    """

    depth: float
    order: int
    draw: Callable[[np.ndarray, int, bool], None]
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
        table = _Plane.spanning(_table_texture(), (g.table_front, half, g.table_z), (0, -1, 0), (-1, 0, 0), g.width,
                                (0, 0, 1))  # fmt: skip
        wall_tex = _sit_wall_texture()
        rows = round(g.wall_height / (g.width / wall_tex.shape[1]))
        if rows > wall_tex.shape[0]:
            raise ValueError("sit wall texture does not cover wall_height")
        # Cropped to the wall's height, so that no wall shows below the table's edge.
        wall = _Plane.spanning(wall_tex[:rows].copy(), (g.table_front, half, g.table_z + g.wall_height), (0, -1, 0),
                               (0, 0, -1), g.width, (-1, 0, 0))  # fmt: skip
        if table.texture.shape[0] * table.texel < g.table_front - back:
            raise ValueError("table texture does not reach back under the robot")
        if realism.red_distractor:
            box = _paint_box(
                table.texture, table, np.array([0.17, -0.15, g.table_z]), np.array([0.12, -0.22, g.table_z])
            )
            table = _Plane(box, table.origin, table.e_col, table.e_row, table.texel, table.normal)
        # The torso does not move while sitting: the background is drawn once.
        background = np.empty((self.height, self.width, 3), np.uint8)
        background[:] = _BACKGROUND
        _draw_plane(background, self._mask, wall, self.k, self.rotation, self.translation)
        _draw_plane(background, self._mask, table, self.k, self.rotation, self.translation)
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

        def draw(img: np.ndarray, value, use_colour: bool) -> None:
            fill = lit if use_colour else value
            cv2.circle(img, _pt(ua, va), round(ra * _ONE), fill, -1, cv2.LINE_8, _SHIFT)
            cv2.circle(img, _pt(ub, vb), round(rb * _ONE), fill, -1, cv2.LINE_8, _SHIFT)
            dx, dy = ub - ua, vb - va
            length = math.hypot(dx, dy)
            if length > 1e-6:
                nx, ny = -dy / length, dx / length
                quad = np.array(
                    [[ua + nx * ra, va + ny * ra], [ub + nx * rb, vb + ny * rb],
                     [ub - nx * rb, vb - ny * rb], [ua - nx * ra, va - ny * ra]]
                )  # fmt: skip
                cv2.fillConvexPoly(img, np.round(quad * _ONE).astype(np.int32), fill, cv2.LINE_8, _SHIFT)

        return _Item(0.5 * float(a[2] + b[2]), order, draw)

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
                items.append(_Item(depth - 1e-9, order + 2, _disc_drawer(u, v, r, fill, rim), colour))
            order += 3
        items.sort(key=lambda i: (-i.depth, i.order))

        image = self._background.copy()
        _paste_patches(image, self._patches, t)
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
        key = (round((u % 1.0) * _ONE), round((v % 1.0) * _ONE), round(r * _ONE))
        if key not in self._full_disc_cache:
            side = math.ceil(r) * 2 + 5
            canvas = np.zeros((side, side), np.uint8)
            cx = side // 2 + key[0] / _ONE
            cv2.circle(canvas, _pt(cx, side // 2 + key[1] / _ONE), key[2], 255, -1, cv2.LINE_8, _SHIFT)
            if len(self._full_disc_cache) > 4096:
                self._full_disc_cache.clear()
            self._full_disc_cache[key] = max(int(cv2.countNonZero(canvas)), 1)
        return self._full_disc_cache[key]


def _pt(u: float, v: float) -> tuple[int, int]:
    return round(u * _ONE), round(v * _ONE)


def _disc_drawer(u: float, v: float, r: float, fill: tuple[int, int, int], rim: tuple[int, int, int]):
    centre = _pt(u, v)

    def draw(img: np.ndarray, value, use_colour: bool) -> None:
        cv2.circle(img, centre, round(r * _ONE), rim if use_colour else value, -1, cv2.LINE_8, _SHIFT)
        if use_colour:
            inner = round(r * (1.0 - _RIM_FRACTION) * _ONE)
            cv2.circle(img, centre, inner, fill, -1, cv2.LINE_8, _SHIFT)

    return draw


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
