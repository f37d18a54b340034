"""Egomotion of the head camera as a fixation point (stage 1 input; ROS-free).

Per frame: Shi-Tomasi corners detected per grid cell (``grid_cols`` x ``grid_rows``), tracked by pyramidal
Lucas-Kanade from the previous frame with a forward-backward check (``fb_threshold_px``), a global motion
model fitted to the tracks (``ransac``, the default: affine RANSAC at 3 px, then again at
``refine_threshold_px`` over its inliers; ``lstsq``, the study's pseudo-inverse; ``homography``), and the
fixation point carried by it, ``f' = A f + b``, from ``(0, 0)``; beside it the accumulated in-plane rotation
of the view (:func:`in_plane_rotation` of each applied map, summed). The ``egomotion`` node publishes them on
``egomotion/fixation`` and ``egomotion/rotation``. A frame whose motion cannot be trusted is *skipped and
counted*: the fixation and rotation stay, and the last good frame stays the reference (up to
``max_consecutive_skips`` frames).

Coordinates: pixels with the origin at the top-left pixel's centre, x right, y down; the fixation point is
relative to the image centre ``(width / 2, height / 2)``, so a map ``p' = A p + t`` fitted in pixels acts on it
as ``f' = A f + (A c + t - c)``. See docs/design.md, "Perception".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

__all__ = ["ESTIMATORS", "EgomotionStep", "EgomotionTracker", "in_plane_rotation", "to_gray"]

#: Valid estimator names (see :class:`EgomotionTracker`).
ESTIMATORS = ("ransac", "lmeds", "lstsq", "homography")

# A head camera moving at babbling speed changes the image scale by a few per cent per frame at most;
# a fitted map that shrinks or stretches the view by more than this factor in one frame is a bad fit.
_MAX_SCALE_CHANGE = 1.5
# A homography whose perspective row is this large bends the 640-px frame by tens of pixels: not a head.
_MAX_PERSPECTIVE = 1e-2


def to_gray(image: np.ndarray) -> np.ndarray:
    """An 8-bit single-channel view of ``image``.

    Parameters
    ----------
    image : numpy.ndarray
        ``(H, W)`` grey or ``(H, W, 3)`` RGB, dtype uint8. (BGR images give a slightly different grey,
        which does not matter for tracking; convert at the edge if exactness matters.)

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` uint8, C-contiguous.

    Raises
    ------
    ValueError
        If the shape or dtype is not one of the above.
    """
    if image.dtype != np.uint8:
        raise ValueError(f"expected a uint8 image, got dtype {image.dtype}")
    if image.ndim == 2:
        return np.ascontiguousarray(image)
    if image.ndim == 3 and image.shape[2] == 3:
        return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    raise ValueError(f"expected an (H, W) grey or (H, W, 3) RGB image, got shape {image.shape}")


@dataclass(frozen=True)
class EgomotionStep:
    """What one frame did to the fixation point.

    Attributes
    ----------
    transform : numpy.ndarray
        ``(3, 3)`` map from the previous reference frame's centred coordinates to this frame's
        (affine estimators: last row ``[0, 0, 1]``); the identity when the frame was skipped.
    inliers : int
        Tracks consistent with the fitted map (``lstsq``: every track used).
    tracked : int
        Tracks that passed the Lucas-Kanade status and the forward-backward check.
    skipped : bool
        True when the frame's motion was not applied (the fixation did not move).
    reason : str
        Why the frame was skipped (``""`` when it was not; ``"first frame"`` on the first frame, which
        only sets the reference and is not counted as a skip).
    """

    transform: np.ndarray
    inliers: int
    tracked: int
    skipped: bool
    reason: str = ""


@dataclass
class EgomotionCounters:
    """Running totals since construction or the last :meth:`EgomotionTracker.reset`."""

    frames: int = 0
    applied: int = 0
    skipped: int = 0
    redetections: int = 0
    skip_reasons: dict[str, int] = field(default_factory=dict)


class EgomotionTracker:
    """Track the head camera's egomotion and carry the fixation point with it.

    Parameters
    ----------
    estimator : {'ransac', 'lmeds', 'lstsq', 'homography'}
        Global motion model and fit. ``ransac`` (default): 6-parameter affine by
        ``cv2.estimateAffine2D`` with RANSAC; ``lmeds``: the same with least median of squares;
        ``lstsq``: the study's 6-parameter affine by pseudo-inverse over every track (no outlier
        rejection; kept to replicate the study); ``homography``: ``cv2.findHomography`` with RANSAC,
        the fixation carried by the perspective map (exact for a purely rotating camera).
    max_corners : int
        Most features tracked at once.
    quality_level : float
        Shi-Tomasi quality relative to the best corner in the frame (0..1).
    min_distance : float
        Minimum spacing of features in pixels (also kept between survivors and new features).
    block_size : int
        Shi-Tomasi neighbourhood in pixels.
    win_size : int
        Lucas-Kanade window side in pixels at each pyramid level.
    max_level : int
        Pyramid levels above the full image (0 = no pyramid); each doubles the motion LK can follow.
    fb_threshold_px : float
        Largest forward-backward round-trip error (pixels) a track may have.
    min_features : int
        Re-detect when fewer tracked features survive (survivors are kept; new ones fill the gaps).
    min_inliers : int
        A frame whose fit has fewer inliers is skipped.
    ransac_threshold_px : float
        Reprojection threshold of ``ransac`` and ``homography`` in pixels.
    max_consecutive_skips : int
        How many frames in a row may be skipped while the last good frame stays the reference; after
        that the tracker restarts from the current frame (the motion in between is lost and counted).
    grid_cols, grid_rows : int
        Features are detected per cell of this grid, each cell holding its share of ``max_corners``,
        so that they cover the whole view.
    refine_threshold_px : float
        ``ransac`` and ``homography``: a second robust fit at this threshold over the first fit's
        inliers, which drops slow independent movers that RANSAC's wider threshold lets in; 0 disables it.

    Raises
    ------
    ValueError
        For an unknown estimator (the message lists the valid ones) or an out-of-range number.

    Examples
    --------
    >>> tracker = EgomotionTracker()
    >>> for frame in frames:  # doctest: +SKIP
    ...     step = tracker.update(frame)
    ...     x, y = tracker.fixation
    """

    def __init__(
        self,
        estimator: str = "ransac",
        *,
        max_corners: int = 200,
        quality_level: float = 0.01,
        min_distance: float = 8.0,
        block_size: int = 7,
        win_size: int = 21,
        max_level: int = 3,
        fb_threshold_px: float = 1.0,
        min_features: int = 100,
        min_inliers: int = 20,
        ransac_threshold_px: float = 3.0,
        max_consecutive_skips: int = 5,
        grid_cols: int = 4,
        grid_rows: int = 3,
        refine_threshold_px: float = 0.5,
    ) -> None:
        if estimator not in ESTIMATORS:
            raise ValueError(f"unknown estimator {estimator!r}; valid: {', '.join(ESTIMATORS)}")
        _check("max_corners", max_corners, 4, 100_000)
        _check("quality_level", quality_level, 1e-6, 1.0)
        _check("min_distance", min_distance, 0.0, 1000.0)
        _check("block_size", block_size, 3, 99)
        _check("win_size", win_size, 5, 201)
        _check("max_level", max_level, 0, 8)
        _check("fb_threshold_px", fb_threshold_px, 0.0, math.inf)
        _check("min_features", min_features, 0, max_corners)
        _check("min_inliers", min_inliers, 4, max_corners)
        _check("ransac_threshold_px", ransac_threshold_px, 1e-3, 100.0)
        _check("max_consecutive_skips", max_consecutive_skips, 0, 1_000_000)
        _check("grid_cols", grid_cols, 1, 64)
        _check("grid_rows", grid_rows, 1, 64)
        _check("refine_threshold_px", refine_threshold_px, 0.0, 100.0)
        self.estimator = estimator
        self.max_corners = int(max_corners)
        self.quality_level = float(quality_level)
        self.min_distance = float(min_distance)
        self.block_size = int(block_size)
        self.win_size = int(win_size)
        self.max_level = int(max_level)
        self.fb_threshold_px = float(fb_threshold_px)
        self.min_features = int(min_features)
        self.min_inliers = int(min_inliers)
        self.ransac_threshold_px = float(ransac_threshold_px)
        self.max_consecutive_skips = int(max_consecutive_skips)
        self.grid_cols = int(grid_cols)
        self.grid_rows = int(grid_rows)
        self.refine_threshold_px = float(refine_threshold_px)
        self._lk_criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)
        self.reset()

    # ----------------------------------------------------------------------------------------- state

    def reset(self) -> None:
        """Forget the reference frame and features, put the fixation back at (0, 0) and the rotation at 0, zero the
        counters."""
        self._fixation = np.zeros(2)
        self._rotation = 0.0
        self._reference: np.ndarray | None = None
        self._points = np.empty((0, 1, 2), np.float32)
        self._consecutive_skips = 0
        self._shape: tuple[int, int] | None = None
        self.counters = EgomotionCounters()

    def recentre(self) -> None:
        """Put the fixation back at (0, 0) and the rotation at 0, and keep tracking (the features and counters
        stay)."""
        self._fixation = np.zeros(2)
        self._rotation = 0.0

    def reconfigure(self, estimator: str, **settings: float) -> None:
        """Change the estimator and settings (the ``__init__`` keywords) while tracking carries on.

        Checked as in ``__init__`` (ValueError, and nothing changes); the fixation, rotation, reference frame,
        tracked features and counters stay, so a consumer of the fixation sees no jump, only the next fits
        made with the new settings.
        """
        fresh = EgomotionTracker(estimator, **settings)
        for name in ("estimator", *settings):
            setattr(self, name, getattr(fresh, name))

    @property
    def fixation(self) -> tuple[float, float]:
        """The fixation point in pixels relative to the image centre (x right, y down)."""
        return float(self._fixation[0]), float(self._fixation[1])

    @property
    def rotation(self) -> float:
        """In-plane rotation of the view since the start or the last reset / recentre (rad, x-axis towards y).

        The sum of :func:`in_plane_rotation` over the applied frames' maps (skipped frames add nothing).
        With y down, a positive angle means the image content turned clockwise as seen on screen.
        """
        return self._rotation

    @property
    def features(self) -> np.ndarray:
        """``(N, 2)`` pixel positions of the features tracked in the reference frame."""
        return self._points.reshape(-1, 2).copy()

    # ---------------------------------------------------------------------------------------- update

    def update(self, image: np.ndarray) -> EgomotionStep:
        """Take the next frame: estimate its motion from the reference frame and move the fixation.

        Parameters
        ----------
        image : numpy.ndarray
            ``(H, W)`` grey or ``(H, W, 3)`` RGB uint8; every frame must have the same size.

        Returns
        -------
        EgomotionStep
            The fitted map and why a frame was skipped, if it was.

        Raises
        ------
        ValueError
            If the image's format is wrong or its size differs from the first frame's.
        """
        gray = to_gray(image)
        if self._shape is None:
            self._shape = gray.shape
        elif gray.shape != self._shape:
            raise ValueError(f"frame size {gray.shape[::-1]} differs from the first frame's {self._shape[::-1]}")
        self.counters.frames += 1
        if self._reference is None:
            self._restart(gray)
            return EgomotionStep(np.eye(3), 0, 0, skipped=False, reason="first frame")

        # The study's pipeline (lstsq) had no outlier rejection at all: it fits every pair LK reports.
        fb_threshold = math.inf if self.estimator == "lstsq" else self.fb_threshold_px
        prev_pts, next_pts = self._track(self._reference, gray, self._points, fb_threshold)
        tracked = len(prev_pts)
        if tracked < self.min_inliers:
            return self._skip(gray, tracked, 0, "too few tracks", f"{tracked} < min_inliers {self.min_inliers}")

        matrix, inlier_mask = self._fit(prev_pts, next_pts)
        inliers = int(inlier_mask.sum()) if inlier_mask is not None else 0
        if matrix is None:
            return self._skip(gray, tracked, inliers, "no fit", f"{self.estimator} found no model")
        if inliers < self.min_inliers:
            return self._skip(gray, tracked, inliers, "too few inliers", f"{inliers} < min_inliers {self.min_inliers}")
        centred = self._centred(matrix)
        why = _degenerate(centred)
        if why:
            return self._skip(gray, tracked, inliers, "degenerate fit", why)
        new_fixation = _apply(centred, self._fixation)
        if not np.all(np.isfinite(new_fixation)):
            return self._skip(gray, tracked, inliers, "non-finite fixation", f"{new_fixation}")

        self._fixation = new_fixation
        self._rotation += in_plane_rotation(centred)
        self.counters.applied += 1
        self._consecutive_skips = 0
        # Only tracks consistent with the camera's motion go on: points on independent movers leave.
        self._reference = gray
        self._points = next_pts[inlier_mask.astype(bool)].reshape(-1, 1, 2)
        if len(self._points) < self.min_features:
            self._add_features(gray)
        return EgomotionStep(centred, inliers, tracked, skipped=False)

    # ------------------------------------------------------------------------------------- internals

    def _restart(self, gray: np.ndarray) -> None:
        self._reference = gray
        self._points = np.empty((0, 1, 2), np.float32)
        self._add_features(gray)

    def _skip(self, gray: np.ndarray, tracked: int, inliers: int, kind: str, detail: str) -> EgomotionStep:
        self.counters.skipped += 1
        self.counters.skip_reasons[kind] = self.counters.skip_reasons.get(kind, 0) + 1
        self._consecutive_skips += 1
        if self._consecutive_skips > self.max_consecutive_skips or len(self._points) < self.min_inliers:
            # The old reference is stale (or has nothing left to track): start again from this frame.
            self._restart(gray)
            self._consecutive_skips = 0
        return EgomotionStep(np.eye(3), inliers, tracked, skipped=True, reason=f"{kind}: {detail}")

    def _add_features(self, gray: np.ndarray) -> None:
        """Fill every grid cell up to its share of ``max_corners``, away from the survivors.

        Detecting per cell (rather than the strongest corners of the whole frame) spreads the features
        over the view: a strongly textured mover then holds only its share of them and cannot outvote
        the background in the fit.
        """
        h, w = gray.shape
        cells = self.grid_cols * self.grid_rows
        quota = -(-self.max_corners // cells)
        mask = np.full(gray.shape, 255, np.uint8)
        radius = max(1, round(self.min_distance))
        survivors = self._points.reshape(-1, 2)
        for x, y in survivors:
            cv2.circle(mask, (round(float(x)), round(float(y))), radius, 0, -1)
        col = np.clip((survivors[:, 0] * self.grid_cols / w).astype(int), 0, self.grid_cols - 1)
        row = np.clip((survivors[:, 1] * self.grid_rows / h).astype(int), 0, self.grid_rows - 1)
        held = np.bincount(row * self.grid_cols + col, minlength=cells)
        found = []
        for r in range(self.grid_rows):
            y0, y1 = r * h // self.grid_rows, (r + 1) * h // self.grid_rows
            for c in range(self.grid_cols):
                wanted = quota - int(held[r * self.grid_cols + c])
                if wanted <= 0:
                    continue
                x0, x1 = c * w // self.grid_cols, (c + 1) * w // self.grid_cols
                new = cv2.goodFeaturesToTrack(
                    gray[y0:y1, x0:x1],
                    wanted,
                    self.quality_level,
                    self.min_distance,
                    mask=mask[y0:y1, x0:x1],
                    blockSize=self.block_size,
                )
                if new is not None:
                    found.append(new.reshape(-1, 2) + np.array([x0, y0], np.float32))
        self.counters.redetections += 1
        if found:
            new_points = np.concatenate(found).astype(np.float32).reshape(-1, 1, 2)
            self._points = np.concatenate([self._points, new_points], axis=0)

    def _track(
        self, prev: np.ndarray, cur: np.ndarray, points: np.ndarray, fb_threshold: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Lucas-Kanade forward (and back, unless ``fb_threshold`` is infinite); the surviving ``(N, 1, 2)`` pairs."""
        if len(points) == 0:
            empty = np.empty((0, 1, 2), np.float32)
            return empty, empty
        win = (self.win_size, self.win_size)
        nxt, status, _ = cv2.calcOpticalFlowPyrLK(
            prev, cur, points, None, winSize=win, maxLevel=self.max_level, criteria=self._lk_criteria
        )
        keep = (status.ravel() == 1) & np.all(np.isfinite(nxt.reshape(-1, 2)), axis=1)
        if math.isfinite(fb_threshold):
            back, status_back, _ = cv2.calcOpticalFlowPyrLK(
                cur, prev, nxt, None, winSize=win, maxLevel=self.max_level, criteria=self._lk_criteria
            )
            round_trip = np.linalg.norm((points - back).reshape(-1, 2), axis=1)
            keep &= (status_back.ravel() == 1) & (round_trip <= fb_threshold)
        return points[keep], nxt[keep]

    def _fit(self, src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
        """The pixel-coordinate map ``(3, 3)`` from ``src`` to ``dst`` and its inlier mask."""
        n = len(src)
        if self.estimator == "lstsq":
            return _affine_pinv(src.reshape(-1, 2), dst.reshape(-1, 2)), np.ones(n, np.uint8)
        if self.estimator == "homography":
            matrix, mask = cv2.findHomography(src, dst, cv2.RANSAC, self.ransac_threshold_px)
        else:
            method = cv2.RANSAC if self.estimator == "ransac" else cv2.LMEDS
            matrix, mask = cv2.estimateAffine2D(src, dst, method=method, ransacReprojThreshold=self.ransac_threshold_px)
            if matrix is not None:
                matrix = np.vstack([matrix, [0.0, 0.0, 1.0]])
        if mask is None or matrix is None:
            return None, np.zeros(n, np.uint8)
        mask = mask.ravel().astype(bool)
        if self.refine_threshold_px > 0 and self.estimator != "lmeds":
            matrix, mask = self._refine(src.reshape(-1, 2), dst.reshape(-1, 2), matrix, mask)
        return matrix, mask.astype(np.uint8)

    def _refine(
        self, src: np.ndarray, dst: np.ndarray, matrix: np.ndarray, mask: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """A second, tight robust fit over the first fit's inliers, kept when enough inliers remain.

        RANSAC's 3 px threshold cannot tell the background from something moving 1-3 px per frame
        against it (a slowly walking person, a sliding shadow); those tracks pass as inliers and bias
        the fit. Background tracks agree with the true motion to a small fraction of a pixel, so a
        second consensus at ``refine_threshold_px`` among the first one's inliers keeps the background
        and drops the slow movers. (A least-squares refit of the points near the first model can
        instead lock onto a mixture when that model is already biased.)
        """
        if mask.sum() < max(self.min_inliers, 4):
            return matrix, mask
        src_in, dst_in = src[mask], dst[mask]
        if self.estimator == "homography":
            refit, tight = cv2.findHomography(src_in, dst_in, cv2.RANSAC, self.refine_threshold_px)
        else:
            refit, tight = cv2.estimateAffine2D(
                src_in, dst_in, method=cv2.RANSAC, ransacReprojThreshold=self.refine_threshold_px
            )
            if refit is not None:
                refit = np.vstack([refit, [0.0, 0.0, 1.0]])
        if refit is None or tight is None or tight.sum() < self.min_inliers or not np.all(np.isfinite(refit)):
            return matrix, mask
        refined = np.zeros_like(mask)
        refined[np.flatnonzero(mask)[tight.ravel().astype(bool)]] = True
        return refit, refined

    def _centred(self, matrix: np.ndarray) -> np.ndarray:
        """Conjugate a pixel-coordinate map into centred coordinates: ``C^-1 M C`` with ``C`` = shift by c."""
        h, w = self._shape
        shift = np.array([[1.0, 0.0, w / 2.0], [0.0, 1.0, h / 2.0], [0.0, 0.0, 1.0]])
        unshift = np.array([[1.0, 0.0, -w / 2.0], [0.0, 1.0, -h / 2.0], [0.0, 0.0, 1.0]])
        centred = unshift @ matrix @ shift
        return centred / centred[2, 2] if centred[2, 2] != 0 else centred


def in_plane_rotation(transform: np.ndarray) -> float:
    """The rotation angle of the similarity nearest to a frame's map (rad, x-axis towards y-axis).

    ``atan2(a10 - a01, a00 + a11)`` of the map's linear part ``A``: the angle of the similarity (rotation times
    scale) nearest to ``A`` in the least-squares sense, exact when ``A`` is one.

    Parameters
    ----------
    transform : numpy.ndarray
        ``(2, 2)``, ``(2, 3)`` or ``(3, 3)`` map (an :attr:`EgomotionStep.transform`); only its top-left
        ``2 x 2`` block is used.

    Returns
    -------
    float
        The angle in ``(-pi, pi]``.
    """
    a = np.asarray(transform, dtype=float)
    return math.atan2(a[1, 0] - a[0, 1], a[0, 0] + a[1, 1])


def _affine_pinv(src: np.ndarray, dst: np.ndarray) -> np.ndarray | None:
    """The study's fit: 6-parameter affine by pseudo-inverse, ``[x y 1] P = [x' y']`` over every pair."""
    if len(src) < 3:
        return None
    design = np.column_stack([src.astype(np.float64), np.ones(len(src))])
    params = np.linalg.pinv(design) @ dst.astype(np.float64)  # (3, 2)
    return np.vstack([params.T, [0.0, 0.0, 1.0]])


def _degenerate(matrix: np.ndarray) -> str:
    """Why ``matrix`` cannot be a frame-to-frame head motion, or ``""`` when it can."""
    if not np.all(np.isfinite(matrix)):
        return "non-finite entries"
    singular = np.linalg.svd(matrix[:2, :2], compute_uv=False)
    if singular[-1] <= 0 or singular[0] / singular[-1] > _MAX_SCALE_CHANGE:
        return f"singular values {singular[0]:.3g}, {singular[-1]:.3g}: shear or collapse"
    scale = math.sqrt(singular[0] * singular[-1])
    if not 1.0 / _MAX_SCALE_CHANGE <= scale <= _MAX_SCALE_CHANGE:
        return f"scale change {scale:.3g} in one frame"
    if np.any(np.abs(matrix[2, :2]) > _MAX_PERSPECTIVE):
        return f"perspective terms {matrix[2, :2]}"
    return ""


def _apply(matrix: np.ndarray, point: np.ndarray) -> np.ndarray:
    """``matrix`` applied to a 2-D point (with the perspective division for a homography)."""
    x, y, w = matrix @ np.array([point[0], point[1], 1.0])
    if w == 0:
        return np.array([math.nan, math.nan])
    return np.array([x / w, y / w])


def _check(name: str, value: float, low: float, high: float) -> None:
    if not (isinstance(value, (int, float, np.integer, np.floating)) and low <= value <= high):
        raise ValueError(f"{name} must be a number in [{low}, {high}], got {value!r}")
