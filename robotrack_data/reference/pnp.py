"""Tag pose from corner detections: IPPE candidates, stereo disambiguation, joint least-squares refinement.

Frames: the pose is ``T_cam_tag``, the **left** camera optical frame <- tag frame. A view ``v`` sees
points through ``T_v_left`` (identity for the left camera, ``rig.T_right_left`` for the right one), so a
right-view IPPE solution ``T_right_tag`` becomes a left-frame candidate ``inv(T_right_left) @ T_right_tag``.

Algorithm (:func:`estimate_tag_pose`):

1. For each view with a detection, both IPPE solutions of ``cv2.solvePnPGeneric(...,
   SOLVEPNP_IPPE_SQUARE)`` (with that camera's ``K`` and ``D``) are candidates, mapped into the left frame.
2. The candidate with the lowest reprojection error over every observing view wins.
3. ``scipy.optimize.least_squares`` (``"trf"``) refines the 6-DoF pose, parametrised as an axis-angle
   increment ``w`` on the winning rotation and a translation, ``R = exp(w) R0``, minimising the corner
   reprojection residuals (px, with distortion through :meth:`PinholeCamera.project`) in all observing
   views; optional robust loss ``"huber"`` / ``"soft_l1"`` with ``f_scale_px``.

With one observing view this is the monocular fallback (method ``"left"`` or ``"right"``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
from scipy.optimize import least_squares

from robotrack_data.camera import PinholeCamera, StereoRig
from robotrack_data.geometry import axis_angle_to_matrix, hat, invert
from robotrack_data.geometry._series import so3_coeffs
from robotrack_data.reference.errors import RefError
from robotrack_data.reference.params import tag_object_points

Loss = Literal["linear", "huber", "soft_l1"]
LOSSES: tuple[str, ...] = ("linear", "huber", "soft_l1")


@dataclass(frozen=True, eq=False)
class ViewObservation:
    """Detected corners ``(4, 2)`` (px, canonical order, OpenCV convention) in one camera.

    ``T_view_left`` ``(4, 4)`` maps left-camera points into this camera's optical frame.
    """

    name: str
    camera: PinholeCamera
    T_view_left: np.ndarray
    corners: np.ndarray


@dataclass(frozen=True, eq=False)
class PoseEstimate:
    """A refined tag pose.

    ``T_cam_tag`` ``(4, 4)``: left camera optical frame <- tag frame. ``method``: ``"stereo"``, ``"left"``
    or ``"right"`` (the views used). ``reproj_rms_px``: per used view, the RMS over the 4 corners of the
    reprojection error norm (px). ``min_depth_m``: smallest corner depth over the used views (m; <= 0
    means the tag would be behind a camera). ``initial_rms_px``: RMS of the chosen IPPE candidate over the
    used views, before refinement. ``converged``: least_squares reported success.
    """

    T_cam_tag: np.ndarray
    method: str
    reproj_rms_px: dict[str, float]
    min_depth_m: float
    initial_rms_px: float
    n_candidates: int
    converged: bool


def ippe_candidates(corners: np.ndarray, camera: PinholeCamera, size_m: float) -> list[np.ndarray]:
    """Both IPPE solutions ``T_view_tag`` ``(4, 4)`` for ``(4, 2)`` canonical corners in ``camera``."""
    obj = tag_object_points(size_m)
    img = np.ascontiguousarray(corners, dtype=np.float64).reshape(4, 1, 2)
    try:
        n, rvecs, tvecs, _ = cv2.solvePnPGeneric(
            obj.reshape(4, 1, 3), img, camera.K, camera.D, flags=cv2.SOLVEPNP_IPPE_SQUARE
        )
    except cv2.error:
        return []
    out = []
    for rvec, tvec in zip(rvecs[:n], tvecs[:n], strict=True):
        T = np.eye(4)
        T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64))[0]
        T[:3, 3] = np.asarray(tvec, dtype=np.float64).reshape(3)
        if np.all(np.isfinite(T)):
            out.append(T)
    return out


def project_with_jacobian(camera: PinholeCamera, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels ``(N, 2)`` of camera-frame points ``(N, 3)`` and their Jacobian ``(N, 2, 3)`` d(u, v)/d(x, y, z).

    The same model as :meth:`PinholeCamera.project` (plumb_bob: k1, k2, p1, p2, k3; no skew). Depths are
    clamped to 1e-9 m so that points behind the camera give finite (meaningless) pixels.
    """
    X, Y = points[:, 0], points[:, 1]
    Z = np.maximum(points[:, 2], 1e-9)
    x, y = X / Z, Y / Z
    dx = np.zeros((len(points), 2, 3))  # d(x, y)/d(X, Y, Z) of the normalised coordinates
    dx[:, 0, 0] = 1.0 / Z
    dx[:, 0, 2] = -x / Z
    dx[:, 1, 1] = 1.0 / Z
    dx[:, 1, 2] = -y / Z
    if camera.distorted:
        k1, k2, p1, p2, k3 = (list(camera.D[:5]) + [0.0] * 5)[:5]
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
        d_radial = 2 * (k1 + 2 * k2 * r2 + 3 * k3 * r2**2)  # d radial / d(r2) * 2, times x or y below
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        dd = np.empty((len(points), 2, 2))  # d(xd, yd)/d(x, y)
        dd[:, 0, 0] = radial + x * d_radial * x + 2 * p1 * y + 6 * p2 * x
        dd[:, 0, 1] = x * d_radial * y + 2 * p1 * x + 2 * p2 * y
        dd[:, 1, 0] = y * d_radial * x + 2 * p1 * x + 2 * p2 * y
        dd[:, 1, 1] = radial + y * d_radial * y + 6 * p1 * y + 2 * p2 * x
        dx = dd @ dx
        x, y = xd, yd
    f = np.array([camera.fx, camera.fy])
    uv = np.stack([x, y], axis=1) * f + [camera.cx, camera.cy]
    return uv, dx * f[None, :, None]


