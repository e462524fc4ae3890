"""``T_ee_tag`` of a sequence: reference tag poses + known camera poses + forward kinematics.

Known ``T_cam_base`` comes from a synthetic ``truth.parquet`` (per frame) or a static calibration JSON
``{"T_cam_base": [[4 rows]]}`` (valid for the frames the user names, e.g. the static start).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robotrack_data.reference.ee_tag import EeTagFit, estimate_T_ee_tag
from robotrack_data.reference.errors import RefError
from robotrack_data.reference.stage import read_reference
from robotrack_data.robot import RobotModel
from robotrack_data.sequence import Sequence
from robotrack_data.tables import column_matrices, read_table
from robotrack_data.transform_json import read_transform_json


@dataclass(frozen=True)
class MountEstimate:
    T_ee_tag: np.ndarray
    fit: EeTagFit
    frames: tuple[int, ...]
    poses_source: str


def parse_frames(text: str, n_frames: int) -> list[int]:
    """``"all"``, or comma-separated indices and inclusive ranges (``"0-19,40"``), checked against ``n_frames``."""
    if text.strip() == "all":
        return list(range(n_frames))
    out: list[int] = []
    for part in text.split(","):
        part = part.strip()
        try:
            if "-" in part:
                a, b = (int(x) for x in part.split("-", 1))
                out.extend(range(a, b + 1))
            elif part:
                out.append(int(part))
        except ValueError as err:
            raise RefError(f"bad frame list {text!r}: use indices and ranges like 0-19,40 or 'all'") from err
    bad = [i for i in out if not 0 <= i < n_frames]
    if bad:
        raise RefError(f"frames {bad[:5]} out of range (the sequence has {n_frames} frames)")
    return sorted(set(out))


def known_camera_poses(path: Path, frames: list[int]) -> np.ndarray:
    """``T_cam_base`` ``(len(frames), 4, 4)`` from a truth table or a static calibration JSON."""
    path = Path(path)
    if path.suffix == ".parquet":
        truth = read_table(path, "truth")
        index = {int(i): k for k, i in enumerate(truth.column("frame_index").to_pylist())}
        missing = [i for i in frames if i not in index]
        if missing:
            raise RefError(f"{path}: no truth for frames {missing[:5]}")
        return column_matrices(truth, "T_cam_base")[[index[i] for i in frames]]
    T = read_transform_json(path, "T_cam_base")  # TransformFileError: the file and what is wrong with it
    return np.broadcast_to(T, (len(frames), 4, 4)).copy()


def sequence_T_base_ee(seq: Sequence, robot: RobotModel, frames: list[int]) -> np.ndarray:
    """Forward kinematics ``T_base_ee`` ``(len(frames), 4, 4)`` from the sequence's joint positions."""
    return robot.T_base_ee(seq.joint_positions_for(robot.joint_names)[frames])


def estimate_sequence_T_ee_tag(
    seq: Sequence, robot: RobotModel, poses: Path, frames: list[int], *, size_m: float
) -> MountEstimate:
    """Fit ``T_ee_tag`` over ``frames`` with a valid reference pose."""
    reference = read_reference(seq.path / "reference.parquet")
    valid = dict(zip(reference.column("frame_index").to_pylist(), reference.column("valid").to_pylist(), strict=True))
    used = [i for i in frames if valid.get(i)]
    if not used:
        raise RefError("none of the chosen frames has a valid reference tag pose")
    rows = {int(i): k for k, i in enumerate(reference.column("frame_index").to_pylist())}
    T_cam_tag = column_matrices(reference, "T_cam_tag")[[rows[i] for i in used]]
    T, fit = estimate_T_ee_tag(
        T_cam_tag, known_camera_poses(poses, used), sequence_T_base_ee(seq, robot, used), size_m=size_m
    )
    return MountEstimate(T, fit, tuple(used), str(poses))
