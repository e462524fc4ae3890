"""Stereo calibration from camera_info and tf: the ``calibration.parquet`` rows and ``T_right_left``.

``T_right_left`` (left optical frame -> right optical frame) has two sources: the static tf tree
(``/tf_static``, the chain between the two cameras' frame ids) and, for a rectified pair, the right
projection matrix (P[0,3] = -fx * b, so the translation is (P[0,3]/fx, P[1,3]/fy, P[2,3]) with identity
rotation). The table uses tf_static when it connects the two frames and the projection otherwise; when
both exist and disagree by more than 2 mm or 0.1° the ingest warns.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from robotrack_data.bags.reader import BagError
from robotrack_data.camera import PinholeCamera, StereoRig
from robotrack_data.geometry import invert, matrix_to_axis_angle, quat_to_matrix, rotation_angle_deg

DISAGREE_M = 0.002
DISAGREE_DEG = 0.1


@dataclass(frozen=True)
class CameraCalibration:
    """One camera_info, in SI units and row-major arrays."""

    frame_id: str
    width: int
    height: int
    distortion_model: str
    d: np.ndarray
    k: np.ndarray  # (3, 3)
    r: np.ndarray  # (3, 3)
    p: np.ndarray  # (3, 4)

    @classmethod
    def from_msg(cls, msg: Any) -> CameraCalibration:
        """From a sensor_msgs/CameraInfo (ROS 2 lowercase ``d, k, r, p``; ROS 1 uppercase)."""

        def field(name: str) -> np.ndarray:
            value = getattr(msg, name, None)
            return np.asarray(value if value is not None else getattr(msg, name.upper()), dtype=np.float64).copy()

        return cls(
            frame_id=str(msg.header.frame_id),
            width=int(msg.width),
            height=int(msg.height),
            distortion_model=str(msg.distortion_model),
            d=field("d"),
            k=field("k").reshape(3, 3),
            r=field("r").reshape(3, 3),
            p=field("p").reshape(3, 4),
        )

    def camera(self) -> PinholeCamera:
        """The camera model (no distortion coefficients: zeros, as for a rectified image)."""
        return PinholeCamera(
            width=self.width,
            height=self.height,
            K=self.k,
            D=self.d if self.d.size else np.zeros(5),
            distortion_model=self.distortion_model,
            frame_id=self.frame_id,
        )

    def same_as(self, other: CameraCalibration) -> bool:
        return (
            (self.width, self.height, self.distortion_model) == (other.width, other.height, other.distortion_model)
            and self.d.shape == other.d.shape
            and all(
                np.allclose(a, b, rtol=0, atol=1e-9)
                for a, b in ((self.d, other.d), (self.k, other.k), (self.p, other.p))
            )
        )


def transform_from_msg(transform: Any) -> np.ndarray:
    """geometry_msgs/Transform -> (4, 4) ``T_parent_child``."""
    q = transform.rotation
    t = transform.translation
    T = np.eye(4)
    T[:3, :3] = quat_to_matrix(np.array([q.x, q.y, q.z, q.w]))
    T[:3, 3] = [t.x, t.y, t.z]
    return T


def chain_transform(edges: list[tuple[str, str, np.ndarray]], source: str, target: str) -> np.ndarray | None:
    """``T_source_target`` through a tree of ``(parent, child, T_parent_child)`` edges (either direction)."""
    graph: dict[str, list[tuple[str, np.ndarray]]] = {}
    for parent, child, T in edges:
        graph.setdefault(parent, []).append((child, T))
        graph.setdefault(child, []).append((parent, invert(T)))
    if source not in graph or target not in graph:
        return None
    seen = {source: np.eye(4)}
    queue = deque([source])
    while queue:
        frame = queue.popleft()
        if frame == target:
            return seen[frame]
        for nxt, T in graph[frame]:
            if nxt not in seen:
                seen[nxt] = seen[frame] @ T
                queue.append(nxt)
    return None


def T_right_left_from_projection(right: CameraCalibration) -> np.ndarray:
    """For a rectified pair: identity rotation, translation from the right P's fourth column."""
    P = right.p
    if P[0, 0] <= 0 or P[1, 1] <= 0:
        raise BagError("right camera_info has an invalid projection matrix P")
    T = np.eye(4)
    T[:3, 3] = [P[0, 3] / P[0, 0], P[1, 3] / P[1, 1], P[2, 3]]
    return T


