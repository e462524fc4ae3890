"""One record of a tracker run, and its one writer, for offline (:func:`tracking.run.track_sequence`) and live
(:func:`tracking.live.track_live`) runs alike.

A :class:`TrackRecord` collects, frame by frame as they are tracked (forward, in reverse, or as a recording
arrives), the tracker's :class:`~tracking.tracker.FrameResult` and the pipeline's stage times; :meth:`TrackRecord.table`
makes the validated ``poses.parquet`` table of them (rows by frame index, non-finite losses as null) and
:meth:`TrackRecord.meta` the ``meta.json`` of the run, whose keys are the same for both kinds of run (each adds
its own under ``extra``: the sequence and the masks offline, the recording under ``live``). :func:`write_record`
writes both atomically as ``tracks/<run>/``.

Frames: ``T_cam_base`` maps points in the robot base frame into the left camera's optical frame; SI units.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from robotrack_data import __version__
from robotrack_data.camera import StereoRig
from robotrack_data.formats import TRACK_FORMAT, TRACK_FORMAT_VERSION
from robotrack_data.robot import RobotModel
from robotrack_data.score.poses import DIAGNOSTICS, poses_table, write_track
from tracking.config import TrackerConfig
from tracking.occluders import Occluder
from tracking.quality import QualitySummary, quality_thresholds, summarise_quality
from tracking.segment import Segmenter
from tracking.tracker import FrameResult

__all__ = ["TIMINGS", "TrackRecord", "write_record"]

#: the per-frame stage times a run records beside the tracker's own optimisation time (``ms``)
TIMINGS = ("decode_ms", "segment_ms", "latency_ms")


@dataclass
class TrackRecord:
    """The frames of one run, in the order they were tracked."""

    frame_index: list[int] = field(default_factory=list)
    stamp_ns: list[int] = field(default_factory=list)
    results: list[FrameResult] = field(default_factory=list)
    timing: dict[str, list[float]] = field(default_factory=lambda: {k: [] for k in TIMINGS})

    def __len__(self) -> int:
        return len(self.frame_index)

    def add(
        self,
        frame_index: int,
        stamp_ns: int,
        result: FrameResult,
        *,
        decode_ms: float,
        segment_ms: float,
        latency_ms: float,
    ) -> None:
        """One tracked frame and its stage times (ms)."""
        self.frame_index.append(int(frame_index))
        self.stamp_ns.append(int(stamp_ns))
        self.results.append(result)
        for key, value in zip(TIMINGS, (decode_ms, segment_ms, latency_ms), strict=True):
            self.timing[key].append(float(value))

    @property
    def held(self) -> int:
        """Frames whose previous pose was kept (nothing finite to track)."""
        return sum(bool(r.held) for r in self.results)

    def _order(self) -> list[int]:
        return sorted(range(len(self)), key=lambda k: self.frame_index[k])

    def table(self) -> pa.Table:
        """The validated ``poses`` table: one row per frame, by frame index."""
        order = self._order()
        results = [self.results[k] for k in order]
        diagnostics: dict[str, list[Any]] = {
            key: [getattr(r, key) for r in results] for key in DIAGNOSTICS if results and hasattr(results[0], key)
        }
        if "loss" in diagnostics:
            diagnostics["loss"] = [None if not np.isfinite(v) else v for v in diagnostics["loss"]]
        for key in TIMINGS:
            diagnostics[key] = [self.timing[key][k] for k in order]
        poses = np.asarray([r.T_cam_base for r in results], dtype=np.float64).reshape(-1, 4, 4)
        return poses_table([self.frame_index[k] for k in order], [self.stamp_ns[k] for k in order], poses, diagnostics)

    def quality(self) -> QualitySummary:
        """The per-frame quality flags, summarised."""
        return summarise_quality(self.frame_index, self.results)

    def stage_means(self) -> dict[str, float]:
        """Mean stage times (ms) of the frames: decode, segment, optimise and latency."""
        return {
            "decode_ms_mean": _mean(self.timing["decode_ms"]),
            "segment_ms_mean": _mean(self.timing["segment_ms"]),
            "optimise_ms_mean": _mean([r.ms for r in self.results]),
            "latency_ms_mean": _mean(self.timing["latency_ms"]),
        }

    def meta(
        self,
        *,
        config: TrackerConfig,
        robot: RobotModel,
        rig: StereoRig,
        segmenter: Segmenter,
        T_init: np.ndarray,
        occluders: tuple[Occluder, ...],
        quality: QualitySummary,
        reverse: bool,
        resolution: str,
        pipeline: dict[str, Any],
        seconds: float,
        extra: dict[str, Any] | None = None,
    ) -> dict[str, Any]:
        """The run's ``meta.json``: every parameter, the cameras it rendered, where it started, the quality
        thresholds and counts (``quality``: :meth:`quality`, which the caller also returns), the pipeline and its
        mean stage times (``pipeline`` adds the mode and threads), and ``extra`` (what only this kind of run
        knows)."""
        n = len(self)
        last = self.results[-1] if n else None  # the last frame tracked: its edge-bias estimate is the final one
        meta: dict[str, Any] = {
            "format": TRACK_FORMAT,
            "format_version": TRACK_FORMAT_VERSION,
            "tracker": "rtd stereo differentiable rendering",
            "rtd_version": __version__,
            "reverse": reverse,
            "resolution": resolution,
            "render_size": [rig.left.width, rig.left.height],
            "segmenter": segmenter.describe(),
            "pipeline": {**pipeline, **self.stage_means()},
            "config": asdict(config),
            "robot": robot.describe(),
            "occluders": [occ.describe() for occ in occluders],
            "T_cam_base_init": np.asarray(T_init).tolist(),
            "T_right_left": np.asarray(rig.T_right_left).tolist(),
            "frames": n,
            "held_frames": self.held,
            "start_held_frames": sum(r.start_held for r in self.results),
            "quality": {**quality_thresholds(config), **quality.to_dict()},
            "edge_bias_px_final": last.edge_bias_px if last is not None else None,
            "seconds": seconds,
        }
        meta.update(extra or {})
        return meta


def _mean(values: list[float]) -> float:
    return float(np.mean(values)) if values else math.nan


def write_record(track_dir: str | Path, record: TrackRecord, meta: dict[str, Any], *, force: bool = False) -> Path:
    """``track_dir/poses.parquet`` and ``meta.json`` of ``record``, atomically as one folder."""
    return write_track(track_dir, record.table(), meta, force=force)
