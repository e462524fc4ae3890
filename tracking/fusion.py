"""Fusing a forward and a reverse track of one sequence, frame by frame (``rtd fuse``).

Offline, every frame of a recording can be tracked twice: forward from the start calibration and in
reverse from the end one. The two fail differently: after a fast motion the forward run lags behind the
robot, the reverse run, which meets that motion the other way round, lags ahead of it, and a run that lost
the robot for a while is right again in the other direction. Per frame, :func:`fuse_tracks` takes the pose of
the run that is more confident there: the better quality flag (``converged`` over ``lagging`` over ``lost``,
:mod:`tracking.quality`), then a pose held at its run's start (:mod:`tracking.start_hold`: a still start, where
the given calibration is the better estimate than the masks' own optimum, which has the lower loss), then the
lower stereo Tversky loss (both runs fit the same masks, so their losses compare). The fused track records
where each frame came from (``fused_from``) and carries that run's diagnostics.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from robotrack_data import __version__
from robotrack_data.formats import TRACK_FORMAT, TRACK_FORMAT_VERSION
from robotrack_data.score.poses import DIAGNOSTICS, Track, poses_table, read_track, write_track
from tracking.errors import FusionError

__all__ = ["FusionError", "FusionResult", "choose_direction", "fuse_sequence_tracks", "fuse_tracks"]

_RANK = {"converged": 0, "lagging": 1, "lost": 2}


@dataclass(frozen=True)
class FusionResult:
    out_dir: Path
    n_frames: int
    from_forward: int
    from_reverse: int


def _column(track: Track, name: str) -> list[Any]:
    return track.table.column(name).to_pylist() if name in track.table.column_names else [None] * len(track.frame_index)


def choose_direction(
    quality: tuple[str | None, str | None],
    loss: tuple[float | None, float | None],
    held: tuple[bool | None, bool | None] = (None, None),
) -> int:
    """0 (forward) or 1 (reverse) for one frame: the better quality flag, then a held start (``held``: the
    runs' ``start_held``), then the lower loss; a missing value ranks last, ties go forward."""

    def key(k: int) -> tuple[int, int, float]:
        q, v = quality[k], loss[k]
        rank = _RANK.get(q, 3) if q is not None else 3
        return (rank, 0 if held[k] else 1, v if v is not None and math.isfinite(v) else math.inf)

    return 0 if key(0) <= key(1) else 1


def fuse_tracks(forward: Track, reverse: Track) -> tuple[np.ndarray, list[str], dict[str, list[Any]]]:
    """``(T_cam_base (N, 4, 4), fused_from (N,), diagnostics)`` of the per-frame choice between two tracks."""
    if forward.reverse or not reverse.reverse:
        raise FusionError("fuse a forward track with a reverse track (meta.json 'reverse': false, then true)")
    if not np.array_equal(forward.frame_index, reverse.frame_index):
        raise FusionError("the two tracks cover different frames (are they of the same sequence?)")
    if not np.array_equal(forward.stamp_ns, reverse.stamp_ns):
        raise FusionError("the two tracks have different frame stamps (are they of the same sequence?)")
    quality = (_column(forward, "quality"), _column(reverse, "quality"))
    loss = (_column(forward, "loss"), _column(reverse, "loss"))
    held = (_column(forward, "start_held"), _column(reverse, "start_held"))
    if all(v is None for v in loss[0] + loss[1]):
        raise FusionError("neither track has per-frame losses (imported tracks cannot be fused)")
    tracks = (forward, reverse)
    picks = [
        choose_direction((quality[0][i], quality[1][i]), (loss[0][i], loss[1][i]), (held[0][i], held[1][i]))
        for i in range(len(forward.frame_index))
    ]
    T = np.stack([tracks[k].T_cam_base[i] for i, k in enumerate(picks)])
    columns = {name: (_column(forward, name), _column(reverse, name)) for name in DIAGNOSTICS if name != "fused_from"}
    diagnostics = {name: [cols[k][i] for i, k in enumerate(picks)] for name, cols in columns.items()}
    fused_from = ["forward" if k == 0 else "reverse" for k in picks]
    return T, fused_from, diagnostics


def fuse_sequence_tracks(
    seq_path: str | Path, forward: str, reverse: str, name: str, *, force: bool = False
) -> FusionResult:
    """Fuse ``SEQ/tracks/<forward>`` and ``SEQ/tracks/<reverse>`` into ``SEQ/tracks/<name>``."""
    seq_path = Path(seq_path)
    runs = {}
    for label, run in (("forward", forward), ("reverse", reverse)):
        path = seq_path / "tracks" / run
        if not (path / "poses.parquet").is_file():
            raise FusionError(f"{path}: no track there (poses.parquet)")
        runs[label] = read_track(path)
    T, fused_from, diagnostics = fuse_tracks(runs["forward"], runs["reverse"])
    diagnostics["fused_from"] = fused_from
    table = poses_table(runs["forward"].frame_index, runs["forward"].stamp_ns, T, diagnostics)
    n_forward = fused_from.count("forward")
    meta = {
        "format": TRACK_FORMAT,
        "format_version": TRACK_FORMAT_VERSION,
        "tracker": "rtd fuse: per frame the better of a forward and a reverse track",
        "rtd_version": __version__,
        "reverse": False,
        "fused": {
            "forward": forward,
            "reverse": reverse,
            "rule": "the better quality flag (converged > lagging > lost), then the lower loss",
            "frames_from_forward": n_forward,
            "frames_from_reverse": len(fused_from) - n_forward,
        },
        "sources": {label: track.meta for label, track in runs.items()},
        "frames": len(fused_from),
    }
    forward_meta: Mapping[str, Any] = runs["forward"].meta
    for key in ("sequence", "robot", "occluders", "resolution", "render_size", "config"):  # what readers of a run use
        if key in forward_meta:
            meta[key] = forward_meta[key]
    out = write_track(seq_path / "tracks" / name, table, meta, force=force)
    return FusionResult(out, len(fused_from), n_forward, len(fused_from) - n_forward)
