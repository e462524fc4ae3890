"""The stereo tracker: contour alignment and AdamW steps per frame on ``T_cam_base``, from the previous frame.

Pose: ``T_cam_base = P @ se3_exp(xi) @ P⁻¹ @ T_ref`` with ``xi = (v, ω)`` a small twist in axes of the LEFT
camera frame (metres, radians) about the pivot ``P``, the robot's centre at the start of the frame (a rotation
about the camera's own origin would swing the robot metres away and couple rotation with translation), and
``T_ref`` the pose at the start of the frame; after each frame the best iterate becomes ``T_ref`` and ``xi`` is
reset, while the one AdamW instance (and its moments) is kept across frames. The right view is rendered
through ``T_right_left``. The robot is posed by forward kinematics once per joint configuration (cached while
the joints do not change). Loss: Tversky (α on false positives, β on false negatives) summed over both views,
rendered inside the robot's ROI of each view. The loss and its gradient in ``T_cam_base`` come from the
compiled :class:`tracking.objective.StereoObjective` (both views concurrently),
:func:`tracking._twist.twist_gradient` chains that gradient to ``xi``, and :class:`tracking.optim.AdamW` steps
``xi``; :meth:`StereoTracker.render` is the torch-autograd reference of the objective. The contour system of
the same renders (:meth:`StereoObjective.contour`, :mod:`tracking._contour`) drives the Gauss–Newton steps.

Per frame (:meth:`StereoTracker.step`, parameters in :class:`tracking.config.TrackerConfig`; the paper's
tracker, :data:`tracking.config.PAPER`, is steps 1, 3 without the extra starts, 5 and 7):

1. **Segmentation check.** A view whose segmentation has fewer than :data:`MIN_SEGMENTED_PX` pixels above
   0.5 is empty; with both empty the frame is ``lost``: the pose is held and the velocity forgotten.
2. **The masks as fitted.** The sequence's edge-bias estimate is taken out of each view's probabilities
   (:mod:`tracking.edge_bias`), and thin false positives away from the previous render are opened away
   (:mod:`tracking.thin_structures`).
3. **Start.** The previous pose, with ``predict="constant-velocity"`` also the pose extrapolated from the last
   two frames, and when the fit shows motion (below) the image-shift start (:mod:`tracking.image_shift`): the
   one with the lowest Tversky loss.
4. **Contour alignment** (``contour_iters`` > 0): Levenberg–Marquardt on the robust distances between the
   render's and the masks' edges, jointly over the pose and the edge bias left in the masks (with the
   sequence's estimate as the prior); converges in a few steps from tens of pixels away. Until the masks show
   the robot moved from the start pose, a prior holds the alignment to it (:mod:`tracking.start_hold`).
5. **Regime** (adaptive mode). ``regime_cue="fit"``: the frame moved if the render-vs-mask IoU of the start
   pose fell below the previous frame's converged IoU by more than three times the sequence's frame-to-frame
   IoU noise (at least 0.002), or if the previous frame was lagging: then the paper's rotation or translation
   settings (chosen by the masks' orientation change), else "stable". So a fit that lags is never frozen by
   the small stable learning rate, and masks that flicker do not look like motion. ``"masks"``: the paper's
   cues between consecutive masks (:mod:`tracking.motion`).
6. **AdamW steps** on the Tversky loss: ``iters`` with gradient clipping, or ``"auto"``: until the best loss
   stops improving (``tol``, ``patience``, ``min_iters``, ``max_iters``), the learning rate decayed after a
   step that raised the loss; everything stops at ``budget_ms``. The best iterate is kept; a non-finite
   result holds the previous pose.
7. **Quality** of the kept pose: ``lost`` (IoU below ``lost_iou`` in every view with a segmentation),
   ``lagging`` (IoU below the sequence's typical IoU by more than ``lag_iou_drop`` or four times its
   frame-to-frame spread, or iterations ran out while the loss still fell), ``converged``. A converged frame
   that shows the robot from a new enough view (or in a new enough joint configuration) updates the edge-bias
   estimate
   (:meth:`tracking.edge_bias.EdgeBias.is_new_view`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import cast

import numpy as np
import torch

from robotrack_data.camera import StereoRig
from robotrack_data.progress import VIEWS
from robotrack_data.robot import RobotModel
from tracking._twist import pose, twist_gradient
from tracking._view_loss import hard_overlap
from tracking.config import TrackerConfig as TrackerConfig  # re-exported: callers import it from here
from tracking.edge_bias import MAX_BIAS_PX, EdgeBias, EdgeResidual, edge_residual, shift_edges
from tracking.errors import TrackConfigError
from tracking.image_shift import rotate_to_shift, silhouette_shift
from tracking.losses import tversky_loss
from tracking.motion import ANGLE_DEG, ROI_PAD_PX, MotionCues, classify, dilated_roi, hyperparameters, motion_cues
from tracking.objective import ContourSystem, StereoObjective, ViewRender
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
from tracking.start_hold import StartHold
from tracking.thin_structures import suppress_thin

#: a view whose segmentation has fewer pixels above 0.5 is empty
MIN_SEGMENTED_PX = 20
_NOISE_START = 0.003  # the frame-to-frame IoU noise assumed before a sequence has shown its own
_NOISE_FLOOR = 0.002
_MAX_BETA_PX = 2.0  # the most a frame's joint solve may move the edge bias from the sequence's estimate
_CORRELATION = 10.0  # neighbouring contour pairs share their noise: their information counts this many times less
# the contour alignment has converged when its step is below 0.2 mm and 0.011° (and 0.02 px of bias): steps
# that small are a twentieth of the noise floor of real masks, and evaluating them took 22 % of the frame's
# contour systems (stress suite, one seed: 8.4 a frame at 2e-5, 6.6 at 2e-4, the same figures to 0.01 cm)
_STEP_TOL = 2e-4
_BETA_TOL = 2e-2
_SHAPE_POINTS = 512  # surface points sampled to tell a new joint configuration (a new view for the edge bias)
_SHIFT_MARGIN_PX = 96  # how far (at 960 px wide) the image-shift start looks around the start's render
# a frame's bias estimate starts from the sequence's with at least σ = 1 px: before a sequence has shown its bias,
# the range of real segmenters' (a dilation or erosion of up to 1-2 px); a narrower floor (0.2 px, until
# 2026-12-24) held the first frames' estimate near 0, so masks dilated by 1.5 px put 8 cm into the first frame's
# depth (bench/track.py --part probes, dilated-1.5), while the stress suite gives the same with either
_BIAS_PRIOR_FLOOR = 1.0 / 1.0**2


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
    held: bool  # the result was not finite, or the segmentation empty: the previous pose was kept
    quality: str = "converged"  # converged, lagging or lost (tracking.config.QUALITIES)
    start: str = "previous"  # the start pose: previous, constant-velocity, or held (nothing to track)
    edge_bias_px: float = 0.0  # the edge-bias estimate taken out of the frame's masks (px, > 0: dilated)
    contour_steps: int = 0  # Gauss-Newton steps of the contour alignment kept
    start_held: bool = False  # the contour alignment held the start pose (the robot had not moved from it)
    empty_views: tuple[str, ...] = ()  # views whose segmentation was empty


def _bias_information(system: ContourSystem, correlation: float = _CORRELATION) -> float:
    """A frame's information about the edge bias (1 / px²), from the contour system at its converged pose: the
    bias's Schur complement over the pose, over the robust residual variance, divided by ``correlation``
    (neighbouring pairs share their noise: they are not independent measurements)."""
    H7 = system.H7
    if not np.isfinite(H7).all() or H7[6, 6] <= 0:
        return 0.0
    try:
        schur = H7[6, 6] - H7[6, :6] @ np.linalg.solve(H7[:6, :6], H7[:6, 6])
    except np.linalg.LinAlgError:
        return 0.0
    return max(float(schur), 0.0) / _cost_units(system, correlation)


def _cost_units(system: ContourSystem, correlation: float = _CORRELATION) -> float:
    """How much the robust contour cost's curvature is per unit of information (1 / px² of a residual): the
    robust residual variance times ``correlation``."""
    scales = [s["scale_px"] for s in system.stats.values() if s["inliers"] > 0]
    return (float(np.mean(scales)) ** 2 if scales else 1.0) * correlation


def _same_pose(A: np.ndarray, B: np.ndarray, tol_m: float = 5e-4, tol_rad: float = 5e-4) -> bool:
    """Whether two poses differ by less than 0.5 mm and 0.03° (a prediction not worth an evaluation)."""
    dR = A[:3, :3].T @ B[:3, :3]
    return bool(
        np.linalg.norm(A[:3, 3] - B[:3, 3]) < tol_m and np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)) < tol_rad
    )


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
                raise TrackConfigError(f"occluder {occ.name!r} is on link {occ.link!r}, not a link of {robot.name}")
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
        self._shape_points: np.ndarray | None = None  # a sample of the posed surface (base frame), for new views
        self._topology: FaceTopology | None = None
        self._n_robot_faces = 0
        self._prev_seg: np.ndarray | None = None
        self._T_prev: np.ndarray | None = None  # the pose of the frame before the previous one
        self.regime: str = "stable" if self.config.mode == "adaptive" else self.config.mode
        self.edge_bias = EdgeBias(self.config.edge_bias_px, adapt=self.config.adapt_edge_bias)
        self._iou_prev: float | None = None  # the previous frame's converged IoU (worst view)
        self._iou_noise = _NOISE_START  # frame-to-frame IoU change of still frames (EMA)
        self._iou_typical: float | None = None  # IoU of the frames that are not lost (EMA)
        self._iou_spread = _NOISE_START  # change of that IoU from frame to frame (EMA)
        self._lagging = False
        self.contour_stats: dict[str, dict[str, float]] = {}
        self._prev_renders: dict[str, ViewRender] = {}
        # the contour search reaches search_px at 960 px wide, in proportion at other widths (at least 8 px)
        self._search_px = max(8, round(self.config.search_px * rig.left.width / 960))
        cfg = self.config
        # the start pose, held while the masks do not show the robot moved from it (tracking.start_hold)
        self.start_hold: StartHold | None = (
            None
            if cfg.start_sigma_m is None or cfg.contour_iters == 0
            else StartHold(self.T_ref.copy(), cfg.start_sigma_m, math.radians(cfg.start_sigma_deg), cfg.start_gate)
        )

    # -- scene --------------------------------------------------------------------------------------
    def set_joints(self, q: np.ndarray) -> None:
        """Pose the robot meshes for joint positions ``q`` (J,) rad; cached while q does not change."""
        q = np.asarray(q, dtype=np.float64)
        if self._q is not None and np.array_equal(q, self._q):
            return
        verts, all_faces, self._n_robot_faces = posed_with_occluders(self.robot, q, self.occluders)
        self._verts_base = torch.as_tensor(verts, dtype=torch.float64)
        self._centre_base = verts.mean(axis=0)
        self._shape_points = verts[:: max(1, len(verts) // _SHAPE_POINTS)].copy()  # the same points at every q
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
    ) -> tuple[dict[str, tuple[torch.Tensor, Roi | None]], torch.Tensor]:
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
                cast(FaceTopology, self._topology),  # set with _verts_base (asserted by _views) in set_joints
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
        n_mask, inter = hard_overlap(render.mask, seg, render.roi.u0, render.roi.v0)
        union = n_mask + n_seg - inter
        return float(inter / union) if union else 1.0

    # -- tracking -----------------------------------------------------------------------------------
    def _mask_cues(self, seg_left: np.ndarray, stale_left: ViewRender) -> MotionCues:
        """The paper's cues between the previous and this frame's left masks, inside the stale render (the left
        render of the frame's start pose) dilated by 5 px."""
        cam = self.rig.left
        roi = stale_left.roi
        w = _window(roi, cam.width, cam.height, ROI_PAD_PX)  # the dilated render lies inside
        stale = np.zeros((w.height, w.width), dtype=np.uint8)  # the render's hard silhouette: all dilated_roi reads
        rows, cols = slice(roi.v0 - w.v0, roi.v0 - w.v0 + roi.height), slice(roi.u0 - w.u0, roi.u0 - w.u0 + roi.width)
        stale[rows, cols] = stale_left.mask > 0.5
        diagonal = math.hypot(cam.width, cam.height)
        assert self._prev_seg is not None
        return motion_cues(crop(self._prev_seg, w), crop(seg_left, w), dilated_roi(stale), diagonal=diagonal)

    def _choose_hyper(self, seg_left: np.ndarray, stale_left: ViewRender) -> None:
        """The paper's adaptive regime from consecutive masks; ``stale_left`` is the left render of the start."""
        if self._prev_seg is not None:
            self.regime = classify(self._mask_cues(seg_left, stale_left))
        self._set_hyper(self.regime)

    def _pivot(self) -> np.ndarray:
        """Translation to the robot's centre in the left camera frame: the increment rotates about it."""
        P = np.eye(4)
        P[:3, 3] = self.T_ref[:3, :3] @ self._centre_base + self.T_ref[:3, 3]
        return P

    def _choose_start(
        self,
        segs: dict[str, np.ndarray],
        sums: dict[str, float],
        stats: dict[str, tuple[float, int]],
        present: list[str],
        use_contour: bool,
    ) -> tuple[float, str, np.ndarray, ContourSystem | np.ndarray, dict[str, ViewRender], ViewRender, float | None]:
        """The frame's start (see the module docstring, step 3): ``(loss, kind, T, system or gradient, renders,
        the previous pose's left render, the start's worst-view IoU)``."""
        cfg = self.config
        candidates = [("previous", self.T_ref)]
        if cfg.predict == "constant-velocity" and self._T_prev is not None:
            T_pred = self.T_ref @ np.linalg.inv(self._T_prev) @ self.T_ref
            if not _same_pose(T_pred, self.T_ref):  # a still robot: the prediction is the previous pose
                candidates.append(("constant-velocity", T_pred))
        evaluated: list[tuple[float, str, np.ndarray, ContourSystem | np.ndarray, dict[str, ViewRender]]] = []
        for kind, T_c in candidates:
            if use_contour:
                sys_c = self._contour_system(T_c, segs, sums)
                evaluated.append((sys_c.loss, kind, T_c, sys_c, sys_c.renders))
            else:
                v_c, g_c, r_c = self.objective(T_c, segs, sums, want_grad=True)
                evaluated.append((v_c, kind, T_c, g_c, r_c))
        stale_left = evaluated[0][4]["left"]
        finite = [e for e in evaluated if math.isfinite(e[0])]
        value, kind, T_start, extra, views = min(finite, key=lambda e: e[0]) if finite else evaluated[0]
        # the start's fit: what the fit-based regime, the image-shift start and their noise statistic look at
        needs_fit = cfg.regime_cue == "fit" or (use_contour and cfg.image_shift)
        iou_start = min(self._hard_iou(views[v], segs[v], stats[v][1]) for v in present) if needs_fit else None
        shift = iou_start is not None and use_contour and cfg.image_shift and "left" in present
        if shift and self._moved(cast(float, iou_start)):  # shift: iou_start is not None
            shifted = self._shift_start(T_start, views["left"], segs, sums, stats, present)
            if shifted is not None and shifted[0] < value:
                value, kind, T_start, extra, views, iou_start = shifted
        return value, kind, T_start, extra, views, stale_left, iou_start

    def _moved(self, iou_start: float) -> bool:
        """Whether the start's fit is worse than the previous frame's by more than the sequence's noise (or the
        previous frame lagged): the robot or the camera moved."""
        if self._iou_prev is None:
            return False
        return self._lagging or self._iou_prev - iou_start > max(3.0 * self._iou_noise, _NOISE_FLOOR)

    def _shift_start(
        self,
        T: np.ndarray,
        left: ViewRender,
        segs: dict[str, np.ndarray],
        sums: dict[str, float],
        stats: dict[str, tuple[float, int]],
        present: list[str],
    ) -> tuple[float, str, np.ndarray, ContourSystem, dict[str, ViewRender], float] | None:
        """The image-shift start (:mod:`tracking.image_shift`) from ``T`` and its left render, evaluated as the
        other starts are; None when there is no usable shift."""
        margin = max(16, round(_SHIFT_MARGIN_PX * self.rig.left.width / 960))
        shift = silhouette_shift(left, segs["left"], margin_px=margin)
        if shift is None or math.hypot(*shift) < 2.0:
            return None
        T_s = rotate_to_shift(T, self._centre_base, self.rig.left.K, *shift)
        sys_s = self._contour_system(T_s, segs, sums)
        if not math.isfinite(sys_s.loss):
            return None
        iou = min(self._hard_iou(sys_s.renders[v], segs[v], stats[v][1]) for v in present)
        return sys_s.loss, "image-shift", T_s, sys_s, sys_s.renders, iou

    def _fit_regime(self, iou_start: float, segs: dict[str, np.ndarray], stale_left: ViewRender) -> str:
        """The regime from the fit of the start pose (see the module docstring)."""
        if not self._moved(iou_start):
            return "stable"
        if self._prev_seg is None:
            return "translation"
        return "rotation" if self._mask_cues(segs["left"], stale_left).angle_change_deg > ANGLE_DEG else "translation"

    def _contour_system(
        self,
        T: np.ndarray,
        segs: dict[str, np.ndarray],
        sums: dict[str, float],
        bias_px: float = 0.0,
        scale_px: dict[str, float] | None = None,
    ) -> ContourSystem:
        centre = T[:3, :3] @ self._centre_base + T[:3, 3]
        return self.objective.contour(
            T, segs, sums, centre, search_px=self._search_px, bias_px=bias_px, scale_px=scale_px
        )

    def _contour_align(
        self, T: np.ndarray, system: ContourSystem, segs: dict[str, np.ndarray], sums: dict[str, float], t0: float
    ) -> tuple[np.ndarray, float, ContourSystem, int]:
        """The contour alignment of a frame from ``T`` (whose system is ``system``; :meth:`_align`). While the
        start is held (:mod:`tracking.start_hold`): aligned with its prior, then on from there with the masks
        alone, to their own optimum; where that lies beyond the gate from the start, in the masks' information
        at their optimum, the robot moved: the prior is dropped for good and the frame aligned afresh from ``T``
        without it. Returns the pose, ``β``, the final system and the steps kept."""
        hold = self.start_hold
        if hold is None:
            return self._align(T, system, segs, sums, t0, None)
        T_held, beta_held, system_held, kept_held = self._align(T, system, segs, sums, t0, hold)
        T_own, beta_own, _, _ = self._align(T_held, system_held, segs, sums, t0, None, beta_held)
        # the masks' information at their optimum, at the robust scale of their residuals there (the alignment's
        # own scale was the held pose's, as wide as the motion it could not follow)
        noise = self._contour_system(T_own, segs, sums, beta_own)
        units = _cost_units(noise)
        d2 = hold.distance(hold.residual(T_own, self._centre_base), noise.H7, self._bias_prior(units), units)
        if d2 > hold.gate:  # the robot moved from the start: it is not held again, the frame aligned afresh
            self.start_hold = None
            return self._align(T, system, segs, sums, t0, None)
        self.contour_stats = system_held.stats
        return T_held, beta_held, system_held, kept_held

    def _bias_prior(self, units: float) -> float:
        """The prior on a frame's edge bias left in the masks, ``β = 0``: the sequence estimate's accumulated
        information (at least :data:`_BIAS_PRIOR_FLOOR`), an information in 1/px², in the units of the robust
        cost (``units``: σ² · correlation per 1/px²); all but a pin when the bias is not adapted."""
        return max(self.edge_bias.info, _BIAS_PRIOR_FLOOR) * units if self.edge_bias.adapt else 1e12

    def _align(
        self,
        T: np.ndarray,
        system: ContourSystem,
        segs: dict[str, np.ndarray],
        sums: dict[str, float],
        t0: float,
        hold: StartHold | None,
        beta: float = 0.0,
    ) -> tuple[np.ndarray, float, ContourSystem, int]:
        """Levenberg–Marquardt on the contour distances from ``T`` (whose system is ``system``, made with the edge
        bias ``beta`` left in the masks), jointly over the pose and ``β``, the edge bias left in the masks after
        the sequence's estimate was taken out (with the estimate's accumulated information as a prior on
        ``β = 0``; pinned at 0 when the bias is not adapted), and with the ``hold`` prior on the start pose when
        one is given. The robust scale of each view stays that of the start within a run of steps, so that costs
        compare; when the steps converge it is re-estimated, and the steps go on while it shrinks. Stops early
        at the frame's time budget (``t0``: its start). Returns the pose, ``β``, the final system and the steps
        kept."""
        cfg = self.config
        units = _cost_units(system)
        prior = self._bias_prior(units)
        W = hold.information(units) if hold is not None else np.zeros((6, 6))

        def held(T_c: np.ndarray) -> tuple[np.ndarray, float]:
            """The start prior's residual at ``T_c`` and its cost."""
            if hold is None:
                return np.zeros(6), 0.0
            r = hold.residual(T_c, self._centre_base)
            return r, 0.5 * float(r @ W @ r)

        res, res_cost = held(T)
        lam = 1e-3
        kept = rejected = rescales = 0
        scales = {v: max(st["scale_px"], 0.5) for v, st in system.stats.items()}
        value = system.cost + 0.5 * prior * beta * beta + res_cost
        for _ in range(cfg.contour_iters + 3):
            if kept + rejected >= cfg.contour_iters or self._over_budget(t0):
                break
            H7, g7 = system.H7, system.g7
            if not (np.isfinite(H7).all() and np.isfinite(g7).all() and np.trace(H7[:6, :6]) > 0):
                break
            A = H7 + lam * np.diag(np.diag(H7)) + 1e-12 * np.trace(H7) * np.eye(7)
            A[6, 6] += prior
            A[:6, :6] += W
            rhs = g7.copy()
            rhs[6] += prior * beta
            rhs[:6] += W @ res
            step = -np.linalg.solve(A, rhs)
            delta = step[:6]
            if (
                np.linalg.norm(delta[:3]) < _STEP_TOL
                and np.linalg.norm(delta[3:]) < _STEP_TOL
                and abs(step[6]) < _BETA_TOL
            ):
                # converged at this scale: re-estimate it (when it was wide), and go on if it shrank
                if rescales >= 2 or max(scales.values()) <= 1.5:
                    break
                fresh = self._contour_system(T, segs, sums, beta)
                new = {v: max(st["scale_px"], 0.5) for v, st in fresh.stats.items()}
                if not all(new[v] < 0.8 * scales[v] for v in new):
                    break
                scales, system, rescales, lam = new, fresh, rescales + 1, 1e-3
                value = fresh.cost + 0.5 * prior * beta * beta + res_cost
                continue
            P = np.eye(4)
            P[:3, 3] = T[:3, :3] @ self._centre_base + T[:3, 3]
            T_new = pose(delta, P, np.linalg.inv(P) @ T)
            beta_new = float(np.clip(beta + step[6], -_MAX_BETA_PX, _MAX_BETA_PX)) if self.edge_bias.adapt else 0.0
            trial = self._contour_system(T_new, segs, sums, beta_new, scales)
            res_new, res_cost_new = held(T_new)
            trial_value = trial.cost + 0.5 * prior * beta_new * beta_new + res_cost_new
            if math.isfinite(trial.loss) and trial_value < value:
                T, beta, system, value, res, res_cost = T_new, beta_new, trial, trial_value, res_new, res_cost_new
                kept += 1
                lam = max(lam / 4.0, 1e-6)
            else:
                rejected += 1
                lam *= 4.0
                if rejected >= 5:
                    break
        self.contour_stats = system.stats
        return T, beta, system, kept

    def _over_budget(self, t0: float) -> bool:
        """Whether the frame (started at ``t0``) has used its optimisation time budget."""
        budget = self.config.budget_ms
        return budget is not None and 1000 * (time.perf_counter() - t0) >= budget

    def _set_hyper(self, regime: str) -> None:
        self.regime = regime
        hp = hyperparameters(self.config.mode, regime)
        self.optimizer.lr, self.optimizer.betas, self.optimizer.weight_decay = hp.lr, hp.betas, hp.weight_decay
        self._grad_clip = hp.grad_clip

    def _prepare_views(self, raw: dict[str, np.ndarray], bias_px: float) -> dict[str, np.ndarray]:
        """:meth:`_prepare` of both views, concurrently as the objective evaluates them (each view's own arrays)."""
        left, right = self.objective.both_views(self._prepare, {v: (v, raw[v], bias_px) for v in VIEWS})
        return {"left": left, "right": right}

    def _prepare(self, view: str, seg: np.ndarray, bias_px: float) -> np.ndarray:
        """One view's probabilities as the frame is fitted to them: ``bias_px`` taken out, thin false positives
        away from the previous render removed."""
        shifted = shift_edges(seg, bias_px)
        return suppress_thin(
            shifted,
            self._prev_renders.get(view),
            radius_px=self.config.thin_radius_px,
            keep_px=self.config.thin_keep_px,
            in_place=shifted is not seg,  # a copy of its own: opened where it lies
        )

    def _lost(
        self, segs: dict[str, np.ndarray], stats: dict[str, tuple[float, int]], t0: float, empty: tuple[str, ...]
    ) -> FrameResult:
        """Nothing to track: hold the pose, forget the velocity, make the next frame look for motion."""
        value, _, views = self.objective(self.T_ref, segs, {v: stats[v][0] for v in VIEWS}, want_grad=False)
        ious = {v: self._hard_iou(views[v], segs[v], stats[v][1]) for v in VIEWS}
        self._T_prev = None
        self._lagging = True
        self.xi[...] = 0.0
        return FrameResult(
            T_cam_base=self.T_ref.copy(),
            loss=value,
            iou_left=ious["left"],
            iou_right=ious["right"],
            regime=self.regime,
            lr=self.optimizer.lr,
            iterations=0,
            ms=1000 * (time.perf_counter() - t0),
            held=True,
            quality="lost",
            start="held",
            edge_bias_px=self.edge_bias.px,
            empty_views=empty,
        )

    def step(self, seg_left: np.ndarray, seg_right: np.ndarray, q: np.ndarray) -> FrameResult:
        """Track one frame: segmentations ``(H, W)`` in [0, 1] at the rig's resolution, joints ``q``."""
        t0 = time.perf_counter()
        cfg = self.config
        self.set_joints(q)
        # float64 once here, not at each of the frame's evaluations
        raw = {v: np.ascontiguousarray(seg, dtype=np.float64) for v, seg in (("left", seg_left), ("right", seg_right))}
        raw_stats = self.objective.segs_stats(raw)
        empty = tuple(v for v in VIEWS if raw_stats[v][1] < MIN_SEGMENTED_PX)
        if len(empty) == len(VIEWS):
            self._prev_seg = raw["left"]
            return self._lost(raw, raw_stats, t0, empty)
        segs = self._prepare_views(raw, self.edge_bias.px)
        stats = raw_stats if all(segs[v] is raw[v] for v in VIEWS) else self.objective.segs_stats(segs)
        sums = {view: stat[0] for view, stat in stats.items()}
        present = [v for v in VIEWS if v not in empty]

        # the start: the previous pose, the constant-velocity guess, or the image shift, whichever fits best
        T_last = self.T_ref.copy()
        use_contour = cfg.contour_iters > 0
        value, start_kind, T_start, extra, views, stale_left, iou_start = self._choose_start(
            segs, sums, stats, present, use_contour
        )
        self.T_ref = np.array(T_start)

        if cfg.mode != "adaptive":
            self._set_hyper(cfg.mode)
        elif cfg.regime_cue == "fit":
            self._set_hyper(self._fit_regime(cast(float, iou_start), segs, stale_left))  # regime_cue "fit": not None
        else:
            self._choose_hyper(segs["left"], stale_left)

        system = None
        contour_steps = 0
        beta = 0.0
        if use_contour and math.isfinite(value):
            # use_contour: the start's extra is its contour system
            self.T_ref, beta, system, contour_steps = self._contour_align(
                self.T_ref, cast(ContourSystem, extra), segs, sums, t0
            )
            grad_T: np.ndarray | ContourSystem | None = None
            if abs(beta) > 0.02:  # the bias left in the masks: taken out before the Tversky steps and the flags
                total = float(np.clip(self.edge_bias.px + beta, -MAX_BIAS_PX, MAX_BIAS_PX))
                segs = self._prepare_views(raw, total)
                stats = self.objective.segs_stats(segs)
                sums = {view: stat[0] for view, stat in stats.items()}
                value, grad_T, views = self.objective(self.T_ref, segs, sums, want_grad=cfg.cap > 0)
            else:  # the final contour system's render is the objective's at T_ref: its loss and gradient
                value, grad_T, views = system.loss, system.grad, system.renders
        else:
            grad_T = extra
        # grad_T is the gradient wherever a step reads it (zeros after a re-preparation with cap 0, where no step
        # runs); a contour system or None only at a start whose loss is not finite (no step runs either)
        best, k, lr_used, ran_out = self._adam_steps(value, views, cast(np.ndarray, grad_T), segs, sums, t0)
        held = best is None or not np.isfinite(best[1]).all()
        if held:  # hold the previous pose, forget the increment
            T_best, value = T_last, math.nan
            views = self.objective(T_last, segs, sums, want_grad=False)[2]
        else:
            value, T_best, views = cast(tuple[float, np.ndarray, dict[str, ViewRender]], best)  # not held: not None
        self._T_prev = T_last
        self.T_ref = T_best.copy()  # continue from the best iterate
        self.xi[...] = 0.0
        self._prev_seg = segs["left"]
        self._prev_renders = dict(views)
        ious = {v: self._hard_iou(views[v], segs[v], stats[v][1]) for v in VIEWS}
        quality = self._assess(min(ious[v] for v in present), iou_start, ran_out or held)
        if system is not None:
            if quality == "converged" and self.edge_bias.is_new_view(T_best, self._shape_points):
                self.edge_bias.update_joint(beta, _bias_information(system))
                self.edge_bias.seen(T_best, self._shape_points)
        elif quality == "converged" and self.regime == "stable" and cfg.mode == "adaptive" and self.edge_bias.adapt:
            self.edge_bias.update_residual([self._residual(views[v], segs[v]) for v in present])
        return FrameResult(
            T_cam_base=T_best.copy(),
            loss=value,
            iou_left=ious["left"],
            iou_right=ious["right"],
            regime=self.regime,
            lr=lr_used,
            iterations=k,
            ms=1000 * (time.perf_counter() - t0),
            held=held,
            quality=quality,
            start=start_kind,
            edge_bias_px=self.edge_bias.px,
            contour_steps=contour_steps,
            empty_views=empty,
            start_held=self.start_hold is not None and system is not None,
        )

    def _adam_steps(
        self,
        value: float,
        views: dict[str, ViewRender],
        grad_T: np.ndarray,
        segs: dict[str, np.ndarray],
        sums: dict[str, float],
        t0: float,
    ) -> tuple[tuple[float, np.ndarray, dict[str, ViewRender]] | None, int, float, bool]:
        """The frame's AdamW steps from :attr:`T_ref` (loss ``value``, renders ``views``, gradient ``grad_T``):
        ``(best (loss, T, renders) or None, steps, the learning rate at the end, whether the steps ran out
        while the loss still fell)``."""
        cfg = self.config
        pivot = self._pivot()
        start = np.linalg.inv(pivot) @ self.T_ref  # constant over the frame's iterations
        self.xi[...] = 0.0
        best: tuple[float, np.ndarray, dict[str, ViewRender]] | None = (
            (value, self.T_ref.copy(), views) if math.isfinite(value) else None
        )
        auto = cfg.iters == "auto"
        cap = cfg.cap
        k = stall = 0
        lr0, previous = self.optimizer.lr, value
        while k < cap and math.isfinite(value) and not self._over_budget(t0):
            grad = twist_gradient(self.xi, pivot, start, grad_T)  # T = pivot exp(hat(xi)) start
            if not np.isfinite(grad).all():
                break
            clip_grad_norm(grad, self._grad_clip)
            self.optimizer.step(grad)
            k += 1
            T = pose(self.xi, pivot, start)
            value, grad_T, views_k = self.objective(T, segs, sums, want_grad=k < cap)
            if not math.isfinite(value):
                break
            improved = best is None or value < best[0] * (1.0 - cfg.tol)
            if best is None or value < best[0]:
                best = (value, T, views_k)
            stall = 0 if improved else stall + 1
            if auto:
                if value > previous:
                    self.optimizer.lr *= cfg.overshoot_decay
                if k >= cfg.min_iters and stall >= cfg.patience:
                    break
            previous = value
        lr_used, self.optimizer.lr = self.optimizer.lr, lr0
        return best, k, lr_used, auto and k >= cap and stall == 0

    def _assess(self, iou: float, iou_start: float | None, unfinished: bool) -> str:
        """The frame's quality, and the sequence's running IoU statistics (see the module docstring).

        ``lagging``: the iterations ran out while the loss still fell, or the IoU is below the sequence's typical
        IoU by more than ``lag_iou_drop`` or four times its frame-to-frame spread (masks that flicker vary more).
        The statistics follow every frame that is not lost, so that a lasting change of the masks (an occluder
        stepping in) stops counting as lagging after a while."""
        cfg = self.config
        typical = self._iou_typical
        if iou < cfg.lost_iou:
            quality = "lost"
        elif unfinished or (typical is not None and iou < typical - max(cfg.lag_iou_drop, 4.0 * self._iou_spread)):
            quality = "lagging"
        else:
            quality = "converged"
        if quality != "lost":
            if self._iou_prev is not None:
                self._iou_spread += 0.1 * (abs(iou - self._iou_prev) - self._iou_spread)
                if iou_start is not None and self.regime in ("stable", "fixed", "fixed-aggressive"):
                    self._iou_noise += 0.1 * (abs(self._iou_prev - iou_start) - self._iou_noise)
            self._iou_typical = iou if typical is None else typical + 0.1 * (iou - typical)
        self._iou_prev = iou
        self._lagging = quality != "converged"
        return quality

    def _residual(self, render: ViewRender, seg: np.ndarray) -> EdgeResidual | None:
        """The edge residual of the (compensated) segmentation against a view's render, occluders left out."""
        s = crop(seg, render.roi)
        occluded = render.occluded
        if occluded.any():
            s = np.where(occluded, 0.0, s)
        return edge_residual(render.mask, s)
