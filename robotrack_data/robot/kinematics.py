"""Forward kinematics of a serial chain, in numpy (float64) and in torch (differentiable).

A :class:`SerialChain` is built from the URDF joints between the base (root) link and the end link.
Both implementations share the parsed joint origins and axes and compute, for every link on the chain,
``T_base_link`` = product over joints of ``origin_j @ motion_j(q_j)``, where ``motion`` is a rotation
about the joint axis (revolute / continuous), a translation along it (prismatic) or the identity (fixed).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from robotrack_data.robot.urdf import Joint

if TYPE_CHECKING:
    import torch

__all__ = ["SerialChain"]

_ROTARY = ("revolute", "continuous")


def _skew(a: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


@dataclass(frozen=True, eq=False)
class SerialChain:
    """Kinematic chain base -> end link.

    ``links`` (L,) are the chain's link names, base first; joint ``k`` connects ``links[k]`` to
    ``links[k + 1]``. ``origins`` (L-1, 4, 4) float64 are the joints' ``T_parent_child`` at q = 0,
    ``axes`` (L-1, 3) their unit axes in the child frame, ``q_index`` (L-1,) the position of each joint's
    value in q, or -1 for fixed joints.

    The joint motion is written ``M = I + s G1 + (1 - c) G2`` (4, 4): for a rotary joint ``s, c`` are the
    sine and cosine of q, ``G1`` the axis' cross-product matrix and ``G2 = G1 @ G1`` (Rodrigues); for a
    prismatic joint ``s = q`` and ``G1`` puts the axis in the translation column.
    """

    links: tuple[str, ...]
    joint_types: tuple[str, ...]
    origins: np.ndarray
    axes: np.ndarray
    q_index: tuple[int, ...]
    _g1: np.ndarray = field(init=False, repr=False)
    _g2: np.ndarray = field(init=False, repr=False)
    _torch_consts: dict[Any, Any] = field(init=False, repr=False, default_factory=dict)

    def __post_init__(self) -> None:
        g1 = np.zeros((len(self.joint_types), 4, 4))
        g2 = np.zeros_like(g1)
        for k, jtype in enumerate(self.joint_types):
            if jtype in _ROTARY:
                K = _skew(self.axes[k])
                g1[k, :3, :3], g2[k, :3, :3] = K, K @ K
            elif jtype == "prismatic":
                g1[k, :3, 3] = self.axes[k]
        object.__setattr__(self, "_g1", g1)
        object.__setattr__(self, "_g2", g2)

    @classmethod
    def from_joints(cls, base: str, joints: list[Joint]) -> SerialChain:
        """Chain from the URDF ``joints`` that lead, in order, from ``base`` to the end link."""
        q_index, n = [], 0
        for joint in joints:
            q_index.append(-1 if joint.type == "fixed" else n)
            n += joint.type != "fixed"
        origins = np.stack([j.origin for j in joints]) if joints else np.zeros((0, 4, 4))
        axes = np.stack([j.axis for j in joints]) if joints else np.zeros((0, 3))
        return cls(
            links=(base, *(j.child for j in joints)),
            joint_types=tuple(j.type for j in joints),
            origins=origins,
            axes=axes,
            q_index=tuple(q_index),
        )

    @property
    def n_dof(self) -> int:
        """Number of actuated (non-fixed) joints J."""
        return sum(i >= 0 for i in self.q_index)

    def fk(self, q: np.ndarray) -> np.ndarray:
        """``T_base_link`` for every chain link: q (..., J) float64 -> (..., L, 4, 4) float64."""
        batch = q.shape[:-1]
        out = np.empty((*batch, len(self.links), 4, 4))
        eye = np.eye(4)
        T = np.broadcast_to(eye, (*batch, 4, 4))
        out[..., 0, :, :] = T
        sin, cos = np.sin(q)[..., None, None], np.cos(q)[..., None, None]
        for k, jtype in enumerate(self.joint_types):
            T = T @ self.origins[k]
            i = self.q_index[k]
            if jtype in _ROTARY:
                T = T @ (eye + sin[..., i, :, :] * self._g1[k] + (1.0 - cos[..., i, :, :]) * self._g2[k])
            elif jtype == "prismatic":
                T = T @ (eye + q[..., i, None, None] * self._g1[k])
            out[..., k + 1, :, :] = T
        return out

    def fk_torch(self, q: torch.Tensor) -> torch.Tensor:
        """Differentiable ``T_base_link``: q (..., J) -> (..., L, 4, 4) in q's dtype and device."""
        import torch

        key = (q.dtype, q.device)
        if key not in self._torch_consts:
            self._torch_consts[key] = tuple(
                torch.as_tensor(x, dtype=q.dtype, device=q.device) for x in (self.origins, self._g1, self._g2)
            )
        origins, g1, g2 = self._torch_consts[key]
        eye = torch.eye(4, dtype=q.dtype, device=q.device)
        T = eye.expand(*q.shape[:-1], 4, 4)
        out = [T]
        sin, cos = torch.sin(q)[..., None, None], torch.cos(q)[..., None, None]
        for k, jtype in enumerate(self.joint_types):
            T = T @ origins[k]
            i = self.q_index[k]
            if jtype in _ROTARY:
                T = T @ (eye + sin[..., i, :, :] * g1[k] + (1.0 - cos[..., i, :, :]) * g2[k])
            elif jtype == "prismatic":
                T = T @ (eye + q[..., i, None, None] * g1[k])
            out.append(T)
        return torch.stack(out, dim=-3)
