"""Plots of scores (matplotlib Agg, PNG): positions against the reference, error CDFs, violins.

Values are shown in centimetres. matplotlib is imported only when a plot is made, and pyplot never: figures
are drawn on the Agg canvas whatever the caller's backend.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from robotrack_data.atomic import atomic_path
from robotrack_data.score.errors import FrameErrors

VIOLIN_CLIP_CM = 15.0


def _subplots(*args: int, **kwargs: Any) -> tuple[Any, Any]:
    """A figure on matplotlib's Agg canvas (no pyplot: the caller's backend and figure list stay untouched)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=kwargs.pop("figsize", None))
    return fig, fig.subplots(*args, **kwargs)


def _save(fig: Any, path: Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120, bbox_inches="tight")
    return path


def plot_positions(errors: FrameErrors, path: str | Path, *, title: str = "") -> Path:
    """Per axis (x horizontal, y vertical, z depth): tracker-implied and reference tag position over frames."""
    fig, axes = _subplots(3, 1, figsize=(9, 7), sharex=True)
    for k, (ax, name) in enumerate(zip(axes, ("x (horizontal)", "y (vertical)", "z (depth)"), strict=True)):
        ax.plot(errors.frame_index, 100 * errors.p_track[:, k], label="track", lw=1.2)
        ax.plot(errors.frame_index, 100 * errors.p_ref[:, k], ".", label="reference (valid)", ms=3)
        ax.set_ylabel(f"{name} cm")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("frame index")
    if title:
        axes[0].set_title(title)
    return _save(fig, Path(path))


def plot_cdf(err_3d_cm: Mapping[str, np.ndarray], path: str | Path, *, max_cm: float = 5.0) -> Path:
    """Empirical CDF of the 3D error (cm) of one or more runs / methods."""
    fig, ax = _subplots(figsize=(6, 4))
    for label, values in err_3d_cm.items():
        v = np.sort(np.asarray(values, dtype=np.float64)[np.isfinite(values)])
        if v.size:
            ax.step(v, np.arange(1, v.size + 1) / v.size, where="post", label=f"{label} (n={v.size})")
    ax.set_xlim(0, max_cm)
    ax.set_ylim(0, 1)
    ax.axvline(1.0, color="grey", ls=":", lw=1)
    ax.set_xlabel("3D error cm")
    ax.set_ylabel("fraction of frames")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    return _save(fig, Path(path))


def plot_violin(err_3d_cm: Mapping[str, np.ndarray], path: str | Path, *, clip_cm: float = VIOLIN_CLIP_CM) -> Path:
    """Violins of the 3D error (cm) per method, values clipped at ``clip_cm``."""
    labels, data = [], []
    for label, values in err_3d_cm.items():
        v = np.asarray(values, dtype=np.float64)
        v = v[np.isfinite(v)]
        if v.size:
            labels.append(label)
            data.append(np.minimum(v, clip_cm))
    fig, ax = _subplots(figsize=(1.6 * max(len(data), 2) + 2, 4))
    if data:
        ax.violinplot(data, showmeans=True, showextrema=True)
        ax.set_xticks(range(1, len(labels) + 1), labels)
    ax.set_ylim(0, clip_cm)
    ax.set_ylabel(f"3D error cm (clipped at {clip_cm:g})")
    ax.grid(alpha=0.3, axis="y")
    return _save(fig, Path(path))


REGIME_COLORS = {"stable": "#2ca02c", "rotation": "#ff7f0e", "translation": "#1f77b4"}


def _regime_spans(frame_index: np.ndarray, regimes: list[str | None]) -> list[tuple[float, float, str]]:
    """Contiguous runs of one regime as ``(first - 0.5, last + 0.5, regime)`` in frame-index units."""
    spans: list[tuple[float, float, str]] = []
    for i, reg in zip(frame_index.tolist(), regimes, strict=True):
        if reg is None:
            continue
        if spans and spans[-1][2] == reg and spans[-1][1] == i - 0.5:
            spans[-1] = (spans[-1][0], i + 0.5, reg)
        else:
            spans.append((i - 0.5, i + 0.5, reg))
    return spans


def plot_error_over_time(
    errors: FrameErrors, path: str | Path, *, regimes: list[str | None] | None = None, title: str = ""
) -> Path:
    """3D error and signed per-axis error (cm, tracker − reference) over frames, motion regimes shaded.

    ``regimes`` (one per frame of ``errors``, e.g. the ``regime`` column of ``poses.parquet``: stable / rotation /
    translation, None where unknown) shade the frames' background; frames without a valid reference are gaps.
    """
    from matplotlib.patches import Patch

    fi = np.asarray(errors.frame_index)
    if regimes is not None and len(regimes) != len(fi):
        raise ValueError(f"regimes: expected {len(fi)} values, got {len(regimes)}")
    fig, axes = _subplots(2, 1, figsize=(9, 5.5), sharex=True)
    spans = _regime_spans(fi, list(regimes)) if regimes is not None else []
    for ax in axes:
        for lo, hi, reg in spans:
            ax.axvspan(lo, hi, color=REGIME_COLORS.get(reg, "#999999"), alpha=0.15, lw=0)
        ax.grid(alpha=0.3)
    axes[0].plot(fi, 100 * errors.err_3d, "-o", color="black", ms=3, lw=1.2, label="3D error")
    axes[0].set_ylabel("3D error cm")
    axes[0].set_ylim(bottom=0)
    for k, name in enumerate(("x", "y", "z")):
        axes[1].plot(fi, 100 * errors.err[:, k], "-", lw=1.1, marker=".", ms=3, label=name)
    axes[1].axhline(0.0, color="grey", lw=0.8)
    axes[1].set_ylabel("signed error cm")
    axes[1].set_xlabel("frame index")
    axes[1].legend(loc="best", fontsize=8, ncol=3)
    present = [r for r in REGIME_COLORS if any(s[2] == r for s in spans)]
    present += sorted({s[2] for s in spans} - set(REGIME_COLORS))
    if present:
        handles = [Patch(color=REGIME_COLORS.get(r, "#999999"), alpha=0.3, label=r) for r in present]
        axes[0].legend(handles=[*axes[0].get_legend_handles_labels()[0], *handles], loc="best", fontsize=8)
    else:
        axes[0].legend(loc="best", fontsize=8)
    if title:
        axes[0].set_title(title)
    return _save(fig, Path(path))
