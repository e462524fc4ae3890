"""Silhouette losses: Tversky (the paper's), soft Dice, a wide-basin distance loss and the stereo sum.

All images are ``(H, W)`` tensors over the same pixel grid; ``mask`` is the rendered silhouette in
``[0, 1]`` and ``seg`` the segmentation probabilities in ``[0, 1]``. ``|X|`` is the sum over pixels.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import cv2
import numpy as np
import torch
from torch import Tensor

__all__ = ["distance_loss", "distance_weights", "soft_dice_loss", "stereo_loss", "tversky_loss"]


def tversky_loss(
    mask: Tensor,
    seg: Tensor,
    alpha: float = 0.7,
    beta: float = 0.3,
    eps: float = 1e-6,
    *,
    seg_sum: float | Tensor | None = None,
) -> Tensor:
    """Tversky loss ``1 - |M S| / (|M S| + alpha |M (1 - S)| + beta |(1 - M) S| + eps)``.

    Args:
        mask: ``(H, W)`` rendered silhouette ``M``.
        seg: ``(H, W)`` segmentation probabilities ``S``.
        alpha: weight of false positives ``M (1 - S)``.
        beta: weight of false negatives ``(1 - M) S``.
        eps: numerical constant.
        seg_sum: ``|S|`` of the full image when ``mask`` and ``seg`` are an ROI crop outside which the
            silhouette is 0 (see :func:`tracking.silhouette.mesh_roi`): the loss then equals the full-image one.

    Returns:
        Scalar tensor. Uses ``|M (1 - S)| = |M| - |M S|`` and ``|(1 - M) S| = |S| - |M S|`` (two reductions).
    """
    tp = torch.sum(mask * seg)
    fp = torch.sum(mask) - tp
    fn = (torch.sum(seg) if seg_sum is None else seg_sum) - tp
    return 1.0 - tp / (tp + alpha * fp + beta * fn + eps)


def soft_dice_loss(mask: Tensor, seg: Tensor, eps: float = 1e-6, *, seg_sum: float | Tensor | None = None) -> Tensor:
    """Soft Dice loss ``1 - 2 |M S| / (|M| + |S| + eps)`` of ``(H, W)`` images (Tversky with alpha = beta = 1/2).

    ``seg_sum``: ``|S|`` of the full image when ``mask``/``seg`` are an ROI crop (as in :func:`tversky_loss`).
    """
    tp = torch.sum(mask * seg)
    s_sum = torch.sum(seg) if seg_sum is None else seg_sum
    return 1.0 - 2.0 * tp / (torch.sum(mask) + s_sum + eps)


def distance_weights(seg: np.ndarray | Tensor, decay: float = 0.05) -> Tensor:
    """Per-pixel penalty for the wide-basin :func:`distance_loss`, computed once per segmentation.

    ``D(p)`` is the Euclidean distance (pixels, ``cv2.distanceTransform``, exact ``DIST_MASK_PRECISE``) from
    pixel ``p`` to the nearest segmented pixel (``seg >= 0.5``), 0 inside the segmentation, divided by the image
    diagonal ``sqrt(H^2 + W^2)``. The weight is the exponential decay transform
    ``w(p) = 1 - exp(-D(p) / decay)``: 0 on the segmentation, rising over ``decay`` of the diagonal and
    saturating at 1 far away, so a silhouette placed far off still feels a slope towards the segmentation.

    Args:
        seg: ``(H, W)`` segmentation probabilities.
        decay: length scale as a fraction of the image diagonal (> 0).

    Returns:
        ``(H, W)`` float64 tensor in ``[0, 1)``; all ones if nothing is segmented.
    """
    s = seg.detach().cpu().numpy() if isinstance(seg, Tensor) else np.asarray(seg)
    H, W = s.shape
    outside = (s < 0.5).astype(np.uint8)
    if outside.all():
        return torch.ones((H, W), dtype=torch.float64)
    dist = cv2.distanceTransform(outside, cv2.DIST_L2, cv2.DIST_MASK_PRECISE).astype(np.float64)
    dist /= float(np.hypot(H, W))
    return torch.from_numpy(1.0 - np.exp(-dist / float(decay)))


def distance_loss(mask: Tensor, weights: Tensor, eps: float = 1e-6) -> Tensor:
    """Wide-basin loss ``|M w| / (|M| + eps)``: the mean :func:`distance_weights` under the silhouette.

    ``mask`` ``(H, W)``; ``weights`` ``(H, W)`` from :func:`distance_weights` of the segmentation. It is 0 when
    the silhouette lies inside the segmentation and grows with how far the silhouette's pixels lie outside it.
    """
    w = weights.to(mask.dtype)
    return torch.sum(mask * w) / (torch.sum(mask) + eps)


def stereo_loss(fn: Callable[[Tensor, Tensor], Tensor], masks: Sequence[Tensor], segs: Sequence[Tensor]) -> Tensor:
    """Stereo objective ``f = f_l + f_r`` (any number of views): ``sum_i fn(masks[i], segs[i])``."""
    if len(masks) != len(segs) or not masks:
        raise ValueError(f"need as many masks as segmentations (>= 1), got {len(masks)} and {len(segs)}")
    total = fn(masks[0], segs[0])
    for m, s in zip(masks[1:], segs[1:], strict=True):
        total = total + fn(m, s)
    return total
