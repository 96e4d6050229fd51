"""core/image_codec.py: Image / CompressedImage <-> numpy round trips, views, padding, errors."""
from __future__ import annotations

import numpy as np
import pytest
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import Header

from perception_nodes.core.image_codec import (ImageFormatError, any_image_to_bgr, bgr_to_compressed,
                                               compressed_to_bgr, image_to_bgr, image_to_numpy, numpy_to_image)

RNG = np.random.default_rng(7)


def random_array(shape: tuple[int, ...], dtype: type) -> np.ndarray:
    if np.dtype(dtype).kind == "f":
        return RNG.uniform(0.1, 80.0, size=shape).astype(dtype)
    return RNG.integers(0, np.iinfo(dtype).max, size=shape, endpoint=True).astype(dtype)


def padded_image(array: np.ndarray, encoding: str, pad: int, big_endian: bool = False) -> Image:
    """An Image whose rows carry `pad` junk bytes after the pixels (as some drivers send)."""
    rows = array.astype(array.dtype.newbyteorder(">" if big_endian else "<")).reshape(array.shape[0], -1)
    raw = rows.view(np.uint8).reshape(array.shape[0], -1)
    junk = np.full((array.shape[0], pad), 0xAB, np.uint8)
    data = np.hstack([raw, junk])
    return Image(height=array.shape[0], width=array.shape[1], encoding=encoding, is_bigendian=int(big_endian),
                 step=data.shape[1], data=data.tobytes())


@pytest.mark.parametrize("encoding, shape, dtype", [
    ("bgr8", (5, 7, 3), np.uint8), ("rgb8", (5, 7, 3), np.uint8), ("mono8", (5, 7), np.uint8),
    ("32FC1", (4, 6), np.float32), ("16UC1", (4, 6), np.uint16),
])
def test_round_trip(encoding: str, shape: tuple[int, ...], dtype: type) -> None:
    array = random_array(shape, dtype)
    header = Header(frame_id="cam")
    msg = numpy_to_image(array, encoding, header)
    assert (msg.height, msg.width, msg.encoding, msg.header.frame_id) == (shape[0], shape[1], encoding, "cam")
    assert msg.step == shape[1] * (shape[2] if len(shape) == 3 else 1) * np.dtype(dtype).itemsize
    back = image_to_numpy(msg)
    assert back.dtype == dtype and back.shape == shape
    np.testing.assert_array_equal(back, array)


@pytest.mark.parametrize("encoding, shape, dtype, pad", [
    ("bgr8", (3, 5, 3), np.uint8, 1), ("mono8", (4, 5), np.uint8, 3),
    ("32FC1", (3, 4), np.float32, 8), ("16UC1", (3, 4), np.uint16, 2),
    ("16UC1", (3, 3), np.uint16, 1),  # step not a multiple of 2 bytes: the row-copy path
])
def test_row_padding_in_step_is_skipped(encoding: str, shape, dtype, pad: int) -> None:
    array = random_array(shape, dtype)
    msg = padded_image(array, encoding, pad)
    np.testing.assert_array_equal(image_to_numpy(msg), array)


def test_short_last_row_is_accepted() -> None:
    # the last row may end right after its pixels (no padding) - data = step * (h - 1) + row bytes
    array = random_array((3, 4), np.uint8)
    msg = padded_image(array, "mono8", 2)
    msg.data = bytes(msg.data)[:-2]
    np.testing.assert_array_equal(image_to_numpy(msg), array)


def test_big_endian_16uc1_is_decoded_to_native_values() -> None:
    depth_mm = np.array([[1, 256, 65535], [4660, 0, 513]], np.uint16)
    msg = padded_image(depth_mm, "16UC1", 0, big_endian=True)
    assert bytes(msg.data)[:2] == b"\x00\x01"
    back = image_to_numpy(msg)
    assert back.dtype == np.uint16 and back.dtype.byteorder in ("=", "<")
    np.testing.assert_array_equal(back, depth_mm)


