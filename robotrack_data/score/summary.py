"""Statistics of per-frame errors and static endpoint errors, as in the paper's Tables 1 and 2.

Inputs are in SI units (metres, degrees for rotations); every statistic is reported in centimetres (keys
end in ``_cm``) or degrees (``_deg``). Standard deviations are population deviations (``ddof=0``).
Percentages: ``pct_below_1cm`` counts errors strictly below 1 cm, ``pct_above_5cm`` strictly above 5 cm.
The bias ratio of an axis is ``|mean signed error| / mean absolute error``: 1 for a constant offset, near 0
for errors symmetric about zero.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from robotrack_data.score.exceptions import ScoreError

AXES = ("x", "y", "z")
RECALL_MAX_CM = 5.0
RECALL_STEP_CM = 0.1


def _f(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _pct(mask: np.ndarray) -> float:
    return 100.0 * float(np.mean(mask)) if mask.size else float("nan")


def recall_curve(err_3d_cm: np.ndarray, max_cm: float = RECALL_MAX_CM, step_cm: float = RECALL_STEP_CM) -> dict:
    """Fraction of frames with 3D error <= t for t in [0, max_cm] (``step_cm`` steps) and its normalised area."""
    thresholds = np.round(np.arange(0.0, max_cm + step_cm / 2, step_cm), 10)
    e = np.sort(np.asarray(err_3d_cm, dtype=np.float64))
    if e.size == 0:
        return {"thresholds_cm": thresholds.tolist(), "recall": [None] * len(thresholds), "auc": None}
    recall = np.searchsorted(e, thresholds, side="right") / e.size
    auc = float(np.sum((recall[1:] + recall[:-1]) * np.diff(thresholds)) / 2 / (thresholds[-1] - thresholds[0]))
    return {"thresholds_cm": thresholds.tolist(), "recall": recall.tolist(), "auc": auc}


def position_stats(err_m: np.ndarray) -> dict[str, Any]:
    """Statistics (cm) of signed per-frame position errors ``err_m`` (N, 3) in metres; NaN rows are skipped."""
    err_m = np.asarray(err_m, dtype=np.float64)
    if err_m.ndim != 2 or err_m.shape[1] != 3:
        raise ScoreError(f"position errors must have shape (N, 3), got {err_m.shape}")
    e = 100.0 * err_m[np.all(np.isfinite(err_m), axis=1)]
    d = np.linalg.norm(e, axis=1)
    n = len(d)
    out: dict[str, Any] = {"n": n}
    if n == 0:
        out["err_3d"] = None
        out["axes"] = {a: None for a in AXES}
        out["recall"] = recall_curve(d)
        return out
    out["err_3d"] = {
        "mean_cm": float(d.mean()),
        "std_cm": float(d.std()),
        "median_cm": float(np.median(d)),
        "rmse_cm": float(np.sqrt(np.mean(d**2))),
        "min_cm": float(d.min()),
        "max_cm": float(d.max()),
        "pct_below_1cm": _pct(d < 1.0),
        "pct_above_5cm": _pct(d > 5.0),
    }
    axes = {}
    for k, axis in enumerate(AXES):
        s = e[:, k]
        a = np.abs(s)
        mae = float(a.mean())
        axes[axis] = {
            "mae_cm": mae,
            "abs_std_cm": float(a.std()),
            "max_abs_cm": float(a.max()),
            "pct_below_1cm": _pct(a < 1.0),
            "pct_above_5cm": _pct(a > 5.0),
            "bias_cm": float(s.mean()),
            "signed_std_cm": float(s.std()),
            "bias_ratio": _f(abs(s.mean()) / mae) if mae > 0 else None,
        }
    out["axes"] = axes
    out["recall"] = recall_curve(d)
    return out


def pooled_stats(errs_m: Sequence[np.ndarray]) -> dict[str, Any]:
    """:func:`position_stats` over the frames of several runs pooled together."""
    arrays = [np.asarray(e, dtype=np.float64).reshape(-1, 3) for e in errs_m]
    return position_stats(np.concatenate(arrays) if arrays else np.empty((0, 3)))


def direction_stats(forward: Sequence[np.ndarray], reverse: Sequence[np.ndarray]) -> dict[str, Any]:
    """Forward, reverse and combined (the frames of both pooled) statistics of per-frame errors."""
    return {
        "forward": pooled_stats(forward),
        "reverse": pooled_stats(reverse),
        "combined": pooled_stats([*forward, *reverse]),
    }


def endpoint_error(T_track: np.ndarray, T_ref: np.ndarray) -> dict[str, float]:
    """Static endpoint error of one pose: translation (cm) and geodesic rotation (deg)."""
    from robotrack_data.score.errors import pose_errors

    trans, rot = pose_errors(np.asarray(T_track)[None], np.asarray(T_ref)[None])
    return {"trans_cm": 100.0 * float(trans[0]), "rot_deg": float(rot[0])}


def static_stats(endpoints: Sequence[Mapping[str, float]]) -> dict[str, Any]:
    """Mean, std, min, max of static endpoint errors over runs (Table 1): translation cm, rotation deg."""
    out: dict[str, Any] = {"n": len(endpoints)}
    for key in ("trans_cm", "rot_deg"):
        v = np.array([float(e[key]) for e in endpoints], dtype=np.float64)
        out[key] = (
            {"mean": float(v.mean()), "std": float(v.std()), "min": float(v.min()), "max": float(v.max())}
            if v.size
            else None
        )
    return out


QUALITY_FLAGS = ("converged", "lagging", "lost")


def quality_stats(err_m: np.ndarray, valid: np.ndarray, flags: np.ndarray) -> dict[str, Any]:
    """The 3D error (cm) of the valid frames by the tracker's per-frame quality flag (``poses.parquet`` column
    ``quality``): for each flag the frame count and, where it has frames, mean, median, max, % < 1 cm and
    % > 5 cm; frames without a flag count as ``unflagged``."""
    out: dict[str, Any] = {}
    labels = np.array([f if f is not None else "unflagged" for f in flags], dtype=object)
    for flag in (*QUALITY_FLAGS, "unflagged"):
        pick = valid & (labels == flag)
        if flag == "unflagged" and not pick.any():
            continue
        stats = position_stats(np.asarray(err_m)[pick])["err_3d"]
        out[flag] = {"n": int(pick.sum()), "n_all": int(np.count_nonzero(labels == flag))}
        if stats is not None:
            out[flag].update(
                {k: stats[k] for k in ("mean_cm", "median_cm", "max_cm", "pct_below_1cm", "pct_above_5cm")}
            )
    return out


def _cell(x: Any, fmt: str = "{:.2f}") -> str:
    return "–" if x is None else fmt.format(x)


def summary_markdown(summary: Mapping[str, Any]) -> str:
    """``summary.md``: the run's counts, dynamic error table (cm), static endpoint error."""
    s = summary["dynamic"]
    lines = [
        f"# Score of track `{summary['track']}` on `{summary['sequence']}`",
        "",
        f"Frames: {summary['n_valid']} valid of {summary['n_frames']} (valid reference tag pose); "
        f"reverse run: {'yes' if summary['reverse'] else 'no'}.",
        "",
        "## Dynamic error (tracker-implied tag position − reference), cm",
        "",
        "| axis | MAE μ | σ | max | % < 1 cm | % > 5 cm | bias (signed mean) | bias ratio |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for axis in AXES:
        a = (s["axes"] or {}).get(axis)
        if a is None:
            lines.append(f"| {axis} | – | – | – | – | – | – | – |")
            continue
        lines.append(
            f"| {axis} | {_cell(a['mae_cm'])} | {_cell(a['abs_std_cm'])} | {_cell(a['max_abs_cm'])} | "
            f"{_cell(a['pct_below_1cm'], '{:.1f}')} | {_cell(a['pct_above_5cm'], '{:.1f}')} | "
            f"{_cell(a['bias_cm'], '{:+.2f}')} | {_cell(a['bias_ratio'], '{:.0%}')} |"
        )
    d = s["err_3d"]
    if d is None:
        lines.append("| 3D | – | – | – | – | – | | |")
    else:
        lines.append(
            f"| 3D | {_cell(d['mean_cm'])} | {_cell(d['std_cm'])} | {_cell(d['max_cm'])} | "
            f"{_cell(d['pct_below_1cm'], '{:.1f}')} | {_cell(d['pct_above_5cm'], '{:.1f}')} | | |"
        )
        lines += [
            "",
            f"3D: median {d['median_cm']:.2f} cm, RMSE {d['rmse_cm']:.2f} cm, min {d['min_cm']:.2f} cm; "
            f"recall area 0–{RECALL_MAX_CM:g} cm: {_cell(s['recall']['auc'], '{:.3f}')}.",
        ]
    lines += ["", "## Static endpoint error", ""]
    st = summary.get("static")
    if st is None:
        lines.append("No static reference (`static_ref` or `truth`: rtd score --static-ref FILE or --truth FILE).")
    else:
        lines.append(
            f"Frame {st['frame_index']} against {st['against']}: translation {st['trans_cm']:.2f} cm, "
            f"rotation {st['rot_deg']:.2f}°."
        )
    bq = summary.get("by_quality")
    if bq:
        lines += [
            "",
            "## 3D error by the tracker's quality flag, cm",
            "",
            "| flag | valid frames (of all) | mean | median | max | % < 1 cm | % > 5 cm |",
            "|---|---|---|---|---|---|---|",
        ]
        for flag, q in bq.items():
            lines.append(
                f"| {flag} | {q['n']} ({q['n_all']}) | {_cell(q.get('mean_cm'))} | {_cell(q.get('median_cm'))} | "
                f"{_cell(q.get('max_cm'))} | {_cell(q.get('pct_below_1cm'), '{:.1f}')} | "
                f"{_cell(q.get('pct_above_5cm'), '{:.1f}')} |"
            )
    pe = summary.get("pose_vs_truth")
    if pe is not None:
        lines += [
            "",
            "## T_cam_base against the ground truth",
            "",
            f"Translation mean {pe['trans_mean_cm']:.2f} cm (max {pe['trans_max_cm']:.2f} cm); "
            f"rotation mean {pe['rot_mean_deg']:.2f}° (max {pe['rot_max_deg']:.2f}°) over {pe['n']} frames.",
        ]
    return "\n".join(lines) + "\n"
