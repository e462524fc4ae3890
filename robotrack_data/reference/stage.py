"""``rtd reference``: per-frame AprilTag stereo-PnP reference poses of a stereo sequence.

:func:`compute_reference` detects the tag in both views of every :class:`StereoFrame`, estimates
``T_cam_tag`` (left camera optical frame <- tag frame) by stereo PnP (monocular fallback when one view
misses it), checks each pose (see :mod:`robotrack_data.reference.quality`) and returns one row per frame,
in input order, as columns of ``schemas/reference.json``. :func:`write_reference` writes them.

Frames without any detection get ``pose_method = "none"`` and an **identity** ``T_cam_tag`` (the
column stays finite); ``valid`` is true only for a pose that exists and passed every check.

Parallelism: ``jobs > 1`` runs frames on a thread pool (each thread owns its detector). Both back ends
release the GIL in their native code (pupil-apriltags through ctypes, OpenCV in C++), so threads scale
without copying images to processes: at 1080p with pupil (quad_decimate 1.0) two threads on two cores
gave 1.4-2.0x the frames/s of one (``bench/reference.py``); the OpenCV back end (the default) is fast enough
(~30 ms a stereo frame with its edge refit) that the Python part (PnP, edge fits) limits it to 1.1-1.5x.
At most ``2 * jobs`` frames are in flight, so a lazy frame iterator is never read far ahead. Output order and
values do not depend on ``jobs``.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Iterable, Mapping, Sized
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pyarrow as pa

from robotrack_data.atomic import check_output
from robotrack_data.camera import PinholeCamera, StereoRig
from robotrack_data.formats import REFERENCE_SUMMARY_FORMAT_VERSION
from robotrack_data.frames import StereoFrame
from robotrack_data.progress import VIEWS, OpenProgressFn
from robotrack_data.reference.detect import Detection, Detector, make_detector
from robotrack_data.reference.errors import RefError
from robotrack_data.reference.params import TagParams
from robotrack_data.reference.pnp import LOSSES, Loss, estimate_tag_pose
from robotrack_data.reference.quality import REASONS, OutlierThresholds, epipolar_error, outlier_reasons, row_disparity
from robotrack_data.sidecars import write_sidecar
from robotrack_data.tables import build_table, read_table, write_table

SCHEMA = "reference"
POSE_METHODS = ("stereo", "left", "right", "none")


@dataclass(frozen=True, eq=False)
class ViewDetection:
    """The target tag in one view, or ``None`` fields when not detected."""

    corners: np.ndarray | None  # (4, 2) px, canonical order, OpenCV convention
    decision_margin: float = math.nan
    hamming: int = -1
    duplicates: int = 0  # further detections of the same id that were ignored (lower decision margin)


@dataclass(frozen=True, eq=False)
class FrameReference:
    """One row of the reference table (see ``schemas/reference.json`` for every field)."""

    frame_index: int
    stamp_ns: int
    views: dict[str, ViewDetection]
    pose_method: str
    T_cam_tag: np.ndarray  # (4, 4) left camera optical <- tag; identity when pose_method == "none"
    reproj_rms_px: dict[str, float]
    row_disparity_px: float
    epipolar_error_px: float
    reasons: tuple[str, ...]

    @property
    def outlier(self) -> bool:
        return bool(self.reasons)

    @property
    def valid(self) -> bool:
        return self.pose_method != "none" and not self.reasons


@dataclass(frozen=True)
class ReferenceSummary:
    """Counts and rates of a reference run. Rates are fractions of all frames (NaN, ``None`` in
    :meth:`to_dict`, for an empty input)."""

    n_frames: int
    detected: dict[str, int]  # left, right, stereo (both views)
    detection_rate: dict[str, float]
    pose_methods: dict[str, int]  # stereo, left, right, none
    outliers: int
    outlier_reasons: dict[str, int]
    valid: int
    duplicate_detections: int
    detector: str
    detector_options: dict[str, Any]
    tag: dict[str, Any]
    thresholds: dict[str, float]
    jobs: int
    seconds: float

    @property
    def frames_per_s(self) -> float:
        return self.n_frames / self.seconds if self.seconds > 0 else math.nan

    def to_dict(self) -> dict[str, Any]:
        return {
            "n_frames": self.n_frames,
            "detected": dict(self.detected),
            "detection_rate": {k: (None if math.isnan(v) else v) for k, v in self.detection_rate.items()},
            "pose_methods": dict(self.pose_methods),
            "outliers": self.outliers,
            "outlier_reasons": dict(self.outlier_reasons),
            "valid": self.valid,
            "duplicate_detections": self.duplicate_detections,
            "detector": self.detector,
            "detector_options": dict(self.detector_options),
            "tag": dict(self.tag),
            "thresholds": dict(self.thresholds),
            "jobs": self.jobs,
            "seconds": round(self.seconds, 6),
            "frames_per_s": round(self.frames_per_s, 6) if self.seconds > 0 else None,
        }


@dataclass(frozen=True, eq=False)
class ReferenceResult:
    """The reference of a sequence: ``columns`` of ``schemas/reference.json`` (numpy arrays / lists, one
    entry per frame in input order) and the run's :class:`ReferenceSummary`."""

    columns: dict[str, Any]
    summary: ReferenceSummary
    rows: tuple[FrameReference, ...] = field(repr=False, default=())

    @property
    def n_frames(self) -> int:
        return len(self.columns["frame_index"])

    @property
    def T_cam_tag(self) -> np.ndarray:
        """``(N, 4, 4)`` left camera optical frame <- tag frame (identity where ``pose_method == "none"``)."""
        return np.asarray(self.columns["T_cam_tag"])

    def table(self) -> pa.Table:
        """The columns as a validated Arrow table."""
        return build_table(SCHEMA, self.columns)