@dataclass(frozen=True)
class StereoCalibration:
    left: CameraCalibration
    right: CameraCalibration
    T_right_left: np.ndarray
    source: str
    T_right_left_tf: np.ndarray | None
    T_right_left_projection: np.ndarray
    warnings: tuple[str, ...]

    def table_columns(self) -> dict[str, Any]:
        cams = (("left", self.left, np.eye(4), "identity"), ("right", self.right, self.T_right_left, self.source))
        return {
            "camera": [c[0] for c in cams],
            "frame_id": [c[1].frame_id for c in cams],
            "width": [c[1].width for c in cams],
            "height": [c[1].height for c in cams],
            "distortion_model": [c[1].distortion_model for c in cams],
            "d": [c[1].d.tolist() for c in cams],
            "k": np.stack([c[1].k.reshape(-1) for c in cams]),
            "r": np.stack([c[1].r.reshape(-1) for c in cams]),
            "p": np.stack([c[1].p.reshape(-1) for c in cams]),
            "T_cam_left": np.stack([c[2] for c in cams]),
            "T_source": [c[3] for c in cams],
        }

    def rig(self) -> StereoRig:
        """Both cameras and ``T_right_left``, as :meth:`robotrack_data.sequence.Sequence.rig` reads them back."""
        return StereoRig(self.left.camera(), self.right.camera(), self.T_right_left)

    def to_meta(self) -> dict[str, Any]:
        return {
            "T_right_left": self.T_right_left.tolist(),
            "T_right_left_source": self.source,
            "T_right_left_tf_static": None if self.T_right_left_tf is None else self.T_right_left_tf.tolist(),
            "T_right_left_projection": self.T_right_left_projection.tolist(),
            "baseline_m": float(np.linalg.norm(self.T_right_left[:3, 3])),
        }


def stereo_calibration(
    left: CameraCalibration, right: CameraCalibration, static_edges: list[tuple[str, str, np.ndarray]]
) -> StereoCalibration:
    """Combine both camera_infos and the static tf tree into the stereo calibration."""
    if (left.width, left.height) != (right.width, right.height):
        raise BagError(
            f"left and right resolutions differ ({left.width}x{left.height} vs {right.width}x{right.height})"
        )
    T_proj = T_right_left_from_projection(right)
    T_left_right_tf = chain_transform(static_edges, left.frame_id, right.frame_id)
    T_tf = None if T_left_right_tf is None else invert(T_left_right_tf)
    warnings: list[str] = []
    if T_tf is not None:
        dt = float(np.linalg.norm(T_tf[:3, 3] - T_proj[:3, 3]))
        dr = float(rotation_angle_deg(T_tf[:3, :3], T_proj[:3, :3]))
        if dt > DISAGREE_M or dr > DISAGREE_DEG:
            warnings.append(
                f"T_right_left from tf_static and from the projection matrices disagree by {1000 * dt:.1f} mm and "
                f"{dr:.2f}°; using tf_static (rotvec {np.round(matrix_to_axis_angle(T_tf[:3, :3]), 5).tolist()})"
            )
    if not np.allclose(left.k, right.k, rtol=0, atol=1e-6) and not np.any(left.d) and not np.any(right.d):
        warnings.append("left and right intrinsics differ although both images look rectified (zero distortion)")
    return StereoCalibration(
        left=left,
        right=right,
        T_right_left=T_tf if T_tf is not None else T_proj,
        source="tf_static" if T_tf is not None else "projection",
        T_right_left_tf=T_tf,
        T_right_left_projection=T_proj,
        warnings=tuple(warnings),
    )
