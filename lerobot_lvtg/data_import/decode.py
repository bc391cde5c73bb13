"""Decoding ROS image messages (and encoded image bytes) to RGB uint8 arrays (H, W, 3).

`sensor_msgs/Image` rows may be padded (`step` >= width * channels), so pixels are read row by row
through `step`. `sensor_msgs/CompressedImage.format` is "jpeg"/"png", or the image_transport form
"<source encoding>; <jpeg|png> compressed <target encoding>": the bytes hold the image in the target
encoding, which is BGR for colour images unless it says rgb (OpenCV writes whatever channel order it
is given).
"""

from __future__ import annotations

import cv2
import numpy as np

from lerobot_lvtg.data_import.errors import DataImportError

# encoding -> (channels, conversion from the stored channel order to RGB, or None for none).
RAW_ENCODINGS: dict[str, tuple[int, int | None]] = {
    "rgb8": (3, None),
    "bgr8": (3, cv2.COLOR_BGR2RGB),
    "rgba8": (4, cv2.COLOR_RGBA2RGB),
    "bgra8": (4, cv2.COLOR_BGRA2RGB),
    "mono8": (1, cv2.COLOR_GRAY2RGB),
    "8UC1": (1, cv2.COLOR_GRAY2RGB),
}
COMPRESSED_FORMATS = ("jpeg", "jpg", "png")


def decode_raw_image(msg, where: str) -> np.ndarray:
    """A `sensor_msgs/Image` as RGB uint8 (H, W, 3).

    Raises:
        DataImportError: Unknown encoding or a data buffer that does not match height/step (`where` names
            the topic and message).
    """
    encoding = str(msg.encoding)
    if encoding not in RAW_ENCODINGS:
        raise DataImportError(
            f"{where}: unknown image encoding {encoding!r}; supported: {sorted(RAW_ENCODINGS)}"
        )
    channels, conversion = RAW_ENCODINGS[encoding]
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8)
    if height <= 0 or width <= 0 or step < width * channels or data.size < height * step:
        raise DataImportError(
            f"{where}: image data of {data.size} bytes does not fit height={height}, width={width}, "
            f"step={step}, encoding {encoding}"
        )
    rows = data[: height * step].reshape(height, step)[:, : width * channels]
    pixels = np.ascontiguousarray(rows.reshape(height, width, channels))
    if conversion is None:
        return pixels
    return cv2.cvtColor(pixels, conversion)


def _is_rgb_target(fmt: str) -> bool:
    # "rgb8; jpeg compressed rgb8" -> the bytes are in RGB order; plain "jpeg" or "... bgr8" -> BGR.
    target = fmt.split("compressed", 1)[1] if "compressed" in fmt else ""
    return "rgb" in target


def decode_encoded_image(data: np.ndarray, where: str, rgb_order: bool = False) -> np.ndarray:
    """Decode JPEG/PNG bytes to uint8 (H, W, 3) with OpenCV; `rgb_order` says the bytes are RGB already.

    Without `rgb_order` the decoded BGR image is converted to RGB.
    """
    buffer = np.asarray(data, dtype=np.uint8).reshape(-1)
    image = cv2.imdecode(buffer, cv2.IMREAD_UNCHANGED) if buffer.size else None
    if image is None:
        raise DataImportError(f"{where}: the image bytes could not be decoded (not a valid JPEG/PNG)")
    if image.dtype != np.uint8:
        raise DataImportError(f"{where}: decoded image is {image.dtype}, only 8-bit images are supported")
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    if image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_RGBA2RGB if rgb_order else cv2.COLOR_BGRA2RGB)
    return np.ascontiguousarray(image) if rgb_order else cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def decode_compressed_image(msg, where: str) -> np.ndarray:
    """A `sensor_msgs/CompressedImage` (JPEG or PNG) as RGB uint8 (H, W, 3).

    Raises:
        DataImportError: The format is not JPEG/PNG (e.g. compressedDepth, h264) or decoding fails.
    """
    fmt = str(msg.format).strip().lower()
    if "compresseddepth" in fmt or not any(name in fmt for name in COMPRESSED_FORMATS):
        raise DataImportError(
            f"{where}: unknown CompressedImage format {msg.format!r}; supported: jpeg, png "
            "(optionally 'enc; jpeg compressed bgr8|rgb8|mono8')"
        )
    return decode_encoded_image(msg.data, where, rgb_order=_is_rgb_target(fmt))