def _to_gray(image: np.ndarray, camera: PinholeCamera, what: str) -> np.ndarray:
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
        raise RefError(f"{what}: images must be uint8 arrays, got {getattr(image, 'dtype', type(image))}")
    if image.ndim == 3 and image.shape[2] == 3:
        gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    elif image.ndim == 2:
        gray = image
    else:
        raise RefError(f"{what}: expected an (H, W, 3) BGR image, got shape {image.shape}")
    if gray.shape != (camera.height, camera.width):
        raise RefError(
            f"{what}: image is {gray.shape[1]}x{gray.shape[0]}, the rig's camera is {camera.width}x{camera.height}"
        )
    return gray


def _pick(detections: list[Detection], tag_id: int) -> ViewDetection:
    mine = [d for d in detections if d.tag_id == tag_id]
    if not mine:
        return ViewDetection(None)
    # highest decision margin first; NaN margins (OpenCV) keep the detector's order
    best = max(mine, key=lambda d: -math.inf if math.isnan(d.decision_margin) else d.decision_margin)
    return ViewDetection(best.corners, best.decision_margin, best.hamming, len(mine) - 1)


@dataclass(frozen=True)
class _FrameJob:
    rig: StereoRig
    params: TagParams
    thresholds: OutlierThresholds
    loss: Loss
    f_scale_px: float

    def __call__(self, frame: StereoFrame, detector: Detector) -> FrameReference:
        what = f"frame {frame.frame_index}"
        views = {}
        for view, image, camera in (("left", frame.left, self.rig.left), ("right", frame.right, self.rig.right)):
            views[view] = _pick(detector.detect(_to_gray(image, camera, f"{what} {view}")), self.params.tag_id)
        left, right = views["left"].corners, views["right"].corners
        pose = estimate_tag_pose(self.rig, left, right, self.params.size_m, loss=self.loss, f_scale_px=self.f_scale_px)
        disparity = epipolar = math.nan
        if left is not None and right is not None:
            disparity = row_disparity(left, right)
            epipolar = epipolar_error(self.rig, left, right)
        if pose is None:
            return FrameReference(
                frame.frame_index, frame.stamp_ns, views, "none", np.eye(4), {}, disparity, epipolar, ()
            )
        reasons = tuple(outlier_reasons(pose, epipolar, self.thresholds))
        return FrameReference(
            frame.frame_index,
            frame.stamp_ns,
            views,
            pose.method,
            pose.T_cam_tag,
            pose.reproj_rms_px,
            disparity,
            epipolar,
            reasons,
        )


