"""Stereo differentiable-rendering refinement of a static ``T_cam_base`` over one or more frames.

Pose: ``T_cam_base = P exp(ξ) P⁻¹ T_0`` with ``ξ = (v, ω)`` a twist in LEFT camera axes about the pivot
``P`` (the robot's centre at ``T_0``), as in the tracker, optimised by AdamW. Every frame (its own joints,
hence its own posed mesh, and its own masks) is rendered into both views (:func:`tracking.silhouette.
render_silhouette` inside the robot's ROI; the right view through ``T_right_left``) and the losses are summed
over frames and views.

1. **Wide basin**: soft Dice plus the exponential distance-transform loss
   (:func:`tracking.losses.distance_loss`, weights from each mask once) for up to ``iterations`` steps,
   the learning rate halved when the loss stops improving for ``patience`` steps (``ReduceLROnPlateau``),
   stopping when it falls below ``min_lr``.
2. **Polish**: the Tversky loss (:func:`tracking.losses.tversky_loss`, ``alpha`` on false positives,
   ``beta`` on false negatives) for up to ``polish_iterations`` steps from the best stage-1 pose, same
   schedule from ``polish_lr``. The default is the symmetric ``alpha = beta = 0.5`` (as the tracker's):
   ``0.7 / 0.3`` favours a silhouette slightly smaller than soft or noisy masks, a bias that a static
   calibration cannot afford (measured on synthetic masks at 960x540, 3 frames, silhouettes only: 5.5 mm
   and 0.8° off the truth with 0.7 / 0.3, 1.8 mm and 0.5° with 0.5 / 0.5).

With ``depth_weight > 0`` and depth matches on the frames, both stages add the depth data term
``depth_weight · mean Huber(n · (T⁻¹ p − m)) / σ²`` over the ICP's inlier matches (held fixed: the
refinement moves millimetres), ``σ`` the ICP's robust residual scale: accurate depth (small σ) keeps the
pose where the depth puts it, noisy stereo depth (σ of several mm) leaves the silhouettes in charge.

Each stage keeps its best iterate (the start pose included), so a refinement never returns a pose its own
loss rates worse than where it began. Reported: hard IoU (render > 0.5 vs mask ≥ 0.5, full image) per frame
and view, at the start and at the end.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from robotrack_data.camera import StereoRig
from robotrack_data.geometry import se3_torch
from robotrack_data.progress import VIEWS, ProgressFn
from tracking.calibrate.errors import CalibrationError
from tracking.losses import distance_loss, distance_weights, soft_dice_loss, tversky_loss
from tracking.silhouette import FaceTopology, Roi, crop, mesh_roi, neighbours, render_occluded_silhouette

__all__ = ["DepthTerm", "RefineFrame", "RefineOptions", "RefineResult", "refine"]


@dataclass(frozen=True, eq=False)
class DepthTerm:
    """Fixed point-to-plane matches of one frame's depth points (from the ICP pose).

    ``points_cam`` ``(N, 3)`` observed points (left camera frame), ``model_base`` ``(N, 3)`` and
    ``normals_base`` ``(N, 3)`` their matched model points and normals (base frame); ``sigma_m`` the depth
    residual scale (ICP's robust estimate).
    """

    points_cam: np.ndarray
    model_base: np.ndarray
    normals_base: np.ndarray
    sigma_m: float


@dataclass(frozen=True, eq=False)
class RefineFrame:
    """One frame of a refinement (this one's and :func:`tracking.calibrate.contour.contour_refine`'s): the posed
    robot (and occluders) ``vertices_base`` ``(V, 3)`` (base frame, metres), the masks ``seg_left``, ``seg_right``
    ``(H, W)`` in [0, 1] at the rig's resolution, and optionally its depth matches."""

    vertices_base: np.ndarray
    seg_left: np.ndarray
    seg_right: np.ndarray
    depth: DepthTerm | None = None


@dataclass(frozen=True)
class RefineOptions:
    """Refinement settings (learning rates in metres / radians per step, AdamW). ``torch_threads``: torch's
    intra-op threads during the refinement (restored after): the tensors are small, and on a busy 2-core
    machine 2 threads made it ~12x slower than 1."""

    iterations: int = 200
    lr: float = 2e-3
    distance_weight: float = 1.0
    distance_decay: float = 0.05
    polish_iterations: int = 100
    polish_lr: float = 5e-4
    alpha: float = 0.5
    beta: float = 0.5
    eps: float = 1e-6
    patience: int = 8
    factor: float = 0.5
    min_lr: float = 2e-5
    grad_clip: float = 1.0
    depth_weight: float = 0.02
    torch_threads: int = 1

    def __post_init__(self) -> None:
        if self.iterations < 0 or self.polish_iterations < 0 or self.lr <= 0 or self.polish_lr <= 0:
            raise CalibrationError(f"bad refinement options {self}")


@dataclass(frozen=True)
class RefineResult:
    """The refined ``T_cam_base`` (4, 4); IoU ``(F, 2)`` (left, right) per frame at the start and the end;
    steps taken per stage; best loss per stage; the loss curves."""

    T_cam_base: np.ndarray
    iou_start: np.ndarray
    iou: np.ndarray
    steps: tuple[int, int]
    loss: tuple[float, float]
    curves: tuple[tuple[float, ...], tuple[float, ...]]


def _depth_tensors(term: DepthTerm | None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, float] | None:
    if term is None or len(term.points_cam) == 0:
        return None
    p, m, n = (
        torch.as_tensor(np.asarray(a, dtype=np.float64)) for a in (term.points_cam, term.model_base, term.normals_base)
    )
    return p, m, n, float(term.sigma_m)


class _Scene:
    def __init__(self, frames: Sequence[RefineFrame], rig: StereoRig, options: RefineOptions) -> None:
        self.rig = rig
        self.opts = options
        self.cams = {"left": rig.left, "right": rig.right}
        self.T_right_left = torch.as_tensor(np.asarray(rig.T_right_left, dtype=np.float64))
        self.verts = [torch.as_tensor(np.asarray(f.vertices_base, dtype=np.float64)) for f in frames]
        self.segs = []
        self.weights = []
        self.seg_sum: list[dict[str, float]] = []
        self.seg_count: list[dict[str, int]] = []
        for f in frames:
            segs, weights = {}, {}
            for view, seg in (("left", f.seg_left), ("right", f.seg_right)):
                cam = self.cams[view]
                seg = np.asarray(seg, dtype=np.float64)
                if seg.shape != (cam.height, cam.width):
                    raise CalibrationError(f"{view} mask is {seg.shape[::-1]}, the rig {cam.width}x{cam.height}")
                segs[view] = seg
                weights[view] = distance_weights(seg, options.distance_decay).numpy()
            self.segs.append(segs)
            self.weights.append(weights)
            self.seg_sum.append({v: float(s.sum()) for v, s in segs.items()})
            self.seg_count.append({v: int(np.count_nonzero(s >= 0.5)) for v, s in segs.items()})
        self.depth = [_depth_tensors(f.depth) if options.depth_weight > 0 else None for f in frames]

    def depth_loss(self, T: torch.Tensor) -> torch.Tensor:
        """``depth_weight`` x mean Huber(point-to-plane residual) / sigma² over every frame with depth."""
        total = torch.zeros((), dtype=torch.float64)
        R, t = T[:3, :3], T[:3, 3]
        for d in self.depth:
            if d is None:
                continue
            p, m, n, sigma = d
            p_base = (p - t) @ R  # R^T (p - t) for row vectors
            r = torch.sum(n * (p_base - m), dim=1)
            h = torch.nn.functional.huber_loss(r, torch.zeros_like(r), reduction="mean", delta=1.345 * sigma)
            total = total + self.opts.depth_weight * h / sigma**2
        return total

    def set_topology(self, topology: FaceTopology, n_silhouette_faces: int | None = None) -> None:
        self.topology = topology
        self.n_silhouette_faces = len(topology.faces) if n_silhouette_faces is None else int(n_silhouette_faces)

    def render(self, T: torch.Tensor) -> Iterator[tuple[int, str, torch.Tensor, Roi | None, np.ndarray]]:
        """Yield ``(frame, view, mask, roi, occluded)`` for every frame and view (``occluded``: where an
        occluder is the visible surface, left out of the loss)."""
        R, t = T[:3, :3], T[:3, 3]
        Rr, tr = self.T_right_left[:3, :3], self.T_right_left[:3, 3]
        for k, vb in enumerate(self.verts):
            left = vb @ R.T + t
            for view, verts in (("left", left), ("right", left @ Rr.T + tr)):
                cam = self.cams[view]
                roi = mesh_roi(verts, cam.K, cam.width, cam.height)
                mask, occluded = render_occluded_silhouette(
                    verts, self.topology, self.n_silhouette_faces, cam.K, cam.width, cam.height, roi=roi
                )
                yield k, view, mask, roi, occluded

    def loss(self, T: torch.Tensor, stage: int) -> tuple[torch.Tensor, np.ndarray]:
        o = self.opts
        total = torch.zeros((), dtype=torch.float64)
        iou = np.zeros((len(self.verts), 2))
        for k, view, mask, roi, occluded in self.render(T):
            seg = self.segs[k][view]
            crop_np = crop(seg, roi)
            seg_sum = self.seg_sum[k][view]
            seg_count = self.seg_count[k][view]
            if occluded.any():  # what an occluder hides is unknown
                seg_sum -= float(crop_np[occluded].sum())
                seg_count -= int(np.count_nonzero(crop_np[occluded] >= 0.5))
                crop_np = np.where(occluded, 0.0, crop_np)
            seg_t = torch.as_tensor(crop_np)
            if stage == 1:
                w = torch.as_tensor(crop(self.weights[k][view], roi))
                total = total + soft_dice_loss(mask, seg_t, o.eps, seg_sum=seg_sum)
                total = total + o.distance_weight * distance_loss(mask, w, o.eps)
            else:
                total = total + tversky_loss(mask, seg_t, o.alpha, o.beta, o.eps, seg_sum=seg_sum)
            iou[k, VIEWS.index(view)] = _hard_iou(mask.detach().numpy(), crop_np, seg_count)
        return total + self.depth_loss(T), iou


def _hard_iou(mask_crop: np.ndarray, seg_crop: np.ndarray, seg_count: int) -> float:
    """IoU of render > 0.5 and mask >= 0.5 over the full image; the render is 0 outside its ROI crop."""
    a, b = mask_crop > 0.5, seg_crop >= 0.5
    inter = np.count_nonzero(a & b)
    union = np.count_nonzero(a) + seg_count - inter
    return float(inter / union) if union else 1.0


def _stage(
    scene: _Scene,
    T0: torch.Tensor,
    stage: int,
    iterations: int,
    lr: float,
    opts: RefineOptions,
    tick: Callable[[], None],
) -> tuple[torch.Tensor, float, np.ndarray, list[float], int]:
    """Run one stage from ``T0``; return its best pose, loss, IoU, loss curve and steps taken."""
    centre = torch.stack([v.mean(dim=0) for v in scene.verts]).mean(dim=0)
    P = torch.eye(4, dtype=torch.float64)
    P[:3, 3] = centre @ T0[:3, :3].T + T0[:3, 3]
    P_inv = torch.linalg.inv(P)
    xi = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    opt = torch.optim.AdamW([xi], lr=lr, betas=(0.9, 0.999), weight_decay=0.0)
    sched = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, mode="min", factor=opts.factor, patience=opts.patience)
    best: tuple[float, torch.Tensor, np.ndarray] | None = None
    curve: list[float] = []
    steps = 0
    for k in range(iterations + 1):
        T = P @ se3_torch.se3_exp(xi) @ P_inv @ T0
        loss, iou = scene.loss(T, stage)
        value = float(loss.detach())
        curve.append(value)
        if math.isfinite(value) and (best is None or value < best[0]):
            best = (value, T.detach().clone(), iou)
        if k == iterations or not math.isfinite(value) or opt.param_groups[0]["lr"] < opts.min_lr:
            break
        opt.zero_grad(set_to_none=True)
        loss.backward()  # type: ignore[no-untyped-call]  # torch leaves Tensor.backward unannotated
        if xi.grad is None or not bool(torch.isfinite(xi.grad).all()):
            break
        torch.nn.utils.clip_grad_norm_([xi], opts.grad_clip)
        opt.step()
        sched.step(value)
        steps += 1
        tick()
    if best is None:
        raise CalibrationError("refinement: the stereo loss is not finite at the start pose (empty masks?)")
    return best[1], best[0], best[2], curve, steps


