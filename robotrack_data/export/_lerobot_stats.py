"""Feature statistics the way LeRobot v3 computes them (``meta/stats.json``, the episodes' ``stats/*`` columns).

LeRobot (``lerobot.datasets.compute_stats``, v0.6) computes, per episode and feature:

* numeric features: over the episode's frames, per component, ``min``, ``max``, ``mean``, ``std``
  (population), ``count`` (frames) and the quantiles ``q01 q10 q50 q90 q99`` read off a 5000-bin histogram
  spanning [min, max] (linear inside the bin). A feature of shape ``(1,)`` (a scalar column) gets stats of
  shape ``(1,)``; a vector feature ``(D,)`` gets ``(D,)``. Two deliberate differences, both only in rounding:
  LeRobot takes ``std`` from the mean of squares, ``sqrt(E[x^2] - E[x]^2)``, which cancels out for values far
  from zero such as int64 ns stamps (2.4e10 instead of 2.3e8 ns on an 8-frame sequence), so rtd computes it
  in two passes; and LeRobot computes in float32 where the data is (uint8 pixels, bool flags), rtd in float64.
* video / image features: on frames sampled evenly over the episode (all of them up to 100 frames, then
  ``n ** 0.75``), channel-first RGB uint8, strided down to about 150 px when the larger side is 300 px or more;
  per channel over every sampled pixel, divided by 255 (``count`` is not), of shape ``(3, 1, 1)``; ``count`` is
  the number of sampled frames.
* fewer than two rows: plain min / max / mean / std, and every quantile equal to the mean.

The dataset's stats aggregate the episodes': min of mins, max of maxes, count-weighted means, the pooled
variance ``sum(count * (std**2 + (mean - total_mean)**2)) / total_count``, and count-weighted quantiles.

This is an independent implementation of that published behaviour (no LeRobot code), so that an exported
dataset normalises exactly as one LeRobot recorded would.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
QUANTILE_KEYS = tuple(f"q{round(q * 100):02d}" for q in QUANTILES)
_BINS = 5000
_EDGE_PAD = 1e-10

Stats = dict[str, np.ndarray]


def sample_indices(n: int) -> list[int]:
    """Indices of the frames LeRobot samples from an ``n``-frame episode for image stats (evenly spaced)."""
    low = min(n, 100)
    count = max(low, min(int(n**0.75), 10_000))
    return np.round(np.linspace(0, n - 1, count)).astype(int).tolist()


def downsample_chw(image: np.ndarray) -> np.ndarray:
    """LeRobot's stride-subsampling of a ``(C, H, W)`` frame for stats: none below 300 px, else to ~150 px."""
    _, height, width = image.shape
    if max(width, height) < 300:
        return image
    factor = int(width / 150) if width > height else int(height / 150)
    return image[:, ::factor, ::factor]


def _quantile(hist: np.ndarray, edges: np.ndarray, target: float) -> float:
    cumsum = np.cumsum(hist)
    idx = int(np.searchsorted(cumsum, target))
    if idx == 0:
        return float(edges[0])
    if idx >= len(cumsum):
        return float(edges[-1])
    before = cumsum[idx - 1]
    inside = cumsum[idx] - before
    if inside == 0:
        return float(edges[idx])
    return float(edges[idx] + (target - before) / inside * (edges[idx + 1] - edges[idx]))


def _rows_stats(rows: np.ndarray, count: int) -> Stats:
    """Stats of ``rows`` ``(M, D)`` per column; ``count`` is what the ``count`` entry reports."""
    rows = rows.astype(np.float64, copy=False)
    if rows.shape[0] < 2:
        mean = np.mean(rows, axis=0)
        stats = {
            "min": np.min(rows, axis=0),
            "max": np.max(rows, axis=0),
            "mean": mean,
            "std": np.std(rows, axis=0),
            "count": np.array([count]),
        }
        stats.update({key: mean.copy() for key in QUANTILE_KEYS})
        return stats
    low, high = np.min(rows, axis=0), np.max(rows, axis=0)
    stats = {
        "min": low,
        "max": high,
        "mean": np.mean(rows, axis=0),
        "std": np.std(rows, axis=0),  # two-pass: LeRobot's E[x^2] - E[x]^2 cancels out for ns stamps
        "count": np.array([count]),
    }
    quantiles = np.empty((len(QUANTILES), rows.shape[1]))
    for j in range(rows.shape[1]):
        edges = np.linspace(low[j] - _EDGE_PAD, high[j] + _EDGE_PAD, _BINS + 1)
        hist, _ = np.histogram(rows[:, j], bins=edges)
        for k, q in enumerate(QUANTILES):
            quantiles[k, j] = _quantile(hist, edges, q * rows.shape[0])
    stats.update({key: quantiles[k] for k, key in enumerate(QUANTILE_KEYS)})
    return stats


def vector_stats(values: np.ndarray) -> Stats:
    """Stats of a numeric feature over an episode: ``values`` ``(N,)`` for a ``(1,)`` feature (stats ``(1,)``)
    or ``(N, D)`` for a vector feature (stats ``(D,)``)."""
    values = np.asarray(values)
    n = values.shape[0]
    rows = values.reshape(n, -1)
    stats = _rows_stats(rows, n)
    if values.ndim == 1:
        return {k: v if k == "count" else np.asarray(v).reshape(1) for k, v in stats.items()}
    return stats


def image_stats(frames_chw: Iterable[np.ndarray]) -> Stats:
    """Stats of a video feature from its sampled ``(3, H, W)`` uint8 RGB frames (already downsampled with
    :func:`downsample_chw`): per channel, in [0, 1], each of shape ``(3, 1, 1)``; ``count`` = frames."""
    batch = np.stack(list(frames_chw))
    n, channels = batch.shape[0], batch.shape[1]
    pixels = batch.transpose(0, 2, 3, 1).reshape(-1, channels)
    stats = _rows_stats(pixels, n)
    return {k: v if k == "count" else np.asarray(v).reshape(channels, 1, 1) / 255.0 for k, v in stats.items()}


def aggregate(stats_list: list[Stats]) -> Stats:
    """The dataset's stats of one feature from its episodes' (see the module docstring)."""
    means = np.stack([s["mean"] for s in stats_list])
    variances = np.stack([s["std"] ** 2 for s in stats_list])
    counts = np.stack([s["count"] for s in stats_list])
    total = counts.sum(axis=0)
    while counts.ndim < means.ndim:
        counts = np.expand_dims(counts, axis=-1)
    mean = (means * counts).sum(axis=0) / total
    variance = ((variances + (means - mean) ** 2) * counts).sum(axis=0) / total
    out = {
        "min": np.min(np.stack([s["min"] for s in stats_list]), axis=0),
        "max": np.max(np.stack([s["max"] for s in stats_list]), axis=0),
        "mean": mean,
        "std": np.sqrt(variance),
        "count": total,
    }
    for key in QUANTILE_KEYS:
        out[key] = (np.stack([s[key] for s in stats_list]) * counts).sum(axis=0) / total
    return out


def to_json(stats: Stats) -> dict[str, list]:
    """``stats`` as JSON lists (``stats.json``, the episodes parquet)."""
    return {k: np.asarray(v).tolist() for k, v in stats.items()}