def _columns(rows: list[FrameReference]) -> dict[str, Any]:
    n = len(rows)
    cols: dict[str, Any] = {
        "frame_index": np.array([r.frame_index for r in rows], dtype=np.int64),
        "stamp_ns": np.array([r.stamp_ns for r in rows], dtype=np.int64),
    }
    for view in VIEWS:
        dets = [r.views[view] for r in rows]
        corners = np.full((n, 8), np.nan)
        for i, d in enumerate(dets):
            if d.corners is not None:
                corners[i] = d.corners.reshape(-1)
        cols[f"detected_{view}"] = np.array([d.corners is not None for d in dets], dtype=bool)
        cols[f"tag_corners_{view}"] = corners
        cols[f"decision_margin_{view}"] = np.array([d.decision_margin for d in dets], dtype=np.float64)
        cols[f"hamming_{view}"] = np.array([d.hamming for d in dets], dtype=np.int64)
    cols["pose_method"] = [r.pose_method for r in rows]
    cols["T_cam_tag"] = np.array([r.T_cam_tag for r in rows], dtype=np.float64).reshape(n, 4, 4)
    for view in VIEWS:
        cols[f"reproj_rms_{view}_px"] = np.array([r.reproj_rms_px.get(view, math.nan) for r in rows])
    cols["row_disparity_px"] = np.array([r.row_disparity_px for r in rows], dtype=np.float64)
    cols["epipolar_error_px"] = np.array([r.epipolar_error_px for r in rows], dtype=np.float64)
    cols["outlier"] = np.array([r.outlier for r in rows], dtype=bool)
    cols["outlier_reason"] = [";".join(r.reasons) for r in rows]
    cols["valid"] = np.array([r.valid for r in rows], dtype=bool)
    return cols


def _summary(rows: list[FrameReference], **info: Any) -> ReferenceSummary:
    n = len(rows)
    detected = {
        "left": sum(r.views["left"].corners is not None for r in rows),
        "right": sum(r.views["right"].corners is not None for r in rows),
        "stereo": sum(all(r.views[v].corners is not None for v in VIEWS) for r in rows),
    }
    methods = Counter(r.pose_method for r in rows)
    reasons = Counter(reason for r in rows for reason in r.reasons)
    return ReferenceSummary(
        n_frames=n,
        detected=detected,
        detection_rate={k: (v / n if n else math.nan) for k, v in detected.items()},
        pose_methods={m: methods.get(m, 0) for m in POSE_METHODS},
        outliers=sum(r.outlier for r in rows),
        outlier_reasons={k: reasons.get(k, 0) for k in REASONS},
        valid=sum(r.valid for r in rows),
        duplicate_detections=sum(r.views[v].duplicates for r in rows for v in VIEWS),
        **info,
    )


