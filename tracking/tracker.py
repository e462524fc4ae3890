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
from robotrack_data.robot import RobotModel
from tracking.config import TrackerConfig
from tracking.losses import tversky_loss
from tracking.motion import ROI_PAD_PX, classify, dilated_roi, hyperparameters, motion_cues
from tracking.occluders import Occluder, posed_with_occluders
from tracking.silhouette import (
    FaceTopology,
    Roi,
    closed_outward,
    crop,
    mesh_roi,
    neighbours,
    render_occluded_silhouette,
)

VIEWS = ("left", "right")


def _generators() -> torch.Tensor:
    """``(6, 4, 4)``: the se(3) generators, ``hat(xi) = sum_i xi_i G_i`` for ``xi = (v, ω)``."""
    G = torch.zeros(6, 4, 4, dtype=torch.float64)
    G[0, 0, 3] = G[1, 1, 3] = G[2, 2, 3] = 1.0
    for i, (a, b) in enumerate(((2, 1), (0, 2), (1, 0))):  # ω_x, ω_y, ω_z
        G[3 + i, a, b], G[3 + i, b, a] = 1.0, -1.0
    return G


_SE3_GENERATORS = _generators()  # exp(hat(xi)) by torch.linalg.matrix_exp: one op, 3x cheaper than Rodrigues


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


def _window(roi: Roi | None, width: int, height: int, pad: int = 0) -> Roi:
    """``roi`` (``None``: the whole image) grown by ``pad`` pixels and clipped to the image."""
    if roi is None:
        return Roi(0, 0, width, height)
    u0, v0 = max(0, roi.u0 - pad), max(0, roi.v0 - pad)
    u1, v1 = min(width, roi.u0 + roi.width + pad), min(height, roi.v0 + roi.height + pad)
    return Roi(u0, v0, u1 - u0, v1 - v0)