def refine(
    frames: Sequence[RefineFrame],
    faces: np.ndarray | FaceTopology,
    rig: StereoRig,
    T_cam_base: np.ndarray,
    options: RefineOptions | None = None,
    *,
    n_silhouette_faces: int | None = None,
    progress: ProgressFn | None = None,
) -> RefineResult:
    """Refine ``T_cam_base`` (4, 4) against the masks of ``frames`` (one shared pose, one mesh per frame).

    ``faces`` ``(F, 3)`` (shared by every frame's vertices) or their :func:`tracking.silhouette.neighbours`;
    ``rig`` the cameras at the masks' resolution (pinhole, rectified). ``n_silhouette_faces``: the robot's
    faces come first and the rest are occluders (:func:`tracking.occluders.posed_with_occluders`); default:
    all faces are robot.
    """
    opts = options or RefineOptions()
    if not frames:
        raise CalibrationError("refinement needs at least one frame")
    if rig.left.distorted or rig.right.distorted:
        raise CalibrationError("refinement renders pinhole cameras: the images must be rectified")
    scene = _Scene(frames, rig, opts)
    scene.set_topology(neighbours(faces), n_silhouette_faces)
    total = opts.iterations + opts.polish_iterations
    done = 0

    def tick() -> None:
        nonlocal done
        done += 1
        if progress is not None:
            progress(done, total)

    T0 = torch.as_tensor(np.asarray(T_cam_base, dtype=np.float64))
    threads = torch.get_num_threads()
    torch.set_num_threads(max(1, opts.torch_threads))  # small tensors: extra intra-op threads only cost
    try:
        with torch.no_grad():
            _, iou_start = scene.loss(T0, 2)
        T1, loss1, iou, curve1, steps1 = _stage(scene, T0, 1, opts.iterations, opts.lr, opts, tick)
        T2, loss2, iou, curve2, steps2 = _stage(scene, T1, 2, opts.polish_iterations, opts.polish_lr, opts, tick)
    finally:
        torch.set_num_threads(threads)
    if progress is not None:
        progress(total, total)
    return RefineResult(
        T_cam_base=T2.numpy().copy(),
        iou_start=iou_start,
        iou=iou,
        steps=(steps1, steps2),
        loss=(loss1, loss2),
        curves=(tuple(curve1), tuple(curve2)),
    )
