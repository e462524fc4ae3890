"""The robot model used by rendering, synthesis and tracking: kinematic chain + per-link triangle meshes.

Frames: the base frame is the URDF root link; ``T_base_link`` maps points in a link frame into the base
frame (``p_base = T_base_link @ p_link``). Units are metres and radians.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from robotrack_data.errors import RobotModelError
from robotrack_data.robot.kinematics import SerialChain

if TYPE_CHECKING:
    import torch

__all__ = ["LinkMesh", "PosedMesh", "RobotModel"]


@dataclass(frozen=True, eq=False)
class LinkMesh:
    """Triangle mesh of one link, in the LINK frame (visual / collision origin already applied).

    ``vertices`` (V, 3) float64 in metres; ``faces`` (F, 3) int32, counter-clockwise seen from outside.
    """

    link: str
    vertices: np.ndarray
    faces: np.ndarray


@dataclass(frozen=True, eq=False)
class PosedMesh:
    """All link meshes of a robot at one joint configuration, in the robot BASE frame.

    ``vertices`` (V, 3) float64; ``faces`` (F, 3) int32 indexing ``vertices``; ``face_link`` (F,) int16:
    the index into :attr:`RobotModel.meshes` of the link each face belongs to.
    """

    vertices: np.ndarray
    faces: np.ndarray
    face_link: np.ndarray


@dataclass(frozen=True, eq=False)
class RobotModel:
    """A serial robot from ``base_link`` to ``ee_link`` with link meshes.

    ``joint_names`` (J,) are the actuated joints in chain order; ``joint_limits`` (J, 2) their lower and
    upper limits in rad (m for prismatic joints); ``meshes`` the chain links that have geometry, in chain
    order; ``urdf_text`` the URDF the model was built from; ``source`` where it came from (a path or
    ``builtin:NAME``); ``geometry`` which URDF elements gave the meshes (``visual`` / ``collision``).
    """

    name: str
    base_link: str
    ee_link: str
    joint_names: tuple[str, ...]
    joint_limits: np.ndarray
    meshes: tuple[LinkMesh, ...]
    urdf_text: str
    chain: SerialChain = field(repr=False)
    source: str = ""
    geometry: str = "visual"
    _faces: np.ndarray = field(init=False, repr=False)
    _face_link: np.ndarray = field(init=False, repr=False)
    _mesh_chain_index: tuple[int, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        index = {name: i for i, name in enumerate(self.chain.links)}
        offsets = np.cumsum([0] + [len(m.vertices) for m in self.meshes])
        faces = [m.faces.astype(np.int32) + np.int32(off) for m, off in zip(self.meshes, offsets[:-1], strict=True)]
        face_link = [np.full(len(m.faces), i, dtype=np.int16) for i, m in enumerate(self.meshes)]
        all_faces = np.concatenate(faces) if faces else np.zeros((0, 3), np.int32)
        all_face_link = np.concatenate(face_link) if face_link else np.zeros(0, np.int16)
        all_faces.flags.writeable = False  # shared by every PosedMesh
        all_face_link.flags.writeable = False
        object.__setattr__(self, "_faces", all_faces)
        object.__setattr__(self, "_face_link", all_face_link)
        object.__setattr__(self, "_mesh_chain_index", tuple(index[m.link] for m in self.meshes))

    # ----------------------------------------------------------------------------------------------
    @property
    def links(self) -> tuple[str, ...]:
        """All links on the chain, base first, ``ee_link`` last."""
        return self.chain.links

    @property
    def n_joints(self) -> int:
        """J, the number of actuated joints."""
        return len(self.joint_names)

    @property
    def n_faces(self) -> int:
        """Total number of triangles over all link meshes."""
        return len(self._faces)

    def _check_q(self, q: Any) -> np.ndarray:
        try:
            arr = np.asarray(q, dtype=np.float64)
        except (TypeError, ValueError):
            raise RobotModelError(f"{self.name}: joint values must be numbers, got {type(q).__name__}") from None
        if arr.ndim == 0 or arr.shape[-1] != self.n_joints:
            raise RobotModelError(
                f"{self.name}: expected {self.n_joints} joint values ({', '.join(self.joint_names)}), "
                f"got shape {arr.shape}"
            )
        if not np.all(np.isfinite(arr)):
            raise RobotModelError(f"{self.name}: joint values must be finite, got {arr.tolist()}")
        return arr

    def fk(self, q: Any) -> dict[str, np.ndarray]:
        """Forward kinematics in float64.

        q (J,) in rad -> ``{link: T_base_link}`` (4, 4) for every chain link, base and ``ee_link`` included,
        in chain order. A batch q (..., J) gives (..., 4, 4) per link.
        """
        T = self.chain.fk(self._check_q(q))
        return {name: T[..., i, :, :] for i, name in enumerate(self.chain.links)}

    def T_base_ee(self, q: Any) -> np.ndarray:
        """``T_base_ee`` (4, 4) float64 for q (J,) (or (..., 4, 4) for q (..., J))."""
        return self.chain.fk(self._check_q(q))[..., -1, :, :]

    def fk_torch(self, q: torch.Tensor) -> dict[str, torch.Tensor]:
        """Differentiable forward kinematics: q (..., J) floating tensor -> ``{link: T_base_link}``
        (..., 4, 4) in q's dtype and device, for every chain link."""
        import torch

        if not isinstance(q, torch.Tensor):
            raise RobotModelError(f"{self.name}: fk_torch needs a torch.Tensor, got {type(q).__name__}")
        if not q.is_floating_point():
            raise RobotModelError(f"{self.name}: fk_torch needs a floating-point tensor, got {q.dtype}")
        if q.ndim == 0 or q.shape[-1] != self.n_joints:
            raise RobotModelError(
                f"{self.name}: expected {self.n_joints} joint values ({', '.join(self.joint_names)}), "
                f"got shape {tuple(q.shape)}"
            )
        if not bool(torch.isfinite(q).all()):
            raise RobotModelError(f"{self.name}: joint values must be finite")
        T = self.chain.fk_torch(q)
        return {name: T[..., i, :, :] for i, name in enumerate(self.chain.links)}

    def posed_mesh(self, q: Any) -> PosedMesh:
        """All link meshes moved to configuration q (J,), in the base frame."""
        arr = self._check_q(q)
        if arr.ndim != 1:
            raise RobotModelError(f"{self.name}: posed_mesh takes one configuration (J,), got {arr.shape}")
        T = self.chain.fk(arr)
        parts = [
            m.vertices @ T[i, :3, :3].T + T[i, :3, 3] for m, i in zip(self.meshes, self._mesh_chain_index, strict=True)
        ]
        vertices = np.concatenate(parts) if parts else np.zeros((0, 3))
        return PosedMesh(vertices=vertices, faces=self._faces, face_link=self._face_link)

    def describe(self) -> dict[str, Any]:
        """JSON-ready summary: name, source, geometry, base/ee link, chain links, joints with limits,
        faces per link and in total."""
        return {
            "name": self.name,
            "source": self.source,
            "geometry": self.geometry,
            "base_link": self.base_link,
            "ee_link": self.ee_link,
            "links": list(self.chain.links),
            "joints": [
                {"name": n, "lower": float(lo), "upper": float(hi)}
                for n, (lo, hi) in zip(self.joint_names, self.joint_limits, strict=True)
            ],
            "faces_per_link": {m.link: len(m.faces) for m in self.meshes},
            "n_faces": self.n_faces,
            "n_vertices": sum(len(m.vertices) for m in self.meshes),
        }
