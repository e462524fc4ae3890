""":class:`LabelDataset`: the segmentation labels of ``rtd label`` as a map-style PyTorch dataset.

A labels folder (``SEQDIR/labels/<run>/``: ``labels.parquet``, schema ``labels``, and the label PNGs) names, per
kept frame, the sequence's video of each view and the frame to decode; the images are not copied. One sample
is one view of one kept frame:

==============  ===================  =================================================================================
key             dtype, shape         what
==============  ===================  =================================================================================
``image``       uint8 ``(3, H, W)``  the decoded video frame, BGR like every rtd image (``channels="rgb"``: RGB)
``label``       uint8 ``(H, W)``     0 background, 1 robot, 255 ignore (``tracking.label``)
``frame_index`` int64 ``()``         the frame's index in its sequence
``view``        int64 ``()``         0 left, 1 right
``folder``      int64 ``()``         index into ``dataset.folders``
==============  ===================  =================================================================================

``cache=True`` decodes every kept frame of a folder's videos on its first use and keeps them (what a training
loop that visits every sample each epoch wants: one sequential decode instead of a seek per sample).
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from robotrack_data.sequence import VIEWS
from robotrack_data.tables import read_table
from robotrack_data.torch.errors import DatasetError, FrameIndexError

__all__ = ["LabelDataset"]


class _Folder:
    """One labels folder: its kept frames, label paths and videos."""

    def __init__(self, path: Path) -> None:
        manifest = path / "labels.parquet"
        if not manifest.is_file():
            raise DatasetError(f"{path} is not a labels folder (no labels.parquet; write one with rtd label)")
        table = read_table(manifest, "labels").to_pandas()
        kept = table[table["kept"]]
        self.path = path
        self.frames = kept["frame_index"].to_numpy(np.int64)
        self.labels = {v: [path / p for p in kept[f"label_{v}"]] for v in VIEWS}
        self.videos = {}
        for v in VIEWS:
            names = set(table[f"image_{v}"])
            if len(names) != 1:
                raise DatasetError(f"{manifest}: the {v} images come from {len(names)} videos; rtd label writes one")
            self.videos[v] = (path / names.pop()).resolve()
            if not self.videos[v].is_file():
                raise DatasetError(f"{manifest}: its {v} video {self.videos[v]} is missing")
        self.cache: dict[str, list[np.ndarray]] | None = None

    def image(self, view: str, k: int, cache: bool) -> np.ndarray:
        from robotrack_data.video.reader import VideoReader

        if cache:
            if self.cache is None:
                self.cache = {}
            if view not in self.cache:
                with VideoReader(self.videos[view]) as reader:
                    self.cache[view] = reader.read_many(self.frames.tolist())
            return self.cache[view][k]
        with VideoReader(self.videos[view]) as reader:
            return reader.read(int(self.frames[k]))

    def label(self, view: str, k: int) -> np.ndarray:
        path = self.labels[view][k]
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None or img.ndim != 2:
            raise DatasetError(f"cannot read the label {path} (an 8-bit single-channel PNG)")
        return img


class LabelDataset(Dataset):
    """The kept frames of one or more ``rtd label`` folders, one sample per view (see the module docstring).

    ``views``: which views to take (default both); ``channels``: ``"bgr"`` (default) or ``"rgb"``.
    """

    def __init__(
        self,
        folders: str | os.PathLike[str] | Iterable[str | os.PathLike[str]],
        *,
        views: Iterable[str] = VIEWS,
        channels: str = "bgr",
        cache: bool = False,
    ) -> None:
        if isinstance(folders, str | os.PathLike):
            folders = [folders]
        self.folders = [_Folder(Path(f)) for f in folders]
        if not self.folders:
            raise DatasetError("no labels folder given")
        self.views = tuple(views)
        if not self.views or any(v not in VIEWS for v in self.views):
            raise DatasetError(f"views must be some of {', '.join(VIEWS)}, got {self.views}")
        if channels not in ("bgr", "rgb"):
            raise DatasetError(f"channels must be bgr or rgb, got {channels!r}")
        self.channels = channels
        self.cache = cache
        self.index = [
            (f, v, k) for f, folder in enumerate(self.folders) for k in range(len(folder.frames)) for v in self.views
        ]

    def __len__(self) -> int:
        return len(self.index)

    def sample_arrays(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Sample ``i`` as numpy: ``(image (H, W, 3) uint8 in self.channels, label (H, W) uint8)``."""
        n = len(self.index)
        if not isinstance(i, int | np.integer) or not -n <= i < n:
            raise FrameIndexError(f"sample {i!r} out of range for {n} samples")
        f, view, k = self.index[int(i)]
        folder = self.folders[f]
        image, label = folder.image(view, k, self.cache), folder.label(view, k)
        if image.shape[:2] != label.shape:
            raise DatasetError(
                f"{folder.labels[view][k]} is {label.shape[1]}x{label.shape[0]}, its image "
                f"{image.shape[1]}x{image.shape[0]}"
            )
        if self.channels == "rgb":
            image = image[:, :, ::-1]
        return np.ascontiguousarray(image), label

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        image, label = self.sample_arrays(i)
        f, view, k = self.index[int(i)]
        return {
            "image": torch.from_numpy(image.transpose(2, 0, 1).copy()),
            "label": torch.from_numpy(label),
            "frame_index": torch.tensor(int(self.folders[f].frames[k])),
            "view": torch.tensor(VIEWS.index(view)),
            "folder": torch.tensor(f),
        }