def _project(obs: ViewObservation, R: np.ndarray, t: np.ndarray, obj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels ``(4, 2)`` and depths ``(4,)`` of the tag corners in ``obs``'s camera for ``T_cam_tag = (R, t)``."""
    p_left = obj @ R.T + t
    p_view = p_left @ obs.T_view_left[:3, :3].T + obs.T_view_left[:3, 3]
    return project_with_jacobian(obs.camera, p_view)[0], p_view[:, 2]


def reprojection_rms(T_cam_tag: np.ndarray, obs: ViewObservation, size_m: float) -> float:
    """RMS (px) over the 4 corners of the reprojection error norm of ``T_cam_tag`` in one view."""
    uv, _ = _project(obs, T_cam_tag[:3, :3], T_cam_tag[:3, 3], tag_object_points(size_m))
    return float(np.sqrt(np.mean(np.sum((uv - obs.corners) ** 2, axis=1))))


def _stereo_rms(T: np.ndarray, observations: Sequence[ViewObservation], size_m: float) -> float:
    sq = [reprojection_rms(T, o, size_m) ** 2 for o in observations]
    return float(np.sqrt(np.mean(sq)))


def refine_pose(
    T_init: np.ndarray,
    observations: Sequence[ViewObservation],
    size_m: float,
    *,
    loss: Loss = "linear",
    f_scale_px: float = 1.0,
    max_nfev: int = 100,
) -> tuple[np.ndarray, bool]:
    """Least-squares refinement of ``T_cam_tag`` ``(4, 4)`` on the corner residuals of all ``observations``.

    Returns ``(T_cam_tag, converged)``.
    """
    if loss not in LOSSES:
        raise RefError(f"unknown loss {loss!r}; use one of {', '.join(LOSSES)}")
    obj = tag_object_points(size_m)
    R0 = T_init[:3, :3]
    measured = np.concatenate([o.corners.reshape(-1) for o in observations])
    n = len(obj)

    def model(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Stacked pixels ``(2 n V,)`` and their Jacobian ``(2 n V, 6)`` w.r.t. ``x = (w, t)``."""
        w, t = x[:3], x[3:]
        theta_sq = np.array(w @ w)
        _, b, c = so3_coeffs(theta_sq, np)
        K = hat(w)
        J_left = np.eye(3) + b * K + c * (K @ K)  # left Jacobian of SO(3): d exp(w) / dw = -[exp(w) q]x J_left
        q = obj @ (axis_angle_to_matrix(w) @ R0).T  # (n, 3) rotated corners
        p_left = q + t
        dp = np.empty((n, 3, 6))  # d p_left / d(w, t)
        dp[:, :, :3] = -hat(q) @ J_left
        dp[:, :, 3:] = np.eye(3)
        uvs, jacs = [], []
        for o in observations:
            R_v = o.T_view_left[:3, :3]
            uv, J = project_with_jacobian(o.camera, p_left @ R_v.T + o.T_view_left[:3, 3])
            uvs.append(uv.reshape(-1))
            jacs.append((J @ R_v @ dp).reshape(-1, 6))
        return np.concatenate(uvs), np.concatenate(jacs)

    cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}

    def evaluate(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        key = x.tobytes()
        if key not in cache:
            cache.clear()
            cache[key] = model(x)
        return cache[key]

    x0 = np.concatenate([np.zeros(3), T_init[:3, 3]])
    sol = least_squares(
        lambda x: evaluate(x)[0] - measured,
        x0,
        jac=lambda x: evaluate(x)[1],
        method="trf",
        loss=loss,
        f_scale=f_scale_px,
        x_scale="jac",
        max_nfev=max_nfev,
    )
    T = np.eye(4)
    T[:3, :3] = axis_angle_to_matrix(sol.x[:3]) @ R0
    T[:3, 3] = sol.x[3:]
    return T, bool(sol.success)


def observations_for(
    rig: StereoRig, corners_left: np.ndarray | None, corners_right: np.ndarray | None
) -> list[ViewObservation]:
    """The views that detected the tag, as :class:`ViewObservation` (left first)."""
    out = []
    if corners_left is not None:
        out.append(ViewObservation("left", rig.left, np.eye(4), np.asarray(corners_left, dtype=np.float64)))
    if corners_right is not None:
        out.append(ViewObservation("right", rig.right, rig.T_right_left, np.asarray(corners_right, dtype=np.float64)))
    return out


def estimate_tag_pose(
    rig: StereoRig,
    corners_left: np.ndarray | None,
    corners_right: np.ndarray | None,
    size_m: float,
    *,
    loss: Loss = "linear",
    f_scale_px: float = 1.0,
) -> PoseEstimate | None:
    """Stereo PnP of the tag (monocular fallback with one view); ``None`` when no view has corners.

    ``corners_*``: ``(4, 2)`` px, canonical order, OpenCV convention, or ``None`` when not detected.
    """
    observations = observations_for(rig, corners_left, corners_right)
    if not observations:
        return None
    candidates = []
    for obs in observations:
        T_left_view = invert(obs.T_view_left)
        candidates += [T_left_view @ T for T in ippe_candidates(obs.corners, obs.camera, size_m)]
    if not candidates:
        return None
    errors = [_stereo_rms(T, observations, size_m) for T in candidates]
    best = int(np.argmin(errors))
    T, converged = refine_pose(candidates[best], observations, size_m, loss=loss, f_scale_px=f_scale_px)
    obj = tag_object_points(size_m)
    rms = {o.name: reprojection_rms(T, o, size_m) for o in observations}
    depth = min(float(_project(o, T[:3, :3], T[:3, 3], obj)[1].min()) for o in observations)
    method = "stereo" if len(observations) == 2 else observations[0].name
    return PoseEstimate(T, method, rms, depth, errors[best], len(candidates), converged)