def test_decoding_is_a_read_only_view_of_the_message_buffer() -> None:
    msg = padded_image(random_array((6, 8, 3), np.uint8), "bgr8", 4)
    view = image_to_numpy(msg)
    assert np.shares_memory(view, np.frombuffer(msg.data, np.uint8))
    assert not view.flags.writeable


def test_bgr_conversion_of_rgb_and_mono() -> None:
    rgb = random_array((2, 3, 3), np.uint8)
    np.testing.assert_array_equal(image_to_bgr(numpy_to_image(rgb, "rgb8")), rgb[:, :, ::-1])
    mono = random_array((2, 3), np.uint8)
    np.testing.assert_array_equal(image_to_bgr(numpy_to_image(mono, "mono8")), np.dstack([mono] * 3))
    with pytest.raises(ImageFormatError, match="'32FC1' is not a colour image"):
        image_to_bgr(numpy_to_image(np.zeros((2, 2), np.float32), "32FC1"))


def test_unsupported_encoding_is_named() -> None:
    msg = Image(height=2, width=2, encoding="bayer_rggb8", step=2, data=bytes(4))
    with pytest.raises(ImageFormatError, match="unsupported image encoding 'bayer_rggb8'"):
        image_to_numpy(msg)
    with pytest.raises(ImageFormatError, match="unsupported image encoding 'yuv422'"):
        numpy_to_image(np.zeros((2, 2, 3), np.uint8), "yuv422")


@pytest.mark.parametrize("height, width, step, nbytes, message", [
    (4, 4, 12, 47, "image data has 47 bytes"),        # one byte short
    (4, 4, 10, 48, "step 10 is smaller than width 4"),
    (0, 4, 12, 0, "zero size"),
])
def test_sizes_that_do_not_add_up_are_reported(height: int, width: int, step: int, nbytes: int,
                                               message: str) -> None:
    msg = Image(height=height, width=width, encoding="bgr8", step=step, data=bytes(nbytes))
    with pytest.raises(ImageFormatError, match=message):
        image_to_numpy(msg)


def test_array_that_does_not_fit_the_encoding_is_reported() -> None:
    with pytest.raises(ImageFormatError, match=r"bgr8 needs 3 channel\(s\) of uint8.*float32"):
        numpy_to_image(np.zeros((2, 2, 3), np.float32), "bgr8")
    with pytest.raises(ImageFormatError, match=r"mono8 needs 1 channel"):
        numpy_to_image(np.zeros((2, 2, 3), np.uint8), "mono8")


def test_png_round_trip_is_exact_and_jpeg_is_close() -> None:
    y, x = np.mgrid[0:48, 0:64]
    image = np.dstack([x * 4, y * 5, (x + y) * 2]).astype(np.uint8)  # smooth: jpeg-friendly
    png = bgr_to_compressed(image, "png", header=Header(frame_id="cam"))
    assert png.format == "png" and png.header.frame_id == "cam"
    np.testing.assert_array_equal(compressed_to_bgr(png), image)
    jpeg = bgr_to_compressed(image, "jpeg", quality=95)
    decoded = any_image_to_bgr(jpeg)
    assert decoded.shape == image.shape
    assert np.abs(decoded.astype(int) - image).mean() < 3.0
    assert isinstance(jpeg, CompressedImage) and len(jpeg.data) < image.nbytes


def test_compressed_errors_are_clear() -> None:
    with pytest.raises(ImageFormatError, match="unsupported compressed format 'tiff'"):
        bgr_to_compressed(np.zeros((2, 2, 3), np.uint8), "tiff")
    with pytest.raises(ImageFormatError, match="unsupported compressed format 'bmp'"):
        compressed_to_bgr(CompressedImage(format="bmp", data=b"BM"))
    with pytest.raises(ImageFormatError, match=r"\(jpeg, 5 bytes\) could not be decoded"):
        compressed_to_bgr(CompressedImage(format="jpeg", data=b"12345"))
