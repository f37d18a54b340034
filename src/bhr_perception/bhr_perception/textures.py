"""Textures of the simulated camera's scenes, built from scikit-image's bundled photographs.

Real photographs give the egomotion tracker the corners and the marker tracker the clutter of a real room,
without test data fetched from the network. Each texture is built once per process (cached) and never
modified; the renderers (:mod:`bhr_perception.render`) copy a texture before painting on it. See
docs/design.md, "Perception".
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

__all__ = [
    "crawl_floor_tiles",
    "crawl_wall_mosaic",
    "patch_sources",
    "photo",
    "sit_table_texture",
    "sit_wall_texture",
    "tint",
]


def photo(name: str) -> np.ndarray:
    """One of scikit-image's sample photographs as contiguous (H, W, 3) uint8 RGB.

    Parameters
    ----------
    name : str
        Name of the ``skimage.data`` function (``'astronaut'``, ``'brick'``, ...); grey images are repeated
        into three channels, an alpha channel is dropped.

    Returns
    -------
    numpy.ndarray
        The photograph.
    """
    # Imported here so that importing the renderer stays cheap for nodes that never draw the sim scenes.
    from skimage import data

    image = getattr(data, name)()
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    return np.ascontiguousarray(image[..., :3])


def tint(grey_rgb: np.ndarray, gains: tuple[float, float, float]) -> np.ndarray:
    """``grey_rgb`` with each channel scaled by its gain, clipped to 0..255 (uint8)."""
    return np.clip(grey_rgb.astype(np.float32) * np.array(gains, np.float32), 0, 255).astype(np.uint8)


@functools.cache
def crawl_wall_mosaic() -> np.ndarray:
    """4 x 8 tiles of 300 px from eight real photographs; neighbours differ (shifted per row, mirrored)."""
    names = ["astronaut", "coffee", "rocket", "chelsea", "camera", "grass", "gravel", "brick"]
    tints = {"camera": (1.0, 0.95, 0.85), "grass": (0.75, 1.0, 0.6), "gravel": (0.9, 0.9, 1.0), "brick": (1, 0.8, 0.7)}
    tiles = []
    for name in names:
        picture = photo(name)
        if name in tints:
            picture = tint(picture, tints[name])
        tiles.append(cv2.resize(picture, (300, 300), interpolation=cv2.INTER_AREA))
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
def crawl_floor_tiles() -> np.ndarray:
    """Brick and gravel in a checkerboard of 360 px tiles (warm tint), 5 x 2 tiles."""
    brick = cv2.resize(tint(photo("brick"), (1.0, 0.82, 0.68)), (360, 360), interpolation=cv2.INTER_AREA)
    gravel = cv2.resize(tint(photo("gravel"), (0.95, 0.9, 0.8)), (360, 360), interpolation=cv2.INTER_AREA)
    rows = []
    for r in range(2):
        rows.append(np.concatenate([(brick, gravel)[(r + c) % 2][:, :: 1 - 2 * (c % 2)] for c in range(5)], axis=1))
    return np.ascontiguousarray(np.concatenate(rows, axis=0))


@functools.cache
def sit_table_texture() -> np.ndarray:
    """Gravel and its mirror image side by side, slightly warm: the table of the sit scene."""
    # Tinted only slightly: low saturation keeps the table out of the markers' colour ranges.
    gravel = tint(photo("gravel"), (1.0, 0.94, 0.84))
    return np.ascontiguousarray(np.concatenate([gravel, gravel[:, ::-1]], axis=1))


@functools.cache
def sit_wall_texture() -> np.ndarray:
    """The rocket photograph, 2 x 2 with mirrored columns: the wall of the sit scene (no saturated red or green)."""
    rocket = photo("rocket")
    row = np.concatenate([rocket, rocket[:, ::-1]], axis=1)
    return np.ascontiguousarray(np.concatenate([row, row], axis=0))


def patch_sources(scene: str) -> list[np.ndarray]:
    """Photographs the moving patches of ``scene`` (``'crawl'`` or ``'sit'``) are cut from."""
    if scene == "sit":
        return [tint(photo("camera"), (0.85, 0.9, 1.0)), tint(photo("brick"), (0.9, 0.9, 0.9))]
    return [photo("rocket"), photo("chelsea"), photo("astronaut")]
