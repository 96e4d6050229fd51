"""sensor_msgs Image / CompressedImage <-> numpy, without needless copies.

Works on the message objects only (no rclpy), so it is testable in microseconds.
Decoding returns a view of the message buffer where the layout allows it; the
view is read-only, callers that draw on it must copy.
"""
from __future__ import annotations

import cv2
import numpy as np
from sensor_msgs.msg import CompressedImage, Image

# encoding -> (dtype, channels)
ENCODINGS = {
    "bgr8": (np.uint8, 3),
    "rgb8": (np.uint8, 3),
    "mono8": (np.uint8, 1),
    "8UC1": (np.uint8, 1),
    "8UC3": (np.uint8, 3),
    "32FC1": (np.float32, 1),
    "16UC1": (np.uint16, 1),
    "mono16": (np.uint16, 1),
}
COMPRESSED_FORMATS = ("jpeg", "png")


class ImageFormatError(ValueError):
    """An image message that cannot be converted (encoding, size or buffer)."""


def image_to_numpy(msg: Image) -> np.ndarray:
    """Image -> HxW or HxWxC array in the message's own encoding (a view when possible)."""
    if msg.encoding not in ENCODINGS:
        raise ImageFormatError(
            f"unsupported image encoding '{msg.encoding}' (supported: {', '.join(ENCODINGS)})")
    dtype, channels = ENCODINGS[msg.encoding]
    itemsize = np.dtype(dtype).itemsize
    row_bytes = msg.width * channels * itemsize
    if msg.width == 0 or msg.height == 0:
        raise ImageFormatError(f"image has zero size ({msg.width}x{msg.height})")
    if msg.step < row_bytes:
        raise ImageFormatError(
            f"image step {msg.step} is smaller than width {msg.width} x {channels} channel(s) "
            f"x {itemsize} byte(s) = {row_bytes}")
    needed = msg.step * (msg.height - 1) + row_bytes
    buffer = memoryview(msg.data) if not isinstance(msg.data, np.ndarray) else msg.data
    if len(buffer) < needed:
        raise ImageFormatError(
            f"image data has {len(buffer)} bytes, {msg.width}x{msg.height} {msg.encoding} "
            f"with step {msg.step} needs {needed}")
    big_endian = bool(msg.is_bigendian) and itemsize > 1
    dt = np.dtype(dtype).newbyteorder(">" if big_endian else "<")
    if msg.step % itemsize == 0 and len(buffer) >= msg.step * msg.height:
        # zero-copy view: rows of `step` bytes, padding sliced off
        flat = np.frombuffer(buffer, dtype=dt, count=msg.step * msg.height // itemsize)
        array = flat.reshape(msg.height, msg.step // itemsize)[:, : msg.width * channels]
        array = array.reshape(msg.height, msg.width, channels)
        array.flags.writeable = False  # a view of the message: drawing on it would change the message
    else:  # odd padding or a short last row: copy row by row
        raw = np.frombuffer(buffer, dtype=np.uint8, count=needed)
        rows = [raw[r * msg.step: r * msg.step + row_bytes] for r in range(msg.height)]
        array = np.stack(rows).view(dt).reshape(msg.height, msg.width, channels)
    if big_endian:
        array = array.astype(dtype)
    return array[:, :, 0] if channels == 1 else array


def numpy_to_image(array: np.ndarray, encoding: str, header=None) -> Image:
    """HxW / HxWxC array -> Image with a tight step. Validates dtype and channels against encoding."""
    if encoding not in ENCODINGS:
        raise ImageFormatError(
            f"unsupported image encoding '{encoding}' (supported: {', '.join(ENCODINGS)})")
    dtype, channels = ENCODINGS[encoding]
    array = np.asarray(array)
    got_channels = 1 if array.ndim == 2 else (array.shape[2] if array.ndim == 3 else -1)
    if got_channels != channels or array.dtype != dtype:
        raise ImageFormatError(
            f"{encoding} needs {channels} channel(s) of {np.dtype(dtype).name}, got array of shape "
            f"{array.shape} and dtype {array.dtype}")
    msg = Image()
    if header is not None:
        msg.header = header
    msg.height, msg.width = int(array.shape[0]), int(array.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = 0
    msg.step = msg.width * channels * array.dtype.itemsize
    msg.data = np.ascontiguousarray(array).tobytes()
    return msg


def image_to_bgr(msg: Image) -> np.ndarray:
    """Any colour or mono8 Image -> HxWx3 uint8 BGR (the networks' common input)."""
    array = image_to_numpy(msg)
    if msg.encoding in ("bgr8", "8UC3"):
        return array
    if msg.encoding == "rgb8":
        return cv2.cvtColor(array, cv2.COLOR_RGB2BGR)
    if msg.encoding in ("mono8", "8UC1"):
        return cv2.cvtColor(np.ascontiguousarray(array), cv2.COLOR_GRAY2BGR)
    raise ImageFormatError(f"image encoding '{msg.encoding}' is not a colour image; expected bgr8, rgb8 or mono8")


def compressed_to_bgr(msg: CompressedImage) -> np.ndarray:
    """CompressedImage (jpeg / png) -> HxWx3 uint8 BGR."""
    fmt = msg.format.lower()
    if not any(name in fmt for name in COMPRESSED_FORMATS):
        raise ImageFormatError(f"unsupported compressed format '{msg.format}' (supported: jpeg, png)")
    data = np.frombuffer(memoryview(msg.data) if not isinstance(msg.data, np.ndarray) else msg.data,
                         dtype=np.uint8)
    image = cv2.imdecode(data, cv2.IMREAD_COLOR) if len(data) else None
    if image is None:
        raise ImageFormatError(f"compressed image ({msg.format}, {len(data)} bytes) could not be decoded")
    return image


def bgr_to_compressed(image: np.ndarray, fmt: str = "jpeg", quality: int = 90, header=None) -> CompressedImage:
    """HxWx3 uint8 BGR -> CompressedImage in jpeg or png."""
    if fmt not in COMPRESSED_FORMATS:
        raise ImageFormatError(f"unsupported compressed format '{fmt}' (supported: jpeg, png)")
    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)] if fmt == "jpeg" else []
    ok, encoded = cv2.imencode(".jpg" if fmt == "jpeg" else ".png", image, params)
    if not ok:
        raise ImageFormatError(f"could not encode image of shape {image.shape} as {fmt}")
    msg = CompressedImage()
    if header is not None:
        msg.header = header
    msg.format = fmt
    msg.data = encoded.tobytes()
    return msg


def any_image_to_bgr(msg: Image | CompressedImage) -> np.ndarray:
    """Image or CompressedImage -> HxWx3 uint8 BGR."""
    if isinstance(msg, CompressedImage):
        return compressed_to_bgr(msg)
    return image_to_bgr(msg)
