"""Depth for the calibration: a bag's depth topic at the frame stamps, or stereo matching, and back-projection.

Depth images are ``(H, W)`` float64 metres along the optical z axis of the LEFT camera, NaN where unknown.
Both sources give depth on the left image's pixel grid (a registered depth topic, or disparity of the
rectified pair referenced to the left view).
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from robotrack_data.camera import StereoRig
from robotrack_data.progress import ProgressFn
from tracking.calibrate.errors import CalibrationError

__all__ = ["backproject", "decode_depth", "read_depth_frames", "robot_pixels", "stereo_depth"]


def decode_depth(msg: Any) -> np.ndarray:
    """A ``sensor_msgs/Image`` depth message as ``(H, W)`` float64 metres, NaN where invalid
    (:func:`robotrack_data.bags.images.decode_depth`, with its errors as :class:`CalibrationError`)."""
    from robotrack_data.bags import BagError
    from robotrack_data.bags.images import decode_depth as decode

    try:
        return decode(msg)
    except BagError as err:  # what the calibration can do without it
        raise CalibrationError(
            f"{err}; calibrate with `depth=stereo` to do without the depth topic", param="depth"
        ) from err


def read_depth_frames(
    bag: str | os.PathLike[str],
    topic: str,
    stamps_ns: Iterable[int],
    *,
    tolerance_ns: int = 5_000_000,
    progress: ProgressFn | None = None,
) -> dict[int, np.ndarray]:
    """Depth images of ``topic`` in ``bag`` whose header stamp matches each of ``stamps_ns`` (nearest within
    ``tolerance_ns``). Returns ``{stamp_ns: (H, W) depth}``; a stamp without a match raises
    :class:`CalibrationError`, a bag that cannot be read its :class:`BagError`. Only messages of ``topic`` are
    deserialised."""
    from robotrack_data.bags import header_stamp_ns, open_bag, read_messages

    wanted = np.array(sorted({int(s) for s in stamps_ns}), dtype=np.int64)
    best: dict[int, tuple[int, Any]] = {}
    with open_bag(Path(bag)) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            raise CalibrationError(f"{bag}: no depth topic {topic}")
        for conn, _, raw in read_messages(reader, Path(bag), conns):  # a damaged bag: one line
            msg = reader.deserialize(raw, conn.msgtype)
            stamp = header_stamp_ns(msg)
            k = int(np.argmin(np.abs(wanted - stamp)))
            dt = abs(int(wanted[k]) - stamp)
            if dt <= tolerance_ns and (int(wanted[k]) not in best or dt < best[int(wanted[k])][0]):
                best[int(wanted[k])] = (dt, decode_depth(msg))
                if progress is not None:
                    progress(len(best), len(wanted))
    missing = [int(s) for s in wanted if int(s) not in best]
    if missing:
        raise CalibrationError(
            f"{bag}: no {topic} message within {tolerance_ns / 1e6:g} ms of frame stamps {missing[:5]}"
            + (" …" if len(missing) > 5 else "")
        )
    return {s: d for s, (_, d) in best.items()}


def stereo_depth(
    left_bgr: np.ndarray,
    right_bgr: np.ndarray,
    rig: StereoRig,
    *,
    min_depth_m: float = 0.3,
    max_depth_m: float = 6.0,
    block_size: int = 5,
) -> np.ndarray:
    """Depth of the LEFT view from a rectified stereo pair by OpenCV semi-global block matching.

    ``left_bgr``, ``right_bgr``: ``(H, W, 3)`` uint8 images of the rig's size. The rig must be rectified
    (same K, no distortion, ``T_right_left`` a pure x translation (-b, 0, 0)). Disparity is searched over the
    range that ``[min_depth_m, max_depth_m]`` implies; matches failing SGBM's uniqueness, speckle and
    left-right consistency (``disp12MaxDiff`` 1 px) tests are NaN, as is the left border that the search
    range leaves unmatched. ``z = fx b / d`` with sub-pixel ``d``.
    """
    left_cam, right_cam = rig.left, rig.right
    if left_cam.distorted or right_cam.distorted or not np.allclose(left_cam.K, right_cam.K, atol=1e-6):
        raise CalibrationError("stereo depth needs a rectified pair (equal K, no distortion)")
    T = np.asarray(rig.T_right_left, dtype=np.float64)
    b = -float(T[0, 3])
    if b <= 0 or not np.allclose(T[:3, :3], np.eye(3), atol=1e-6) or abs(T[1, 3]) + abs(T[2, 3]) > 1e-3 * b:
        raise CalibrationError("stereo depth needs a rectified rig: T_right_left must be a translation (-b, 0, 0)")
    if left_bgr.shape[:2] != (left_cam.height, left_cam.width) or right_bgr.shape != left_bgr.shape:
        raise CalibrationError(
            f"stereo images {left_bgr.shape[:2]} / {right_bgr.shape[:2]} do not match the rig "
            f"{left_cam.width}x{left_cam.height}"
        )
    fx = left_cam.fx
    d_min = max(0, int(np.floor(fx * b / max_depth_m)))
    d_max = int(np.ceil(fx * b / min_depth_m))
    n_disp = max(16, int(np.ceil((d_max - d_min) / 16.0)) * 16)
    gl = cv2.cvtColor(left_bgr, cv2.COLOR_BGR2GRAY)
    gr = cv2.cvtColor(right_bgr, cv2.COLOR_BGR2GRAY)
    params = {
        "minDisparity": d_min,
        "numDisparities": n_disp,
        "blockSize": block_size,
        "P1": 8 * block_size**2,
        "P2": 32 * block_size**2,
        "disp12MaxDiff": 1,
        "uniquenessRatio": 10,
        "speckleWindowSize": 100,
        "speckleRange": 2,
        "mode": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    }
    sgbm = cv2.StereoSGBM_create(**params)  # type: ignore[attr-defined]  # missing from OpenCV's stubs (it exists at runtime)
    disp = sgbm.compute(gl, gr).astype(np.float64) / 16.0
    valid = disp > max(d_min, 0.5)
    depth = np.full(disp.shape, np.nan)
    depth[valid] = fx * b / disp[valid]
    return depth


def robot_pixels(seg: np.ndarray, *, threshold: float = 0.5, erode_px: int = 2) -> np.ndarray:
    """``(H, W)`` bool: the segmented robot (``seg >= threshold``) eroded by ``erode_px`` pixels, so that the
    depth of the background just outside the silhouette (edge jitter, mixed pixels) stays out."""
    mask: np.ndarray = (np.asarray(seg) >= threshold).astype(np.uint8)
    if erode_px > 0:
        k = 2 * int(erode_px) + 1
        mask = cv2.erode(mask, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    return mask.astype(bool)


def backproject(depth: np.ndarray, K: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """``(N, 3)`` points in the camera optical frame (metres) of the pixels with finite depth (inside ``mask``).

    ``depth`` ``(H, W)`` metres along z; ``K`` ``(3, 3)``; pixel ``(u, v)`` at its centre (OpenCV convention).
    """
    depth = np.asarray(depth, dtype=np.float64)
    ok = np.isfinite(depth) & (depth > 0)
    if mask is not None:
        if mask.shape != depth.shape:
            raise CalibrationError(f"mask {mask.shape} and depth {depth.shape} differ in size")
        ok &= mask
    v, u = np.nonzero(ok)
    z = depth[v, u]
    K = np.asarray(K, dtype=np.float64)
    y = (v - K[1, 2]) / K[1, 1]
    x = (u - K[0, 2] - K[0, 1] * y) / K[0, 0]
    return np.stack([x * z, y * z, z], axis=1)
