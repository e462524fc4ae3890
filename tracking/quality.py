"""Per-frame confidence of a track: the quality flags, what they were judged on, and what to warn about.

Every frame the tracker returns is flagged (:class:`tracking.tracker.FrameResult`, column ``quality`` of
``poses.parquet``):

* ``converged``: the fit is as good as the sequence's still frames make it;
* ``lagging``: the render-vs-mask IoU (the worse view) is more than ``lag_iou_drop`` below the sequence's
  typical converged IoU, or the iterations ran out while the loss was still falling: the pose may trail a
  fast motion, or the masks disagree with the robot (an occluder, a segmenter failure);
* ``lost``: the IoU is below ``lost_iou`` in every view that has a segmentation, or both views' segmentations
  are empty (fewer than :data:`tracking.tracker.MIN_SEGMENTED_PX` pixels above 0.5), in which case the pose
  was held: a frame whose pose should not be trusted.

:func:`summarise_quality` counts them for ``meta.json`` and words the warnings ``rtd track`` prints: frames
with an empty segmentation (per view) and stretches of lost frames.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from tracking.config import QUALITIES, TrackerConfig

__all__ = ["QualitySummary", "quality_thresholds", "summarise_quality"]


def quality_thresholds(config: TrackerConfig) -> dict[str, Any]:
    """What the flags were judged on, for ``meta.json``."""
    from tracking.tracker import MIN_SEGMENTED_PX

    return {
        "flags": list(QUALITIES),
        "lost_iou": config.lost_iou,
        "lag_iou_drop": config.lag_iou_drop,
        "empty_segmentation_px": MIN_SEGMENTED_PX,
        "iou": "hard IoU of render > 0.5 and mask > 0.5, the worse view with a segmentation",
    }


def _spans(frames: list[int]) -> list[tuple[int, int]]:
    """Consecutive runs ``(first, last)`` of sorted frame indices."""
    out: list[tuple[int, int]] = []
    for f in frames:
        if out and f == out[-1][1] + 1:
            out[-1] = (out[-1][0], f)
        else:
            out.append((f, f))
    return out


def _shown(spans: list[tuple[int, int]], limit: int = 4) -> str:
    text = ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in spans[:limit])
    return text + (f" … ({len(spans)} stretches)" if len(spans) > limit else "")


@dataclass(frozen=True)
class QualitySummary:
    """Flag counts, frames with an empty segmentation per view, and the stretches of lost frames."""

    counts: dict[str, int]
    empty_frames: dict[str, list[int]] = field(default_factory=dict)
    lost_spans: list[tuple[int, int]] = field(default_factory=list)

    @property
    def frames(self) -> int:
        return sum(self.counts.values())

    def warnings(self) -> list[str]:
        """One line per problem a user should look at."""
        out = []
        for view, frames in self.empty_frames.items():
            if frames:
                out.append(
                    f"the {view} segmentation is empty in {len(frames)} of {self.frames} frames "
                    f"({_shown(_spans(frames))}): no robot segmented there"
                )
        lost = self.counts.get("lost", 0)
        if lost:
            out.append(
                f"{lost} of {self.frames} frames are lost (frames {_shown(self.lost_spans)}): the render does not "
                "match the segmentation; their poses were held or are unreliable"
            )
        return out

    def to_dict(self) -> dict[str, Any]:
        return {
            "counts": dict(self.counts),
            "empty_frames": {v: list(f) for v, f in self.empty_frames.items()},
            "lost_spans": [list(s) for s in self.lost_spans],
            "warnings": self.warnings(),
        }


def summarise_quality(frame_index: Sequence[int], results: Sequence[Any]) -> QualitySummary:
    """The summary of ``results`` (:class:`tracking.tracker.FrameResult`, one per frame of ``frame_index``)."""
    counts = {q: 0 for q in QUALITIES}
    empty: dict[str, list[int]] = {"left": [], "right": []}
    lost = []
    for i, r in sorted(zip(frame_index, results, strict=True), key=lambda x: x[0]):
        counts[r.quality] = counts.get(r.quality, 0) + 1
        for view in r.empty_views:
            empty[view].append(int(i))
        if r.quality == "lost":
            lost.append(int(i))
    return QualitySummary(counts, empty, _spans(lost))
