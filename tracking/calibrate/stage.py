"""``rtd calibrate`` as a library call: a sequence's static frames in, a calibration JSON out.

Steps: pick the frames (``start`` / ``end``: the first / last ``static_count`` frames; or explicit indices),
read their masks and depth (the bag's depth topic at the frame stamps, or SGBM on the rectified pair), back-
project the segmented robot pixels (mask ≥ 0.5, eroded), pose the robot meshes at each frame's joints,
search a global start, run Huber point-to-plane ICP over all frames jointly, and refine by stereo
differentiable rendering against the masks. Every frame used must show the same static camera and robot
base (checked first, :mod:`tracking.calibrate.stillness`); the joints may differ between them (several
configurations constrain the pose better).

The JSON (``T_cam_base`` first-class, readable by :func:`robotrack_data.transform_json.read_transform_json`,
hence by ``rtd track --init`` and ``rtd score --static-ref``) also carries the ICP pose, residuals, per-view
IoU, the frames, the method, the parameters and timings.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np

from robotrack_data import __version__
from robotrack_data.robot import RobotModel
from robotrack_data.sequence import Sequence, SequenceError
from robotrack_data.transform_json import write_transform_json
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
from tracking.calibrate.stillness import Stillness, check_stillness
from tracking.masks import MaskError, open_masks
from tracking.occluders import Occluder, OccluderError, posed_with_occluders

__all__ = [
    "CalibrationConfig",
    "CalibrationResult",
    "calibrate_sequence",
    "calibration_document",
    "resolve_frames",
    "write_calibration",
]

DepthSource = Literal["auto", "topic", "stereo"]
ProgressFn = Callable[[str, int, int], None]
CALIBRATION_FORMAT = "rtd-calibration"
CALIBRATION_FORMAT_VERSION = 1


@dataclass(frozen=True)
class CalibrationConfig:
    """Everything that determines a calibration (recorded in the JSON).

    ``depth``: ``topic`` (the bag's depth topic; ``depth_topic`` overrides the one ingest found), ``stereo``
    (SGBM) or ``auto`` (topic when the sequence's bag has one, stereo otherwise). ``erode_px``: erosion of
    the mask before back-projection (at the depth image's resolution). ``max_points``: observed points kept
    per frame (random, fixed seed). ``surface_spacing_m``: model surface sampling. ``refine``: ``None`` skips
    the stereo refinement. ``render``: ``full`` renders at the image size, ``masks`` at the masks' size.
    ``depth_term``: whether the refinement keeps the depth data term (weight ``refine.depth_weight``);
    ``auto``: with topic depth (a sensor's, independent of the masks) but not with stereo depth (SGBM on the
    same images, biased by a few mm at the robot's edges: it serves the initialisation only).
    ``refine_depth_points``: depth matches per frame kept for the refinement's depth term.
    ``check_still``: refuse frames whose robot masks show that the camera or the base moved between them
    (:mod:`tracking.calibrate.stillness`, thresholds ``min_mask_iou`` and ``max_background_shift_px``); with
    ``False`` the checks' findings are only recorded.
    """

    depth: DepthSource = "auto"
    depth_topic: str | None = None
    depth_tolerance_ns: int = 5_000_000
    erode_px: int = 2
    max_points: int = 20000
    surface_spacing_m: float = 0.003
    icp: IcpOptions = field(default_factory=IcpOptions)
    global_start: GlobalOptions = field(default_factory=GlobalOptions)
    refine: RefineOptions | None = field(default_factory=RefineOptions)
    render: Literal["full", "masks"] = "full"
    depth_term: Literal["auto", "on", "off"] = "auto"
    refine_depth_points: int = 4000
    check_still: bool = True
    min_mask_iou: float = 0.95
    max_background_shift_px: float = 0.25
    seed: int = 0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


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
    refined: RefineResult | None
    depth_term_used: bool
    timings_s: dict[str, float]
    config: CalibrationConfig
    sequence: Path
    robot: dict[str, Any]
    occluders: tuple[dict[str, Any], ...] = ()
    stillness: Stillness | None = None
    depth_from: str | None = None  # topic depth: "sequence" (kept by rtd ingest --keep-depth) or the bag's path


def resolve_frames(spec: str, n_frames: int, static_count: int = 3) -> list[int]:
    """Frame indices from ``start`` (the first ``static_count``), ``end`` (the last ``static_count``),
    or a comma list of indices and ranges ``I-J`` (inclusive), e.g. ``0,1,2`` or ``0-4,100``."""
    if n_frames < 1:
        raise CalibrationError("the sequence has no frames")
    if static_count < 1:
        raise CalibrationError(f"--static-count must be at least 1, got {static_count}")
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
        raise CalibrationError(f"--frames {spec!r}: use start, end, or indices like 0,1,2 or 0-4") from None
    bad = [i for i in frames if not 0 <= i < n_frames]
    if bad:
        shown = ", ".join(str(i) for i in bad[:5]) + (f" … ({len(bad)} in all)" if len(bad) > 5 else "")
        raise CalibrationError(f"--frames {shown}: out of range (the sequence has {n_frames} frames)")
    return sorted(set(frames))


def _depth_plan(seq: Sequence, config: CalibrationConfig, bag: str | os.PathLike[str] | None) -> tuple[str, Any, Any]:
    """(source, topic, bag path) after resolving ``auto``; a ``None`` bag path with topic depth: the depth
    images the sequence kept (``rtd ingest --keep-depth``), used unless ``bag`` or another topic is asked for."""
    kept = (seq.meta.get("depth") or {}).get("topic") if seq.has_depth else None
    topic = config.depth_topic or (seq.meta.get("topics") or {}).get("depth")
    if config.depth == "stereo":
        return "stereo", None, None
    if config.depth not in ("auto", "topic"):
        raise CalibrationError(f"unknown depth source {config.depth!r}; use auto, topic or stereo")
    if kept and bag is None and topic in (None, kept):
        return "topic", kept, None
    bag_path = Path(bag) if bag is not None else Path((seq.meta.get("source") or {}).get("path", ""))
    have_bag = bool(str(bag_path)) and bag_path.exists()
    if config.depth == "auto":
        return ("topic", topic, bag_path) if topic and have_bag else ("stereo", None, None)
    if not topic:
        raise CalibrationError(
            f"{seq.path}: its bag has no depth topic (use --depth stereo, or --depth-topic for one ingest missed)"
        )
    if not have_bag:
        raise CalibrationError(
            f"the sequence's source bag {bag_path} is not there; give it with --bag PATH "
            "(or ingest the bag with --keep-depth, so that the sequence holds its depth)"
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
    progress: ProgressFn | None = None,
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
    try:
        source = open_masks(masks)
        mask_size = source.size()
        segs = [{v: source.read(v, i, size) for v in ("left", "right")} for i in frames]
        source.close()
    except MaskError as err:
        raise CalibrationError(str(err)) from err
    q = seq.joint_positions_for(robot.joint_names)
    stamps = [int(s) for s in seq.stamps_ns[frames]]
    images = {i: seq.frame(i) for i in frames}  # decoded once: the stillness check, and stereo depth
    stillness = check_stillness(
        frames,
        segs,
        [images[i].left for i in frames],
        q[frames],
        min_mask_iou=cfg.min_mask_iou,
        max_background_shift_px=cfg.max_background_shift_px,
    )
    if cfg.check_still and not stillness.still:
        raise CalibrationError(
            "the frames are not still: "
            + "; ".join(stillness.errors)
            + ". Calibrate from frames where the camera and the robot base stand still (--frames), "
            "or pass --no-still-check"
        )

    # depth and observed points
    t0 = time.perf_counter()
    depth_source, topic, bag_path = _depth_plan(seq, cfg, bag)
    depths: list[np.ndarray] = []
    if depth_source == "topic" and bag_path is None:
        for k, i in enumerate(frames):
            try:
                depths.append(seq.depth(i))
            except SequenceError as err:
                raise CalibrationError(str(err)) from err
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

    # stereo refinement
    refined: RefineResult | None = None
    use_depth_term = False
    T = fit.T_cam_base
    if cfg.refine is not None:
        t0 = time.perf_counter()
        rrig = rig.scaled(*mask_size) if cfg.render == "masks" else rig
        rsize = (rrig.left.width, rrig.left.height)
        ref_frames = []
        if cfg.depth_term not in ("auto", "on", "off"):
            raise CalibrationError(f"unknown depth_term {cfg.depth_term!r}; use auto, on or off")
        use_depth_term = cfg.refine.depth_weight > 0 and (
            cfg.depth_term == "on" or (cfg.depth_term == "auto" and depth_source == "topic")
        )
        for k, i in enumerate(frames):
            s = segs[k]
            if rsize != size:
                s = {v: cv2.resize(img, rsize, interpolation=cv2.INTER_LINEAR) for v, img in s.items()}
            depth_term = None
            if use_depth_term:
                p, m, n = inlier_matches(observations[k], T, cfg.icp)
                if len(p) > cfg.refine_depth_points:
                    keep = rng.choice(len(p), cfg.refine_depth_points, replace=False)
                    p, m, n = p[keep], m[keep], n[keep]
                depth_term = DepthTerm(p, m, n, fit.huber_delta_m / 1.345)
            try:
                verts, faces, n_robot = posed_with_occluders(robot, q[i], occluders)
            except OccluderError as err:
                raise CalibrationError(str(err)) from err
            ref_frames.append(RefineFrame(verts, s["left"], s["right"], depth_term))
        refined = refine(ref_frames, faces, rrig, T, cfg.refine, n_silhouette_faces=n_robot, progress=report("refine"))
        T = refined.T_cam_base
        timings["refine"] = time.perf_counter() - t0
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
        refined=refined,
        depth_term_used=refined is not None and use_depth_term,
        timings_s=timings,
        config=cfg,
        sequence=seq.path,
        robot=robot.describe(),
        occluders=tuple(occ.describe() for occ in occluders),
        stillness=stillness,
    )


def _finite(x: float) -> float | None:
    """JSON has no NaN: a value that could not be computed is null."""
    return float(x) if np.isfinite(x) else None


def calibration_document(result: CalibrationResult) -> dict[str, Any]:
    """The JSON-ready document (without ``T_cam_base``, which :func:`write_calibration` puts first-class)."""
    r = result.refined
    icp_res = result.icp
    method = {
        "depth": result.depth_source,
        "depth_topic": result.depth_topic,
        "depth_from": result.depth_from,
        "refinement_depth_term": result.depth_term_used,
        "init": f"global start over {result.global_candidates} rotations (centroid alignment, short ICP each)",
        "registration": "Huber point-to-plane ICP on SE(3), jointly over the frames (one T_cam_base)",
        "refinement": None
        if r is None
        else "stereo differentiable rendering: soft Dice + distance-transform loss (ReduceLROnPlateau), "
        "then Tversky polishing" + (" (+ depth data term)" if result.depth_term_used else ""),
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
        doc["refine"] = {
            "steps": list(r.steps),
            "loss": [_finite(x) for x in r.loss],
            "iou_start": [
                {"frame_index": i, "left": float(a), "right": float(b)}
                for i, (a, b) in zip(result.frames, r.iou_start, strict=True)
            ],
        }
        doc["iou"] = [
            {"frame_index": i, "left": float(a), "right": float(b)}
            for i, (a, b) in zip(result.frames, r.iou, strict=True)
        ]
        doc["iou_mean"] = {"left": float(r.iou[:, 0].mean()), "right": float(r.iou[:, 1].mean())}
    return doc


def write_calibration(path: str | os.PathLike[str], result: CalibrationResult, *, force: bool = False) -> Path:
    """Write the calibration JSON atomically (refused if ``path`` exists, unless ``force``)."""
    return write_transform_json(path, "T_cam_base", result.T_cam_base, extra=calibration_document(result), force=force)
