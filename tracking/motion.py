"""Motion-aware adaptive hyperparameters (the paper's "Motion-aware adaptive optimisation").

For frame N the stale render of frame N−1's pose, dilated by 5 px, defines a region of interest; the
segmentations of frames N−1 and N are compared inside it through three cues:

- soft IoU ``Σ min(a, b) / Σ max(a, b)`` of the two probability maps (overall displacement; 1 for identical
  maps even where they are not binary, so that a still robot seen through a soft segmenter is "stable");
- the shift of the probability-weighted centroid (global pixel coordinates), divided by the image
  diagonal ``sqrt(W² + H²)`` (translation);
- the change of the orientation ``½ atan2(2 μ11, μ20 − μ02)`` of the probability-weighted second central
  moments, in degrees (rotation).

Regimes and AdamW settings (weight decay 1e-4 and gradient clipping 0.1 in all of them):

=========== ========================================= ========== ==============
regime      condition                                 lr         betas
=========== ========================================= ========== ==============
stable      IoU ≥ 0.995                               5e-4       (0.95, 0.999)
rotation    IoU < 0.995 and angle change > 0.1°       2.75e-2    (0.9, 0.95)
translation IoU < 0.995 otherwise (centroid shift)    2.75e-2    (0.9, 0.98)
=========== ========================================= ========== ==============

Rotation is tested first. The paper does not say what a low IoU with neither cue above its threshold
(angle ≤ 0.1°, centroid shift ≤ 0.001) is: rtd calls it translation, because the segmentation did change
(a camera moving slowly along its axis, or rotating out of the image plane, changes the silhouette's scale
and shape but hardly its centroid or orientation); calling it stable would give those frames the 50 times
smaller learning rate and the tracker would lag (measured in ``bench/track.py``).

The ablation modes keep one setting throughout: ``fixed`` (lr 5e-3) and ``fixed-aggressive``
(lr 2.75e-2), both with AdamW's default betas (0.9, 0.999).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import cv2
import numba
import numpy as np

from tracking.config import Mode

Regime = Literal["stable", "rotation", "translation", "fixed"]

ROI_PAD_PX = 5
IOU_STABLE = 0.995
ANGLE_DEG = 0.1


@dataclass(frozen=True)
class Hyper:
    """AdamW settings of one regime."""

    lr: float
    betas: tuple[float, float]
    weight_decay: float = 1e-4
    grad_clip: float = 0.1


REGIMES: dict[str, Hyper] = {
    "stable": Hyper(5e-4, (0.95, 0.999)),
    "rotation": Hyper(2.75e-2, (0.9, 0.95)),
    "translation": Hyper(2.75e-2, (0.9, 0.98)),
}
FIXED: dict[str, Hyper] = {
    "fixed": Hyper(5e-3, (0.9, 0.999)),
    "fixed-aggressive": Hyper(2.75e-2, (0.9, 0.999)),
}


@dataclass(frozen=True)
class MotionCues:
    """The three cues between consecutive segmentations inside the ROI."""

    soft_iou: float
    centroid_shift: float  # normalised by the image diagonal
    angle_change_deg: float


def dilated_roi(render: np.ndarray, pad: int = ROI_PAD_PX) -> np.ndarray:
    """Boolean ``(H, W)``: the rendered silhouette (``render > 0.5``) dilated by ``pad`` pixels."""
    mask = (np.asarray(render) > 0.5).astype(np.uint8)
    if pad <= 0:
        return mask.astype(bool)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * pad + 1, 2 * pad + 1))
    return cv2.dilate(mask, kernel).astype(bool)


@numba.njit(cache=True, nogil=True)
def _cue_sums(a_img: np.ndarray, b_img: np.ndarray, roi: np.ndarray) -> np.ndarray:
    """Sums over the ``roi`` pixels of two probability maps ``a`` and ``b``, in two passes.

    Returns ``(14,)``: ``Σ min(a, b)``, ``Σ max(a, b)``, then for ``a`` (entries 2-7) and ``b`` (8-13) the
    total, the weighted centroid ``(u, v)`` and the weighted central moments ``μ20, μ02, μ11`` (divided by
    the total; zeros for a map whose total is zero)."""
    h, w = roi.shape
    out = np.zeros(14)
    first = np.zeros(6)  # per map: Σ p, Σ p u, Σ p v
    for v in range(h):
        for u in range(w):
            if roi[v, u]:
                a = a_img[v, u]
                b = b_img[v, u]
                out[0] += min(a, b)
                out[1] += max(a, b)
                first[0] += a
                first[1] += a * u
                first[2] += a * v
                first[3] += b
                first[4] += b * u
                first[5] += b * v
    for k in range(2):
        base, t = 2 + 6 * k, first[3 * k]
        out[base] = t
        if t > 0.0:
            out[base + 1] = first[3 * k + 1] / t
            out[base + 2] = first[3 * k + 2] / t
    second = np.zeros(6)  # per map: Σ p du², Σ p dv², Σ p du dv
    for v in range(h):
        for u in range(w):
            if roi[v, u]:
                for k in range(2):
                    p = a_img[v, u] if k == 0 else b_img[v, u]
                    du = u - out[3 + 6 * k]
                    dv = v - out[4 + 6 * k]
                    second[3 * k] += p * du * du
                    second[3 * k + 1] += p * dv * dv
                    second[3 * k + 2] += p * du * dv
    for k in range(2):
        base, t = 2 + 6 * k, first[3 * k]
        if t > 0.0:
            out[base + 3] = second[3 * k] / t
            out[base + 4] = second[3 * k + 1] / t
            out[base + 5] = second[3 * k + 2] / t
    return out


def motion_cues(prev_seg: np.ndarray, seg: np.ndarray, roi: np.ndarray, *, diagonal: float | None = None) -> MotionCues:
    """Cues between segmentation probabilities ``prev_seg`` and ``seg`` ``(H, W)`` in [0, 1], inside the
    boolean ``roi`` ``(H, W)``.

    The three may be the same window of larger images (the cues do not depend on the window's offset); pass
    the full images' ``diagonal`` ``sqrt(W² + H²)`` then (default: that of these arrays).
    """
    # windows of larger images are read where they lie (a copy of each cost more than the sums at 1080p)
    prev_seg = np.asarray(prev_seg, dtype=np.float64)
    seg = np.asarray(seg, dtype=np.float64)
    h, w = seg.shape
    diagonal = math.hypot(w, h) if diagonal is None else float(diagonal)
    s = _cue_sums(prev_seg, seg, np.ascontiguousarray(roi, dtype=np.bool_))
    iou = float(s[0] / s[1]) if s[1] > 1e-9 else 1.0
    if s[2] <= 1e-9 or s[8] <= 1e-9:  # nothing segmented in one of them
        return MotionCues(iou, 0.0, 0.0)
    shift = math.hypot(s[9] - s[3], s[10] - s[4]) / diagonal
    theta_a = 0.5 * math.atan2(2.0 * s[7], s[5] - s[6])
    theta_b = 0.5 * math.atan2(2.0 * s[13], s[11] - s[12])
    dtheta = (theta_b - theta_a + math.pi / 2) % math.pi - math.pi / 2  # orientation is defined modulo 180°
    return MotionCues(iou, shift, abs(math.degrees(dtheta)))


def classify(cues: MotionCues) -> str:
    """The regime for these cues (see the module docstring)."""
    if cues.soft_iou >= IOU_STABLE:
        return "stable"
    if cues.angle_change_deg > ANGLE_DEG:
        return "rotation"
    return "translation"  # the paper's centroid shift > 0.001, or a low IoU without either cue


def hyperparameters(mode: Mode, regime: str) -> Hyper:
    """AdamW settings for a mode and (adaptive mode) a regime."""
    if mode == "adaptive":
        return REGIMES[regime]
    if mode in FIXED:
        return FIXED[mode]
    raise ValueError(f"unknown mode {mode!r}; use adaptive, fixed or fixed-aggressive")