class StereoTracker:
    """Tracks ``T_cam_base`` over a stereo sequence of segmentation probabilities.

    ``rig``: the cameras at the render resolution (segmentations are given at that size). ``occluders``:
    rigid bodies on robot links that hide the robot but are not robot in the segmentation (the tag plate);
    they are rendered with the robot and the pixels they cover are left out of the loss.
    """

    def __init__(
        self,
        robot: RobotModel,
        rig: StereoRig,
        T_cam_base: np.ndarray,
        config: TrackerConfig | None = None,
        *,
        occluders: tuple[Occluder, ...] | list[Occluder] = (),
    ):
        self.robot = robot
        self.occluders = tuple(occluders)
        for occ in self.occluders:
            if occ.link not in robot.links:
                raise ValueError(f"occluder {occ.name!r} is on link {occ.link!r}, not a link of {robot.name}")
        # back-face culling halves the rasterising and leaves the silhouette of closed, outward-wound meshes
        self.cull_backfaces = all(closed_outward(m.vertices, m.faces) for m in robot.meshes) and all(
            closed_outward(o.vertices, o.faces) for o in self.occluders
        )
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
        self._n_robot_faces = 0
        self._prev_seg: np.ndarray | None = None
        self._T_prev: torch.Tensor | None = None  # the pose of the frame before the previous one
        self.regime = "stable" if self.config.mode == "adaptive" else self.config.mode

    # -- scene --------------------------------------------------------------------------------------
    def set_joints(self, q: np.ndarray) -> None:
        """Pose the robot meshes for joint positions ``q`` (J,) rad; cached while q does not change."""
        q = np.asarray(q, dtype=np.float64)
        if self._q is not None and np.array_equal(q, self._q):
            return
        verts, all_faces, self._n_robot_faces = posed_with_occluders(self.robot, q, self.occluders)
        self._verts_base = torch.as_tensor(verts, dtype=torch.float64)
        if self._topology is None or not np.array_equal(self._topology.faces, all_faces):
            self._topology = neighbours(all_faces)
        self._q = q.copy()

    def _views(self, T_cam_base: torch.Tensor) -> dict[str, torch.Tensor]:
        assert self._verts_base is not None
        R, t = T_cam_base[:3, :3], T_cam_base[:3, 3]
        left = self._verts_base @ R.T + t
        Rr, tr = self.T_right_left[:3, :3], self.T_right_left[:3, 3]
        return {"left": left, "right": left @ Rr.T + tr}

    def render(
        self,
        T_cam_base: torch.Tensor,
        segs: dict[str, np.ndarray] | None = None,
        seg_sums: dict[str, float] | None = None,
    ):
        """Silhouettes of both views (inside each view's ROI) and, with ``segs``, the stereo loss.

        ``seg_sums``: ``|S|`` of each full segmentation, if already known (computed otherwise)."""
        cams = {"left": self.rig.left, "right": self.rig.right}
        out = {}
        loss = torch.zeros((), dtype=torch.float64)
        for view, verts in self._views(T_cam_base).items():
            cam = cams[view]
            roi = mesh_roi(verts, cam.K, cam.width, cam.height)
            mask, occluded = render_occluded_silhouette(
                verts,
                self._topology,
                self._n_robot_faces,
                cam.K,
                cam.width,
                cam.height,
                roi=roi,
                n_threads=None,  # numba's thread count: the rasteriser's row bands in parallel
                cull_backfaces=self.cull_backfaces,
            )
            out[view] = (mask, roi)
            if segs is not None:
                seg = segs[view]
                seg_crop = crop(seg, roi)
                seg_sum = float(seg.sum()) if seg_sums is None else seg_sums[view]
                if occluded.any():  # what an occluder hides is unknown: out of the loss
                    seg_sum -= float(seg_crop[occluded].sum())
                    seg_crop = np.where(occluded, 0.0, seg_crop)
                loss = loss + tversky_loss(
                    mask,
                    torch.as_tensor(seg_crop, dtype=torch.float64),
                    self.config.alpha,
                    self.config.beta,
                    self.config.eps,
                    seg_sum=seg_sum,
                )
        return out, loss

    def full_image(self, mask: torch.Tensor, roi: Roi | None, view: str) -> np.ndarray:
        """A view's silhouette ``(H, W)`` from its ROI render ``(mask, roi)`` (as :meth:`render` returns it)."""
        cam = self.rig.left if view == "left" else self.rig.right
        m = mask.detach().numpy()
        if roi is None:
            return m
        full = np.zeros((cam.height, cam.width))
        crop(full, roi)[...] = m
        return full

    def _hard_iou(self, mask: torch.Tensor, roi: Roi | None, view: str, seg: np.ndarray, n_seg: int) -> float:
        """IoU of ``render > 0.5`` and ``seg > 0.5`` (``n_seg`` pixels in the whole image), from the ROI."""
        cam = self.rig.left if view == "left" else self.rig.right
        a = mask.detach().numpy() > 0.5
        inter = np.count_nonzero(a & (crop(seg, _window(roi, cam.width, cam.height)) > 0.5))
        union = np.count_nonzero(a) + n_seg - inter
        return float(inter / union) if union else 1.0

    # -- tracking -----------------------------------------------------------------------------------
    def _choose_hyper(self, seg_left: np.ndarray, stale_left: tuple[torch.Tensor, Any]) -> None:
        """Set the AdamW settings; ``stale_left`` is the left render (mask, roi) of the frame's start pose."""
        if self.config.mode == "adaptive" and self._prev_seg is not None:
            mask, roi = stale_left
            cam = self.rig.left
            w = _window(roi, cam.width, cam.height, ROI_PAD_PX)  # the dilated render lies inside
            stale = np.zeros((w.height, w.width))
            r = _window(roi, cam.width, cam.height)
            stale[r.v0 - w.v0 : r.v0 - w.v0 + r.height, r.u0 - w.u0 : r.u0 - w.u0 + r.width] = mask.detach().numpy()
            diagonal = math.hypot(cam.width, cam.height)
            cues = motion_cues(crop(self._prev_seg, w), crop(seg_left, w), dilated_roi(stale), diagonal=diagonal)
            self.regime = classify(cues)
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
        sums = {view: float(seg.sum()) for view, seg in segs.items()}
        best: tuple[float, torch.Tensor, dict] | None = None
        T_last = self.T_ref.clone()
        if self.config.predict == "constant-velocity" and self._T_prev is not None:
            with torch.no_grad():
                views, loss = self.render(self.T_ref, segs, sums)
                self._choose_hyper(seg_left, views["left"])
                best = (float(loss), self.T_ref.clone(), views)
                T_pred = self.T_ref @ torch.linalg.inv(self._T_prev) @ self.T_ref
                if float(self.render(T_pred, segs, sums)[1]) < best[0]:
                    self.T_ref = T_pred
        pivot = self._pivot()
        start = torch.linalg.inv(pivot) @ self.T_ref  # constant over the frame's iterations
        for k in range(self.config.iters + 1):
            last = k == self.config.iters
            with torch.set_grad_enabled(not last):  # the last iterate is only evaluated
                T = pivot @ torch.linalg.matrix_exp(torch.tensordot(self.xi, _SE3_GENERATORS, 1)) @ start
                views, loss = self.render(T, segs, sums)
            if k == 0 and best is None:  # the first iterate is the start pose: its render is the stale render
                self._choose_hyper(seg_left, views["left"])
            value = float(loss.detach())
            if math.isfinite(value) and (best is None or value < best[0]):
                best = (value, T.detach().clone(), views)
            if last or not math.isfinite(value):
                break
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if not bool(torch.isfinite(self.xi.grad).all()):  # type: ignore[arg-type]
                break
            torch.nn.utils.clip_grad_norm_([self.xi], self._grad_clip)
            self.optimizer.step()
        held = best is None or not bool(torch.isfinite(best[1]).all())
        if held:  # hold the previous pose, forget the increment
            T_best, value, views = T_last.clone(), math.nan, self.render(T_last)[0]
        else:
            value, T_best, views = best  # type: ignore[misc]
        with torch.no_grad():  # continue from the best iterate
            self._T_prev = T_last
            self.T_ref = T_best
            self.xi.zero_()
        self._prev_seg = seg_left
        ious = {v: self._hard_iou(*views[v], v, segs[v], int(np.count_nonzero(segs[v] > 0.5))) for v in VIEWS}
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
