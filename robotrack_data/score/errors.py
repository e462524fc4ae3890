"""Per-frame errors of a track: tracker-implied tag positions against the AprilTag reference.

``p_track = (T_cam_base @ T_base_ee(q) @ T_ee_tag)[:3, 3]`` is where the track puts the tag centre in the
left camera optical frame; ``p_ref`` is the translation of the reference ``T_cam_tag``. The signed error is
``err = p_track - p_ref`` (x horizontal, y vertical (down), z depth), in metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robotrack_data.geometry import rotation_angle_deg
from robotrack_data.robot import RobotModel
from robotrack_data.score.exceptions import ScoreError
from robotrack_data.sequence import Sequence


@dataclass(frozen=True)
class FrameErrors:
    """Per-frame errors, arrays of length N (NaN where the reference is not valid)."""

    frame_index: np.ndarray
    stamp_ns: np.ndarray
    valid: np.ndarray
    p_track: np.ndarray
    p_ref: np.ndarray
    err: np.ndarray
    err_3d: np.ndarray
    trans_err_m: np.ndarray | None = None
    rot_err_deg: np.ndarray | None = None

    def columns(self) -> dict[str, object]:
        """The ``errors`` table columns (``schemas/errors.json``)."""
        n = len(self.frame_index)
        return {
            "frame_index": self.frame_index,
            "stamp_ns": self.stamp_ns,
            "valid": self.valid,
            "p_track": self.p_track,
            "p_ref": self.p_ref,
            "err": self.err,
            "err_3d": self.err_3d,
            "trans_err_m": [None] * n if self.trans_err_m is None else self.trans_err_m,
            "rot_err_deg": [None] * n if self.rot_err_deg is None else self.rot_err_deg,
        }


def batched_T_base_ee(seq: Sequence, robot: RobotModel) -> np.ndarray:
    """``T_base_ee`` (N, 4, 4) for every frame of ``seq`` in one batched forward-kinematics call."""
    return robot.T_base_ee(seq.joint_positions_for(robot.joint_names))


def tag_positions(T_cam_base: np.ndarray, T_base_ee: np.ndarray, T_ee_tag: np.ndarray) -> np.ndarray:
    """Tag centres (N, 3) in the camera frame implied by the track: ``(T_cam_base T_base_ee T_ee_tag)[:3, 3]``."""
    T_cam_ee = T_cam_base @ T_base_ee
    return T_cam_ee[:, :3, :3] @ T_ee_tag[:3, 3] + T_cam_ee[:, :3, 3]


def pose_errors(T_est: np.ndarray, T_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Translation error (m) and geodesic rotation error (deg) between two (N, 4, 4) pose series."""
    trans = np.linalg.norm(T_est[..., :3, 3] - T_ref[..., :3, 3], axis=-1)
    return trans, np.asarray(rotation_angle_deg(T_est[..., :3, :3], T_ref[..., :3, :3]), dtype=np.float64)


def frame_errors(
    frame_index: np.ndarray,
    stamp_ns: np.ndarray,
    T_cam_base: np.ndarray,
    T_base_ee: np.ndarray,
    T_ee_tag: np.ndarray,
    T_cam_tag: np.ndarray,
    valid: np.ndarray,
    T_cam_base_truth: np.ndarray | None = None,
) -> FrameErrors:
    """Per-frame errors from aligned arrays (all indexed like ``frame_index``)."""
    n = len(frame_index)
    for name, arr in (("T_cam_base", T_cam_base), ("T_base_ee", T_base_ee), ("T_cam_tag", T_cam_tag)):
        if np.shape(arr) != (n, 4, 4):
            raise ScoreError(f"{name}: expected shape ({n}, 4, 4), got {np.shape(arr)}")
    if np.shape(T_ee_tag) != (4, 4):
        raise ScoreError(f"T_ee_tag: expected a 4x4 matrix, got shape {np.shape(T_ee_tag)}")
    valid = np.asarray(valid, dtype=bool)
    p_track = tag_positions(T_cam_base, T_base_ee, T_ee_tag)
    p_ref = np.where(valid[:, None], T_cam_tag[:, :3, 3], np.nan)
    err = p_track - p_ref
    trans = rot = None
    if T_cam_base_truth is not None:
        trans, rot = pose_errors(T_cam_base, T_cam_base_truth)
    return FrameErrors(
        frame_index=np.asarray(frame_index, dtype=np.int64),
        stamp_ns=np.asarray(stamp_ns, dtype=np.int64),
        valid=valid,
        p_track=p_track,
        p_ref=p_ref,
        err=err,
        err_3d=np.linalg.norm(err, axis=1),
        trans_err_m=trans,
        rot_err_deg=rot,
    )
