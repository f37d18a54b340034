"""Drawing for the simulated camera: textured planes by homography warp, moving patches, arm and marker shapes.

Pure OpenCV / numpy, no scene knowledge: :mod:`bhr_perception.render` places these in the crawl and sit scenes
and owns the ground truth. Planes are drawn by ``cv2.warpPerspective`` of their texture with the plane -> image
homography, clipped to the plane's visible convex polygon (front side, texture bounds). Shapes are drawn with
OpenCV's sub-pixel coordinates (:data:`SHIFT` fractional bits). See docs/design.md, "Perception".
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from bhr_perception.textures import patch_sources

__all__ = [
    "ONE",
    "RED_BOX",
    "RIM_FRACTION",
    "SHIFT",
    "Drawer",
    "Patch",
    "Plane",
    "capsule_drawer",
    "clip_polygon",
    "disc_drawer",
    "draw_plane",
    "make_patches",
    "paint_box",
    "paste_patches",
    "pixel_point",
]

SHIFT = 4  # OpenCV drawing sub-pixel bits
ONE = 1 << SHIFT
RED_BOX = (220, 22, 22)
RIM_FRACTION = 0.28

#: ``draw(image, value, use_colour)`` paints a shape in its own colours, or in ``value`` on a truth mask.
Drawer = Callable[[np.ndarray, int, bool], None]


# --- planes --------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Plane:
    """A textured rectangle: texel (a, b) sits at ``origin + a * texel * e_col + b * texel * e_row``."""

    texture: np.ndarray
    origin: np.ndarray
    e_col: np.ndarray
    e_row: np.ndarray
    texel: float
    normal: np.ndarray  # towards the side the plane is seen from

    @classmethod
    def spanning(cls, texture: np.ndarray, origin, e_col, e_row, extent_col: float, normal) -> Plane:
        """The plane of ``texture`` at ``origin`` along unit axes ``e_col``, ``e_row``, ``extent_col`` m wide."""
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
        """World point of texel coordinates ``(a, b)`` (column, row)."""
        return self.origin + self.texel * (a * self.e_col + b * self.e_row)

    def contains(self, p: np.ndarray) -> bool:
        """True if the in-plane point ``p`` lies on the texture (within half a texel of its edge pixels)."""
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


def clip_polygon(poly: list[tuple[float, float]], line: np.ndarray) -> list[tuple[float, float]]:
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


def draw_plane(
    image: np.ndarray, mask_scratch: np.ndarray, plane: Plane, k: np.ndarray, rotation: np.ndarray, t: np.ndarray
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
        poly = clip_polygon(poly, line / max(float(np.abs(line[:2]).max()), 1e-12))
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
    shifted = np.round((pts - [x0, y0]) * ONE).astype(np.int32)
    cv2.fillConvexPoly(roi_mask, shifted, 255, cv2.LINE_8, SHIFT)
    to_image = np.array([[1.0, 0.0, x0], [0.0, 1.0, y0], [0.0, 0.0, 1.0]])
    warped = cv2.warpPerspective(
        plane.texture,
        h_inv @ to_image,
        (x1 - x0, y1 - y0),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REPLICATE,
    )
    cv2.copyTo(warped, roi_mask, image[y0:y1, x0:x1])


def paint_box(texture: np.ndarray, plane: Plane, corner_a: np.ndarray, corner_b: np.ndarray) -> np.ndarray:
    """A copy of ``texture`` with a red box between two plane points (painted flat on the plane)."""
    out = texture.copy()
    coords = []
    for corner in (corner_a, corner_b):
        rel = corner - plane.origin
        coords.append((float(rel @ plane.e_col) / plane.texel, float(rel @ plane.e_row) / plane.texel))
    (a0, b0), (a1, b1) = coords
    cv2.rectangle(out, (int(min(a0, a1)), int(min(b0, b1))), (int(max(a0, a1)), int(max(b0, b1))), RED_BOX, -1)
    return out


# --- moving patches ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Patch:
    """A textured square that moves over the image on a Lissajous path, independently of the camera."""

    texture: np.ndarray
    centre: tuple[float, float]
    amplitude: tuple[float, float]
    omega: tuple[float, float]
    phase: tuple[float, float]

    def top_left(self, t: float) -> tuple[int, int]:
        """Image position (x, y) of the patch's top-left pixel at time ``t`` (s)."""
        h, w = self.texture.shape[:2]
        x = self.centre[0] + self.amplitude[0] * math.sin(self.omega[0] * t + self.phase[0]) - w / 2
        y = self.centre[1] + self.amplitude[1] * math.sin(self.omega[1] * t + self.phase[1]) - h / 2
        return round(x), round(y)


