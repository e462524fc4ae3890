"""``rtd calibrate`` as a library call: a sequence's static frames in, a calibration JSON out.

Steps: pick the frames (``start`` / ``end``: the first / last ``static_count`` frames; or explicit indices),
read their masks, check that the camera and the robot base stood still between them
(:mod:`tracking.calibrate.stillness`), read their depth (the bag's depth topic at the frame stamps, or SGBM on
the rectified pair), back-project the segmented robot pixels (mask ≥ 0.5, eroded), pose the robot meshes at
each frame's joints, search a global start, run Huber point-to-plane ICP over all frames jointly, and refine
against the masks (:func:`refine_static`): by default the joint pose and edge-bias contour refinement
(:mod:`tracking.calibrate.contour`), optionally after the torch differentiable-rendering refinement
(:mod:`tracking.calibrate.refine`). The joints may differ between the frames (several configurations
constrain the pose better).

The JSON (``T_cam_base`` first-class, readable by :func:`robotrack_data.transform_json.read_transform_json`,
hence by ``rtd track --init`` and ``rtd score --static-ref``; ``edge_bias_px`` top-level, read by ``rtd track
--init`` through :func:`tracking.run.read_edge_bias`) also carries the ICP pose, residuals, per-view IoU, the
stillness numbers, the frames, the method, the parameters and timings.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal, cast

import cv2
import numpy as np

from robotrack_data import __version__
from robotrack_data.camera import StereoRig
from robotrack_data.formats import CALIBRATION_FORMAT, CALIBRATION_FORMAT_VERSION
from robotrack_data.masks import open_masks
from robotrack_data.progress import StepProgressFn
from robotrack_data.robot import RobotModel
from robotrack_data.sequence import Sequence
from robotrack_data.transform_json import write_transform_json
from tracking.calibrate.contour import ContourOptions, ContourResult, contour_refine, parse_edge_bias
from tracking.calibrate.depth import backproject, read_depth_frames, robot_pixels, stereo_depth
from tracking.calibrate.errors import CalibrationError
from tracking.calibrate.global_init import GlobalOptions, global_start
from tracking.calibrate.icp import (
    IcpOptions,
    IcpResult,
    ModelSurface,
    Observation,
    icp,
    inlier_matches,
    sample_surface,
)
from tracking.calibrate.refine import DepthTerm, RefineFrame, RefineOptions, RefineResult, refine
from tracking.calibrate.stillness import Stillness, StillOptions, check_stillness
from tracking.edge_bias import shift_edges
from tracking.occluders import Occluder, posed_with_occluders
from tracking.silhouette import closed_outward, neighbours

__all__ = [
    "CalibrationConfig",
    "CalibrationResult",
    "calibrate_sequence",
    "calibration_document",
    "refine_static",
    "resolve_frames",
    "write_calibration",
]

DepthSource = Literal["auto", "topic", "stereo"]


@dataclass(frozen=True)
class CalibrationConfig:
    """Everything that determines a calibration (recorded in the JSON).

    ``depth``: ``topic`` (the bag's depth topic; ``depth_topic`` overrides the one ingest found), ``stereo``
    (SGBM) or ``auto`` (topic when the sequence's bag has one, stereo otherwise). ``erode_px``: erosion of
    the mask before back-projection (at the depth image's resolution). ``max_points``: observed points kept
    per frame (random, fixed seed). ``surface_spacing_m``: model surface sampling.

    The refinement against the masks, after ICP, has two stages, each skipped when ``None``: ``refine``, the
    torch differentiable-rendering refinement (:mod:`tracking.calibrate.refine`; off by default: minutes with a
    real robot's mesh, and no edge-bias estimate), and ``contour``, the joint
    pose and edge-bias Levenberg–Marquardt on contour distances (:mod:`tracking.calibrate.contour`), with
    ``edge_bias`` ``auto`` (estimated there), ``off`` (masks taken as they are) or a known bias in px at the
    render resolution (taken out of the masks of both stages). ``render``: ``full`` renders at the image size,
    ``masks`` at the masks' size. ``depth_term``: whether the refinement keeps a depth data term (the ICP's
    inlier matches; weights ``refine.depth_weight``, ``contour.depth_weight``); ``auto``: with topic depth (a
    sensor's, independent of the masks) but not with stereo depth (SGBM on the same images, biased by a few mm
    at the robot's edges: it serves the initialisation only). ``refine_depth_points``: depth matches per frame
    kept for that term.

    ``check_still``: refuse frames whose left image or robot masks show that the camera or the base moved
    between them
    (:mod:`tracking.calibrate.stillness`, thresholds in ``still``); with ``False`` the checks' findings are
    only recorded.
    """

    depth: DepthSource = "auto"
    depth_topic: str | None = None
    depth_tolerance_ns: int = 5_000_000
    erode_px: int = 2
    max_points: int = 20000
    surface_spacing_m: float = 0.003
    icp: IcpOptions = field(default_factory=IcpOptions)
    global_start: GlobalOptions = field(default_factory=GlobalOptions)
    refine: RefineOptions | None = None
    contour: ContourOptions | None = field(default_factory=ContourOptions)
    edge_bias: str | float = "auto"
    render: Literal["full", "masks"] = "full"
    depth_term: Literal["auto", "on", "off"] = "auto"
    refine_depth_points: int = 4000
    check_still: bool = True
    still: StillOptions = field(default_factory=StillOptions)
    seed: int = 0

    def __post_init__(self) -> None:
        bias = parse_edge_bias(self.edge_bias)
        object.__setattr__(self, "edge_bias", bias)
        if bias == "auto" and self.contour is None and self.refine is not None:
            raise CalibrationError(
                "`edge_bias=auto` is estimated by the contour refinement: keep it, or give `edge_bias=off` or a value",
                param="edge_bias",
            )
        if self.depth_term not in ("auto", "on", "off"):
            raise CalibrationError(f"unknown `depth_term` {self.depth_term!r}; use auto, on or off", param="depth_term")
        if self.render not in ("full", "masks"):
            raise CalibrationError(f"unknown `render` {self.render!r}; use full or masks", param="render")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class Refinement:
    """What the refinement against the masks gave: ``T_cam_base`` (4, 4), the torch stage's result and the
    contour stage's (each ``None`` if skipped), whether the depth term was used, the render size
    ``(W, H)`` (the edge bias is in its pixels) and the stages' timings (s)."""

    T_cam_base: np.ndarray
    torch: RefineResult | None
    contour: ContourResult | None
    depth_term_used: bool
    render_size: tuple[int, int]
    edge_bias: str | float
    timings_s: dict[str, float]
    contour_tol_px: float = 0.02

    @property
    def edge_bias_px(self) -> float | None:
        """The edge bias estimated or given (px at ``render_size``); None when it was off or not estimated."""
        if self.contour is not None and self.contour.edge_bias_mode != "off":
            return float(self.contour.edge_bias_px)
        return float(self.edge_bias) if isinstance(self.edge_bias, float) else None

    @property
    def iou(self) -> np.ndarray | None:
        """The final hard IoU ``(F, 2)`` (left, right), with the compensated masks."""
        if self.contour is not None:
            return self.contour.iou
        return None if self.torch is None else self.torch.iou


@dataclass(frozen=True)
class CalibrationResult:
    """``T_cam_base`` (4, 4), the ICP result, the refinement (``None`` if skipped) and provenance."""

    T_cam_base: np.ndarray
    frames: tuple[int, ...]
    stamps_ns: tuple[int, ...]
    depth_source: str
    depth_topic: str | None
    points_per_frame: tuple[int, ...]
    global_candidates: int
    T_cam_base_global: np.ndarray
    icp: IcpResult
    refinement: Refinement | None
    timings_s: dict[str, float]
    config: CalibrationConfig
    sequence: Path
    robot: dict[str, Any]
    occluders: tuple[dict[str, Any], ...] = ()
    stillness: Stillness | None = None
    depth_from: str | None = None  # topic depth: "sequence" (kept by rtd ingest --keep-depth) or the bag's path

    @property
    def refined(self) -> RefineResult | None:
        """The torch refinement's result (``None`` if it did not run)."""
        return None if self.refinement is None else self.refinement.torch

    @property
    def depth_term_used(self) -> bool:
        return self.refinement is not None and self.refinement.depth_term_used

    @property
    def edge_bias_px(self) -> float | None:
        return None if self.refinement is None else self.refinement.edge_bias_px


def resolve_frames(spec: str, n_frames: int, static_count: int = 3) -> list[int]:
    """Frame indices from ``start`` (the first ``static_count``), ``end`` (the last ``static_count``),
    or a comma list of indices and ranges ``I-J`` (inclusive), e.g. ``0,1,2`` or ``0-4,100``."""
    if n_frames < 1:
        raise CalibrationError("the sequence has no frames")
    if static_count < 1:
        raise CalibrationError(f"`static_count` must be at least 1, got {static_count}", param="static_count")
    spec = spec.strip().lower()
    k = min(static_count, n_frames)
    if spec == "start":
        return list(range(k))
    if spec == "end":
        return list(range(n_frames - k, n_frames))
    frames: list[int] = []
    try:
        for part in spec.split(","):
            part = part.strip()
            if "-" in part:
                a, b = (int(x) for x in part.split("-", 1))
                if b < a:
                    raise ValueError(part)
                frames.extend(range(a, b + 1))
            else:
                frames.append(int(part))
    except ValueError:
        raise CalibrationError(
            f"`spec` {spec!r}: use start, end, or frame indices like 0,1,2 or 0-4", param="spec"
        ) from None
    bad = [i for i in frames if not 0 <= i < n_frames]
    if bad:
        shown = ", ".join(str(i) for i in bad[:5]) + (f" … ({len(bad)} in all)" if len(bad) > 5 else "")
        raise CalibrationError(f"`spec` {shown}: out of range (the sequence has {n_frames} frames)", param="spec")
    return sorted(set(frames))


def _depth_plan(seq: Sequence, config: CalibrationConfig, bag: str | os.PathLike[str] | None) -> tuple[str, Any, Any]:
    """(source, topic, bag path) after resolving ``auto``; a ``None`` bag path with topic depth: the depth
    images the sequence kept (``rtd ingest --keep-depth``), used unless ``bag`` or another topic is asked for."""
    kept = (seq.meta.get("depth") or {}).get("topic") if seq.has_depth else None
    topic = config.depth_topic or (seq.meta.get("topics") or {}).get("depth")
    if config.depth == "stereo":
        return "stereo", None, None
    if config.depth not in ("auto", "topic"):
        raise CalibrationError(f"unknown `depth` source {config.depth!r}; use auto, topic or stereo", param="depth")
    if kept and bag is None and topic in (None, kept):
        return "topic", kept, None
    bag_path = Path(bag) if bag is not None else Path((seq.meta.get("source") or {}).get("path", ""))
    have_bag = bool(str(bag_path)) and bag_path.exists()
    if config.depth == "auto":
        return ("topic", topic, bag_path) if topic and have_bag else ("stereo", None, None)
    if not topic:
        raise CalibrationError(
            f"{seq.path}: its bag has no depth topic (use `depth=stereo`, or `depth_topic` for one ingest missed)",
            param=("depth", "depth_topic"),
        )
    if not have_bag:
        raise CalibrationError(
            f"the sequence's source bag {bag_path} is not there; give it as `bag` (or ingest the bag keeping its "
            "depth, rtd ingest --keep-depth, so that the sequence holds it)",
            param="bag",
        )
    return "topic", topic, bag_path


def calibrate_sequence(
    seq: Sequence,
    masks: str | os.PathLike[str],
    robot: RobotModel,
    frames: list[int],
    config: CalibrationConfig | None = None,
    *,
    bag: str | os.PathLike[str] | None = None,
    occluders: tuple[Occluder, ...] = (),
    progress: StepProgressFn | None = None,
) -> CalibrationResult:
    """Calibrate ``T_cam_base`` from ``frames`` of ``seq`` (static camera and base) and the masks at ``masks``.

    ``occluders`` (e.g. the tag plate, :mod:`tracking.occluders`) are rendered with the robot in the
    refinement and the pixels they cover are left out of its loss.

    ``progress(step, done, total)`` is called with step ``depth``, ``global``, ``icp`` and ``refine``.
    """
    cfg = config or CalibrationConfig()
    if not frames:
        raise CalibrationError("no frames to calibrate from")

    def report(step: str) -> Callable[[int, int], None]:
        return lambda done, total: progress(step, done, total) if progress is not None else None

    timings: dict[str, float] = {}
    t_all = time.perf_counter()
    rig = seq.rig()
    if rig.left.distorted or rig.right.distorted:
        raise CalibrationError("calibration needs rectified images (the sequence's cameras have distortion)")
    size = (rig.left.width, rig.left.height)
    source = open_masks(masks)  # MaskError: the masks' file and what is wrong
    mask_size = source.size()
    segs = [{v: source.read(v, i, size) for v in ("left", "right")} for i in frames]
    source.close()
    q = seq.joint_positions_for(robot.joint_names)
    stamps = [int(s) for s in seq.stamps_ns[frames]]
    images = {i: seq.frame(i) for i in frames}  # decoded once: the stillness check, and stereo depth
    stillness = check_stillness(frames, segs, [images[i].left for i in frames], q[frames], cfg.still)
    if cfg.check_still and not stillness.still:
        raise CalibrationError(
            "the frames are not still: "
            + "; ".join(stillness.errors)
            + ". Calibrate from frames where the camera and the robot base stand still (`frames`), "
            "or pass `check_still=False`",
            param=("frames", "check_still"),
        )

    # depth and observed points
    t0 = time.perf_counter()
    depth_source, topic, bag_path = _depth_plan(seq, cfg, bag)
    depths: list[np.ndarray] = []
    if depth_source == "topic" and bag_path is None:
        for k, i in enumerate(frames):
            depths.append(seq.depth(i))
            report("depth")(k + 1, len(frames))
    elif depth_source == "topic":
        by_stamp = read_depth_frames(
            bag_path, topic, stamps, tolerance_ns=cfg.depth_tolerance_ns, progress=report("depth")
        )
        depths = [by_stamp[s] for s in stamps]
    else:
        for k, i in enumerate(frames):
            f = images[i]
            depths.append(stereo_depth(f.left, f.right, rig))
            report("depth")(k + 1, len(frames))
    rng = np.random.default_rng(cfg.seed)
    surfaces: dict[bytes, ModelSurface] = {}
    observations: list[Observation] = []
    for k, i in enumerate(frames):
        depth = depths[k]
        K = rig.left.K
        seg = segs[k]["left"]
        if depth.shape != seg.shape:  # a depth image of another resolution: scale K, resize the mask
            h, w = depth.shape
            K = rig.left.scaled(w, h).K
            seg = cv2.resize(seg, (w, h), interpolation=cv2.INTER_LINEAR)
        pts = backproject(depth, K, robot_pixels(seg, erode_px=cfg.erode_px))
        if len(pts) < 50:
            raise CalibrationError(
                f"frame {i}: only {len(pts)} segmented pixels with valid depth ({depth_source}); is the robot in view?"
            )
        if len(pts) > cfg.max_points:
            pts = pts[rng.choice(len(pts), cfg.max_points, replace=False)]
        key = np.asarray(q[i], dtype=np.float64).tobytes()
        if key not in surfaces:
            posed = robot.posed_mesh(q[i])
            surfaces[key] = sample_surface(posed.vertices, posed.faces, spacing_m=cfg.surface_spacing_m, seed=cfg.seed)
        observations.append(Observation(pts, surfaces[key]))
    timings["depth"] = time.perf_counter() - t0

    # global start + ICP
    t0 = time.perf_counter()
    start = global_start(observations, cfg.icp, cfg.global_start, progress=report("global"))
    timings["global_start"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    fit = icp(observations, start.T_cam_base, cfg.icp)
    report("icp")(1, 1)
    timings["icp"] = time.perf_counter() - t0

    # refinement against the masks
    refinement = None
    T = fit.T_cam_base
    if cfg.refine is not None or cfg.contour is not None:
        depth_terms = None
        if cfg.depth_term == "on" or (cfg.depth_term == "auto" and depth_source == "topic"):
            depth_terms = [_depth_term(o, fit, cfg, rng) for o in observations]
        refinement = refine_static(
            rig,
            mask_size,
            robot,
            q[frames],
            segs,
            T,
            cfg,
            occluders=occluders,
            depth_terms=depth_terms,
            progress=progress,
        )
        T = refinement.T_cam_base
        timings.update(refinement.timings_s)
    timings["total"] = time.perf_counter() - t_all
    return CalibrationResult(
        T_cam_base=T,
        frames=tuple(int(i) for i in frames),
        stamps_ns=tuple(stamps),
        depth_source=depth_source,
        depth_topic=topic,
        depth_from=None if depth_source != "topic" else ("sequence" if bag_path is None else str(bag_path)),
        points_per_frame=tuple(len(o.points_cam) for o in observations),
        global_candidates=start.n_candidates,
        T_cam_base_global=start.T_cam_base,
        icp=fit,
        refinement=refinement,
        timings_s=timings,
        config=cfg,
        sequence=seq.path,
        robot=robot.describe(),
        occluders=tuple(occ.describe() for occ in occluders),
        stillness=stillness,
    )


def _depth_term(
    observation: Observation, fit: IcpResult, cfg: CalibrationConfig, rng: np.random.Generator
) -> DepthTerm:
    """The ICP's inlier matches of one frame at its pose (at most ``refine_depth_points``), for the torch stage."""
    p, m, n = inlier_matches(observation, fit.T_cam_base, cfg.icp)
    if len(p) > cfg.refine_depth_points:
        keep = rng.choice(len(p), cfg.refine_depth_points, replace=False)
        p, m, n = p[keep], m[keep], n[keep]
    return DepthTerm(p, m, n, fit.huber_delta_m / 1.345)


def _cull_flags(robot: RobotModel, occluders: tuple[Occluder, ...]) -> np.ndarray:
    """Per-face back-face culling flags of the robot's meshes and then the occluders' (as the tracker's)."""
    parts = [(m.vertices, m.faces) for m in robot.meshes] + [(o.vertices, o.faces) for o in occluders]
    return np.concatenate([np.full(len(f), closed_outward(v, f)) for v, f in parts] or [np.zeros(0, dtype=bool)])


def refine_static(
    rig: StereoRig,
    mask_size: tuple[int, int],
    robot: RobotModel,
    joints: np.ndarray,
    segs: list[dict[str, np.ndarray]],
    T_cam_base: np.ndarray,
    config: CalibrationConfig | None = None,
    *,
    occluders: tuple[Occluder, ...] = (),
    depth_terms: list[DepthTerm] | None = None,
    progress: StepProgressFn | None = None,
) -> Refinement:
    """Refine ``T_cam_base`` (4, 4: left camera <- robot base) against static frames' masks: the torch stage
    (``config.refine``), then the joint pose and edge-bias contour stage (``config.contour``).

    ``rig``: the sequence's cameras (rectified); ``mask_size`` ``(W, H)`` of the masks as segmented (the render
    size with ``config.render == "masks"``); ``joints`` ``(F, J)`` rad per frame; ``segs[k][view]``: frame k's
    probabilities ``(H, W)`` in [0, 1] at the rig's size; ``depth_terms``: per frame, the ICP's depth matches
    for the depth data term (None: no depth term). ``progress(step, done, total)`` with step ``refine`` and ``contour``.
    """
    cfg = config or CalibrationConfig()
    rrig = rig.scaled(*mask_size) if cfg.render == "masks" else rig
    rsize = (rrig.left.width, rrig.left.height)
    size = (rig.left.width, rig.left.height)
    if rsize != size:
        segs = [{v: cv2.resize(img, rsize, interpolation=cv2.INTER_LINEAR) for v, img in s.items()} for s in segs]
    scenes = [posed_with_occluders(robot, q, occluders) for q in joints]
    faces, n_robot = scenes[0][1], scenes[0][2]
    topology = neighbours(faces)
    timings: dict[str, float] = {}
    T = np.asarray(T_cam_base, dtype=np.float64)
    bias = cfg.edge_bias
    torch_result = contour_result = None
    if cfg.refine is not None:
        t0 = time.perf_counter()
        known = bias if isinstance(bias, float) else 0.0  # a known bias is taken out for this stage too
        use_depth = depth_terms is not None and cfg.refine.depth_weight > 0
        frames = [
            RefineFrame(
                verts,
                shift_edges(s["left"], known),
                shift_edges(s["right"], known),
                cast(list[DepthTerm], depth_terms)[k] if use_depth else None,  # use_depth: depth_terms is not None
            )
            for k, ((verts, _, _), s) in enumerate(zip(scenes, segs, strict=True))
        ]
        report = None if progress is None else (lambda done, total: progress("refine", done, total))
        torch_result = refine(frames, topology, rrig, T, cfg.refine, n_silhouette_faces=n_robot, progress=report)
        T = torch_result.T_cam_base
        timings["refine"] = time.perf_counter() - t0
    if cfg.contour is not None:
        t0 = time.perf_counter()
        frames_c = [
            RefineFrame(verts, s["left"], s["right"], None if depth_terms is None else depth_terms[k])
            for k, ((verts, _, _), s) in enumerate(zip(scenes, segs, strict=True))
        ]
        report = None if progress is None else (lambda done, total: progress("contour", done, total))
        contour_result = contour_refine(
            frames_c,
            topology,
            rrig,
            T,
            cfg.contour,
            edge_bias=bias,
            n_silhouette_faces=n_robot,
            cull_backfaces=_cull_flags(robot, occluders),
            progress=report,
        )
        T = contour_result.T_cam_base
        timings["contour"] = time.perf_counter() - t0
    tol = cfg.contour.bias_tol_px if cfg.contour is not None else 0.0
    used = (torch_result is not None and cfg.refine is not None and cfg.refine.depth_weight > 0) or (
        contour_result is not None and contour_result.depth_term
    )
    return Refinement(T, torch_result, contour_result, depth_terms is not None and used, rsize, bias, timings, tol)


def _finite(x: float) -> float | None:
    """JSON has no NaN: a value that could not be computed is null."""
    return float(x) if np.isfinite(x) else None


def _per_frame(frames: tuple[int, ...], iou: np.ndarray) -> list[dict[str, float]]:
    return [{"frame_index": i, "left": float(a), "right": float(b)} for i, (a, b) in zip(frames, iou, strict=True)]


def _refinement_method(r: Refinement) -> str:
    parts = []
    if r.torch is not None:
        parts.append(
            "stereo differentiable rendering: soft Dice + distance-transform loss (ReduceLROnPlateau), then "
            "Tversky polishing" + (" (+ depth data term)" if r.depth_term_used else "")
        )
    if r.contour is not None:
        what = {
            "auto": "joint pose and edge-bias Levenberg-Marquardt on robust (Tukey) contour distances, both views, "
            "all frames (one T_cam_base, one bias); the bias re-taken out of the masks until it changed by < "
            f"{r.contour_tol_px:g} px",
            "fixed": "pose Levenberg-Marquardt on robust (Tukey) contour distances, both views, all frames, on the "
            "masks with the given edge bias taken out",
            "off": "pose Levenberg-Marquardt on robust (Tukey) contour distances, both views, all frames, on the "
            "masks as they are (no edge-bias compensation)",
        }[r.contour.edge_bias_mode]
        parts.append(what + (" (+ depth data term)" if r.contour.depth_term else ""))
    return "; then ".join(parts)


def _edge_bias_method(r: Refinement) -> str:
    px = r.edge_bias_px
    if r.contour is not None and r.contour.edge_bias_mode == "auto":
        return f"estimated: {px:+.3f} px at {r.render_size[0]}x{r.render_size[1]} (> 0: the masks are dilated)"
    if px is not None:
        return f"given: {px:+.3f} px at {r.render_size[0]}x{r.render_size[1]}, taken out of the masks"
    return "off: the masks were fitted as they are"


def _refinement_document(result: CalibrationResult) -> dict[str, Any]:
    """The refinement's keys of the calibration JSON (top-level ``edge_bias_px``, ``iou``, ``iou_mean``, …)."""
    r = result.refinement
    assert r is not None
    frames = result.frames
    doc: dict[str, Any] = {"edge_bias_px": r.edge_bias_px}
    c = r.contour
    doc["edge_bias"] = {
        "mode": c.edge_bias_mode if c is not None else ("fixed" if isinstance(r.edge_bias, float) else "off"),
        "px": r.edge_bias_px,
        "resolution": list(r.render_size),
        "history_px": [] if c is None else [float(x) for x in c.bias_history_px],
        "converged": None if c is None else bool(c.converged),
    }
    if r.torch is not None:
        t = r.torch
        doc["refine"] = {
            "steps": list(t.steps),
            "loss": [_finite(x) for x in t.loss],
            "iou_start": _per_frame(frames, t.iou_start),
            "iou": _per_frame(frames, t.iou),
        }
    if c is not None:
        doc["contour"] = {
            "steps": list(c.steps),
            "cost_start": _finite(c.cost_start),
            "cost": _finite(c.cost),
            "tversky_loss": _finite(c.loss),
            "inlier_fraction": c.inlier_fraction,
            "iou_start": _per_frame(frames, c.iou_start),
            "iou_uncompensated": _per_frame(frames, c.iou_raw),
        }
    iou = r.iou
    if iou is not None:
        doc["iou"] = _per_frame(frames, iou)
        doc["iou_mean"] = {"left": float(iou[:, 0].mean()), "right": float(iou[:, 1].mean())}
    return doc


def calibration_document(result: CalibrationResult) -> dict[str, Any]:
    """The JSON-ready document (without ``T_cam_base``, which :func:`write_calibration` puts first-class).

    ``edge_bias_px`` (top level, read by ``rtd track --init``): the masks' edge bias in px at the render
    resolution (``edge_bias.resolution``), > 0 for dilated masks; null when it was neither estimated nor given.
    ``iou``: the final hard IoU per frame and view, with the bias taken out of the masks."""
    r = result.refinement
    icp_res = result.icp
    method = {
        "depth": result.depth_source,
        "depth_topic": result.depth_topic,
        "depth_from": result.depth_from,
        "refinement_depth_term": result.depth_term_used,
        "init": f"global start over {result.global_candidates} rotations (centroid alignment, short ICP each)",
        "registration": "Huber point-to-plane ICP on SE(3), jointly over the frames (one T_cam_base)",
        "refinement": None if r is None else _refinement_method(r),
        "edge_bias": None if r is None else _edge_bias_method(r),
        "stillness": "per view, a robust 2-D translation + scale + rotation fit of each frame's robot-mask outline "
        "onto the reference frame's (both ways), among frames with equal joints; the left background's shift",
    }
    doc: dict[str, Any] = {
        "format": CALIBRATION_FORMAT,
        "format_version": CALIBRATION_FORMAT_VERSION,
        "rtd_version": __version__,
        "sequence": str(result.sequence),
        "frames": list(result.frames),
        "stamps_ns": list(result.stamps_ns),
        "method": method,
        "icp": {
            "T_cam_base": icp_res.T_cam_base.tolist(),
            "T_cam_base_global_start": result.T_cam_base_global.tolist(),
            "iterations": icp_res.iterations,
            "converged": icp_res.converged,
            "rmse_m": _finite(icp_res.rmse_m),
            "per_frame_rmse_m": [_finite(x) for x in icp_res.per_observation_rmse_m],
            "inlier_fraction": icp_res.inlier_fraction,
            "huber_delta_m": icp_res.huber_delta_m,
            "points": list(result.points_per_frame),
        },
        "timings_s": result.timings_s,
        "config": result.config.to_dict(),
        "robot": result.robot,
        "occluders": list(result.occluders),
    }
    if result.stillness is not None:
        doc["stillness"] = result.stillness.to_dict()
    if r is not None:
        doc.update(_refinement_document(result))
    return doc


def write_calibration(path: str | os.PathLike[str], result: CalibrationResult, *, force: bool = False) -> Path:
    """Write the calibration JSON atomically (refused if ``path`` exists, unless ``force``)."""
    return write_transform_json(path, "T_cam_base", result.T_cam_base, extra=calibration_document(result), force=force)
