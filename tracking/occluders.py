"""Known occluders: rigid bodies on a robot link that hide the robot but are not robot in the segmentation.

The benchmark's AprilTag plate on the flange is the case in point: a segmenter labels it background, so a
render of the bare robot claims robot pixels where the plate is (about 1,000 px at 960x540 for a 9 cm
plate at 1.5 m) and the loss drags the pose to explain them. The tracker renders occluders with the robot
and leaves the pixels where an occluder is the visible surface out of the loss
(:func:`tracking.silhouette.render_occluded_silhouette`).

Frames: an occluder's vertices are in its own frame ``o``; ``T_link_o`` places it on ``link`` (``p_link =
T_link_o @ p_o``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import cast

import numpy as np
import trimesh

from robotrack_data.geometry import check_transform
from robotrack_data.robot import RobotModel
from robotrack_data.transform_json import read_transform_file
from tracking.config import DEFAULT_PLATE_SIZE_M, DEFAULT_PLATE_THICKNESS_M
from tracking.errors import OccluderError

__all__ = ["Occluder", "OccluderError", "posed_with_occluders", "read_tag_plate", "tag_plate"]


@dataclass(frozen=True, eq=False)
class Occluder:
    """A rigid mesh on a robot link.

    Attributes:
        name: what it is (recorded in a run's meta.json).
        link: the robot link it is fixed to.
        T_link_o: ``(4, 4)`` its frame in the link frame.
        vertices: ``(V, 3)`` float64 in its own frame, metres.
        faces: ``(F, 3)`` int64 vertex indices.
    """

    name: str
    link: str
    T_link_o: np.ndarray
    vertices: np.ndarray
    faces: np.ndarray

    def __post_init__(self) -> None:
        check_transform(self.T_link_o, f"occluder {self.name}: T_link_o", error=OccluderError)
        v, f = np.asarray(self.vertices), np.asarray(self.faces)
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
            raise OccluderError(f"occluder {self.name}: vertices must be (V, 3) and faces (F, 3), F > 0")
        if f.min() < 0 or f.max() >= len(v):
            raise OccluderError(f"occluder {self.name}: face indices outside [0, {len(v)})")

    def vertices_link(self) -> np.ndarray:
        """``(V, 3)`` vertices in the link frame."""
        R, t = self.T_link_o[:3, :3], self.T_link_o[:3, 3]
        return cast(np.ndarray, np.asarray(self.vertices, dtype=np.float64) @ R.T + t)

    def describe(self) -> dict[str, object]:
        return {
            "name": self.name,
            "link": self.link,
            "T_link_o": np.asarray(self.T_link_o).tolist(),
            "n_faces": len(self.faces),
            "extents_m": np.ptp(np.asarray(self.vertices), axis=0).round(6).tolist(),
        }


def tag_plate(
    T_ee_tag: np.ndarray,
    link: str,
    *,
    size_m: float = DEFAULT_PLATE_SIZE_M,
    thickness_m: float = DEFAULT_PLATE_THICKNESS_M,
) -> Occluder:
    """A square tag plate: a box ``size x size x thickness`` in the tag frame (README: origin at the tag
    centre, z out of the printed face), its printed face at ``z = 0``, the body behind it."""
    if not (size_m > 0 and thickness_m > 0 and np.isfinite(size_m) and np.isfinite(thickness_m)):
        raise OccluderError(f"tag plate size and thickness must be positive, got {size_m} and {thickness_m}")
    box = trimesh.creation.box(extents=(size_m, size_m, thickness_m))
    vertices = np.asarray(box.vertices, dtype=np.float64) - [0.0, 0.0, thickness_m / 2]
    return Occluder(
        "tag_plate", link, np.asarray(T_ee_tag, dtype=np.float64), vertices, np.asarray(box.faces, np.int64)
    )


def read_tag_plate(
    path: str | Path,
    *,
    default_link: str,
    size_m: float = DEFAULT_PLATE_SIZE_M,
    thickness_m: float = DEFAULT_PLATE_THICKNESS_M,
) -> Occluder:
    """The tag plate of an ``rtd ee-tag`` file (``{"T_ee_tag": 4x4, "ee_link": name, …}``); ``default_link``
    when the file names no link."""
    path = Path(path)
    T_ee_tag, doc = read_transform_file(path, "T_ee_tag")  # TransformFileError: the file and what is wrong with it
    link = doc.get("ee_link") or default_link
    if not isinstance(link, str):
        raise OccluderError(f"{path}: ee_link must be a link name, got {link!r}")
    return tag_plate(T_ee_tag, link, size_m=size_m, thickness_m=thickness_m)


def posed_with_occluders(
    robot: RobotModel, q: np.ndarray, occluders: tuple[Occluder, ...] | list[Occluder] = ()
) -> tuple[np.ndarray, np.ndarray, int]:
    """The robot posed at joints ``q`` (J,) with its occluders, in the BASE frame.

    Returns ``(vertices (V, 3) float64, faces (F, 3) int64, n_robot_faces)``: the robot's faces come first,
    then each occluder's (what :func:`tracking.silhouette.render_occluded_silhouette` expects).
    """
    posed = robot.posed_mesh(q)
    verts = [np.asarray(posed.vertices, dtype=np.float64)]
    faces = [np.asarray(posed.faces, dtype=np.int64)]
    if occluders:
        T_base_link = robot.fk(q)
        for occ in occluders:
            if occ.link not in T_base_link:
                raise OccluderError(f"occluder {occ.name!r} is on link {occ.link!r}, not a link of {robot.name}")
            T = T_base_link[occ.link]
            faces.append(np.asarray(occ.faces, dtype=np.int64) + sum(len(v) for v in verts))
            verts.append(occ.vertices_link() @ T[:3, :3].T + T[:3, 3])
    return np.concatenate(verts), np.concatenate(faces), len(faces[0])
