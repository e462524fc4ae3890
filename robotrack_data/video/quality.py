"""Image-quality measures for encoded video (used by tests, benchmarks and ingest checks)."""

from __future__ import annotations

import math

import numpy as np

from robotrack_data.video.errors import VideoError


def mse(reference: np.ndarray, decoded: np.ndarray) -> float:
    """Mean squared error (in squared 8-bit levels) of uint8 ``decoded`` against uint8 ``reference``.

    Both arrays have the same shape, e.g. one frame ``(H, W, 3)`` or a stack ``(N, H, W, 3)``; the mean is
    over every sample. For frames of one size, the mean of per-frame values equals the value of the stack.
    """
    if reference.shape != decoded.shape:
        raise VideoError(f"mse needs equal shapes, got {reference.shape} and {decoded.shape}")
    diff = np.subtract(reference, decoded, dtype=np.int16)
    return float(np.square(diff, dtype=np.int32).sum(dtype=np.int64)) / max(diff.size, 1)


def psnr_from_mse(value: float) -> float:
    """PSNR in dB for 8-bit samples (peak 255) from a mean squared error; ``math.inf`` for 0."""
    return math.inf if value == 0.0 else 10.0 * math.log10(255.0**2 / value)


def psnr(reference: np.ndarray, decoded: np.ndarray) -> float:
    """Peak signal-to-noise ratio in dB of uint8 ``decoded`` against ``reference`` (same shapes, see :func:`mse`)."""
    return psnr_from_mse(mse(reference, decoded))
