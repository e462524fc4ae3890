"""Decoding sensor_msgs/Image and sensor_msgs/CompressedImage into 8-bit BGR arrays.

Supported raw encodings: ``bgra8``, ``bgr8``, ``rgba8``, ``rgb8``, ``mono8`` and ``mono16`` (scaled
to 8 bits by dropping the low byte); compressed: ``jpeg`` and ``png`` (any format OpenCV decodes).
Depth images (``16UC1``, ``32FC1``) are not camera images and are refused there; :func:`decode_depth` reads
them as metres.
"""

from __future__ import annotations

from typing import Any, cast

import cv2
import numpy as np

from robotrack_data.bags.errors import BagError

RAW_ENCODINGS = ("bgra8", "bgr8", "rgba8", "rgb8", "mono8", "mono16")
IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
DEPTH_ENCODINGS = ("16UC1", "32FC1", "16SC1", "32SC1", "64FC1")


def image_size(msg: Any, msgtype: str) -> tuple[int, int]:
    """``(width, height)`` of an image message (decodes compressed images)."""
    if msgtype.endswith("CompressedImage"):
        h, w = decode_image(msg, msgtype).shape[:2]
        return w, h
    return int(msg.width), int(msg.height)


def decode_image(msg: Any, msgtype: str) -> np.ndarray:
    """An image message as ``(H, W, 3)`` uint8 BGR (a copy that owns its memory)."""
    if msgtype.endswith("CompressedImage"):
        buf = np.frombuffer(np.asarray(msg.data, dtype=np.uint8).tobytes(), dtype=np.uint8)
        img = cast(np.ndarray | None, cv2.imdecode(buf, cv2.IMREAD_UNCHANGED))  # None: undecodable
        if img is None:
            raise BagError(f"cannot decode compressed image (format {msg.format!r})")
        if img.dtype == np.uint16:
            img = (img >> 8).astype(np.uint8)
        if img.ndim == 2:
            return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        return cv2.cvtColor(img, cv2.COLOR_BGRA2BGR) if img.shape[2] == 4 else img
    enc = msg.encoding.lower()
    if enc.upper() in DEPTH_ENCODINGS:
        raise BagError(f"encoding {msg.encoding} is a depth image, not a camera image")
    if enc not in RAW_ENCODINGS:
        raise BagError(f"unsupported image encoding {msg.encoding!r}; supported: {', '.join(RAW_ENCODINGS)}")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8)
    if enc == "mono16":
        dtype = np.dtype(">u2" if msg.is_bigendian else "<u2")
        rows = data[: h * step].reshape(h, step)[:, : 2 * w]
        gray = np.ascontiguousarray(rows).view(dtype).reshape(h, w)
        return cv2.cvtColor((gray >> 8).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    channels = {"bgra8": 4, "rgba8": 4, "bgr8": 3, "rgb8": 3, "mono8": 1}[enc]
    if data.size < h * step or step < w * channels:
        raise BagError(f"image data too short for {w}x{h} {enc} (step {step}, {data.size} bytes)")
    img = data[: h * step].reshape(h, step)[:, : w * channels].reshape(h, w, channels)
    conversion = {
        "bgra8": cv2.COLOR_BGRA2BGR,
        "rgba8": cv2.COLOR_RGBA2BGR,
        "rgb8": cv2.COLOR_RGB2BGR,
        "mono8": cv2.COLOR_GRAY2BGR,
    }.get(enc)
    return cv2.cvtColor(img, conversion) if conversion is not None else img.copy()


def is_depth_message(msg: Any, msgtype: str) -> bool:
    return msgtype.endswith("/Image") and msg.encoding.upper() in DEPTH_ENCODINGS


def decode_depth(msg: Any) -> np.ndarray:
    """A ``sensor_msgs/Image`` depth message as ``(H, W)`` float64 metres, NaN where invalid.

    Encodings: ``32FC1`` / ``64FC1`` (metres; NaN, inf and values <= 0 are invalid) and ``16UC1`` / ``mono16``
    (millimetres, 0 is invalid), little or big endian.
    """
    enc = str(msg.encoding).upper()
    dtypes = {"32FC1": "f4", "64FC1": "f8", "16UC1": "u2", "MONO16": "u2"}
    if enc not in dtypes:
        raise BagError(f"unsupported depth encoding {msg.encoding!r} (use 32FC1, 64FC1 or 16UC1)")
    dtype = np.dtype(dtypes[enc]).newbyteorder(">" if msg.is_bigendian else "<")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    raw = msg.data
    data = np.frombuffer(raw, dtype=np.uint8) if isinstance(raw, bytes | bytearray) else np.asarray(raw, np.uint8)
    if data.size < h * step or step < w * dtype.itemsize:
        raise BagError(f"depth image data too short for {w}x{h} {msg.encoding} (step {step})")
    rows = np.ascontiguousarray(data[: h * step].reshape(h, step)[:, : w * dtype.itemsize])
    depth = rows.view(dtype).reshape(h, w)
    if dtype.kind == "u":
        return mm_to_depth(depth)
    depth = depth.astype(np.float64)
    return np.where(np.isfinite(depth) & (depth > 0), depth, np.nan)


def mm_to_depth(mm: np.ndarray) -> np.ndarray:
    """Unsigned millimetres (0 invalid, the ``16UC1`` convention) -> float64 metres, NaN where invalid."""
    return np.where(mm > 0, mm.astype(np.float64) / 1000.0, np.nan)


def depth_to_mm(depth_m: np.ndarray) -> np.ndarray:
    """Metres (NaN invalid) -> uint16 millimetres (0 invalid; beyond 65.535 m invalid too)."""
    mm = np.rint(np.where(np.isfinite(depth_m), depth_m, 0.0) * 1000.0)
    return np.where((mm > 0) & (mm <= np.iinfo(np.uint16).max), mm, 0).astype(np.uint16)
