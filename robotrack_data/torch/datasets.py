"""The map-style datasets of :mod:`robotrack_data.torch`: :class:`SequenceDataset` (one sequence folder) and
:class:`DatasetOfSequences` (several, concatenated). What a sample holds: the package docstring."""

from __future__ import annotations

import bisect
import operator
import os
from collections import OrderedDict
from collections.abc import Iterable
from collections.abc import Sequence as SequenceT
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset, get_worker_info

from robotrack_data.score.summary import QUALITY_FLAGS
from robotrack_data.sequence import VIEWS, Sequence, dataset_sequence_dirs
from robotrack_data.torch.errors import DatasetError, FrameIndexError
from robotrack_data.video.fork import after_fork, hook_fork, keep_inherited

__all__ = ["CHANNELS", "QUALITY", "DatasetOfSequences", "Sample", "SequenceDataset"]

QUALITY = QUALITY_FLAGS  # T_cam_base_quality k is QUALITY[k] (converged, lagging, lost); -1: no flag
CHANNELS = ("bgr", "rgb")

Sample = dict[str, torch.Tensor]


def _checked_index(i: Any, n: int, what: str, holder: str) -> int:
    """``i`` as an index ``0 <= k < n`` (negative indices count from the end); :class:`FrameIndexError` else."""
    try:
        k = operator.index(i)
    except TypeError:
        raise FrameIndexError(f"an index must be an integer, got {type(i).__name__}") from None
    if k < 0:
        k += n
    if not 0 <= k < n:
        raise FrameIndexError(f"{what} out of range: {holder} has {n} frames (0..{n - 1})")
    return k


@dataclass
class _Readers:
    """The open readers of one process (never pickled)."""

    pid: int
    videos: dict[str, Any] = field(default_factory=dict)  # view -> robotrack_data.video.VideoReader
    masks: Any = None  # robotrack_data.masks.MaskSource

    def close(self) -> None:
        for reader in self.videos.values():
            reader.close()
        if self.masks is not None:
            self.masks.close()
        self.videos, self.masks = {}, None


def _masks_folder(spec: str | os.PathLike[str] | bool | None, seq: Sequence) -> Path | None:
    """The masks folder of ``seq`` named by ``spec``: ``True`` is ``<sequence>/masks`` (what ``rtd segment``
    writes); a path may hold ``{sequence}`` (the sequence folder) and ``{name}`` (its name)."""
    if spec is None or spec is False:
        return None
    if spec is True:
        return seq.path / "masks"
    text = os.fspath(spec)
    if "{" in text:
        try:
            text = text.format(sequence=seq.path, name=seq.name)
        except (KeyError, IndexError, ValueError) as err:
            raise DatasetError(f"masks {text!r}: only {{sequence}} and {{name}} may be filled in ({err})") from err
    return Path(text)


