"""The scoring stage: import / export tracks, score a track of a sequence into ``scores/<run>/``.

``scores/<run>/`` holds ``errors.parquet`` (``schemas/errors.json``), ``summary.json`` (statistics in cm
and degrees, see :mod:`robotrack_data.score.summary`) and ``summary.md``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from robotrack_data import __version__
from robotrack_data.atomic import atomic_dir, check_output, write_bytes_atomic
from robotrack_data.formats import SCORE_SUMMARY_FORMAT_VERSION, TRACK_FORMAT_VERSION
from robotrack_data.reference import read_reference, read_T_ee_tag
from robotrack_data.robot import RobotModel
from robotrack_data.score.errors import FrameErrors, batched_T_base_ee, frame_errors
from robotrack_data.score.exceptions import ScoreError
from robotrack_data.score.poses import (
    RIGID_ATOL,
    import_poses,
    poses_table,
    read_track,
    rigid,
    tum_text,
    write_track,
)
from robotrack_data.score.summary import endpoint_error, position_stats, quality_stats, summary_markdown
from robotrack_data.sequence import Sequence
from robotrack_data.sidecars import write_sidecar
from robotrack_data.tables import column_matrices, read_table, write_table
from robotrack_data.transform_json import read_transform_json


def _frame_index(seq: Sequence) -> np.ndarray:
    return seq.frames_table.column("frame_index").to_numpy()


def import_track(
    seq: Sequence,
    fmt: str,
    src: str | os.PathLike[str],
    run: str,
    *,
    reverse: bool = False,
    invert: bool = False,
    tolerance_ns: int = 5_000_000,
    force: bool = False,
) -> Path:
    """Import foreign poses as ``seq/tracks/<run>/`` (poses.parquet + meta.json); returns the folder."""
    if not run or "/" in run or run.startswith("."):
        raise ScoreError(f"bad run name {run!r}: a plain folder name is needed")
    out = check_output(seq.path / "tracks" / run, force=force)
    frame_index, stamps = _frame_index(seq), seq.stamps_ns
    T = import_poses(fmt, src, frame_index, stamps, invert=invert, tolerance_ns=tolerance_ns)
    meta = {
        "format": fmt,
        "format_version": TRACK_FORMAT_VERSION,
        "source": str(Path(src).resolve()),
        "reverse": bool(reverse),
        "inverted": bool(invert),
        "sequence": seq.name,
        "n_frames": len(frame_index),
        "rtd_version": __version__,
    }
    return write_track(out, poses_table(frame_index, stamps, T), meta, force=force)


def export_track(seq: Sequence, run: str, fmt: str, out: str | os.PathLike[str], *, force: bool = False) -> Path:
    """Write a track of ``seq`` as a TUM trajectory (for evo)."""
    if fmt != "tum":
        raise ScoreError(f"unknown export format {fmt!r} (known: tum)")
    out = check_output(out, force=force)
    track = read_track(seq.path / "tracks" / run)
    write_bytes_atomic(out, tum_text(track.stamp_ns, track.T_cam_base).encode(), replace=force)
    return out


def read_static_ref(path: str | os.PathLike[str]) -> np.ndarray:
    """``T_cam_base`` (4, 4) from a static calibration JSON ``{"T_cam_base": 4x4}``."""
    T = read_transform_json(path, "T_cam_base", atol=RIGID_ATOL)  # TransformFileError: the file, what is wrong
    return rigid(T, f"{path}: T_cam_base")


@dataclass(frozen=True)
class ScoreResult:
    errors: FrameErrors
    summary: dict[str, Any]


def score_track(
    seq: Sequence,
    run: str,
    ee_tag: str | os.PathLike[str],
    robot: RobotModel,
    *,
    truth: str | os.PathLike[str] | None = None,
    static_ref: str | os.PathLike[str] | None = None,
) -> ScoreResult:
    """Per-frame errors and the summary of ``seq/tracks/<run>`` against ``seq/reference.parquet``."""
    ref_path = seq.path / "reference.parquet"
    if not ref_path.is_file():
        raise ScoreError(f"{ref_path} is missing: run `rtd reference {seq.path}` first")
    T_ee_tag = read_T_ee_tag(ee_tag)
    track = read_track(seq.path / "tracks" / run)
    frame_index = _frame_index(seq)
    n = len(frame_index)
    if len(track.frame_index) != n or not np.array_equal(np.sort(track.frame_index), frame_index):
        raise ScoreError(
            f"track {run!r} has {len(track.frame_index)} frames, the sequence {n}: "
            "a track needs exactly the sequence's frames"
        )
    order = np.argsort(track.frame_index, kind="stable")
    T_cam_base = track.T_cam_base[order]

    reference = read_reference(ref_path)
    ref_index = reference.column("frame_index").to_numpy()
    if not np.array_equal(ref_index, frame_index):
        raise ScoreError(f"{ref_path} has {len(ref_index)} frames, the sequence {n}: rerun `rtd reference --force`")
    T_cam_tag = column_matrices(reference, "T_cam_tag")
    valid = np.asarray(reference.column("valid").to_pylist(), dtype=bool)

    T_truth = None
    if truth is not None:
        table = read_table(truth, "truth")
        rows = {int(i): k for k, i in enumerate(table.column("frame_index").to_numpy())}
        missing = [int(i) for i in frame_index if int(i) not in rows]
        if missing:
            raise ScoreError(f"{truth}: no truth for {len(missing)} frames (first: {missing[:5]})")
        T_truth = column_matrices(table, "T_cam_base")[[rows[int(i)] for i in frame_index]]

    errors = frame_errors(
        frame_index, seq.stamps_ns, T_cam_base, batched_T_base_ee(seq, robot), T_ee_tag, T_cam_tag, valid, T_truth
    )

    final = 0 if track.reverse else n - 1
    static = None
    if static_ref is not None:
        static = {**endpoint_error(T_cam_base[final], read_static_ref(static_ref)), "against": str(static_ref)}
    elif T_truth is not None:
        static = {**endpoint_error(T_cam_base[final], T_truth[final]), "against": str(truth)}
    if static is not None:
        static["frame_index"] = int(frame_index[final])

    pose_vs_truth = None
    if errors.trans_err_m is not None and errors.rot_err_deg is not None:
        pose_vs_truth = {
            "n": n,
            "trans_mean_cm": 100.0 * float(errors.trans_err_m.mean()),
            "trans_max_cm": 100.0 * float(errors.trans_err_m.max()),
            "rot_mean_deg": float(errors.rot_err_deg.mean()),
            "rot_max_deg": float(errors.rot_err_deg.max()),
        }
    by_quality = None
    if "quality" in track.table.column_names:
        flags = np.asarray(track.table.column("quality").to_pylist(), dtype=object)[order]
        by_quality = quality_stats(errors.err, valid, flags)
    summary = {
        "sequence": seq.name,
        "track": run,
        "reverse": track.reverse,
        "track_meta": track.meta,
        "n_frames": n,
        "n_valid": int(valid.sum()),
        "ee_tag": str(ee_tag),
        "robot": robot.name,
        "dynamic": position_stats(errors.err[valid]),
        "static": static,
        "pose_vs_truth": pose_vs_truth,
        "by_quality": by_quality,
        "rtd_version": __version__,
    }
    return ScoreResult(errors, summary)


def write_score(out: str | os.PathLike[str], result: ScoreResult, *, force: bool = False, plots: bool = False) -> Path:
    """Write ``errors.parquet``, ``summary.json`` and ``summary.md`` into the folder ``out`` atomically.

    With ``plots``: also ``positions.png`` (per-axis track and reference tag positions over frames) and
    ``cdf.png`` (the 3D error CDF).
    """
    out = Path(out)
    with atomic_dir(out, force=force) as tmp:
        write_table(tmp / "errors.parquet", "errors", result.errors.columns())
        summary = {"format_version": SCORE_SUMMARY_FORMAT_VERSION, **result.summary}
        write_sidecar(tmp / "summary.json", summary, "score_summary")
        (tmp / "summary.md").write_text(summary_markdown(result.summary))
        if plots:
            from robotrack_data.score.plots import plot_cdf, plot_positions

            e = result.errors
            title = f"{result.summary['track']} on {result.summary['sequence']}"
            plot_positions(e, tmp / "positions.png", title=title)
            plot_cdf({result.summary["track"]: 100 * e.err_3d[e.valid]}, tmp / "cdf.png")
    return out
