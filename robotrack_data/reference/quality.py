"""Consistency checks of a stereo tag observation and its pose: reprojection, epipolar geometry, depth.

Outlier reasons are tokens (joined with ``";"`` in the ``outlier_reason`` column):

* ``reproj_left`` / ``reproj_right``: that view's reprojection RMS above ``max_reproj_px``;
* ``epipolar``: the corners of the two views disagree with the stereo geometry by more than
  ``max_row_disparity_px`` (for a rectified rig: mean ``|v_left - v_right|``; otherwise the mean
  symmetric distance of the undistorted corners to their epipolar lines) — usually a wrong match;
* ``negative_depth``: a corner of the refined pose lies at or behind a camera's image plane;
* ``not_converged``: the least-squares refinement hit its evaluation limit.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from robotrack_data.camera import PinholeCamera, StereoRig
from robotrack_data.geometry import hat
from robotrack_data.reference.errors import RefError
from robotrack_data.reference.pnp import PoseEstimate

REASONS = ("reproj_left", "reproj_right", "epipolar", "negative_depth", "not_converged")


@dataclass(frozen=True)
class OutlierThresholds:
    """Limits beyond which a frame's pose is flagged (px)."""

    max_reproj_px: float = 1.5
    max_row_disparity_px: float = 2.0

    def __post_init__(self) -> None:
        for name in ("max_reproj_px", "max_row_disparity_px"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and np.isfinite(value) and value > 0):
                raise RefError(f"{name} must be a positive number of pixels, got {value!r}")


def is_rectified(rig: StereoRig, atol: float = 1e-9) -> bool:
    """Whether the pair is row-aligned: no distortion, identical rotation, baseline along x, equal fy, cy."""
    T = rig.T_right_left
    return (
        not rig.left.distorted
        and not rig.right.distorted
        and bool(np.allclose(T[:3, :3], np.eye(3), atol=atol))
        and abs(T[1, 3]) <= atol
        and abs(T[2, 3]) <= atol
        and bool(np.isclose(rig.left.fy, rig.right.fy, atol=atol))
        and bool(np.isclose(rig.left.cy, rig.right.cy, atol=atol))
    )


def row_disparity(corners_left: np.ndarray, corners_right: np.ndarray) -> float:
    """Mean ``|v_left - v_right|`` (px) over corresponding corners ``(4, 2)``."""
    return float(np.mean(np.abs(np.asarray(corners_left)[:, 1] - np.asarray(corners_right)[:, 1])))


def _undistort(camera: PinholeCamera, uv: np.ndarray) -> np.ndarray:
    if not camera.distorted:
        return np.asarray(uv, dtype=np.float64)
    pts = np.ascontiguousarray(uv, dtype=np.float64).reshape(-1, 1, 2)
    return cv2.undistortPoints(pts, camera.K, camera.D, P=camera.K).reshape(-1, 2)


def epipolar_error(rig: StereoRig, corners_left: np.ndarray, corners_right: np.ndarray) -> float:
    """Mean symmetric epipolar distance (px) of corresponding corners ``(4, 2)``.

    Equals :func:`row_disparity` for a rectified rig.
    """
    if is_rectified(rig):
        return row_disparity(corners_left, corners_right)
    R, t = rig.T_right_left[:3, :3], rig.T_right_left[:3, 3]
    F = np.linalg.inv(rig.right.K).T @ hat(t) @ R @ np.linalg.inv(rig.left.K)
    xl = np.column_stack([_undistort(rig.left, corners_left), np.ones(len(corners_left))])
    xr = np.column_stack([_undistort(rig.right, corners_right), np.ones(len(corners_right))])
    lines_r = xl @ F.T  # epipolar lines in the right image
    lines_l = xr @ F  # epipolar lines in the left image
    algebraic = np.abs(np.sum(xr * lines_r, axis=1))
    d_r = algebraic / np.hypot(lines_r[:, 0], lines_r[:, 1])
    d_l = algebraic / np.hypot(lines_l[:, 0], lines_l[:, 1])
    return float(np.mean(0.5 * (d_r + d_l)))


def outlier_reasons(pose: PoseEstimate, epipolar_px: float, thresholds: OutlierThresholds) -> list[str]:
    """The :data:`REASONS` that apply to ``pose`` (empty: an inlier). ``epipolar_px`` may be NaN (mono)."""
    reasons = [f"reproj_{view}" for view, rms in pose.reproj_rms_px.items() if not rms <= thresholds.max_reproj_px]
    if np.isfinite(epipolar_px) and epipolar_px > thresholds.max_row_disparity_px:
        reasons.append("epipolar")
    if not pose.min_depth_m > 0:
        reasons.append("negative_depth")
    if not pose.converged:
        reasons.append("not_converged")
    return reasons
