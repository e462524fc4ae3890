"""A start for frames that moved farther than the contour search reaches: the silhouette's shift in the image.

A camera panning at 70°/s moves the robot by about 65 px a frame at 960x540 and 10 Hz; while it accelerates,
the constant-velocity guess can be off by more than the contour alignment's search (32 px). The shift that
best lays the start pose's rendered silhouette onto the segmentation is found by phase correlation in a
window around the render (:func:`silhouette_shift`), and turned into a rotation of the camera about its optical
centre that moves the robot's centre by that shift (:func:`rotate_to_shift`): exact for a pan or tilt, a good
start for a sideways motion. The tracker evaluates it beside its other starts and keeps the one with the
lowest loss.
"""

from __future__ import annotations

import cv2
import numpy as np

from tracking.objective import ViewRender

__all__ = ["rotate_to_shift", "silhouette_shift"]


def silhouette_shift(
    render: ViewRender, seg: np.ndarray, *, margin_px: int, min_response: float = 0.05
) -> tuple[float, float] | None:
    """The image shift ``(du, dv)`` (pixels) from ``render``'s silhouette to the segmentation ``seg`` ``(H, W)``,
    by phase correlation in the render's window grown by ``margin_px``; None when the correlation is too weak
    (``min_response``) or the window is empty."""
    H, W = seg.shape
    r = render.roi
    u0, v0 = max(0, r.u0 - margin_px), max(0, r.v0 - margin_px)
    u1, v1 = min(W, r.u0 + r.width + margin_px), min(H, r.v0 + r.height + margin_px)
    if u1 - u0 < 16 or v1 - v0 < 16:
        return None
    a = np.zeros((v1 - v0, u1 - u0), dtype=np.float64)
    a[r.v0 - v0 : r.v0 - v0 + r.height, r.u0 - u0 : r.u0 - u0 + r.width] = render.mask
    b = np.ascontiguousarray(seg[v0:v1, u0:u1], dtype=np.float64)
    if a.sum() <= 0 or b.sum() <= 0:
        return None
    window = cv2.createHanningWindow((u1 - u0, v1 - v0), cv2.CV_64F)
    (du, dv), response = cv2.phaseCorrelate(a, b, window)
    if not (np.isfinite(du) and np.isfinite(dv)) or response < min_response:
        return None
    return float(du), float(dv)


def rotate_to_shift(T_cam_base: np.ndarray, point_base: np.ndarray, K: np.ndarray, du: float, dv: float) -> np.ndarray:
    """``T_cam_base`` (4, 4) turned about the camera's optical centre so that ``point_base`` (3,) (base frame)
    appears ``(du, dv)`` pixels away from where it does now (intrinsics ``K``)."""
    p = T_cam_base[:3, :3] @ point_base + T_cam_base[:3, 3]
    if p[2] <= 1e-6:
        return T_cam_base.copy()
    uv = K @ (p / p[2])
    K_inv = np.linalg.inv(K)
    r0 = K_inv @ np.array([uv[0], uv[1], 1.0])
    r1 = K_inv @ np.array([uv[0] + du, uv[1] + dv, 1.0])
    r0, r1 = r0 / np.linalg.norm(r0), r1 / np.linalg.norm(r1)
    axis = np.cross(r0, r1)
    s, c = float(np.linalg.norm(axis)), float(np.dot(r0, r1))
    if s < 1e-12:
        return T_cam_base.copy()
    k = axis / s
    Kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    R = np.eye(3) + s * Kx + (1.0 - c) * (Kx @ Kx)
    out = T_cam_base.copy()
    out[:3, :3] = R @ T_cam_base[:3, :3]
    out[:3, 3] = R @ T_cam_base[:3, 3]
    return out