def compute_reference(
    frames: Iterable[StereoFrame],
    rig: StereoRig,
    spec: Any,
    *,
    detector: str = "opencv",
    detector_options: Mapping[str, Any] | None = None,
    jobs: int = 1,
    max_reproj_px: float = 1.5,
    max_row_disparity_px: float = 2.0,
    loss: Loss = "linear",
    f_scale_px: float = 1.0,
    progress: OpenProgressFn | None = None,
) -> ReferenceResult:
    """AprilTag stereo-PnP reference for every frame of ``frames`` (rectified or not; see module docstring).

    ``rig``: the calibrated pair (images must match its sizes). ``spec``: the tag (``family``, ``tag_id``,
    ``size_m``; a :class:`TagParams`, a synth ``TagSpec`` or a mapping). ``detector``: a registered back
    end (``"pupil"`` or ``"opencv"``) with ``detector_options`` (e.g. ``{"quad_decimate": 2.0}``).
    ``jobs``: worker threads (1 runs inline). ``max_reproj_px`` / ``max_row_disparity_px``: outlier
    limits. ``loss`` / ``f_scale_px``: the refinement's robust loss (``"linear"``, ``"huber"``,
    ``"soft_l1"``) and its scale in px. ``progress(done, total)`` is called after each frame, in order.

    Raises :class:`RefError` on bad parameters, images that do not match the rig, or repeated
    frame indices.
    """
    t0 = time.perf_counter()
    params = TagParams.from_spec(spec)
    if not isinstance(rig, StereoRig):
        raise RefError(f"rig must be a StereoRig, got {type(rig).__name__}")
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise RefError(f"jobs must be a positive integer, got {jobs!r}")
    if loss not in LOSSES:
        raise RefError(f"unknown loss {loss!r}; use one of {', '.join(LOSSES)}")
    if not (isinstance(f_scale_px, int | float) and f_scale_px > 0):
        raise RefError(f"f_scale_px must be a positive number of pixels, got {f_scale_px!r}")
    thresholds = OutlierThresholds(max_reproj_px, max_row_disparity_px)
    options = dict(detector_options or {})
    first = make_detector(detector, params, **options)  # fails fast on a bad name or options
    job = _FrameJob(rig, params, thresholds, loss, float(f_scale_px))
    total = len(frames) if isinstance(frames, Sized) else None

    rows: list[FrameReference] = []
    seen: set[int] = set()

    def collect(row: FrameReference) -> None:
        if row.frame_index in seen:
            raise RefError(f"frame index {row.frame_index} appears twice in the input")
        seen.add(row.frame_index)
        rows.append(row)
        if progress is not None:
            progress(len(rows), total)

    created = [first]

    def new_detector() -> Detector:
        det = make_detector(detector, params, **options)
        created.append(det)
        return det

    try:
        if jobs == 1:
            for frame in frames:
                collect(job(frame, first))
        else:
            _run_threaded(frames, job, jobs, new_detector, first, collect)
    finally:
        for det in created:  # free native detectors now, not whenever the garbage collector runs
            close = getattr(det, "close", None)
            if callable(close):
                close()

    return ReferenceResult(
        columns=_columns(rows),
        summary=_summary(
            rows,
            detector=detector,
            detector_options=dict(getattr(first, "options", options)),
            tag=params.to_dict(),
            thresholds={"max_reproj_px": float(max_reproj_px), "max_row_disparity_px": float(max_row_disparity_px)},
            jobs=jobs,
            seconds=time.perf_counter() - t0,
        ),
        rows=tuple(rows),
    )


def _run_threaded(
    frames: Iterable[StereoFrame],
    job: _FrameJob,
    jobs: int,
    new_detector: Callable[[], Detector],
    first: Detector,
    collect: Callable[[FrameReference], None],
) -> None:
    """Run ``job`` on a pool of ``jobs`` threads, at most ``2 * jobs`` frames in flight, collecting in order."""
    local = threading.local()
    spare = [first]
    lock = threading.Lock()

    def detector() -> Detector:
        det = getattr(local, "detector", None)
        if det is None:
            with lock:  # hand out ``first``, then new ones (``new_detector`` records them)
                det = spare.pop() if spare else new_detector()
            local.detector = det
        return det

    pending: deque[Future[FrameReference]] = deque()
    with ThreadPoolExecutor(max_workers=jobs, thread_name_prefix="rtd-reference") as pool:
        try:
            for frame in frames:
                pending.append(pool.submit(lambda f: job(f, detector()), frame))
                if len(pending) >= 2 * jobs:
                    collect(pending.popleft().result())
            while pending:
                collect(pending.popleft().result())
        except BaseException:
            pool.shutdown(wait=True, cancel_futures=True)
            raise


def write_reference(path: str | os.PathLike[str], result: ReferenceResult, *, force: bool = False) -> Path:
    """Write ``result`` as ``reference.parquet`` (schemas/reference.json), atomically.

    Refuses an existing file unless ``force``.
    """
    path = check_output(path, force=force)
    return write_table(path, SCHEMA, result.columns, replace=force)


def write_reference_summary(path: str | os.PathLike[str], summary: ReferenceSummary) -> Path:
    """Write ``summary`` as ``reference_summary.json`` (``schemas/sidecars/reference_summary.json``), atomically."""
    doc = {"format_version": REFERENCE_SUMMARY_FORMAT_VERSION, **summary.to_dict()}
    return write_sidecar(path, doc, "reference_summary")


def read_reference(path: str | os.PathLike[str]) -> pa.Table:
    """Read and validate a ``reference.parquet``."""
    return read_table(path, SCHEMA)
