"""The tag mount ``T_ee_tag`` (end-effector link <- tag frame) from tag poses, ``T_cam_base`` and FK.

Model, per frame ``i``: ``T_cam_tag_i ≈ T_cam_base_i @ T_base_ee_i @ T_ee_tag`` (``T_cam_tag`` from
the stereo-PnP reference, ``T_cam_base`` from a static calibration or synthetic truth, ``T_base_ee``
from forward kinematics). Each frame gives a direct estimate ``inv(T_cam_base_i @ T_base_ee_i) @
T_cam_tag_i``; their closed-form average (rotation: chordal L2 mean, the SVD projection of the summed
rotation matrices, equivalent to the quaternion eigenvector mean for small spreads; translation: mean, or
median when ``robust``) starts a ``scipy.optimize.least_squares`` refinement on the 3-D residuals of the
four tag corners in the camera frame (metres), with a ``soft_l1`` loss of scale ``f_scale_m`` when
``robust``.

The JSON file (:func:`write_T_ee_tag`) is ``{"T_ee_tag": [[4 rows]], "residuals": {...}, ...}``.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from robotrack_data.formats import EE_TAG_FORMAT, EE_TAG_FORMAT_VERSION
from robotrack_data.geometry import axis_angle_to_matrix, check_transform, invert, rotation_angle_deg
from robotrack_data.reference.errors import RefError
from robotrack_data.reference.params import tag_object_points
from robotrack_data.transform_json import TransformFileError, read_transform_json, write_transform_json


def _stats(values: np.ndarray) -> dict[str, float]:
    return {
        "mean": float(np.mean(values)),
        "median": float(np.median(values)),
        "p95": float(np.percentile(values, 95)),
        "max": float(np.max(values)),
    }


@dataclass(frozen=True, eq=False)
class EeTagFit:
    """Residuals of ``T_cam_base_i @ T_base_ee_i @ T_ee_tag`` against the measured ``T_cam_tag_i``.

    ``position_error_m`` ``(N,)``: distance between predicted and measured tag origins (m);
    ``rotation_error_deg`` ``(N,)``: geodesic angle between their rotations; ``corner_rms_m`` ``(N,)``:
    RMS 3-D distance of the four corners. ``inliers`` ``(N,)``: frames whose corner RMS is within
    ``3 * f_scale_m`` (all frames when not robust).
    """

    n_frames: int
    position_error_m: np.ndarray
    rotation_error_deg: np.ndarray
    corner_rms_m: np.ndarray
    inliers: np.ndarray
    robust: bool
    converged: bool

    def to_dict(self) -> dict[str, Any]:
        """Summary statistics (mm, degrees) for reports and the JSON file."""
        return {
            "n_frames": self.n_frames,
            "n_inliers": int(np.count_nonzero(self.inliers)),
            "robust": self.robust,
            "converged": self.converged,
            "position_error_mm": _stats(self.position_error_m * 1000.0),
            "rotation_error_deg": _stats(self.rotation_error_deg),
            "corner_rms_mm": _stats(self.corner_rms_m * 1000.0),
        }


def _stack(name: str, T: Any, n: int | None) -> np.ndarray:
    try:
        arr = np.asarray(T, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise RefError(f"{name} must be a numeric (N, 4, 4) array") from err
    if arr.shape == (4, 4) and n is not None:
        arr = np.broadcast_to(arr, (n, 4, 4))
    if arr.ndim != 3 or arr.shape[1:] != (4, 4):
        raise RefError(f"{name} must have shape (N, 4, 4), got {arr.shape}")
    if n is not None and arr.shape[0] != n:
        raise RefError(f"{name} has {arr.shape[0]} poses, T_cam_tag has {n}")
    check_transform(arr, name, atol=1e-5, error=RefError)
    return arr


def _chordal_mean(R: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(R.sum(axis=0))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def estimate_T_ee_tag(
    T_cam_tag: Any,
    T_cam_base: Any,
    T_base_ee: Any,
    *,
    robust: bool = True,
    size_m: float = 0.06,
    f_scale_m: float = 0.002,
) -> tuple[np.ndarray, EeTagFit]:
    """Fit the fixed tag mount ``T_ee_tag`` ``(4, 4)`` (end-effector link <- tag frame).

    ``T_cam_tag`` ``(N, 4, 4)``: left camera <- tag (e.g. valid rows of the reference); ``T_cam_base``
    ``(N, 4, 4)`` or ``(4, 4)``: left camera <- robot base; ``T_base_ee`` ``(N, 4, 4)`` or ``(4, 4)``:
    robot base <- end-effector link (FK). ``size_m``: tag edge, sets the corner points of the residual.
    ``robust``: median translation start and ``soft_l1`` loss with scale ``f_scale_m`` (m).

    Returns ``(T_ee_tag, fit)``. Raises :class:`RefError` on bad shapes, non-rigid or non-finite
    transforms, or no frames.
    """
    if not (isinstance(size_m, int | float) and math.isfinite(size_m) and size_m > 0):
        raise RefError(f"size_m must be a positive length in metres, got {size_m!r}")
    if not (isinstance(f_scale_m, int | float) and f_scale_m > 0):
        raise RefError(f"f_scale_m must be a positive length in metres, got {f_scale_m!r}")
    meas = _stack("T_cam_tag", T_cam_tag, None)
    n = meas.shape[0]
    if n == 0:
        raise RefError("estimate_T_ee_tag needs at least one frame")
    A = _stack("T_cam_base", T_cam_base, n) @ _stack("T_base_ee", T_base_ee, n)  # camera <- ee, (N, 4, 4)

    direct = invert(A) @ meas  # per-frame T_ee_tag
    R0 = _chordal_mean(direct[:, :3, :3])
    t0 = np.median(direct[:, :3, 3], axis=0) if robust else direct[:, :3, 3].mean(axis=0)

    corners = tag_object_points(size_m)  # (4, 3)
    measured = (corners @ np.swapaxes(meas[:, :3, :3], 1, 2) + meas[:, None, :3, 3]).reshape(-1)

    def predict(x: np.ndarray) -> np.ndarray:
        R = axis_angle_to_matrix(x[:3]) @ R0
        p_ee = corners @ R.T + x[3:]  # (4, 3) in the ee frame
        return p_ee @ np.swapaxes(A[:, :3, :3], 1, 2) + A[:, None, :3, 3]  # (N, 4, 3)

    sol = least_squares(
        lambda x: predict(x).reshape(-1) - measured,
        np.concatenate([np.zeros(3), t0]),
        method="trf",
        loss="soft_l1" if robust else "linear",
        f_scale=f_scale_m,
        x_scale="jac",
        xtol=1e-14,
        ftol=1e-14,
    )
    T = np.eye(4)
    T[:3, :3] = axis_angle_to_matrix(sol.x[:3]) @ R0
    T[:3, 3] = sol.x[3:]

    pred = A @ T
    corner_err = np.linalg.norm(predict(sol.x) - measured.reshape(n, 4, 3), axis=2)
    corner_rms = np.sqrt(np.mean(corner_err**2, axis=1))
    fit = EeTagFit(
        n_frames=n,
        position_error_m=np.linalg.norm(pred[:, :3, 3] - meas[:, :3, 3], axis=1),
        rotation_error_deg=rotation_angle_deg(pred[:, :3, :3], meas[:, :3, :3]),
        corner_rms_m=corner_rms,
        inliers=corner_rms <= 3 * f_scale_m if robust else np.ones(n, dtype=bool),
        robust=robust,
        converged=bool(sol.success),
    )
    return T, fit


def write_T_ee_tag(
    path: str | os.PathLike[str],
    T_ee_tag: np.ndarray,
    fit: EeTagFit | None = None,
    *,
    extra: dict[str, Any] | None = None,
    force: bool = False,
) -> Path:
    """Write ``{"T_ee_tag": [[4 rows]], "format": "rtd-ee-tag", "format_version": 1, "residuals": fit.to_dict(),
    **extra}`` atomically (``schemas/sidecars/ee_tag.json``)."""
    T = check_transform(T_ee_tag, "T_ee_tag", atol=1e-6, error=RefError)
    doc: dict[str, Any] = {"format": EE_TAG_FORMAT, "format_version": EE_TAG_FORMAT_VERSION, **(extra or {})}
    if fit is not None:
        doc["residuals"] = fit.to_dict()
    return write_transform_json(path, "T_ee_tag", T, extra=doc, force=force)


def read_T_ee_tag(path: str | os.PathLike[str]) -> np.ndarray:
    """``T_ee_tag`` ``(4, 4)`` from a JSON file written by :func:`write_T_ee_tag` (or any ``{"T_ee_tag": ...}``)."""
    try:
        return read_transform_json(path, "T_ee_tag")
    except TransformFileError as err:  # what the file should be, after what is wrong with it
        raise RefError(f"{err}; a tag mount file is what rtd ee-tag writes") from err
