"""Thin false positives next to the robot: taking them out of the segmentation before it is fitted.

Segmenters take thin things that touch the robot for robot: a cable clipped along the arm, an instrument at
the flange, a drape's edge. They move with the robot, so frame after frame they pull the fitted silhouette
towards them (on ``rtd synth``'s two attached structures, 1 cm at the tag; ``bench/track.py --part stress``,
condition ``structures``). The robot's own silhouette is wide where such structures are thin, so a grey-level
morphological *opening* (a minimum then a maximum filter over a disc of radius ``radius_px``) removes them
and leaves the robot's edges where they are (an opening keeps every part of the map that a disc of that
radius fits into: straight and convex edges of wider parts exactly, soft ramps included).

Only the part of the map farther than ``keep_px`` from the previous frame's render is opened: there, a thin
segment is not a part of the robot the tracker knows about (a robot with thin parts of its own, a gripper's
fingers say, keeps them where its render explains them).
"""

from __future__ import annotations

import cv2
import numpy as np

from tracking.objective import ViewRender

__all__ = ["suppress_thin"]


def suppress_thin(
    seg: np.ndarray, render: ViewRender | None, *, radius_px: int = 3, keep_px: int = 3, in_place: bool = False
) -> np.ndarray:
    """``seg`` ``(H, W)`` float64 in [0, 1] with the structures narrower than ``2 radius_px + 1`` pixels removed,
    except within ``keep_px`` of ``render``'s silhouette (the previous frame's; None: everywhere). Returns a
    new array (``seg`` itself when ``radius_px`` is 0 or nothing is segmented), or with ``in_place`` ``seg``
    itself, changed (an array the caller owns and no longer needs as it was: no copy of the whole image)."""
    if radius_px <= 0:
        return seg
    above = (seg > 0.02).astype(np.uint8)
    u, v, w, h = cv2.boundingRect(above)
    if w == 0 or h == 0:
        return seg
    H, W = seg.shape
    m = radius_px + 1
    u0, v0, u1, v1 = max(0, u - m), max(0, v - m), min(W, u + w + m), min(H, v + h + m)
    window = np.ascontiguousarray(seg[v0:v1, u0:u1], dtype=np.float32)
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1))
    opened = cv2.morphologyEx(window, cv2.MORPH_OPEN, disc, borderType=cv2.BORDER_CONSTANT, borderValue=0.0)
    if render is not None:
        near: np.ndarray = np.zeros(window.shape, dtype=np.uint8)
        r = render.roi
        a0, b0 = max(r.u0, u0), max(r.v0, v0)
        a1, b1 = min(r.u0 + r.width, u1), min(r.v0 + r.height, v1)
        if a1 > a0 and b1 > b0:
            near[b0 - v0 : b1 - v0, a0 - u0 : a1 - u0] = render.mask[b0 - r.v0 : b1 - r.v0, a0 - r.u0 : a1 - r.u0] > 0.5
        if keep_px > 0:
            near = cv2.dilate(near, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * keep_px + 1, 2 * keep_px + 1)))
        opened = np.where(near > 0, window, opened)
    out = seg if in_place else np.array(seg, dtype=np.float64, copy=True)
    out[v0:v1, u0:u1] = opened
    return out
