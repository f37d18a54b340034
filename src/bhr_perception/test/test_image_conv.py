"""sensor_msgs/Image <-> numpy: round trips, padded rows, and a clear error for every malformed image."""

from __future__ import annotations

import numpy as np
import pytest
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from bhr_perception.image_conv import (
    ImageConversionError,
    image_to_gray,
    image_to_numpy,
    image_to_rgb,
    numpy_to_image,
)

RGB = np.arange(4 * 5 * 3, dtype=np.uint8).reshape(4, 5, 3)


def test_rgb_round_trip_keeps_header_and_layout():
    header = Header(frame_id="head_camera")
    header.stamp.sec, header.stamp.nanosec = 12, 345
    msg = numpy_to_image(RGB, "rgb8", header)
    assert (msg.height, msg.width, msg.step, msg.encoding) == (4, 5, 15, "rgb8")
    assert msg.header.stamp.sec == 12 and msg.header.stamp.nanosec == 345 and msg.header.frame_id == "head_camera"
    assert np.array_equal(image_to_numpy(msg), RGB)
    assert np.array_equal(image_to_rgb(msg), RGB)


def test_bgr_is_reordered_to_rgb():
    msg = numpy_to_image(RGB[..., ::-1].copy(), "bgr8")
    assert np.array_equal(image_to_rgb(msg), RGB)
    assert np.array_equal(image_to_gray(msg), image_to_gray(numpy_to_image(RGB, "rgb8")))


def test_mono():
    grey = RGB[..., 0].copy()
    msg = numpy_to_image(grey, "mono8")
    assert msg.step == 5
    assert np.array_equal(image_to_gray(msg), grey)
    assert np.array_equal(image_to_rgb(msg), np.dstack([grey] * 3))


def test_padded_rows_are_cropped():
    msg = Image(height=2, width=3, encoding="mono8", step=4)
    msg.data = bytes([1, 2, 3, 99, 4, 5, 6, 99])
    assert image_to_numpy(msg).tolist() == [[1, 2, 3], [4, 5, 6]]


@pytest.mark.parametrize(
    ("fields", "match"),
    [
        ({"encoding": "yuv422"}, "unsupported image encoding 'yuv422'; supported: rgb8, bgr8, mono8"),
        ({"step": 14}, "step 14 < width \\* channels = 15"),
        ({"data": bytes(59)}, "59 bytes of data, expected step \\* height = 60"),
        ({"height": 0, "data": b""}, "empty image"),
    ],
)
def test_malformed_images_say_what_is_wrong(fields, match):
    msg = numpy_to_image(RGB, "rgb8")
    for key, value in fields.items():
        setattr(msg, key, value)
    with pytest.raises(ImageConversionError, match=match):
        image_to_numpy(msg)


def test_arrays_that_do_not_fit_the_encoding_are_refused():
    with pytest.raises(ImageConversionError, match="rgb8 needs a \\(H, W, 3\\) uint8 array"):
        numpy_to_image(RGB[..., 0], "rgb8")
    with pytest.raises(ImageConversionError, match="mono8 needs"):
        numpy_to_image(RGB, "mono8")
    with pytest.raises(ImageConversionError, match="uint8"):
        numpy_to_image(RGB.astype(np.float32), "rgb8")
    with pytest.raises(ImageConversionError, match="unsupported"):
        numpy_to_image(RGB, "rgba8")
