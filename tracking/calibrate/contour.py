"""Joint pose and edge-bias refinement of a static ``T_cam_base``: Levenberg–Marquardt on contour distances.

A segmentation network's masks are dilated or eroded by a fraction of a pixel (:mod:`tracking.edge_bias`); a
silhouette fit absorbs that bias into the pose (a 0.5 px dilation at 960x540 brings the robot ~2 cm too
close). A dilation moves every edge outward by the same distance, in both views; moving the robot moves
its edges in proportion to their distance from the image of its centre, and differently in the two views.
So a stereo contour fit can tell them apart: this module fits ``T_cam_base`` and one bias ``b`` (pixels at
the render resolution, > 0: the masks are dilated) to all the calibration frames at once.

The compiled :meth:`tracking.objective.StereoObjective.contour` gives, per frame (its own joints, hence its
own posed mesh) and for both views, the robust (Tukey) Gauss–Newton system of the distances between the
render's outline and the masks' 0.5 crossings, in a twist ``δ = (v, ω)`` of the LEFT camera's axes about a
pivot (the robots' centre), with a 7th parameter ``β``, an edge bias added to every residual. The frames
share ``T_cam_base`` and ``b``, so their systems add up.

* **Inner solve** (:func:`_solve`): Levenberg–Marquardt on ``(δ, β)`` with the systems evaluated at the
  current ``β`` (``bias_px = β``); a step is kept when the summed robust contour cost decreases, the
  damping divided by 4 after a kept step and multiplied by 10 after a rejected one.
* **Outer loop**: the bias found (``b + β``) is taken out of the masks (:func:`tracking.edge_bias.
  shift_edges`) and the inner solve rerun from ``β = 0``, until the bias changes by less than
  ``bias_tol_px``: the compensated masks are then consistent with the estimate (their outline, the IoU and
  the Tversky loss are those of masks without the bias).

A known bias (``edge_bias`` a number) is taken out of the masks once and only the pose is fitted; ``off``
fits the pose to the masks as they are.

With depth matches (:class:`tracking.calibrate.refine.DepthTerm`: the ICP's point-to-plane inliers, held
fixed), their Huber-weighted residuals join the system: each term is normalised by its noise, the contour
distances by their robust scale² times ``correlation`` (neighbouring outline pairs share their noise: the
masks' edges wander smoothly), the depth residuals by the ICP's σ² times ``depth_weight``⁻¹. Accurate depth
then holds the pose where the depth puts it and the contours fix the bias; noisy depth leaves the contours
in charge. Reported: the hard IoU per frame and view (render > 0.5 vs mask
≥ 0.5 over the full image, occluded pixels left out) at the start (raw masks) and at the end (compensated
masks), the robust cost, the steps.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import cast

import numpy as np

from robotrack_data.camera import StereoRig
from robotrack_data.progress import VIEWS, ProgressFn
from tracking._twist import pose
from tracking.calibrate.errors import CalibrationError
from tracking.calibrate.refine import RefineFrame
from tracking.edge_bias import MAX_BIAS_PX, shift_edges
from tracking.objective import ContourSystem, StereoObjective, ViewRender
from tracking.silhouette import FaceTopology, crop
from tracking.thin_structures import suppress_thin

__all__ = ["ContourOptions", "ContourResult", "EdgeBiasMode", "contour_refine", "parse_edge_bias"]

EdgeBiasMode = str | float  # "auto", "off", or a known bias in px


@dataclass(frozen=True)
class ContourOptions:
    """Settings of the contour refinement.

    ``search_px``: how far (px) each outline pair searches the mask for its edge (the capture range);
    ``iterations``: LM steps per inner solve at most; ``outer``: bias re-compensations at most; ``bias_tol_px``:
    the outer loop stops when the bias changes by less; ``min_scale_px``, ``tukey_c``: the robust scale's floor
    and Tukey's constant (units of the scale); ``alpha``, ``beta``, ``eps``: the Tversky loss that is reported
    (not optimised); ``max_rejected``: consecutive rejected steps that end a solve."""

    search_px: int = 20
    iterations: int = 40
    outer: int = 6
    bias_tol_px: float = 0.02
    min_scale_px: float = 0.5
    tukey_c: float = 4.685
    alpha: float = 0.5
    beta: float = 0.5
    eps: float = 1e-6
    max_rejected: int = 4
    correlation: float = 10.0
    depth_weight: float = 1.0
    thin_radius_px: int = 0
    thin_keep_px: int = 3

    def __post_init__(self) -> None:
        if self.search_px < 1 or self.iterations < 0 or self.outer < 1 or self.bias_tol_px <= 0:
            raise CalibrationError(f"bad contour refinement options {self}")


@dataclass(frozen=True)
class ContourResult:
    """The refined ``T_cam_base`` (4, 4) and the edge bias (px at the rig's resolution, > 0: dilated masks).

    ``edge_bias_mode``: ``auto`` (estimated), ``fixed`` (given) or ``off``; ``bias_history_px``: the bias after
    each outer iteration; ``iou_start`` ``(F, 2)`` (left, right) with the raw masks at the start pose, ``iou``
    with the compensated masks at the end, ``iou_raw`` with the raw masks at the end; ``cost_start`` / ``cost``
    the summed robust contour cost (raw masks at the start, compensated at the end); ``loss`` the stereo
    Tversky loss summed over frames at the end; ``steps`` the LM steps kept per outer iteration;
    ``inlier_fraction`` of the outline pairs at the end; ``depth_term``: whether depth matches were used."""

    T_cam_base: np.ndarray
    edge_bias_px: float
    edge_bias_mode: str
    bias_history_px: tuple[float, ...]
    iou_start: np.ndarray
    iou: np.ndarray
    iou_raw: np.ndarray
    cost_start: float
    cost: float
    loss: float
    steps: tuple[int, ...]
    converged: bool
    inlier_fraction: float
    depth_term: bool = False
    stats: list[dict[str, dict[str, float]]] = field(default_factory=list)


def parse_edge_bias(value: str | float) -> EdgeBiasMode:
    """``auto``, ``off`` or a bias in px (within ±:data:`tracking.edge_bias.MAX_BIAS_PX`) from a CLI string."""
    if isinstance(value, (int, float)):
        px = float(value)
    else:
        text = str(value).strip().lower()
        if text in ("auto", "off"):
            return text
        try:
            px = float(text)
        except ValueError:
            raise CalibrationError(
                f"`edge_bias` {value!r}: use auto, off or a bias in px (e.g. 0.5)", param="edge_bias"
            ) from None
    if not (math.isfinite(px) and abs(px) <= MAX_BIAS_PX):
        raise CalibrationError(f"`edge_bias` {px:g}: a bias must be within ±{MAX_BIAS_PX:g} px", param="edge_bias")
    return px


class _Problem:
    """The frames' objectives (one per frame, each with its posed scene) and their raw masks."""

    def __init__(
        self,
        frames: Sequence[RefineFrame],
        topology: FaceTopology,
        n_silhouette_faces: int,
        cull: np.ndarray | bool,
        rig: StereoRig,
        opts: ContourOptions,
    ) -> None:
        self.opts = opts
        self.objectives: list[StereoObjective] = []
        self.raw: list[dict[str, np.ndarray]] = []
        centres = []
        for f in frames:
            obj = StereoObjective(rig, alpha=opts.alpha, beta=opts.beta, eps=opts.eps)
            obj.set_scene(f.vertices_base, topology, n_silhouette_faces, cull)
            self.objectives.append(obj)
            segs = {}
            for view, seg in (("left", f.seg_left), ("right", f.seg_right)):
                cam = rig.left if view == "left" else rig.right
                seg = np.ascontiguousarray(seg, dtype=np.float64)
                if seg.shape != (cam.height, cam.width):
                    raise CalibrationError(f"{view} mask is {seg.shape[::-1]}, the rig {cam.width}x{cam.height}")
                segs[view] = seg
            self.raw.append(segs)
            centres.append(np.asarray(f.vertices_base, dtype=np.float64).mean(axis=0))
        self.centre_base = np.mean(centres, axis=0)
        self.depth = [
            f.depth for f in frames if f.depth is not None and len(f.depth.points_cam) and opts.depth_weight > 0
        ]
        self.contour_weight = 1.0  # 1 / (scale² correlation) of the contour distances, set per solve
        self.set_bias(0.0)

    def set_bias(self, bias_px: float, renders: list[dict[str, ViewRender]] | None = None) -> None:
        """Take ``bias_px`` out of every raw mask (the masks the systems are evaluated on), and with
        ``renders`` (each frame's at the current pose) the thin structures away from them."""
        self.bias_px = float(bias_px)
        r = self.opts.thin_radius_px
        frame_renders: Sequence[dict[str, ViewRender] | None] = renders or [None] * len(self.raw)
        self.segs = [
            {
                v: suppress_thin(shift_edges(s[v], self.bias_px), rend[v], radius_px=r, keep_px=self.opts.thin_keep_px)
                if rend is not None
                else shift_edges(s[v], self.bias_px)
                for v in VIEWS
            }
            for s, rend in zip(self.raw, frame_renders, strict=True)
        ]
        self.sums = [{v: float(s[v].sum()) for v in VIEWS} for s in self.segs]

    def pivot(self, T: np.ndarray) -> np.ndarray:
        """The robots' centre in the left camera frame at ``T`` (3,)."""
        return cast(np.ndarray, T[:3, :3] @ self.centre_base + T[:3, 3])

    def systems(self, T: np.ndarray, beta_px: float) -> list[ContourSystem]:
        """Every frame's contour system at ``T`` with ``beta_px`` of bias left in the current masks."""
        o = self.opts
        centre = self.pivot(T)
        return [
            obj.contour(
                T,
                segs,
                sums,
                centre,
                search_px=o.search_px,
                min_scale_px=o.min_scale_px,
                tukey_c=o.tukey_c,
                bias_px=beta_px,
            )
            for obj, segs, sums in zip(self.objectives, self.segs, self.sums, strict=True)
        ]

    def depth_system(self, T: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """``(H, g, cost)`` (6 parameters) of the depth matches at ``T``, each normalised by its σ², times
        ``depth_weight``: residual ``r = n · (p - T m)`` (left camera frame, metres), Huber at 1.345 σ."""
        H, g, cost = np.zeros((6, 6)), np.zeros(6), 0.0
        R, t = T[:3, :3], T[:3, 3]
        pivot = self.pivot(T)
        for d in self.depth:
            X = np.asarray(d.model_base) @ R.T + t
            n = np.asarray(d.normals_base) @ R.T
            r = np.einsum("ij,ij->i", n, np.asarray(d.points_cam) - X)
            J = -np.concatenate([n, np.cross(X - pivot, n)], axis=1)  # dX = v + ω × (X - pivot)
            delta = 1.345 * d.sigma_m
            a = np.abs(r)
            w = np.where(a <= delta, 1.0, delta / np.maximum(a, 1e-300))
            scale = self.opts.depth_weight / d.sigma_m**2
            H += scale * (J * w[:, None]).T @ J
            g += scale * (J * w[:, None]).T @ r
            cost += scale * float(np.sum(np.where(a <= delta, 0.5 * r * r, delta * (a - 0.5 * delta))))
        return H, g, cost

    def total(self, systems: list[ContourSystem], T: np.ndarray, joint: bool) -> tuple[np.ndarray, np.ndarray, float]:
        """The summed normalised ``(H, g, cost)`` of every frame's contour system and the depth matches at ``T``:
        7 parameters (pose and bias) when ``joint``, else 6."""
        H, g, cost = _total(systems, joint)
        H, g, cost = H * self.contour_weight, g * self.contour_weight, cost * self.contour_weight
        if self.depth:
            Hd, gd, cd = self.depth_system(T)
            H[:6, :6] += Hd
            g[:6] += gd
            cost += cd
        return H, g, cost

    def set_contour_weight(self, systems: list[ContourSystem]) -> None:
        """``1 / (mean robust scale² · correlation)`` of the outline distances in ``systems``."""
        scales = [s.stats[v]["scale_px"] for s in systems for v in VIEWS if s.stats[v]["inliers"] > 0]
        sigma2 = float(np.mean(np.square(scales))) if scales else 1.0
        self.contour_weight = 1.0 / (sigma2 * self.opts.correlation)


def _total(systems: list[ContourSystem], joint: bool) -> tuple[np.ndarray, np.ndarray, float]:
    """Summed ``(H, g, cost)`` of the contour systems (px²): 7 parameters (pose and bias) when ``joint``, else 6."""
    H = sum((s.H7 if joint else s.H) for s in systems)
    g = sum((s.g7 if joint else s.g) for s in systems)
    cost = float(sum(s.cost for s in systems))
    return np.asarray(H, dtype=np.float64), np.asarray(g, dtype=np.float64), cost


def _solve(
    problem: _Problem, T: np.ndarray, joint: bool, tick: Callable[[], None]
) -> tuple[np.ndarray, float, list[ContourSystem], int]:
    """Levenberg–Marquardt from ``T`` (and ``β = 0``) on the current masks; returns ``(T, β, systems, kept)``."""
    opts = problem.opts
    beta = 0.0
    systems = problem.systems(T, beta)
    problem.set_contour_weight(systems)
    H, g, cost = problem.total(systems, T, joint)
    n = 7 if joint else 6
    lam = 1e-3
    kept = rejected = 0
    for _ in range(opts.iterations):
        if not (np.isfinite(H).all() and np.isfinite(g).all() and math.isfinite(cost) and np.trace(H) > 0):
            break
        A = H + lam * np.diag(np.diag(H)) + 1e-12 * np.trace(H) * np.eye(n)
        try:
            delta = -np.linalg.solve(A, g)
        except np.linalg.LinAlgError:
            break
        small_bias = not joint or abs(delta[6]) < 1e-3
        if np.linalg.norm(delta[:3]) < 1e-6 and np.linalg.norm(delta[3:6]) < 1e-6 and small_bias:
            break  # converged: a step of a micrometre, 0.00006° and 0.001 px
        P = np.eye(4)
        P[:3, 3] = problem.pivot(T)
        T_new = pose(np.ascontiguousarray(delta[:6]), P, np.linalg.inv(P) @ T)
        beta_new = beta + (float(delta[6]) if joint else 0.0)
        if abs(problem.bias_px + beta_new) > MAX_BIAS_PX:
            beta_new = float(np.clip(problem.bias_px + beta_new, -MAX_BIAS_PX, MAX_BIAS_PX)) - problem.bias_px
        trial = problem.systems(T_new, beta_new)
        H_new, g_new, cost_new = problem.total(trial, T_new, joint)
        tick()
        if math.isfinite(cost_new) and cost_new < cost:
            T, beta, systems, H, g, cost = T_new, beta_new, trial, H_new, g_new, cost_new
            kept += 1
            rejected = 0
            lam = max(lam / 4.0, 1e-7)
        else:
            rejected += 1
            lam *= 10.0
            if rejected >= opts.max_rejected:
                break
    return T, beta, systems, kept


def _hard_iou(render: ViewRender, seg: np.ndarray) -> float:
    """IoU of ``render > 0.5`` and ``seg >= 0.5`` over the full image, the occluded pixels left out."""
    above = seg >= 0.5
    window = crop(above, render.roi)
    occluded = render.occluded
    a = (render.mask > 0.5) & ~occluded
    b = window & ~occluded
    inter = np.count_nonzero(a & b)
    seg_count = np.count_nonzero(above) - np.count_nonzero(window & occluded)
    union = np.count_nonzero(a) + seg_count - inter
    return float(inter / union) if union else 1.0


def _ious(systems: list[ContourSystem], segs: list[dict[str, np.ndarray]]) -> np.ndarray:
    return np.array([[_hard_iou(s.renders[v], seg[v]) for v in VIEWS] for s, seg in zip(systems, segs, strict=True)])


def contour_refine(
    frames: Sequence[RefineFrame],
    topology: FaceTopology,
    rig: StereoRig,
    T_cam_base: np.ndarray,
    options: ContourOptions | None = None,
    *,
    edge_bias: EdgeBiasMode = "auto",
    n_silhouette_faces: int | None = None,
    cull_backfaces: np.ndarray | bool = False,
    progress: ProgressFn | None = None,
) -> ContourResult:
    """Refine ``T_cam_base`` (4, 4) and the masks' edge bias against ``frames`` (one pose, one mesh per frame).

    ``topology``: :func:`tracking.silhouette.neighbours` of the faces shared by every frame's vertices; the
    first ``n_silhouette_faces`` are the robot's (default: all), the rest occluders'. ``rig``: the cameras at
    the masks' resolution (pinhole, rectified). ``edge_bias``: ``auto`` (estimate it), ``off`` (none) or a
    known bias in px. ``cull_backfaces``: per-face flags (:func:`tracking.silhouette.closed_outward` meshes).
    """
    opts = options or ContourOptions()
    if not frames:
        raise CalibrationError("contour refinement needs at least one frame")
    if rig.left.distorted or rig.right.distorted:
        raise CalibrationError("contour refinement renders pinhole cameras: the images must be rectified")
    mode = parse_edge_bias(edge_bias)
    n_sil = len(topology.faces) if n_silhouette_faces is None else int(n_silhouette_faces)
    problem = _Problem(frames, topology, n_sil, cull_backfaces, rig, opts)
    joint = mode == "auto"
    total = opts.iterations * (opts.outer if joint else 1)
    done = 0

    def tick() -> None:
        nonlocal done
        done += 1
        if progress is not None:
            progress(min(done, total), total)

    T = np.array(T_cam_base, dtype=np.float64)
    start = problem.systems(T, 0.0)
    iou_start = _ious(start, problem.raw)
    cost_start = _total(start, False)[2]
    if not math.isfinite(cost_start) or not any(s.stats[v]["matched"] > 0 for s in start for v in VIEWS):
        raise CalibrationError("contour refinement: no outline of the robot's render meets a mask edge (empty masks?)")
    bias = 0.0 if mode in ("auto", "off") else float(mode)
    history: list[float] = []
    steps: list[int] = []
    converged = not joint
    renders = [s.renders for s in start] if opts.thin_radius_px > 0 else None
    for _ in range(opts.outer if joint else 1):
        if bias != problem.bias_px or renders is not None:
            problem.set_bias(bias, renders)
        T, beta, systems, kept = _solve(problem, T, joint, tick)
        renders = [s.renders for s in systems] if opts.thin_radius_px > 0 else None
        steps.append(kept)
        new_bias = float(np.clip(bias + beta, -MAX_BIAS_PX, MAX_BIAS_PX))
        if not joint:
            break
        history.append(new_bias)
        change, bias = abs(new_bias - bias), new_bias
        if change < opts.bias_tol_px:
            converged = True
            break
    if joint and bias != problem.bias_px:  # the last solve's masks carry the previous estimate: re-take it out
        problem.set_bias(bias, renders)
    final = problem.systems(T, 0.0)
    if progress is not None:
        progress(total, total)
    matched = sum(s.stats[v]["matched"] for s in final for v in VIEWS)
    inliers = sum(s.stats[v]["inliers"] for s in final for v in VIEWS)
    return ContourResult(
        T_cam_base=T,
        edge_bias_px=bias if mode != "off" else 0.0,
        edge_bias_mode="auto" if joint else ("off" if mode == "off" else "fixed"),
        bias_history_px=tuple(history),
        iou_start=iou_start,
        iou=_ious(final, problem.segs),
        iou_raw=_ious(final, problem.raw),
        cost_start=cost_start,
        cost=_total(final, False)[2],
        loss=float(sum(s.loss for s in final)),
        steps=tuple(steps),
        converged=converged,
        inlier_fraction=float(inliers / matched) if matched else 0.0,
        depth_term=bool(problem.depth),
        stats=[s.stats for s in final],
    )
