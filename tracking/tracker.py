"""The stereo tracker: a few AdamW steps per frame on ``T_cam_base``, from the previous frame's pose.

Pose: ``T_cam_base = P @ se3_exp(xi) @ P⁻¹ @ T_ref`` with ``xi = (v, ω)`` a small twist in axes of the LEFT
camera frame (metres, radians) about the pivot ``P``, the robot's centre at the start of the frame (a rotation
about the camera's own origin would swing the robot metres away and couple rotation with translation), and
``T_ref`` the pose at the start of the frame; after each frame the best iterate
becomes ``T_ref`` and ``xi`` is reset, while the one AdamW instance (and its moments) is kept across frames. The right
view is rendered through ``T_right_left``. The robot is posed by forward kinematics once per joint
configuration (cached while the joints do not change). Loss: Tversky (α on false positives, β on false
negatives) summed over both views, rendered inside the robot's ROI of each view. The loss and its gradient in
``T_cam_base`` come from the compiled :class:`tracking.objective.StereoObjective` (both views concurrently),
:func:`tracking._twist.twist_gradient` chains that gradient to ``xi``, and :class:`tracking.optim.AdamW`
steps ``xi``; :meth:`StereoTracker.render` is the torch-autograd reference of the objective.

Per frame: choose the hyperparameters (:mod:`tracking.motion`: adaptive regimes or a fixed mode), run
``iters`` AdamW steps with gradient clipping, evaluate the final pose too, keep the best iterate, and
hold the previous pose if the result is not finite.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import torch

from robotrack_data.camera import StereoRig
from robotrack_data.robot import RobotModel
from tracking._twist import pose, twist_gradient
from tracking.config import TrackerConfig
from tracking.losses import tversky_loss
from tracking.motion import ROI_PAD_PX, classify, dilated_roi, hyperparameters, motion_cues
from tracking.objective import StereoObjective, ViewRender
from tracking.occluders import Occluder, posed_with_occluders
from tracking.optim import AdamW, clip_grad_norm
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
        # unchanged: it is applied per mesh (link or occluder), to the faces of the closed ones
        parts = [(m.vertices, m.faces) for m in robot.meshes] + [(o.vertices, o.faces) for o in self.occluders]
        self.cull_faces = np.concatenate(
            [np.full(len(f), closed_outward(v, f)) for v, f in parts] or [np.zeros(0, dtype=bool)]
        )
        self.rig = rig
        self.config = config or TrackerConfig()
        self.objective = StereoObjective(
            rig,
            alpha=self.config.alpha,
            beta=self.config.beta,
            eps=self.config.eps,
        )
        self.T_ref = np.array(T_cam_base, dtype=np.float64)  # (4, 4) left camera <- robot base, frame start
        self.xi = np.zeros(6)  # the increment of the current frame, (v, ω)
        hp = hyperparameters(self.config.mode, "stable")
        self.optimizer = AdamW(self.xi, lr=hp.lr, betas=hp.betas, weight_decay=hp.weight_decay)
        self._grad_clip = hp.grad_clip
        self.T_right_left = torch.as_tensor(rig.T_right_left, dtype=torch.float64)
        self._q: np.ndarray | None = None
        self._verts_base: torch.Tensor | None = None
        self._centre_base = np.zeros(3)
        self._topology: FaceTopology | None = None
        self._n_robot_faces = 0
        self._prev_seg: np.ndarray | None = None
        self._T_prev: np.ndarray | None = None  # the pose of the frame before the previous one
        self.regime = "stable" if self.config.mode == "adaptive" else self.config.mode

    # -- scene --------------------------------------------------------------------------------------
    def set_joints(self, q: np.ndarray) -> None:
        """Pose the robot meshes for joint positions ``q`` (J,) rad; cached while q does not change."""
        q = np.asarray(q, dtype=np.float64)
        if self._q is not None and np.array_equal(q, self._q):
            return
        verts, all_faces, self._n_robot_faces = posed_with_occluders(self.robot, q, self.occluders)
        self._verts_base = torch.as_tensor(verts, dtype=torch.float64)
        self._centre_base = verts.mean(axis=0)
        if self._topology is None or not np.array_equal(self._topology.faces, all_faces):
            self._topology = neighbours(all_faces)
        self.objective.set_scene(verts, self._topology, self._n_robot_faces, self.cull_faces)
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
        """Silhouettes of both views (inside each view's ROI) and, with ``segs``, the stereo loss, through torch
        autograd (differentiable in ``T_cam_base``).

        This is the reference path, built from :mod:`tracking.silhouette` and :func:`tracking.losses.tversky_loss`;
        :meth:`step` evaluates the same loss and gradient with the compiled :attr:`objective` (the tests hold the
        two to each other). ``seg_sums``: ``|S|`` of each full segmentation, if already known."""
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
                cull_backfaces=self.cull_faces,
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

    def full_image(self, mask: torch.Tensor | np.ndarray, roi: Roi | None, view: str) -> np.ndarray:
        """A view's silhouette ``(H, W)`` from its window render ``(mask, roi)`` (``roi`` None: the whole image)."""
        cam = self.rig.left if view == "left" else self.rig.right
        m = mask.detach().numpy() if isinstance(mask, torch.Tensor) else np.asarray(mask)
        if roi is None:
            return m
        full = np.zeros((cam.height, cam.width))
        crop(full, roi)[...] = m
        return full

    @staticmethod
    def _hard_iou(render: ViewRender, seg: np.ndarray, n_seg: int) -> float:
        """IoU of ``render > 0.5`` and ``seg > 0.5`` (``n_seg`` pixels in the whole image), from the window."""
        a = render.mask > 0.5
        inter = np.count_nonzero(a & (crop(seg, render.roi) > 0.5))
        union = np.count_nonzero(a) + n_seg - inter
        return float(inter / union) if union else 1.0

    # -- tracking -----------------------------------------------------------------------------------
    def _choose_hyper(self, seg_left: np.ndarray, stale_left: ViewRender) -> None:
        """Set the AdamW settings; ``stale_left`` is the left render of the frame's start pose."""
        if self.config.mode == "adaptive" and self._prev_seg is not None:
            cam = self.rig.left
            roi = stale_left.roi
            w = _window(roi, cam.width, cam.height, ROI_PAD_PX)  # the dilated render lies inside
            stale = np.zeros((w.height, w.width))
            stale[roi.v0 - w.v0 : roi.v0 - w.v0 + roi.height, roi.u0 - w.u0 : roi.u0 - w.u0 + roi.width] = (
                stale_left.mask
            )
            diagonal = math.hypot(cam.width, cam.height)
            cues = motion_cues(crop(self._prev_seg, w), crop(seg_left, w), dilated_roi(stale), diagonal=diagonal)
            self.regime = classify(cues)
        hp = hyperparameters(self.config.mode, self.regime)
        self.optimizer.lr, self.optimizer.betas, self.optimizer.weight_decay = hp.lr, hp.betas, hp.weight_decay
        self._grad_clip = hp.grad_clip

    def _pivot(self) -> np.ndarray:
        """Translation to the robot's centre in the left camera frame: the increment rotates about it."""
        P = np.eye(4)
        P[:3, 3] = self.T_ref[:3, :3] @ self._centre_base + self.T_ref[:3, 3]
        return P

    def step(self, seg_left: np.ndarray, seg_right: np.ndarray, q: np.ndarray) -> FrameResult:
        """Track one frame: segmentations ``(H, W)`` in [0, 1] at the rig's resolution, joints ``q``."""
        t0 = time.perf_counter()
        self.set_joints(q)
        # float64 once here, not at each of the frame's evaluations
        segs = {v: np.ascontiguousarray(seg, dtype=np.float64) for v, seg in (("left", seg_left), ("right", seg_right))}
        stats = self.objective.segs_stats(segs)
        sums = {view: stat[0] for view, stat in stats.items()}
        best: tuple[float, np.ndarray, dict[str, ViewRender]] | None = None
        T_last = self.T_ref.copy()
        if self.config.predict == "constant-velocity" and self._T_prev is not None:
            value, _, views = self.objective(self.T_ref, segs, sums, want_grad=False)
            self._choose_hyper(segs["left"], views["left"])
            best = (value, self.T_ref.copy(), views)
            T_pred = self.T_ref @ np.linalg.inv(self._T_prev) @ self.T_ref
            if self.objective(T_pred, segs, sums, want_grad=False)[0] < value:
                self.T_ref = T_pred
        pivot = self._pivot()
        start = np.linalg.inv(pivot) @ self.T_ref  # constant over the frame's iterations
        for k in range(self.config.iters + 1):
            last = k == self.config.iters  # the last iterate is only evaluated
            T = pose(self.xi, pivot, start)
            value, grad_T, views = self.objective(T, segs, sums, want_grad=not last)
            if k == 0 and best is None:  # the first iterate is the start pose: its render is the stale render
                self._choose_hyper(segs["left"], views["left"])
            if math.isfinite(value) and (best is None or value < best[0]):
                best = (value, T, views)
            if last or not math.isfinite(value):
                break
            grad = twist_gradient(self.xi, pivot, start, grad_T)  # T = pivot exp(hat(xi)) start
            if not np.isfinite(grad).all():
                break
            clip_grad_norm(grad, self._grad_clip)
            self.optimizer.step(grad)
        held = best is None or not np.isfinite(best[1]).all()
        if held:  # hold the previous pose, forget the increment
            T_best, value = T_last, math.nan
            views = self.objective(T_last, segs, sums, want_grad=False)[2]
        else:
            value, T_best, views = best  # type: ignore[misc]
        self._T_prev = T_last
        self.T_ref = T_best.copy()  # continue from the best iterate
        self.xi[...] = 0.0
        self._prev_seg = segs["left"]
        ious = {v: self._hard_iou(views[v], segs[v], stats[v][1]) for v in VIEWS}
        return FrameResult(
            T_cam_base=T_best.copy(),
            loss=value,
            iou_left=ious["left"],
            iou_right=ious["right"],
            regime=self.regime,
            lr=self.optimizer.lr,
            iterations=self.config.iters,
            ms=1000 * (time.perf_counter() - t0),
            held=held,
        )
