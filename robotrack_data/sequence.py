"""Reading a sequence folder written by ``rtd ingest`` (the reader API every later stage uses).

    seq = Sequence.open("dataset/sequences/robot_fast")
    rig = seq.rig()                      # StereoRig from calibration.parquet
    for frame in seq.frames():           # StereoFrame, in order (sequential decode)
        ...
    frame = seq.frame(120)               # frame-accurate random access (seek + decode forward)
    depth = seq.depth(120)               # metres, NaN invalid (sequences ingested with --keep-depth)
    T_cam_tag, valid = seq.reference_poses()   # (N, 4, 4) and (N,) per frame, from reference.parquet

Layout and tables: see README "Dataset layout"; every table is validated against its schema on read.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from robotrack_data.camera import PinholeCamera, StereoRig
from robotrack_data.errors import SequenceError
from robotrack_data.formats import SEQUENCE_FORMAT
from robotrack_data.frames import StereoFrame
from robotrack_data.progress import VIEWS
from robotrack_data.sidecars import check_sidecar, load_json
from robotrack_data.tables import column_matrices, column_vectors, read_table


def dataset_sequence_dirs(dataset: str | os.PathLike[str]) -> list[Path] | None:
    """The sequence folders of the dataset folder ``dataset``: ``sequences/<name>/``, sorted by name, hidden ones
    (the temporary folders of an unfinished write) left out; None when ``dataset`` has no ``sequences/`` folder."""
    root = Path(dataset) / "sequences"
    if not root.is_dir():
        return None
    return sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))


def spread_by_frame(
    frame_index: np.ndarray, n: int, values: np.ndarray, fill: Any, where: str
) -> tuple[np.ndarray, np.ndarray]:
    """Rows ``values`` of a per-frame table (one per ``frame_index``) spread over a sequence's ``n`` frames:
    ``(out, has_row)``, ``out[frame_index] = values`` and ``fill`` where a frame has no row.

    Raises :class:`SequenceError` (naming ``where``) for indices outside ``0..n-1``: a table made for another
    sequence."""
    frame_index = np.asarray(frame_index, dtype=np.int64)
    if len(frame_index) and (frame_index.min() < 0 or frame_index.max() >= n):
        raise SequenceError(f"{where} names frames outside the sequence's 0..{n - 1}: was it made for another one?")
    values = np.asarray(values)
    out = np.empty((n, *values.shape[1:]), dtype=values.dtype)
    out[...] = fill
    has = np.zeros(n, dtype=bool)
    out[frame_index] = values
    has[frame_index] = True
    return out, has


@dataclass(frozen=True)
class SequenceCheck:
    """Result of :meth:`Sequence.check`: decoded frame counts against ``frames.parquet``."""

    frames_table: int
    decoded: dict[str, int]

    @property
    def ok(self) -> bool:
        return all(n == self.frames_table for n in self.decoded.values())


class Sequence:
    """An ingested sequence folder (``<dataset>/sequences/<name>/``)."""

    def __init__(self, path: Path, meta: dict[str, Any]) -> None:
        self.path = path
        self.meta = meta

    @classmethod
    def open(cls, path: str | os.PathLike[str]) -> Sequence:
        path = Path(path)
        if not path.is_dir():
            raise SequenceError(f"{path}: not a sequence folder (run rtd ingest first)")
        missing = [
            name
            for name in ("meta.json", "frames.parquet", "calibration.parquet", "video/left.mp4", "video/right.mp4")
            if not (path / name).is_file()
        ]
        if missing:
            raise SequenceError(f"{path}: not a complete sequence folder; missing {', '.join(missing)}")
        meta = load_json(path / "meta.json", error=SequenceError)
        if not isinstance(meta, dict) or meta.get("format") != SEQUENCE_FORMAT:
            raise SequenceError(f"{path}: meta.json does not describe an rtd sequence")
        check_sidecar(meta, "sequence", what=str(path / "meta.json"), error=SequenceError)
        return cls(path, meta)

    @property
    def name(self) -> str:
        return self.path.name

    @cached_property
    def frames_table(self) -> pa.Table:
        return read_table(self.path / "frames.parquet", "frames")

    def __len__(self) -> int:
        return self.frames_table.num_rows

    @property
    def stamps_ns(self) -> np.ndarray:
        """``(N,)`` int64 frame stamps (left header stamps)."""
        return self.frames_table.column("stamp_ns").to_numpy()

    @cached_property
    def calibration_table(self) -> pa.Table:
        return read_table(self.path / "calibration.parquet", "calibration")

    def rig(self) -> StereoRig:
        """The stereo rig: both cameras (K, distortion, size, frame id) and ``T_right_left``."""
        table = self.calibration_table
        cams: dict[str, PinholeCamera] = {}
        K = column_vectors(table, "k").reshape(-1, 3, 3)
        T = column_matrices(table, "T_cam_left")
        rows = {cam: i for i, cam in enumerate(table.column("camera").to_pylist())}
        if set(rows) != set(VIEWS):
            raise SequenceError(f"{self.path}: calibration.parquet must have a left and a right row")
        for view, i in rows.items():
            d = table.column("d")[i].as_py()
            cams[view] = PinholeCamera(
                width=int(table.column("width")[i].as_py()),
                height=int(table.column("height")[i].as_py()),
                K=K[i],
                D=np.asarray(d, dtype=np.float64) if d else np.zeros(5),
                distortion_model=table.column("distortion_model")[i].as_py(),
                frame_id=table.column("frame_id")[i].as_py(),
            )
        return StereoRig(cams["left"], cams["right"], T[rows["right"]])

    def pinhole_cameras(self, views: tuple[str, ...] = VIEWS, *, doing: str) -> dict[str, PinholeCamera]:
        """The cameras of ``views`` by view, refused (:class:`SequenceError`) where one has lens distortion: what
        renders the robot into the images (``doing``, e.g. "overlays") needs rectified (pinhole) cameras."""
        rig = self.rig()
        cams = {"left": rig.left, "right": rig.right}
        for view in views:
            if cams[view].distorted:
                raise SequenceError(
                    f"the {view} camera has lens distortion: {doing} render rectified (pinhole) images only"
                )
        return {view: cams[view] for view in views}

    @cached_property
    def frame_joints_table(self) -> pa.Table:
        return read_table(self.path / "frame_joints.parquet", "frame_joints")

    def joint_positions(self) -> tuple[tuple[str, ...], np.ndarray]:
        """Joint names and positions ``(N, J)`` (rad) at every frame stamp."""
        table = self.frame_joints_table
        if table.num_rows == 0:
            raise SequenceError(f"{self.path}: the sequence has no joint states (its bag had no joint topic)")
        names = tuple(table.column("name")[0].as_py())
        q = np.asarray(table.column("position").to_pylist(), dtype=np.float64)
        return names, q

    def joint_positions_for(self, joint_names: tuple[str, ...] | list[str]) -> np.ndarray:
        """Joint positions ``(N, J)`` (rad) at every frame, in the order of ``joint_names`` (a robot's chain)."""
        names, q = self.joint_positions()
        missing = [n for n in joint_names if n not in names]
        if missing:
            raise SequenceError(f"the sequence's joint states lack the robot's joints {missing} (have {list(names)})")
        return q[:, [names.index(n) for n in joint_names]]

    def video_path(self, view: str) -> Path:
        """The H.264 video of ``view`` (``video/left.mp4`` or ``video/right.mp4``)."""
        if view not in VIEWS:
            raise SequenceError(f"unknown view {view!r}; use one of {', '.join(VIEWS)}")
        return self.path / "video" / f"{view}.mp4"

    def video(self, view: str, threads: int | None = None) -> Any:
        """An open :class:`robotrack_data.video.VideoReader` of ``view``'s video (the caller closes it; frame k
        is ``frame_index`` k). ``threads``: the decoder's threads (``None``: one per core)."""
        from robotrack_data.video import VideoReader

        return VideoReader(self.video_path(view), threads=threads)

    def frames(
        self, start: int = 0, stop: int | None = None, *, decode_threads: int | None = None
    ) -> Iterator[StereoFrame]:
        """Stereo frames ``start <= i < stop`` in order, decoded sequentially (bounded memory).

        ``decode_threads``: threads of each view's decoder (``None``: one per core)."""
        n = len(self)
        stop = n if stop is None else min(stop, n)
        if not 0 <= start <= stop:
            raise SequenceError(f"bad frame range {start}:{stop} for {n} frames")
        stamps = self.stamps_ns
        left_reader, right_reader = self.video("left", decode_threads), self.video("right", decode_threads)
        with left_reader, right_reader:
            for i in range(start, stop):
                yield StereoFrame(i, int(stamps[i]), left_reader.read(i), right_reader.read(i))

    def frame(self, index: int) -> StereoFrame:
        """Frame-accurate random access to one stereo frame."""
        n = len(self)
        if not 0 <= index < n:
            raise SequenceError(f"frame {index} out of range (the sequence has {n} frames)")
        with self.video("left") as left, self.video("right") as right:
            return StereoFrame(index, int(self.stamps_ns[index]), left.read(index), right.read(index))

    @property
    def has_reference(self) -> bool:
        """Whether ``rtd reference`` has written ``reference.parquet``."""
        return (self.path / "reference.parquet").is_file()

    def reference_poses(self) -> tuple[np.ndarray, np.ndarray]:
        """The AprilTag reference per frame: ``T_cam_tag`` ``(N, 4, 4)`` (left camera optical <- tag frame,
        metres; the table's pose, also for outliers; identity for frames without a row) and ``valid`` ``(N,)``
        (``reference.parquet``'s ``valid``: a pose to trust). Raises :class:`SequenceError` without a reference."""
        path = self.path / "reference.parquet"
        if not path.is_file():
            raise SequenceError(f"{self.path}: no reference.parquet (run rtd reference first)")
        table = read_table(path, "reference")
        index = table.column("frame_index").to_numpy()
        T, _ = spread_by_frame(index, len(self), column_matrices(table, "T_cam_tag"), np.eye(4), str(path))
        valid, _ = spread_by_frame(
            index, len(self), table.column("valid").to_numpy(zero_copy_only=False), False, str(path)
        )
        return T, valid.astype(bool)

    @property
    def has_depth(self) -> bool:
        """Whether ``rtd ingest --keep-depth`` kept the bag's depth topic (``depth.parquet``, ``depth/``)."""
        return (self.path / "depth.parquet").is_file()

    @cached_property
    def depth_table(self) -> pa.Table:
        if not self.has_depth:
            raise SequenceError(f"{self.path}: no depth kept (ingest the bag with rtd ingest --keep-depth)")
        return read_table(self.path / "depth.parquet", "depth")

    def depth(self, index: int) -> np.ndarray:
        """The depth image kept for frame ``index``: ``(H, W)`` float64 metres, NaN where invalid, in the depth
        topic's own frame and size (``depth_table``'s ``frame_id``, ``width``, ``height``)."""
        import cv2

        from robotrack_data.bags.images import mm_to_depth

        table = self.depth_table
        rows = np.nonzero(table.column("frame_index").to_numpy() == index)[0]
        if not len(rows):
            raise SequenceError(f"{self.path}: frame {index} has no depth image (none within the sync tolerance)")
        path = self.path / table.column("file")[int(rows[0])].as_py()
        mm = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if mm is None or mm.dtype != np.uint16 or mm.ndim != 2:
            raise SequenceError(f"{path}: missing or not a 16-bit depth PNG")
        return mm_to_depth(mm)

    def check(self) -> SequenceCheck:
        """Decode both videos completely and compare the frame counts with ``frames.parquet``."""
        decoded = {}
        for view in VIEWS:
            with self.video(view) as reader:
                decoded[view] = sum(1 for _ in reader)
        return SequenceCheck(len(self), decoded)
