"""Sub-pixel refinement of a tag's outer corners by fitting straight lines to its four edges.

The outer border of an AprilTag is a dark square on a light background. For each edge of the detected
quad, intensity profiles are sampled along the outward normal at points spread over the middle 76 % of
the edge (bilinear, OpenCV's pixel convention), the edge position on each profile is the centroid of the
positive (dark -> light) derivative, a weighted total-least-squares line is fitted through those
positions, and each corner is the intersection of its two edge lines. Two passes, the second with a
narrower search. For a blurred straight edge the derivative's centroid is unbiased, unlike the corner
windows of ``cv2.cornerSubPix``, which see the tag's inner bit edges and pull corners towards the tag
centre.

The search reaches ``0.6`` cell (at most 3 px) to either side of the detected edge: within the black
border on the inside and the quiet zone on the outside, and never onto the data bits. A refinement that
moves a corner by more than ``max(2 px, 1 cell)`` is rejected (the input corners are returned).
"""

from __future__ import annotations

import cv2
import numpy as np

_STEP_PX = 0.25


def _edge_line(roi: np.ndarray, a: np.ndarray, b: np.ndarray, centre: np.ndarray, reach: float):
    """``(normal, offset)`` of the fitted edge line ``normal @ p = offset``, or ``None``."""
    length = float(np.linalg.norm(b - a))
    if length < 4.0:
        return None
    d = (b - a) / length
    n = np.array([d[1], -d[0]])
    if ((a + b) / 2 - centre) @ n < 0:
        n = -n  # outward
    t = np.linspace(0.12, 0.88, max(8, int(length)))
    s = np.arange(-reach, reach + 1e-9, _STEP_PX)
    base = a + np.outer(t, b - a)  # (m, 2)
    samples = (base[:, None, :] + s[None, :, None] * n).astype(np.float32)  # (m, S, 2)
    profile = cv2.remap(roi, samples[..., 0], samples[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    rise = np.clip(np.gradient(profile, _STEP_PX, axis=1), 0.0, None)  # dark -> light, outward
    weight = rise.sum(axis=1)
    ok = weight > 1e-3 * max(float(weight.max()), 1e-12)
    if np.count_nonzero(ok) < 4:
        return None
    offset = (rise[ok] * s).sum(axis=1) / weight[ok]
    points = base[ok] + offset[:, None] * n
    w = weight[ok]
    mean = (points * w[:, None]).sum(axis=0) / w.sum()
    _, _, Vt = np.linalg.svd((points - mean) * np.sqrt(w)[:, None], full_matrices=False)
    normal = Vt[1]
    return normal, float(normal @ mean)


def refine_quad_edges(gray: np.ndarray, corners: np.ndarray, *, cells: int, passes: int = 2) -> np.ndarray:
    """Refined ``(4, 2)`` corners (canonical order, OpenCV convention) of a tag of ``cells`` x ``cells``
    modules (including its black border) in the ``(H, W)`` uint8 image ``gray``."""
    corners = np.asarray(corners, dtype=np.float64)
    side = float(np.mean(np.linalg.norm(corners - np.roll(corners, -1, axis=0), axis=1)))
    cell = side / cells
    margin = 6
    lo = np.maximum(np.floor(corners.min(axis=0)).astype(int) - margin, 0)
    hi = np.minimum(np.ceil(corners.max(axis=0)).astype(int) + margin + 1, [gray.shape[1], gray.shape[0]])
    if np.any(hi - lo < 8):
        return corners
    roi = gray[lo[1] : hi[1], lo[0] : hi[0]].astype(np.float32)
    c = corners - lo
    for k in range(passes):
        reach = float(np.clip(0.6 * cell, 1.0, 3.0)) if k == 0 else float(np.clip(0.4 * cell, 1.0, 2.0))
        centre = c.mean(axis=0)
        lines = [_edge_line(roi, c[i], c[(i + 1) % 4], centre, reach) for i in range(4)]
        if any(line is None for line in lines):
            return corners
        new = np.empty_like(c)
        for i in range(4):
            (n1, d1), (n2, d2) = lines[(i - 1) % 4], lines[i]  # the edges ending and starting at corner i
            A = np.array([n1, n2])
            if abs(np.linalg.det(A)) < 1e-6:
                return corners
            new[i] = np.linalg.solve(A, [d1, d2])
        c = new
    refined = c + lo
    if not np.all(np.isfinite(refined)) or np.max(np.linalg.norm(refined - corners, axis=1)) > max(2.0, cell):
        return corners
    return refined