def make_patches(scene: str, count: int, seed: int, width: int, height: int) -> list[Patch]:
    """``count`` patches cut from the photographs of ``scene``, placed and moving at random from ``seed``.

    Parameters
    ----------
    scene : str
        ``'crawl'`` or ``'sit'`` (see :func:`bhr_perception.textures.patch_sources`).
    count : int
        Number of patches.
    seed : int
        Seeds sizes, crops, paths and phases.
    width, height : int
        Image size, px.

    Returns
    -------
    list of Patch
        The patches, in drawing order.
    """
    rng = np.random.default_rng([seed, 0x9A7C])
    sources = patch_sources(scene)
    patches = []
    for i in range(count):
        src = sources[i % len(sources)]
        size = int(rng.integers(48, 96))
        y = int(rng.integers(0, src.shape[0] - size))
        x = int(rng.integers(0, src.shape[1] - size))
        patches.append(
            Patch(
                np.ascontiguousarray(src[y : y + size, x : x + size]),
                (float(rng.uniform(0.25, 0.75) * width), float(rng.uniform(0.25, 0.75) * height)),
                (float(rng.uniform(60, 0.3 * width)), float(rng.uniform(40, 0.3 * height))),
                (float(rng.uniform(0.8, 2.5)), float(rng.uniform(0.8, 2.5))),
                (float(rng.uniform(0, 2 * math.pi)), float(rng.uniform(0, 2 * math.pi))),
            )
        )
    return patches


def paste_patches(image: np.ndarray, patches: list[Patch], t: float) -> None:
    """Paste each patch at its position at time ``t`` (s) into ``image`` in place, clipped to the image."""
    height, width = image.shape[:2]
    for patch in patches:
        x, y = patch.top_left(t)
        ph, pw = patch.texture.shape[:2]
        xa, ya, xb, yb = max(x, 0), max(y, 0), min(x + pw, width), min(y + ph, height)
        if xa < xb and ya < yb:
            image[ya:yb, xa:xb] = patch.texture[ya - y : yb - y, xa - x : xb - x]


# --- arm and marker shapes (sit scene) -----------------------------------------------------------------------
def pixel_point(u: float, v: float) -> tuple[int, int]:
    """Image point ``(u, v)`` in OpenCV's fixed-point drawing coordinates (:data:`SHIFT` fractional bits)."""
    return round(u * ONE), round(v * ONE)


def disc_drawer(u: float, v: float, r: float, fill: tuple[int, int, int], rim: tuple[int, int, int]) -> Drawer:
    """A hand marker: a disc of radius ``r`` px at ``(u, v)``, its outer :data:`RIM_FRACTION` in ``rim``."""
    centre = pixel_point(u, v)

    def draw(img: np.ndarray, value, use_colour: bool) -> None:
        cv2.circle(img, centre, round(r * ONE), rim if use_colour else value, -1, cv2.LINE_8, SHIFT)
        if use_colour:
            inner = round(r * (1.0 - RIM_FRACTION) * ONE)
            cv2.circle(img, centre, inner, fill, -1, cv2.LINE_8, SHIFT)

    return draw


def capsule_drawer(
    a: tuple[float, float, float], b: tuple[float, float, float], colour: tuple[int, int, int]
) -> Drawer:
    """An arm segment: discs of radius ``ra``, ``rb`` at its ends ``a = (ua, va, ra)``, ``b`` and the hull between."""
    ua, va, ra = a
    ub, vb, rb = b

    def draw(img: np.ndarray, value, use_colour: bool) -> None:
        fill = colour if use_colour else value
        cv2.circle(img, pixel_point(ua, va), round(ra * ONE), fill, -1, cv2.LINE_8, SHIFT)
        cv2.circle(img, pixel_point(ub, vb), round(rb * ONE), fill, -1, cv2.LINE_8, SHIFT)
        dx, dy = ub - ua, vb - va
        length = math.hypot(dx, dy)
        if length > 1e-6:
            nx, ny = -dy / length, dx / length
            quad = np.array(
                [[ua + nx * ra, va + ny * ra], [ub + nx * rb, vb + ny * rb],
                 [ub - nx * rb, vb - ny * rb], [ua - nx * ra, va - ny * ra]]
            )  # fmt: skip
            cv2.fillConvexPoly(img, np.round(quad * ONE).astype(np.int32), fill, cv2.LINE_8, SHIFT)

    return draw
