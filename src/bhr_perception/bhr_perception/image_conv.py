"""sensor_msgs/Image <-> numpy at the nodes' edges (rgb8, bgr8, mono8).

Every perception node converts its images here and nowhere else, so the layout checks (encoding, step,
data size) live in one place and a malformed image is one clear error, not a reshape traceback deep in a
callback. Arrays are ``(H, W, 3)`` for the colour encodings and ``(H, W)`` for mono8, dtype uint8.
"""

from __future__ import annotations

import cv2
import numpy as np
from sensor_msgs.msg import Image

__all__ = ["ENCODINGS", "ImageConversionError", "image_to_gray", "image_to_numpy", "image_to_rgb", "numpy_to_image"]

#: Supported encodings and their channel counts.
ENCODINGS = {"rgb8": 3, "bgr8": 3, "mono8": 1}


class ImageConversionError(ValueError):
    """An Image message (or array) cannot be converted: the message says what was expected."""


def image_to_numpy(msg: Image) -> np.ndarray:
    """The pixels of an Image message as an array in the message's own channel order.

    Parameters
    ----------
    msg : sensor_msgs.msg.Image
        ``rgb8``, ``bgr8`` or ``mono8``; rows may be padded (``step >= width * channels``).

    Returns
    -------
    numpy.ndarray
        ``(H, W, 3)`` or ``(H, W)`` uint8; a read-only view of the message's buffer when the rows are
        not padded.

    Raises
    ------
    ImageConversionError
        For another encoding, a step shorter than a row, or a data size other than ``step * height``.
    """
    channels = ENCODINGS.get(msg.encoding)
    if channels is None:
        raise ImageConversionError(f"unsupported image encoding {msg.encoding!r}; supported: {', '.join(ENCODINGS)}")
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    row = width * channels
    if height == 0 or width == 0:
        raise ImageConversionError(f"empty image ({width}x{height})")
    if step < row:
        raise ImageConversionError(f"{msg.encoding} image {width}x{height}: step {step} < width * channels = {row}")
    data = np.frombuffer(msg.data, dtype=np.uint8)
    if data.size != step * height:
        raise ImageConversionError(
            f"{msg.encoding} image {width}x{height}: {data.size} bytes of data, expected step * height = "
            f"{step * height}"
        )
    rows = data.reshape(height, step)[:, :row]
    return rows.reshape(height, width, channels) if channels == 3 else rows.reshape(height, width)


def image_to_rgb(msg: Image) -> np.ndarray:
    """An Image message as ``(H, W, 3)`` uint8 RGB (bgr8 reordered, mono8 replicated)."""
    array = image_to_numpy(msg)
    if msg.encoding == "bgr8":
        return cv2.cvtColor(array, cv2.COLOR_BGR2RGB)
    if msg.encoding == "mono8":
        return cv2.cvtColor(array, cv2.COLOR_GRAY2RGB)
    return array


def image_to_gray(msg: Image) -> np.ndarray:
    """An Image message as ``(H, W)`` uint8 grey (the luma of the colour encodings)."""
    array = image_to_numpy(msg)
    if msg.encoding == "mono8":
        return array
    code = cv2.COLOR_RGB2GRAY if msg.encoding == "rgb8" else cv2.COLOR_BGR2GRAY
    return cv2.cvtColor(array, code)


def numpy_to_image(array: np.ndarray, encoding: str = "rgb8", header=None) -> Image:
    """An Image message holding ``array``.

    Parameters
    ----------
    array : numpy.ndarray
        ``(H, W, 3)`` uint8 for ``rgb8``/``bgr8`` (channels already in that order), ``(H, W)`` for ``mono8``.
    encoding : str
        ``rgb8``, ``bgr8`` or ``mono8``.
    header : std_msgs.msg.Header, optional
        Copied into the message (stamp = capture time, frame_id).

    Raises
    ------
    ImageConversionError
        For another encoding or an array whose shape or dtype does not match it.
    """
    channels = ENCODINGS.get(encoding)
    if channels is None:
        raise ImageConversionError(f"unsupported image encoding {encoding!r}; supported: {', '.join(ENCODINGS)}")
    expected = "(H, W, 3)" if channels == 3 else "(H, W)"
    shape_ok = array.ndim == 3 and array.shape[2] == 3 if channels == 3 else array.ndim == 2
    if array.dtype != np.uint8 or not shape_ok:
        raise ImageConversionError(f"{encoding} needs a {expected} uint8 array, got {array.shape} {array.dtype}")
    msg = Image()
    if header is not None:
        msg.header = header
    msg.height, msg.width = int(array.shape[0]), int(array.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = 0
    msg.step = msg.width * channels
    msg.data = np.ascontiguousarray(array).tobytes()
    return msg
