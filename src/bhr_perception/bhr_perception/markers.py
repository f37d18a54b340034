"""Colour-marker tracking: where each hand's marker is in the head camera image (stages 2, 3; ROS-free).

Per colour and frame: HSV boxes (red needs two, OpenCV's hue wraps at 0/180), morphological open and close,
connected components gated by area (``min_area_px`` .. ``max_area_px``) and *roundness* (blob area over its
smallest enclosing circle's: 1 for a disc, 0.5 for a half disc; at least ``min_roundness``). The blob nearest
the previous position wins, unless it jumped more than ``max_jump_px`` or changed size by more than
``max_size_change``; a new track starts only on the largest blob of roundness ``start_roundness``. Static
blobs of the marker's colour seen while it is tracked become scenery and are never chosen.

A marker not found is **lost (None), never guessed**: no prediction, no hold-over; the next frame searches
the whole image. Size is the equivalent diameter ``2 sqrt(area / pi)`` of the visible pixels (the simulated
camera's ``2 f R / Z`` when unoccluded): a partly hidden marker reads smaller and its centroid is that of the
visible part. See docs/design.md, "Perception".
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["DEFAULT_COLORS", "ColorSpec", "Detection", "MarkerTracker", "equivalent_diameter"]

HsvRange = tuple[tuple[int, int, int], tuple[int, int, int]]


def equivalent_diameter(area: float) -> float:
    """Diameter of the disc with the given area: ``2 sqrt(area / pi)``."""
    return 2.0 * math.sqrt(max(area, 0.0) / math.pi)


@dataclass(frozen=True)
class ColorSpec:
    """One marker colour as a union of HSV boxes (OpenCV scale: H 0..180, S and V 0..255).

    Attributes
    ----------
    hsv_ranges : tuple
        ``((h_lo, s_lo, v_lo), (h_hi, s_hi, v_hi))`` per box, bounds inclusive. A hue range that wraps
        (red) is written as two boxes, e.g. ``0..10`` and ``170..180``.
    """

    hsv_ranges: tuple[HsvRange, ...]

    def __post_init__(self) -> None:
        if not self.hsv_ranges:
            raise ValueError("a ColorSpec needs at least one HSV range")
        for low, high in self.hsv_ranges:
            if len(low) != 3 or len(high) != 3:
                raise ValueError(f"an HSV range is (h, s, v) low and high, got {low}, {high}")
            for channel, top, lo, hi in zip("hsv", (180, 255, 255), low, high, strict=True):
                if not (0 <= lo <= hi <= top):
                    raise ValueError(
                        f"HSV range {low}..{high}: {channel} must satisfy 0 <= low <= high <= {top} "
                        "(write a hue range that wraps at 180 as two ranges)"
                    )

    @classmethod
    def from_flat(cls, values: Sequence[int]) -> ColorSpec:
        """From a flat list ``[h_lo, s_lo, v_lo, h_hi, s_hi, v_hi, ...]`` (6 integers per range)."""
        values = [int(v) for v in values]
        if not values or len(values) % 6:
            raise ValueError(f"expected 6 integers per HSV range (h s v low, h s v high), got {len(values)}")
        boxes = tuple((tuple(values[i : i + 3]), tuple(values[i + 3 : i + 6])) for i in range(0, len(values), 6))
        return cls(boxes)  # type: ignore[arg-type]

    def flat(self) -> list[int]:
        """The inverse of :meth:`from_flat`."""
        return [v for low, high in self.hsv_ranges for v in (*low, *high)]

    def mask(self, hsv: np.ndarray) -> np.ndarray:
        """``(H, W)`` uint8 mask (255 inside any box) of an HSV image."""
        result = None
        for low, high in self.hsv_ranges:
            box = cv2.inRange(hsv, np.array(low, np.uint8), np.array(high, np.uint8))
            result = box if result is None else cv2.bitwise_or(result, box)
        return result


#: The study's markers: red on the right hand, green on the left (saturated, reasonably bright).
DEFAULT_COLORS: dict[str, ColorSpec] = {
    "red": ColorSpec((((0, 120, 70), (10, 255, 255)), ((170, 120, 70), (180, 255, 255)))),
    "green": ColorSpec((((40, 100, 60), (85, 255, 255)),)),
}


@dataclass(frozen=True)
class Detection:
    """One marker in one frame.

    Attributes
    ----------
    x, y : float
        Centroid of the blob's pixels (image pixels, origin at the top-left pixel's centre, y down).
    size : float
        Equivalent diameter ``2 sqrt(area / pi)`` in pixels (shrinks under occlusion: see the module).
    area : int
        Number of pixels in the blob (after the morphological clean-up).
    bbox : tuple of int
        ``(left, top, width, height)`` of the blob in pixels.
    roundness : float
        ``area / (pi r^2)`` with ``r`` the radius of the blob's smallest enclosing circle: about 1 for
        a whole disc (a little above for small rasterised discs), less when it is partly hidden.
    """

    x: float
    y: float
    size: float
    area: int
    bbox: tuple[int, int, int, int]
    roundness: float


class MarkerTracker:
    """Find and follow one marker per colour through a sequence of RGB frames.

    Parameters
    ----------
    colors : mapping of str to ColorSpec
        Marker colours by name (e.g. ``{'red': ..., 'green': ...}``); the names key the results.
    min_area_px, max_area_px : int
        Blobs outside this pixel-area range are not markers (defaults: the sit camera's 30-70 px
        marker diameters, about 700-3800 px, with room for partial occlusion and the closest reach).
    max_jump_px : float
        Largest centroid move between consecutive frames; a nearer candidate or nothing.
    max_size_change : float
        Largest relative size change between consecutive frames.
    min_roundness : float
        Least roundness (see :class:`Detection`) of any candidate.
    start_roundness : float
        Least roundness of the blob that starts a new track.
    open_px, close_px : int
        Side of the elliptical kernels of the morphological open and close (0 or 1 disables each).
    distractor_memory_frames : int
        How long (frames since last seen) a confirmed static distractor stays excluded; 0 disables
        the distractor memory.

    Raises
    ------
    ValueError
        For an empty colour set or an out-of-range gate.
    """

    def __init__(
        self,
        colors: Mapping[str, ColorSpec] = DEFAULT_COLORS,
        *,
        min_area_px: int = 60,
        max_area_px: int = 6000,
        max_jump_px: float = 80.0,
        max_size_change: float = 0.35,
        min_roundness: float = 0.3,
        start_roundness: float = 0.6,
        open_px: int = 3,
        close_px: int = 5,
        distractor_memory_frames: int = 300,
    ) -> None:
        if not colors:
            raise ValueError("at least one marker colour is needed")
        if not 1 <= min_area_px <= max_area_px:
            raise ValueError(f"need 1 <= min_area_px <= max_area_px, got {min_area_px}, {max_area_px}")
        if not max_jump_px > 0:
            raise ValueError(f"max_jump_px must be > 0, got {max_jump_px}")
        if not max_size_change > 0:
            raise ValueError(f"max_size_change must be > 0, got {max_size_change}")
        if not 0.0 <= min_roundness <= start_roundness <= 1.0:
            raise ValueError(f"need 0 <= min_roundness <= start_roundness <= 1, got {min_roundness}, {start_roundness}")
        if open_px < 0 or close_px < 0:
            raise ValueError(f"open_px and close_px must be >= 0, got {open_px}, {close_px}")
        if distractor_memory_frames < 0:
            raise ValueError(f"distractor_memory_frames must be >= 0, got {distractor_memory_frames}")
        self.colors = dict(colors)
        self.min_area_px = int(min_area_px)
        self.max_area_px = int(max_area_px)
        self.max_jump_px = float(max_jump_px)
        self.max_size_change = float(max_size_change)
        self.min_roundness = float(min_roundness)
        self.start_roundness = float(start_roundness)
        self._open = _kernel(open_px)
        self._close = _kernel(close_px)
        self.distractor_memory_frames = int(distractor_memory_frames)
        self.frames = 0
        self.lost_counts: dict[str, int] = dict.fromkeys(self.colors, 0)
        self.reset()

    def reconfigure(self, colors: Mapping[str, ColorSpec], **settings: float) -> None:
        """New HSV boxes (the same colour names) and gates (the ``__init__`` keywords), tracking carrying on.

        Checked as in ``__init__`` (ValueError, and nothing changes); each marker's last position, the known
        distractors and the counters stay, so the next frame is searched with the new settings.
        """
        if set(colors) != set(self.colors):
            raise ValueError(f"the colour names are fixed at start-up ({', '.join(self.colors)})")
        fresh = MarkerTracker(colors, **settings)
        self.colors = fresh.colors
        for name in settings:
            attribute = {"open_px": "_open", "close_px": "_close"}.get(name, name)
            setattr(self, attribute, getattr(fresh, attribute))

    def reset(self) -> None:
        """Forget every marker's previous position and the known distractors (search from scratch)."""
        self._last: dict[str, Detection | None] = dict.fromkeys(self.colors)
        self._watched: dict[str, list[_Watched]] = {name: [] for name in self.colors}

    def distractors(self, name: str) -> list[tuple[float, float]]:
        """Positions of the blobs of colour ``name`` currently known to be scenery."""
        return [(w.x, w.y) for w in self._watched[name] if self._confirmed(w)]

    def update(self, rgb: np.ndarray) -> dict[str, Detection | None]:
        """Detect every colour's marker in one frame.

        Parameters
        ----------
        rgb : numpy.ndarray
            ``(H, W, 3)`` uint8 RGB image.

        Returns
        -------
        dict of str to Detection or None
            Per colour name, the marker or None when it is not in view (lost: reported, never guessed).
        """
        if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ValueError(f"expected an (H, W, 3) uint8 RGB image, got {rgb.shape} {rgb.dtype}")
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
        self.frames += 1
        results: dict[str, Detection | None] = {}
        for name, spec in self.colors.items():
            blobs = self.candidates(hsv, spec)
            found = self._choose(name, blobs)
            self._last[name] = found
            if found is None:
                self.lost_counts[name] += 1
            else:
                self._remember_distractors(name, [b for b in blobs if b is not found])
            results[name] = found
        return results

    def candidates(self, hsv: np.ndarray, spec: ColorSpec) -> list[Detection]:
        """Every blob of ``spec``'s colour in an HSV image that passes the area and shape gates."""
        mask = spec.mask(hsv)
        if self._open is not None:
            mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, self._open)
        if self._close is not None:
            mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, self._close)
        count, labels, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
        blobs = []
        for label in range(1, count):  # 0 is the background
            left, top, width, height, area = (int(v) for v in stats[label])
            if not self.min_area_px <= area <= self.max_area_px:
                continue
            own = (labels[top : top + height, left : left + width] == label).astype(np.uint8)
            contours, _ = cv2.findContours(own, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            _, radius = cv2.minEnclosingCircle(np.concatenate(contours))
            # Contours run through pixel centres: the pixels themselves reach half a pixel further.
            roundness = area / (math.pi * (radius + 0.5) ** 2)
            if roundness < self.min_roundness:
                continue
            x, y = (float(v) for v in centroids[label])
            blobs.append(Detection(x, y, equivalent_diameter(area), area, (left, top, width, height), roundness))
        return blobs

    def _choose(self, name: str, blobs: list[Detection]) -> Detection | None:
        blobs = [b for b in blobs if not any(self._confirmed(w) and w.matches(b) for w in self._watched[name])]
        if not blobs:
            return None
        last = self._last[name]
        if last is None:
            convincing = [b for b in blobs if b.roundness >= self.start_roundness]
            return max(convincing, key=lambda b: b.area) if convincing else None
        nearest = min(blobs, key=lambda b: math.hypot(b.x - last.x, b.y - last.y))
        if math.hypot(nearest.x - last.x, nearest.y - last.y) > self.max_jump_px:
            return None
        if abs(nearest.size - last.size) > self.max_size_change * last.size:
            return None
        return nearest

    def _confirmed(self, watched: _Watched) -> bool:
        return watched.seen >= _CONFIRM_FRAMES and self.frames - watched.last_seen <= self.distractor_memory_frames

    def _remember_distractors(self, name: str, others: list[Detection]) -> None:
        if self.distractor_memory_frames == 0:
            return
        watched = self._watched[name]
        for blob in others:
            match = next((w for w in watched if w.matches(blob)), None)
            if match is None:
                watched.append(_Watched(blob.x, blob.y, blob.size, seen=1, last_seen=self.frames))
            else:
                match.seen += 1
                match.last_seen = self.frames
        watched[:] = [w for w in watched if self.frames - w.last_seen <= self.distractor_memory_frames]


# A blob is static when its centroid stays this close to where it was first seen (noise moves a still
# blob's centroid by far less than a pixel; a moving hand leaves this radius within a frame or two) ...
_STATIC_PX = 3.0
# ... at a size within this fraction ...
_SAME_SIZE = 0.2
# ... for this many frames while the marker is tracked elsewhere.
_CONFIRM_FRAMES = 10


@dataclass
class _Watched:
    """A blob seen beside a tracked marker: where it was first seen and how often since."""

    x: float
    y: float
    size: float
    seen: int
    last_seen: int

    def matches(self, blob: Detection) -> bool:
        return (
            math.hypot(blob.x - self.x, blob.y - self.y) <= _STATIC_PX
            and abs(blob.size - self.size) <= _SAME_SIZE * self.size
        )


def _kernel(side: int) -> np.ndarray | None:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (side, side)) if side > 1 else None
