"""``masks:DIR``: precomputed probabilities (PNG folders or mask videos, read by :mod:`robotrack_data.masks`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from robotrack_data.frames import StereoFrame
from robotrack_data.masks import MaskError, MaskSource, open_masks
from tracking.segment.base import register_segmenter, unknown_options
from tracking.segment.errors import SegmentError


class PrecomputedSegmenter:
    """Reads the stored 8-bit probabilities of ``frame.frame_index``; never looks at the images."""

    needs_images = False

    def __init__(self, path: str | Path, spec: str | None = None) -> None:
        self.path = Path(path)
        self.spec = spec or f"masks:{self.path}"
        try:
            self.source: MaskSource = open_masks(self.path)
            self._size = self.source.size()
        except MaskError as err:  # which segmenter (the spec the user gave) cannot read its masks
            raise SegmentError(f"segmenter {self.spec!r} cannot read its masks: {err}") from err

    def output_size(self, image_size: tuple[int, int]) -> tuple[int, int]:
        return self._size

    def segment(self, frame: StereoFrame) -> tuple[np.ndarray, np.ndarray]:
        try:
            return self.source.load("left", frame.frame_index), self.source.load("right", frame.frame_index)
        except MaskError as err:  # which segmenter and frame
            raise SegmentError(f"segmenter {self.spec!r}, frame {frame.frame_index}: {err}") from err

    def describe(self) -> dict[str, Any]:
        layout = "video" if (self.path / "left.mp4").is_file() else "png"
        return {"spec": self.spec, "backend": "masks", "path": str(self.path), "layout": layout, "size": self._size}

    def close(self) -> None:
        self.source.close()


def _factory(arg: str | None, spec: str, **options: Any) -> PrecomputedSegmenter:
    unknown_options("masks", options)
    if not arg:
        raise SegmentError("masks needs a folder: masks:DIR (DIR/{left,right}/NNNNNN.png or DIR/{left,right}.mp4)")
    return PrecomputedSegmenter(arg, spec)


def register() -> None:
    register_segmenter(
        "masks",
        _factory,
        "masks:DIR — precomputed 8-bit probabilities: DIR/{left,right}/NNNNNN.png or DIR/{left,right}.mp4",
    )