class SequenceDataset(Dataset[Sample]):
    """The frames of one sequence folder as a map-style dataset (``len`` = the sequence's frame count).

    ``sequence``: a sequence folder or an open :class:`Sequence`.
    ``views``: the views decoded into each sample (``()``: none, for joints and poses alone).
    ``channels``: ``"bgr"`` (rtd's order, default) or ``"rgb"``.
    ``joints``: joint positions (rad) as ``joints`` (the sequence must have joint states).
    ``masks``: segmentation masks as ``mask_<view>`` for each view in ``views``: ``True`` for
    ``<sequence>/masks`` (``rtd segment``'s mask videos), or a folder of ``left/NNNNNN.png``, ``right/…``
    (``rtd synth``'s ``masks/``) or ``left.mp4``, ``right.mp4``, in which ``{sequence}`` and ``{name}`` are
    filled in; ``None``: no masks.
    ``track``: a run name of ``tracks/<run>/poses.parquet`` for ``T_cam_base``, ``_valid``, ``_quality``.
    ``reference``: ``T_cam_tag`` and ``T_cam_tag_valid`` from ``reference.parquet``.
    ``calibration``: the rig's ``K_*``, ``D_*``, ``T_right_left`` in every sample (always in ``.calibration``).
    ``decode_threads``: threads of each video decoder; ``None``: one in a DataLoader worker (the workers
    already use the cores), FFmpeg's choice (one per core) in the main process.

    Indices are ``0 <= i < len`` (negative ones count from the end); the sample's ``frame_index`` is ``i``.
    Raises :class:`DatasetError` for bad arguments and missing data (a track, masks, joint states, the
    reference), :class:`FrameIndexError` for an index out of range.
    """

    def __init__(
        self,
        sequence: str | os.PathLike[str] | Sequence,
        *,
        views: SequenceT[str] = VIEWS,
        channels: str = "bgr",
        joints: bool = True,
        masks: str | os.PathLike[str] | bool | None = None,
        track: str | None = None,
        reference: bool = False,
        calibration: bool = False,
        decode_threads: int | None = None,
    ) -> None:
        hook_fork()
        self.sequence = sequence if isinstance(sequence, Sequence) else Sequence.open(sequence)
        seq = self.sequence
        if len(seq) == 0:
            raise DatasetError(f"{seq.path}: the sequence has no frames")
        if isinstance(views, str):
            views = (views,)
        self.views = tuple(dict.fromkeys(views))
        if any(v not in VIEWS for v in self.views):
            raise DatasetError(f"views must be some of {', '.join(VIEWS)}, got {', '.join(map(str, views))}")
        if channels not in CHANNELS:
            raise DatasetError(f"channels must be one of {', '.join(CHANNELS)}, got {channels!r}")
        self.channels = channels
        if decode_threads is not None and (
            isinstance(decode_threads, bool) or not isinstance(decode_threads, int) or decode_threads < 1
        ):
            raise DatasetError(f"decode_threads must be a positive int or None, got {decode_threads!r}")
        self.decode_threads = decode_threads
        self.stamps_ns = seq.stamps_ns.astype(np.int64)
        rig = seq.rig()
        self.image_size = (rig.left.width, rig.left.height)  # (width, height), px
        self.include_calibration = calibration
        self.calibration = self._calibration_tensors(rig)

        self.joint_names: tuple[str, ...] = ()
        self._joints: np.ndarray | None = None
        if joints:
            if seq.frame_joints_table.num_rows == 0:
                raise DatasetError(f"{seq.path}: the sequence has no joint states; pass joints=False")
            self.joint_names, self._joints = seq.joint_positions()

        self.track = track
        self._track: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        if track is not None:
            self._track = self._read_track(track)

        self._reference: tuple[np.ndarray, np.ndarray] | None = None
        if reference:
            self._reference = self._read_reference()

        self.masks = _masks_folder(masks, seq)
        if self.masks is not None:
            self._check_masks(self.masks)
        self._readers: _Readers | None = None

    # -- construction ------------------------------------------------------------------------------
    @staticmethod
    def _calibration_tensors(rig: Any) -> dict[str, torch.Tensor]:
        out: dict[str, torch.Tensor] = {}
        for view in VIEWS:
            camera = getattr(rig, view)
            out[f"K_{view}"] = torch.from_numpy(np.array(camera.K, dtype=np.float64))
            out[f"D_{view}"] = torch.from_numpy(np.array(camera.D, dtype=np.float64))
        out["T_right_left"] = torch.from_numpy(np.array(rig.T_right_left, dtype=np.float64))
        return out

    def _read_track(self, run: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        from robotrack_data.score import read_track

        seq = self.sequence
        folder = seq.path / "tracks" / run
        if not (folder / "poses.parquet").is_file():
            runs = sorted(p.name for p in (seq.path / "tracks").glob("*") if (p / "poses.parquet").is_file())
            raise DatasetError(
                f"{seq.path}: no track {run!r} (tracks/{run}/poses.parquet); "
                f"{'it has ' + ', '.join(runs) if runs else 'it has no tracks'} (run rtd track or rtd import-poses)"
            )
        return read_track(folder).by_frame(len(seq), str(folder / "poses.parquet"))

    def _read_reference(self) -> tuple[np.ndarray, np.ndarray]:
        seq = self.sequence
        if not seq.has_reference:
            raise DatasetError(f"{seq.path}: no reference poses (run rtd reference first, or pass reference=False)")
        T_cam_tag, valid = seq.reference_poses()
        T_cam_tag = T_cam_tag.copy()
        T_cam_tag[~valid] = np.nan
        return T_cam_tag, valid

    def _check_masks(self, folder: Path) -> None:
        """Masks for every frame of every view read, before any frame is: fail here, not in a worker."""
        from robotrack_data.masks import VideoMasks

        source = self._open_masks(folder)
        try:
            if isinstance(source, VideoMasks):
                if len(source) != len(self):
                    raise DatasetError(
                        f"{folder}: the mask videos have {len(source)} frames, the sequence has {len(self)}"
                    )
            else:
                for view in self.views:
                    have = {p.name for p in (folder / view).glob("*.png")}
                    missing = [i for i in range(len(self)) if f"{i:06d}.png" not in have]
                    if missing:
                        raise DatasetError(
                            f"{folder / view}: no masks for {len(missing)} of {len(self)} frames "
                            f"(first: {missing[0]:06d}.png)"
                        )
        finally:
            source.close()

    @staticmethod
    def _open_masks(folder: Path) -> Any:
        from robotrack_data.masks import MaskError, open_masks

        try:
            return open_masks(folder)
        except MaskError as err:
            raise DatasetError(f"masks: {err}") from err

    # -- the per-process readers -------------------------------------------------------------------
    def _open(self) -> _Readers:
        pid = os.getpid()
        if self._readers is not None and self._readers.pid == pid:
            return self._readers
        after_fork()
        if self._readers is not None:  # inherited through fork: the parent's; leave them be, open our own
            keep_inherited(self._readers)
            self._readers = None
        readers = _Readers(pid)
        threads = self.decode_threads
        if threads is None and get_worker_info() is not None:
            threads = 1
        try:
            for view in self.views:
                readers.videos[view] = self.sequence.video(view, threads)
            if self.masks is not None and self.views:
                readers.masks = self._open_masks(self.masks)
        except BaseException:
            readers.close()
            raise
        self._readers = readers
        return readers

    def close(self) -> None:
        """Close this process's readers (they reopen on the next read)."""
        if self._readers is not None and self._readers.pid == os.getpid():
            self._readers.close()
        elif self._readers is not None:
            keep_inherited(self._readers)
        self._readers = None

    @property
    def is_open(self) -> bool:
        """Whether this process holds open readers of the sequence."""
        return self._readers is not None and self._readers.pid == os.getpid()

    def decoder_seeks(self) -> int:
        """Seeks this process's video readers have made so far (frames read in order make about one per
        keyframe interval)."""
        if not self.is_open:
            return 0
        assert self._readers is not None
        return sum(reader.seeks for reader in self._readers.videos.values())

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_readers"] = None
        return state

    def __del__(self) -> None:
        # Close this process's decoders now rather than leave them to a later garbage collection, which a
        # forked DataLoader worker could run on its copy (and hang); a copy inherited through fork is kept.
        readers = self.__dict__.get("_readers")
        if readers is None:
            return
        try:
            if readers.pid == os.getpid():
                readers.close()
            else:
                keep_inherited(readers)
        except Exception:  # interpreter shutdown: modules half torn down
            pass

    # -- samples -----------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.stamps_ns)

    def index(self, i: Any) -> int:
        """``i`` as a frame index ``0 <= i < len`` (negative indices count from the end)."""
        return _checked_index(i, len(self), f"frame {i}", self.sequence.name)

    def __getitem__(self, i: Any) -> Sample:
        k = self.index(i)
        sample: Sample = {
            "frame_index": torch.tensor(k, dtype=torch.int64),
            "stamp_ns": torch.tensor(int(self.stamps_ns[k]), dtype=torch.int64),
        }
        if self.views:
            readers = self._open()
            for view in self.views:
                sample[view] = self._image(readers.videos[view].read(k))
                if readers.masks is not None:
                    sample[f"mask_{view}"] = self._mask(readers.masks, view, k, self.image_size)
        if self._joints is not None:
            sample["joints"] = torch.from_numpy(self._joints[k].copy())
        if self._track is not None:
            T, valid, quality = self._track
            sample["T_cam_base"] = torch.from_numpy(T[k].copy())
            sample["T_cam_base_valid"] = torch.tensor(bool(valid[k]))
            sample["T_cam_base_quality"] = torch.tensor(int(quality[k]), dtype=torch.int64)
        if self._reference is not None:
            T, valid = self._reference
            sample["T_cam_tag"] = torch.from_numpy(T[k].copy())
            sample["T_cam_tag_valid"] = torch.tensor(bool(valid[k]))
        if self.include_calibration:
            sample.update({key: value.clone() for key, value in self.calibration.items()})
        return sample

    def _image(self, bgr: np.ndarray) -> torch.Tensor:
        """``(H, W, 3)`` BGR -> ``(3, H, W)`` uint8 in the dataset's channel order (a new contiguous tensor)."""
        planes = cv2.split(bgr)  # (the fastest way to planar here: 0.25 ms at 960x540, a strided copy takes 0.5)
        return torch.from_numpy(np.stack(planes[::-1] if self.channels == "rgb" else planes))

    @staticmethod
    def _mask(source: Any, view: str, k: int, size: tuple[int, int]) -> torch.Tensor:
        from robotrack_data.masks import MaskError, probabilities

        try:
            stored = source.load(view, k)
        except MaskError as err:
            raise DatasetError(f"masks: {err}") from err
        return torch.from_numpy(probabilities(stored, size).astype(np.float32)[None])

    def __repr__(self) -> str:
        parts = [f"{self.sequence.path}", f"{len(self)} frames", f"views={self.views}", f"channels={self.channels}"]
        parts += [f"{name}={value}" for name, value in (("track", self.track), ("masks", self.masks)) if value]
        return f"SequenceDataset({', '.join(parts)})"


class DatasetOfSequences(Dataset[Sample]):
    """The frames of several sequences, one after the other (sequence 0's frames, then sequence 1's, …).

    ``source``: a dataset folder (its ``sequences/*`` in name order) or an iterable of sequence folders.
    ``max_open``: sequences whose readers a process keeps open at once (the least recently read are closed).
    Every other keyword goes to each :class:`SequenceDataset` (``masks`` may name each sequence's folder with
    ``{sequence}`` or ``{name}``; a ``track`` must exist in every sequence). Samples carry ``sequence``, the
    index into ``sequences``; :meth:`locate` maps a dataset index to ``(sequence, frame_index)`` and
    :meth:`index` back.
    """

    def __init__(
        self,
        source: str | os.PathLike[str] | Iterable[str | os.PathLike[str] | Sequence],
        *,
        max_open: int = 4,
        **options: Any,
    ) -> None:
        if isinstance(max_open, bool) or not isinstance(max_open, int) or max_open < 1:
            raise DatasetError(f"max_open must be a positive int, got {max_open!r}")
        self.max_open = max_open
        if isinstance(source, (str, os.PathLike)):
            root = Path(source)
            dirs = dataset_sequence_dirs(root)
            if dirs is None:
                raise DatasetError(f"{root}: not a dataset folder (no sequences/; give sequence folders instead)")
            folders: list[Any] = list(dirs)
            if not folders:
                raise DatasetError(f"{root}: no sequences under sequences/ (run rtd ingest)")
        else:
            folders = list(source)
            if not folders:
                raise DatasetError("no sequences given")
        self.sequences = [SequenceDataset(folder, **options) for folder in folders]
        names = [ds.sequence.name for ds in self.sequences]
        if len(set(names)) != len(names):
            twice = sorted({name for name in names if names.count(name) > 1})
            raise DatasetError(f"two sequences of one name: {', '.join(twice)} (a dataset's names must be unique)")
        self.names = tuple(names)
        self.offsets = np.cumsum([0] + [len(ds) for ds in self.sequences]).tolist()
        self._recent: tuple[int, OrderedDict[int, None]] | None = None  # (pid, sequences open, least recent first)

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_recent"] = None
        return state

    def __len__(self) -> int:
        return self.offsets[-1]

    def locate(self, i: Any) -> tuple[int, int]:
        """``(sequence, frame_index)`` of dataset index ``i`` (negative indices count from the end)."""
        k = _checked_index(i, len(self), f"index {i}", "the dataset")
        s = bisect.bisect_right(self.offsets, k) - 1
        return s, k - self.offsets[s]

    def index(self, sequence: int | str, frame_index: int) -> int:
        """The dataset index of frame ``frame_index`` of ``sequence`` (its position or its name)."""
        if isinstance(sequence, str):
            if sequence not in self.names:
                raise DatasetError(f"no sequence {sequence!r}; the dataset has {', '.join(self.names)}")
            s = self.names.index(sequence)
        else:
            s = operator.index(sequence)
            if not 0 <= s < len(self.sequences):
                raise FrameIndexError(f"sequence {sequence} out of range: the dataset has {len(self.sequences)}")
        return self.offsets[s] + self.sequences[s].index(frame_index)

    def __getitem__(self, i: Any) -> Sample:
        s, k = self.locate(i)
        self._touch(s)
        sample = self.sequences[s][k]
        sample["sequence"] = torch.tensor(s, dtype=torch.int64)
        return sample

    def _touch(self, s: int) -> None:
        """Mark sequence ``s`` as read now; close the least recently read beyond ``max_open``."""
        pid = os.getpid()
        if self._recent is None or self._recent[0] != pid:
            self._recent = (pid, OrderedDict())
        recent = self._recent[1]
        recent[s] = None
        recent.move_to_end(s)
        while len(recent) > self.max_open:
            old, _ = recent.popitem(last=False)
            self.sequences[old].close()

    def close(self) -> None:
        """Close this process's readers of every sequence."""
        for ds in self.sequences:
            ds.close()
        self._recent = None

    def __repr__(self) -> str:
        return f"DatasetOfSequences({len(self.sequences)} sequences, {len(self)} frames: {', '.join(self.names)})"
