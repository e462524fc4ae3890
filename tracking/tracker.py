"""The stereo tracker: a few AdamW steps per frame on ``T_cam_base``, from the previous frame's pose.

Pose: ``T_cam_base = P @ se3_exp(xi) @ P⁻¹ @ T_ref`` with ``xi = (v, ω)`` a small twist in axes of the LEFT
camera frame (metres, radians) about the pivot ``P``, the robot's centre at the start of the frame (a rotation
about the camera's own origin would swing the robot metres away and couple rotation with translation), and
``T_ref`` the pose at the start of the frame; after each frame the best iterate
becomes ``T_ref`` and ``xi`` is reset, while the one AdamW instance (and its moments) is kept across frames. The right
view is rendered through ``T_right_left``. The robot is posed by forward kinematics once per joint
configuration (cached while the joints do not change). Loss: Tversky (α on false positives, β on false
negatives) summed over both views, rendered inside the robot's ROI of each view.

Per frame: choose the hyperparameters (:mod:`tracking.motion`: adaptive regimes or a fixed mode), run
``iters`` AdamW steps with gradient clipping, evaluate the final pose too, keep the best iterate, and
hold the previous pose if the result is not finite.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from robotrack_data.camera import StereoRig
from robotrack_data.geometry import se3_torch
from robotrack_data.robot import RobotModel
from tracking.losses import tversky_loss
from tracking.motion import Mode, classify, dilated_roi, hyperparameters, motion_cues
from tracking.silhouette import FaceTopology, mesh_roi, neighbours, render_silhouette

VIEWS = ("left", "right")


@dataclass(frozen=True)
class TrackerConfig:
    """Tracker parameters (recorded in a run's meta.json)."""

    iters: int = 5
    mode: Mode = "adaptive"
    alpha: float = 0.7
    beta: float = 0.3
    eps: float = 1e-6

    def __post_init__(self) -> None:
        if self.iters < 1:
            raise ValueError("iters must be at least 1")
        hyperparameters(self.mode, "stable")  # validates the mode


@dataclass(frozen=True)
class FrameResult:
    """What the tracker did on one frame."""

    T_cam_base: np.ndarray  # (4, 4) left camera optical frame <- robot base
    loss: float
    iou_left: float
    iou_right: float
    regime: str
    lr: float
    iterations: int
    ms: float
    held: bool  # the result was not finite: the previous pose was kept


def _hard_iou(mask: np.ndarray, seg: np.ndarray) -> float:
    a, b = mask > 0.5, seg > 0.5
    union = np.count_nonzero(a | b)
    return float(np.count_nonzero(a & b) / union) if union else 1.0


class StereoTracker:
    """Tracks ``T_cam_base`` over a stereo sequence of segmentation probabilities.

    ``rig``: the cameras at the render resolution (segmentations are given at that size).
    """

    def __init__(self, robot: RobotModel, rig: StereoRig, T_cam_base: np.ndarray, config: TrackerConfig | None = None):
        self.robot = robot
        self.rig = rig
        self.config = config or TrackerConfig()
        self.T_ref = torch.as_tensor(np.asarray(T_cam_base, dtype=np.float64))
        self.xi = torch.zeros(6, dtype=torch.float64, requires_grad=True)
        hp = hyperparameters(self.config.mode, "stable")
        self.optimizer = torch.optim.AdamW([self.xi], lr=hp.lr, betas=hp.betas, weight_decay=hp.weight_decay)
        self.T_right_left = torch.as_tensor(rig.T_right_left, dtype=torch.float64)
        self._q: np.ndarray | None = None
        self._verts_base: torch.Tensor | None = None
        self._topology: FaceTopology | None = None
        self._prev_seg: np.ndarray | None = None
        self.regime = "stable" if self.config.mode == "adaptive" else self.config.mode

    # -- scene --------------------------------------------------------------------------------------
    def set_joints(self, q: np.ndarray) -> None:
        """Pose the robot meshes for joint positions ``q`` (J,) rad; cached while q does not change."""
        q = np.asarray(q, dtype=np.float64)
        if self._q is not None and np.array_equal(q, self._q):
            return
        posed = self.robot.posed_mesh(q)
        self._verts_base = torch.as_tensor(posed.vertices, dtype=torch.float64)
        if self._topology is None or not np.array_equal(self._topology.faces, posed.faces):
            self._topology = neighbours(np.asarray(posed.faces))
        self._q = q.copy()

    def _views(self, T_cam_base: torch.Tensor) -> dict[str, torch.Tensor]:
        assert self._verts_base is not None
        R, t = T_cam_base[:3, :3], T_cam_base[:3, 3]
        left = self._verts_base @ R.T + t
        Rr, tr = self.T_right_left[:3, :3], self.T_right_left[:3, 3]
        return {"left": left, "right": left @ Rr.T + tr}

    def render(self, T_cam_base: torch.Tensor, segs: dict[str, np.ndarray] | None = None):
        """Silhouettes of both views (inside each view's ROI) and, with ``segs``, the stereo loss."""
        cams = {"left": self.rig.left, "right": self.rig.right}
        out = {}
        loss = torch.zeros((), dtype=torch.float64)
        for view, verts in self._views(T_cam_base).items():
            cam = cams[view]
            roi = mesh_roi(verts, cam.K, cam.width, cam.height)
            mask = render_silhouette(verts, self._topology, cam.K, cam.width, cam.height, roi=roi, cull_backfaces=False)
            out[view] = (mask, roi)
            if segs is not None:
                seg = segs[view]
                crop = seg if roi is None else seg[roi.v0 : roi.v0 + roi.height, roi.u0 : roi.u0 + roi.width]
                loss = loss + tversky_loss(
                    mask,
                    torch.as_tensor(crop, dtype=torch.float64),
                    self.config.alpha,
                    self.config.beta,
                    self.config.eps,
                    seg_sum=float(seg.sum()),
                )
        return out, loss

    def _full(self, mask: torch.Tensor, roi, view: str) -> np.ndarray:
        cam = self.rig.left if view == "left" else self.rig.right
        full = np.zeros((cam.height, cam.width))
        m = mask.detach().numpy()
        if roi is None:
            return m
        full[roi.v0 : roi.v0 + roi.height, roi.u0 : roi.u0 + roi.width] = m
        return full

    # -- tracking -----------------------------------------------------------------------------------
    def _choose_hyper(self, seg_left: np.ndarray, stale_left: tuple[torch.Tensor, Any]) -> None:
        """Set the AdamW settings; ``stale_left`` is the left render (mask, roi) of the frame's start pose."""
        if self.config.mode == "adaptive" and self._prev_seg is not None:
            stale = self._full(*stale_left, "left")
            self.regime = classify(motion_cues(self._prev_seg, seg_left, dilated_roi(stale)))
        hp = hyperparameters(self.config.mode, self.regime)
        for group in self.optimizer.param_groups:
            group["lr"], group["betas"], group["weight_decay"] = hp.lr, hp.betas, hp.weight_decay
        self._grad_clip = hp.grad_clip

    def _pivot(self) -> torch.Tensor:
        """Translation to the robot's centre in the left camera frame: the increment rotates about it."""
        assert self._verts_base is not None
        centre = self._verts_base.mean(dim=0) @ self.T_ref[:3, :3].T + self.T_ref[:3, 3]
        P = torch.eye(4, dtype=torch.float64)
        P[:3, 3] = centre
        return P

    def step(self, seg_left: np.ndarray, seg_right: np.ndarray, q: np.ndarray) -> FrameResult:
        """Track one frame: segmentations ``(H, W)`` in [0, 1] at the rig's resolution, joints ``q``."""
        t0 = time.perf_counter()
        self.set_joints(q)
        segs = {"left": seg_left, "right": seg_right}
        best: tuple[float, torch.Tensor, dict] | None = None
        pivot = self._pivot()
        for k in range(self.config.iters + 1):
            T = pivot @ se3_torch.se3_exp(self.xi) @ torch.linalg.inv(pivot) @ self.T_ref
            views, loss = self.render(T, segs)
            if k == 0:  # the first iterate is the start pose: its render is the stale render
                self._choose_hyper(seg_left, views["left"])
            value = float(loss.detach())
            if math.isfinite(value) and (best is None or value < best[0]):
                best = (value, T.detach().clone(), views)
            if k == self.config.iters or not math.isfinite(value):
                break
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if not bool(torch.isfinite(self.xi.grad).all()):  # type: ignore[arg-type]
                break
            torch.nn.utils.clip_grad_norm_([self.xi], self._grad_clip)
            self.optimizer.step()
        held = best is None or not bool(torch.isfinite(best[1]).all())
        if held:  # hold the previous pose, forget the increment
            T_best, value, views = self.T_ref.clone(), math.nan, self.render(self.T_ref)[0]
        else:
            value, T_best, views = best  # type: ignore[misc]
        with torch.no_grad():  # continue from the best iterate
            self.T_ref = T_best
            self.xi.zero_()
        self._prev_seg = seg_left
        ious = {v: _hard_iou(self._full(*views[v], v), segs[v]) for v in VIEWS}
        return FrameResult(
            T_cam_base=T_best.numpy().copy(),
            loss=value,
            iou_left=ious["left"],
            iou_right=ious["right"],
            regime=self.regime,
            lr=float(self.optimizer.param_groups[0]["lr"]),
            iterations=self.config.iters,
            ms=1000 * (time.perf_counter() - t0),
            held=held,
        )
