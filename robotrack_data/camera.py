"""Pinhole cameras and rectified stereo rigs.

Frames: every camera frame is an OpenCV optical frame (x right, y down, z forward, metres). Pixel
coordinates follow OpenCV: the centre of pixel (row v, column u) is at (u, v) with integer values, so
the image spans [-0.5, W - 0.5] x [-0.5, H - 0.5]. The stereo extrinsic is ``T_right_left`` (maps
points in the left optical frame into the right optical frame).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from robotrack_data.errors import CameraError


@dataclass(frozen=True)
class PinholeCamera:
    """A pinhole camera with optional OpenCV (plumb_bob) distortion.

    ``K`` is the (3, 3) intrinsic matrix; ``D`` the distortion coefficients (k1, k2, p1, p2, k3), all
    zero for a rectified image.
    """

    width: int
    height: int
    K: np.ndarray
    D: np.ndarray = field(default_factory=lambda: np.zeros(5))
    distortion_model: str = "plumb_bob"
    frame_id: str = "camera_optical_frame"

    def __post_init__(self) -> None:
        K = np.asarray(self.K, dtype=np.float64)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise CameraError(f"camera {self.frame_id}: K must be a finite (3, 3) matrix with fx, fy > 0")
        if self.width <= 0 or self.height <= 0:
            raise CameraError(f"camera {self.frame_id}: bad image size {self.width}x{self.height}")
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "D", np.asarray(self.D, dtype=np.float64).reshape(-1))

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    @property
    def distorted(self) -> bool:
        return bool(np.any(self.D != 0))

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Project ``(N, 3)`` points in this camera's optical frame to ``(N, 2)`` pixels (u, v).

        Distortion is applied when ``D`` is non-zero. Points must have z > 0.
        """
        p = np.asarray(points_cam, dtype=np.float64).reshape(-1, 3)
        x = p[:, 0] / p[:, 2]
        y = p[:, 1] / p[:, 2]
        if self.distorted:
            k1, k2, p1, p2, k3 = (list(self.D[:5]) + [0.0] * 5)[:5]
            r2 = x * x + y * y
            radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
            xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
            yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
            x, y = xd, yd
        return np.stack([self.fx * x + self.cx, self.fy * y + self.cy], axis=-1)

    def rays(self, uv: np.ndarray) -> np.ndarray:
        """Unit-less rays ``(N, 3)`` with z = 1 through pixels ``(N, 2)`` (undistorted cameras only)."""
        if self.distorted:
            raise CameraError("rays() needs an undistorted (rectified) camera")
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        return np.stack([(uv[:, 0] - self.cx) / self.fx, (uv[:, 1] - self.cy) / self.fy, np.ones(len(uv))], axis=-1)

    def scaled(self, width: int, height: int) -> PinholeCamera:
        """The same camera resampled to ``width x height``, respecting pixel-centre coordinates.

        With scale s, a pixel edge at u + 0.5 maps to s (u + 0.5), so u' = s (u + 0.5) - 0.5.
        """
        sx, sy = width / self.width, height / self.height
        K = self.K.copy()
        K[0, 0] *= sx
        K[1, 1] *= sy
        K[0, 2] = sx * (self.cx + 0.5) - 0.5
        K[1, 2] = sy * (self.cy + 0.5) - 0.5
        return PinholeCamera(width, height, K, self.D.copy(), self.distortion_model, self.frame_id)

    def in_image(self, uv: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Boolean ``(N,)``: pixel positions inside the image, at least ``margin`` px from the border."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        return (
            (uv[:, 0] >= -0.5 + margin)
            & (uv[:, 0] <= self.width - 0.5 - margin)
            & (uv[:, 1] >= -0.5 + margin)
            & (uv[:, 1] <= self.height - 0.5 - margin)
        )


@dataclass(frozen=True)
class StereoRig:
    """A stereo pair: the left camera is the reference; ``T_right_left`` maps left into right."""

    left: PinholeCamera
    right: PinholeCamera
    T_right_left: np.ndarray

    def __post_init__(self) -> None:
        T = np.asarray(self.T_right_left, dtype=np.float64)
        if T.shape != (4, 4):
            raise CameraError("T_right_left must be (4, 4)")
        object.__setattr__(self, "T_right_left", T)

    @property
    def baseline_m(self) -> float:
        """Distance between the optical centres, metres."""
        return float(np.linalg.norm(self.T_right_left[:3, 3]))

    def projection_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """ROS ``camera_info.p`` (3, 4) of both views for a rectified pair: right has Tx = -fx * b."""
        P_left = np.hstack([self.left.K, np.zeros((3, 1))])
        P_right = np.hstack([self.right.K, np.zeros((3, 1))])
        P_right[:, 3] = self.right.K @ self.T_right_left[:3, 3]
        return P_left, P_right

    def scaled(self, width: int, height: int) -> StereoRig:
        return StereoRig(self.left.scaled(width, height), self.right.scaled(width, height), self.T_right_left)


def zed2i_like(
    width: int = 1920,
    height: int = 1080,
    *,
    fx_1080p: float = 1067.0,
    baseline_m: float = 0.12,
    left_frame: str = "zed_left_camera_optical_frame",
    right_frame: str = "zed_right_camera_optical_frame",
) -> StereoRig:
    """A rectified ZED-2i-like stereo pair (fx ~ 1067 px at 1080p, 0.12 m baseline), scaled to ``width``."""
    f = fx_1080p * width / 1920.0
    K = np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])
    T_right_left = np.eye(4)
    T_right_left[0, 3] = -baseline_m
    left = PinholeCamera(width, height, K, frame_id=left_frame)
    right = PinholeCamera(width, height, K.copy(), frame_id=right_frame)
    return StereoRig(left, right, T_right_left)
