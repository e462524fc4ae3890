"""Segmentation probabilities on disk: the masks a tracker, a calibration or a report reads.

Two layouts, both holding 8-bit probabilities (0 = background, 255 = robot) indexed by ``frame_index``:

* PNG folders ``DIR/left/NNNNNN.png`` and ``DIR/right/NNNNNN.png`` (any resolution; what ``rtd synth``
  writes);
* mask videos ``DIR/left.mp4`` and ``DIR/right.mp4`` (what ``rtd segment`` writes: lossless H.264, the
  probability in every colour channel; frame k is ``frame_index`` k).

:func:`open_masks` picks the layout; :meth:`MaskSource.read` returns float64 probabilities in [0, 1],
resized (bilinear) to the size asked for (:func:`probabilities`); :meth:`MaskSource.load` the stored uint8.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from robotrack_data.errors import MaskError
from robotrack_data.sequence import VIEWS


class MaskSource(Protocol):
    path: Path

    def size(self) -> tuple[int, int]:
        """(width, height) of the stored masks."""
        ...

    def load(self, view: str, index: int) -> np.ndarray:
        """The stored 8-bit probabilities (H, W) uint8 of ``view`` at ``frame_index`` ``index``."""
        ...

    def read(self, view: str, index: int, size: tuple[int, int] | None = None) -> np.ndarray:
        """Probabilities (H, W) float64 in [0, 1] of ``view`` at ``frame_index`` ``index``."""
        ...

    def close(self) -> None: ...


def probabilities(img: np.ndarray, size: tuple[int, int] | None = None) -> np.ndarray:
    """8-bit probabilities ``(h, w)`` uint8 -> float64 in [0, 1], resized (bilinear, on the 8-bit values) to
    ``size`` ``(width, height)`` when given. Every reader of masks goes through this one conversion."""
    if size is not None and (img.shape[1], img.shape[0]) != tuple(size):
        img = cv2.resize(img, tuple(size), interpolation=cv2.INTER_LINEAR)
    return img.astype(np.float64) / 255.0


def mask_iou(a: np.ndarray, b: np.ndarray, threshold: float = 0.5) -> float:
    """IoU of ``a > threshold`` and ``b > threshold`` (probabilities or bool masks; 1 when both are empty)."""
    ma, mb = a > threshold, b > threshold
    union = np.count_nonzero(ma | mb)
    return 1.0 if union == 0 else float(np.count_nonzero(ma & mb) / union)


def _check_view(view: str) -> None:
    if view not in VIEWS:
        raise MaskError(f"unknown view {view!r}; use left or right")


class PngMasks:
    """``DIR/left/NNNNNN.png`` and ``DIR/right/NNNNNN.png``."""

    def __init__(self, path: Path) -> None:
        self.path = path
        for view in VIEWS:
            if not (path / view).is_dir():
                raise MaskError(f"{path}: expected mask folders {view}/ with NNNNNN.png files (or left.mp4, right.mp4)")

    def _file(self, view: str, index: int) -> Path:
        return self.path / view / f"{index:06d}.png"

    def size(self) -> tuple[int, int]:
        img = self.load("left", 0)
        return img.shape[1], img.shape[0]

    def load(self, view: str, index: int) -> np.ndarray:
        _check_view(view)
        file = self._file(view, index)
        img = cv2.imread(str(file), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise MaskError(f"missing or unreadable mask {file}")
        return img

    def read(self, view: str, index: int, size: tuple[int, int] | None = None) -> np.ndarray:
        return probabilities(self.load(view, index), size)

    def close(self) -> None:
        pass


class VideoMasks:
    """``DIR/left.mp4`` and ``DIR/right.mp4``; frame k of each video is ``frame_index`` k."""

    def __init__(self, path: Path) -> None:
        from robotrack_data.video import VideoError, VideoReader

        self.path = path
        self._readers = {}
        try:
            for view in VIEWS:
                self._readers[view] = VideoReader(path / f"{view}.mp4")
        except VideoError as err:
            self.close()
            raise MaskError(f"{path}: cannot open mask video ({err})") from err
        if len(self._readers["left"]) != len(self._readers["right"]):
            n_left, n_right = len(self._readers["left"]), len(self._readers["right"])
            self.close()
            raise MaskError(f"{path}: left.mp4 has {n_left} frames but right.mp4 has {n_right}")

    def __len__(self) -> int:
        return len(self._readers["left"])

    def size(self) -> tuple[int, int]:
        img = self.load("left", 0)
        return img.shape[1], img.shape[0]

    def load(self, view: str, index: int) -> np.ndarray:
        _check_view(view)
        reader = self._readers[view]
        if not 0 <= index < len(reader):
            raise MaskError(f"{self.path / (view + '.mp4')}: no frame {index} ({len(reader)} frames)")
        return reader.read(index)[:, :, 0]

    def read(self, view: str, index: int, size: tuple[int, int] | None = None) -> np.ndarray:
        return probabilities(self.load(view, index), size)

    def close(self) -> None:
        for reader in self._readers.values():
            reader.close()
        self._readers = {}


def open_masks(path: str | os.PathLike[str]) -> MaskSource:
    """The masks at ``path``: mask videos when ``left.mp4`` is there, PNG folders otherwise."""
    path = Path(path)
    if not path.is_dir():
        raise MaskError(f"{path}: not a folder of masks")
    if (path / "left.mp4").is_file() or (path / "right.mp4").is_file():
        return VideoMasks(path)
    return PngMasks(path)
