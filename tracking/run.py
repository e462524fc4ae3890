"""Tracking a whole sequence: masks in, ``tracks/<run>/poses.parquet`` + ``meta.json`` out.

Masks are 8-bit probabilities indexed by ``frame_index`` (any resolution): PNG folders ``DIR/left/``,
``DIR/right/`` or mask videos ``DIR/left.mp4``, ``DIR/right.mp4`` (:mod:`tracking.masks`).
``resolution="full"`` renders at the sequence's image size (masks are
resized to it); ``"low"`` renders at the masks' size (the cameras are rescaled, pixel centres respected).
A ``reverse`` run plays the sequence backwards from the last frame; its rows still carry the sequence's own
``frame_index``. The initial pose file is JSON ``{"T_cam_base": [[4 rows]]}``, a roboreg-style 4x4
``.npy`` / ``.csv`` holding ``T_cam_base``, or a synthetic ``truth.parquet`` (the calibrated start: its first
frame, or its last for a reverse run).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from robotrack_data import __version__
from robotrack_data.errors import RtdError
from robotrack_data.geometry import TransformError, check_transform
from robotrack_data.robot import RobotModel
from robotrack_data.score.poses import DIAGNOSTICS, poses_table, write_track
from robotrack_data.sequence import Sequence
from robotrack_data.tables import column_matrices, read_table
from robotrack_data.transform_json import TransformFileError, read_transform_json
from tracking.masks import MaskError, open_masks
from tracking.tracker import StereoTracker, TrackerConfig

Resolution = Literal["full", "low"]
ProgressFn = Callable[[int, int], None]


class TrackError(RtdError):
    """Bad input to the tracker (masks, initial pose, cameras)."""


@dataclass(frozen=True)
class TrackRunResult:
    out_dir: Path
    n_frames: int
    seconds: float
    regimes: dict[str, int]
    held: int

    @property
    def fps(self) -> float:
        return self.n_frames / self.seconds if self.seconds > 0 else float("nan")


def read_init(path: str | Path, *, reverse: bool = False) -> np.ndarray:
    """``T_cam_base`` (4, 4) from JSON ``{"T_cam_base": ...}``, a 4x4 ``.npy`` / ``.csv``, or a synthetic
    ``truth.parquet`` (its first frame; the last one for a reverse run)."""
    path = Path(path)
    if path.suffix == ".parquet":
        T_all = column_matrices(read_table(path, "truth"), "T_cam_base")
        return T_all[-1 if reverse else 0]
    if path.suffix not in (".npy", ".csv"):
        try:
            return read_transform_json(path, "T_cam_base")
        except TransformFileError as err:
            raise TrackError(str(err)) from err
    try:
        T = np.load(path) if path.suffix == ".npy" else np.loadtxt(path, delimiter=",")
    except (OSError, ValueError) as err:
        raise TrackError(f"{path}: cannot read an initial T_cam_base ({err})") from err
    try:
        return check_transform(np.asarray(T, dtype=np.float64), f"{path}: T_cam_base", atol=1e-6)
    except TransformError as err:
        raise TrackError(str(err)) from err


def track_sequence(
    seq: Sequence,
    masks: str | Path,
    T_init: np.ndarray,
    robot: RobotModel,
    config: TrackerConfig,
    *,
    name: str,
    reverse: bool = False,
    resolution: Resolution = "full",
    force: bool = False,
    progress: ProgressFn | None = None,
) -> TrackRunResult:
    """Track every frame of ``seq`` and write ``seq/tracks/<name>/``."""
    t0 = time.perf_counter()
    try:
        source = open_masks(masks)
        mask_size = source.size()
    except MaskError as err:
        raise TrackError(str(err)) from err
    rig = seq.rig()
    if rig.left.distorted or rig.right.distorted:
        raise TrackError("the tracker renders pinhole cameras: the sequence's images must be rectified")
    n = len(seq)
    if resolution == "low":
        rig = rig.scaled(*mask_size)
    elif resolution != "full":
        raise TrackError(f"unknown resolution {resolution!r}; use full or low")
    size = (rig.left.width, rig.left.height)
    q = seq.joint_positions_for(robot.joint_names)
    order = range(n - 1, -1, -1) if reverse else range(n)
    tracker = StereoTracker(robot, rig, T_init, config)
    diagnostics: dict[str, list] = {k: [None] * n for k in DIAGNOSTICS}
    poses = np.empty((n, 4, 4))
    held = 0
    for k, i in enumerate(order):
        try:
            seg_left, seg_right = source.read("left", i, size), source.read("right", i, size)
        except MaskError as err:
            raise TrackError(str(err)) from err
        r = tracker.step(seg_left, seg_right, q[i])
        poses[i] = r.T_cam_base
        for key in diagnostics:
            diagnostics[key][i] = getattr(r, key)
        held += r.held
        if progress is not None:
            progress(k + 1, n)
    source.close()
    diagnostics["loss"] = [None if not np.isfinite(v) else v for v in diagnostics["loss"]]
    table = poses_table(np.arange(n), seq.stamps_ns, poses, diagnostics)
    seconds = time.perf_counter() - t0
    meta = {
        "format": "rtd-track",
        "tracker": "rtd stereo differentiable rendering",
        "rtd_version": __version__,
        "sequence": str(seq.path),
        "reverse": reverse,
        "resolution": resolution,
        "render_size": list(size),
        "masks": str(masks),
        "config": asdict(config),
        "robot": robot.describe(),
        "T_cam_base_init": np.asarray(T_init).tolist(),
        "frames": n,
        "held_frames": held,
        "seconds": seconds,
    }
    out = write_track(seq.path / "tracks" / name, table, meta, force=force)
    regimes: dict[str, int] = {}
    for reg in diagnostics["regime"]:
        regimes[reg] = regimes.get(reg, 0) + 1
    return TrackRunResult(out, n, seconds, regimes, held)
