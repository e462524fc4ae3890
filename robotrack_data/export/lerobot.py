"""``rtd export lerobot``: an rtd dataset as a LeRobot v3.0 dataset (``LeRobotDataset(repo_id, root=OUT)``).

Layout (LeRobot's ``codebase_version`` "v3.0"; chunks of at most ``chunks_size`` files, files of at most
``data_files_size_in_mb`` / ``video_files_size_in_mb``)::

    OUT/meta/info.json                                features, fps, counts, path templates; + stereo_calibration, rtd
    OUT/meta/stats.json                               per feature min/max/mean/std/count/q01..q99 (as LeRobot computes)
    OUT/meta/tasks.parquet                            task strings (index "task") -> task_index
    OUT/meta/episodes/chunk-000/file-000.parquet      one row per episode: length, tasks, data and video offsets, stats
    OUT/data/chunk-000/file-000.parquet               one row per frame, every episode (a new file past the size limit)
    OUT/videos/observation.images.left/chunk-000/file-000.mp4   the episodes' H.264 packets, copied (not re-encoded)
    OUT/videos/observation.images.right/chunk-000/file-000.mp4

Episodes: one per sequence, or (``per_track``) one per sequence and track run, whose episodes of one sequence
share the same video frames (one copy in the file, the same ``from_timestamp`` / ``to_timestamp``).

Features (every frame of an episode; frames of the left camera optical frame are OpenCV optical frames):

=========================  =============  =====================================================================
key                        dtype, shape   what
=========================  =============  =====================================================================
observation.images.left    video          the left view, H.264 remuxed; LeRobot decodes RGB
observation.images.right   video          the right view
observation.state          float32 (J,)   joint positions at the frame stamp (rad), named after the joints
observation.stamp_ns       int64 (1,)     the frame's real stamp (ns, frames.parquet)
T_cam_base                 float64 (16,)  the track's left camera optical <- robot base link, row-major 4x4 (m)
T_cam_base_valid           bool (1,)      the track has a (finite) pose for the frame; identity where not
T_cam_base_quality         int64 (1,)     the tracker's flag: index into (converged, lagging, lost); -1: none
T_cam_tag                  float64 (16,)  the AprilTag reference, left camera optical <- tag frame (m)
T_cam_tag_valid            bool (1,)      reference.parquet's ``valid``; identity where no pose
timestamp, frame_index,    LeRobot's      ``timestamp = frame_index / fps`` (s), the frame's index in its episode
episode_index, index,                     (= its sequence frame_index), the episode, the global frame index, the
task_index                                task
=========================  =============  =====================================================================

The T_cam_base features exist when a track is exported, T_cam_tag when any sequence has a reference.

``fps``: LeRobot needs one whole-number rate for the dataset and addresses frames by ``frame_index / fps``;
rtd's stamps are real sensor stamps. The rate is the sequences' nominal rate (``round(1 / median frame
interval)``, the same for every sequence) unless given; the videos are retimed to it by a remux (see
:mod:`robotrack_data.export._lerobot_video`) and the real stamps are kept in ``observation.stamp_ns``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from robotrack_data import __version__
from robotrack_data.atomic import atomic_dir, check_output
from robotrack_data.camera import PinholeCamera
from robotrack_data.export import _lerobot_stats as lstats
from robotrack_data.export._lerobot_video import Segment, StreamKey, VideoFile, probe
from robotrack_data.export.errors import LeRobotExportError
from robotrack_data.progress import ProgressFn
from robotrack_data.score import read_track
from robotrack_data.sequence import VIEWS, Sequence, dataset_sequence_dirs

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000
DATA_FILES_SIZE_IN_MB = 100
VIDEO_FILES_SIZE_IN_MB = 200
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
IMAGE_KEYS = {view: f"observation.images.{view}" for view in VIEWS}
MATRIX_NAMES = [f"m{r}{c}" for r in range(4) for c in range(4)]
_MB = 1024 * 1024
_IDENTITY16 = np.eye(4).reshape(16)


@dataclass(frozen=True)
class EpisodeInfo:
    """One exported episode: its index, sequence, track run (or None) and frame count."""

    episode_index: int
    sequence: str
    track: str | None
    frames: int


@dataclass(frozen=True)
class LeRobotExport:
    """What :func:`export_lerobot` wrote.

    ``max_stamp_offset_s``: per sequence, the largest gap between a frame's real stamp and its LeRobot time
    ``first_stamp + frame_index / fps`` (how far the fixed rate is from the recording)."""

    path: Path
    fps: int
    episodes: tuple[EpisodeInfo, ...]
    total_frames: int
    video_files: int
    data_files: int
    max_stamp_offset_s: dict[str, float] = field(default_factory=dict)


def _sequence_dirs(dataset: Path) -> list[Path]:
    if (dataset / "meta.json").is_file() and not (dataset / "sequences").is_dir():
        return [dataset]  # a single sequence folder
    dirs = dataset_sequence_dirs(dataset)
    if dirs is None:
        raise LeRobotExportError(f"{dataset}: not an rtd dataset (no sequences/ folder) nor a sequence folder")
    if not dirs:
        raise LeRobotExportError(f"{dataset / 'sequences'}: no sequences to export (run rtd ingest first)")
    return dirs


def nominal_fps(stamps_ns: np.ndarray) -> int:
    """A sequence's nominal whole-number frame rate: ``round(1 / median frame interval)``."""
    if len(stamps_ns) < 2:
        raise LeRobotExportError("a sequence of one frame has no frame rate; give `fps`", param="fps")
    # numpy's stubs type np.diff of an int64 array as timedelta64; its median is a float64
    dt = float(cast(np.float64, np.median(np.diff(stamps_ns.astype(np.int64)))))
    if dt <= 0:
        raise LeRobotExportError("frame stamps do not increase; cannot tell the frame rate (give `fps`)", param="fps")
    return max(1, round(1e9 / dt))


def _camera_json(cam: PinholeCamera) -> dict[str, Any]:
    return {
        "width": cam.width,
        "height": cam.height,
        "K": np.asarray(cam.K, dtype=float).tolist(),
        "D": np.asarray(cam.D, dtype=float).tolist(),
        "distortion_model": cam.distortion_model,
        "frame_id": cam.frame_id,
    }


@dataclass
class _Source:
    """A sequence to export and what was read of it."""

    seq: Sequence
    runs: list[str | None]
    keys: dict[str, StreamKey]
    video_bytes: dict[str, int]


def _episode_runs(seq: Sequence, tracks: tuple[str, ...], per_track: bool) -> list[str | None]:
    tracks_dir = seq.path / "tracks"
    if per_track:
        have = (
            sorted(p.name for p in tracks_dir.iterdir() if (p / "poses.parquet").is_file())
            if tracks_dir.is_dir()
            else []
        )
        return [r for r in have if not tracks or r in tracks]
    if not tracks:
        return [None]
    (run,) = tracks
    if not (tracks_dir / run / "poses.parquet").is_file():
        raise LeRobotExportError(f"{seq.path}: no track {run!r} (tracks/{run}/poses.parquet); run rtd track first")
    return [run]


def _features(
    sources: list[_Source], fps: int, joint_names: tuple[str, ...] | None, with_track: bool, with_reference: bool
) -> dict[str, dict[str, Any]]:
    first = sources[0]
    encoder = first.seq.meta.get("video", {}).get("encoder", {})
    features: dict[str, dict[str, Any]] = {}
    for view in VIEWS:
        key = first.keys[view]
        info: dict[str, Any] = {
            "video.height": key.height,
            "video.width": key.width,
            "video.codec": "h264",
            "video.pix_fmt": key.pix_fmt,
            "video.fps": fps,
            "video.channels": 3,
            "has_audio": False,
            "is_depth_map": False,
        }
        for field_name, rtd_name in (("g", "gop"), ("crf", "crf"), ("preset", "preset")):
            if encoder.get(rtd_name) is not None:
                info[f"video.{field_name}"] = encoder[rtd_name]
        features[IMAGE_KEYS[view]] = {
            "dtype": "video",
            "shape": [key.height, key.width, 3],
            "names": ["height", "width", "channels"],
            "info": info,
        }
    if joint_names is not None:
        features["observation.state"] = {"dtype": "float32", "shape": [len(joint_names)], "names": list(joint_names)}
    features["observation.stamp_ns"] = {"dtype": "int64", "shape": [1], "names": None}
    if with_track:
        features["T_cam_base"] = {"dtype": "float64", "shape": [16], "names": MATRIX_NAMES}
        features["T_cam_base_valid"] = {"dtype": "bool", "shape": [1], "names": None}
        features["T_cam_base_quality"] = {"dtype": "int64", "shape": [1], "names": None}
    if with_reference:
        features["T_cam_tag"] = {"dtype": "float64", "shape": [16], "names": MATRIX_NAMES}
        features["T_cam_tag_valid"] = {"dtype": "bool", "shape": [1], "names": None}
    for name in ("timestamp",):
        features[name] = {"dtype": "float32", "shape": [1], "names": None}
    for name in ("frame_index", "episode_index", "index", "task_index"):
        features[name] = {"dtype": "int64", "shape": [1], "names": None}
    return features


def _track_columns(seq: Sequence, run: str) -> dict[str, np.ndarray]:
    folder = seq.path / "tracks" / run
    T, valid, quality = read_track(folder).by_frame(len(seq), str(folder / "poses.parquet"))
    T[~valid] = np.eye(4)
    return {"T_cam_base": T.reshape(-1, 16), "T_cam_base_valid": valid, "T_cam_base_quality": quality}


def _reference_columns(seq: Sequence) -> dict[str, np.ndarray]:
    if not seq.has_reference:
        return {"T_cam_tag": np.tile(_IDENTITY16, (len(seq), 1)), "T_cam_tag_valid": np.zeros(len(seq), dtype=bool)}
    T, valid = seq.reference_poses()
    return {"T_cam_tag": T.reshape(-1, 16), "T_cam_tag_valid": valid}


def _image_stats(seq: Sequence, view: str) -> lstats.Stats:
    with seq.video(view) as reader:
        frames = reader.read_many(lstats.sample_indices(len(seq)))
    return lstats.image_stats(
        lstats.downsample_chw(np.ascontiguousarray(f[..., ::-1].transpose(2, 0, 1))) for f in frames
    )


def _arrow_column(values: np.ndarray, feature: dict[str, Any]) -> pa.Array:
    dtype = np.dtype(feature["dtype"])
    if feature["shape"] == [1]:
        return pa.array(values.astype(dtype).reshape(-1))
    flat = pa.array(values.astype(dtype).reshape(-1))
    return pa.FixedSizeListArray.from_arrays(flat, feature["shape"][0])


def _file_path(template: str, number: int, **kwargs: Any) -> str:
    return template.format(chunk_index=number // CHUNKS_SIZE, file_index=number % CHUNKS_SIZE, **kwargs)


class _Videos:
    """The video files of one camera key, filled episode after episode."""

    def __init__(self, root: Path, video_key: str, fps: int) -> None:
        self.root, self.video_key, self.fps = root, video_key, fps
        self.number = -1
        self.current: VideoFile | None = None
        self.files = 0

    def add(self, src: Path, key: StreamKey, size: int) -> tuple[int, Segment]:
        cur = self.current
        if cur is None or cur.key != key or (cur.frames and cur.bytes + size >= VIDEO_FILES_SIZE_IN_MB * _MB):
            if cur is not None:
                cur.close()
            self.number += 1
            path = self.root / _file_path(VIDEO_PATH, self.number, video_key=self.video_key)
            path.parent.mkdir(parents=True, exist_ok=True)
            cur = self.current = VideoFile(path, self.fps)
            self.files += 1
        return self.number, cur.append(src, key)

    def close(self) -> None:
        if self.current is not None:
            self.current.close()
            self.current = None


def export_lerobot(
    dataset: str | Path,
    out: str | Path,
    *,
    tracks: tuple[str, ...] = (),
    per_track: bool = False,
    fps: int | None = None,
    robot_type: str | None = None,
    force: bool = False,
    progress: ProgressFn | None = None,
) -> LeRobotExport:
    """Write the rtd dataset (or sequence folder) ``dataset`` as a LeRobot v3.0 dataset folder ``out``.

    ``tracks``: one run whose ``T_cam_base`` goes into each sequence's episode (every sequence must have it);
    with ``per_track`` one episode per sequence and run instead (every run, or those in ``tracks``).
    ``fps``: the dataset's whole-number frame rate (default: the sequences' common nominal rate).
    ``progress(done, total)`` is called per episode. Raises :class:`LeRobotExportError` (and the readers'
    :class:`RtdError`) for what cannot be exported; ``out`` is written atomically (``force``: replace it)."""
    dataset, out = Path(dataset), Path(out)
    if fps is not None and (isinstance(fps, bool) or not isinstance(fps, int) or fps < 1):
        raise LeRobotExportError(f"`fps` must be a positive whole number, got {fps!r}", param="fps")
    if not per_track and len(tracks) > 1:
        raise LeRobotExportError(
            "one episode per sequence takes one track; pass `per_track=True` for several", param="per_track"
        )
    check_output(out, force=force)
    if out.resolve().is_relative_to(dataset.resolve()):
        raise LeRobotExportError(f"{out}: write the export outside the dataset {dataset}")

    sources: list[_Source] = []
    for path in _sequence_dirs(dataset):
        seq = Sequence.open(path)
        runs = _episode_runs(seq, tracks, per_track)
        if not runs:
            continue
        keys, sizes = {}, {}
        for view in VIEWS:
            keys[view], sizes[view] = probe(seq.video_path(view))
        sources.append(_Source(seq, runs, keys, sizes))
    if not sources:
        raise LeRobotExportError(f"{dataset}: no sequence has a track to export (tracks/<run>/poses.parquet)")

    rates = {s.seq.name: nominal_fps(s.seq.stamps_ns) for s in sources} if fps is None else {}
    if fps is None:
        if len(set(rates.values())) > 1:
            raise LeRobotExportError(
                f"the sequences' nominal frame rates differ ({rates}); give `fps` to pick one", param="fps"
            )
        fps = next(iter(rates.values()))
    first = sources[0]
    for s in sources[1:]:
        for view in VIEWS:
            a, b = first.keys[view], s.keys[view]
            if (a.width, a.height) != (b.width, b.height):
                raise LeRobotExportError(
                    f"{s.seq.name}: {view} images are {b.width}x{b.height}, {first.seq.name}'s {a.width}x{a.height}; "
                    "a LeRobot dataset has one image size per camera (export them separately)"
                )
    has_joints = [
        (s.seq.path / "frame_joints.parquet").is_file() and s.seq.frame_joints_table.num_rows > 0 for s in sources
    ]
    joint_names: tuple[str, ...] | None = None
    if any(has_joints):
        joint_names = sources[has_joints.index(True)].seq.joint_positions()[0]
        for s in sources:
            names = s.seq.joint_positions()[0]  # raises for a sequence without joint states
            if set(names) != set(joint_names):
                raise LeRobotExportError(
                    f"{s.seq.name}: joints {list(names)} differ from {list(joint_names)}; export them separately"
                )
    with_track = bool(tracks) or per_track
    with_reference = any((s.seq.path / "reference.parquet").is_file() for s in sources)
    features = _features(sources, fps, joint_names, with_track, with_reference)
    total_episodes = sum(len(s.runs) for s in sources)

    episodes: list[EpisodeInfo] = []
    episode_rows: list[dict[str, Any]] = []
    ep_stats_all: list[dict[str, lstats.Stats]] = []
    tasks: dict[str, int] = {}
    offsets: dict[str, float] = {}
    global_index = 0
    with atomic_dir(out, force=force) as tmp:
        videos = {view: _Videos(tmp, IMAGE_KEYS[view], fps) for view in VIEWS}
        data_number, data_bytes, data_frames_in_file = 0, 0, 0
        data_tables: list[pa.Table] = []
        data_files = 0

        def flush_data() -> None:
            nonlocal data_tables, data_files
            if data_tables:
                path = tmp / _file_path(DATA_PATH, data_number)
                path.parent.mkdir(parents=True, exist_ok=True)
                pq.write_table(pa.concat_tables(data_tables), path, compression="snappy")
                data_tables = []
                data_files += 1

        try:
            for s in sources:
                seq, n = s.seq, len(s.seq)
                stamps = seq.stamps_ns.astype(np.int64)
                offsets[seq.name] = float(np.max(np.abs((stamps - stamps[0]) / 1e9 - np.arange(n) / fps)))
                common: dict[str, np.ndarray] = {"observation.stamp_ns": stamps}
                if joint_names is not None:
                    common["observation.state"] = seq.joint_positions_for(joint_names).astype(np.float32)
                if with_reference:
                    common.update(_reference_columns(seq))
                segments = {}
                for view in VIEWS:
                    number, segment = videos[view].add(seq.video_path(view), s.keys[view], s.video_bytes[view])
                    if segment.frames != n:
                        raise LeRobotExportError(
                            f"{seq.path}: video/{view}.mp4 has {segment.frames} frames, frames.parquet {n}"
                        )
                    segments[view] = (number, segment)
                image_stats = {IMAGE_KEYS[view]: _image_stats(seq, view) for view in VIEWS}
                for run in s.runs:
                    episode_index = len(episodes)
                    task = seq.name if run is None else f"{seq.name}/{run}"
                    task_index = tasks.setdefault(task, len(tasks))
                    columns = dict(common)
                    if run is not None:
                        columns.update(_track_columns(seq, run))
                    frame_index = np.arange(n, dtype=np.int64)
                    columns["timestamp"] = (frame_index / fps).astype(np.float32)
                    columns["frame_index"] = frame_index
                    columns["episode_index"] = np.full(n, episode_index, dtype=np.int64)
                    columns["index"] = np.arange(global_index, global_index + n, dtype=np.int64)
                    columns["task_index"] = np.full(n, task_index, dtype=np.int64)
                    data_keys = [k for k, f in features.items() if f["dtype"] != "video"]
                    table = pa.table({k: _arrow_column(columns[k], features[k]) for k in data_keys})
                    if data_tables and data_bytes + table.nbytes >= DATA_FILES_SIZE_IN_MB * _MB:
                        flush_data()
                        data_number, data_bytes, data_frames_in_file = data_number + 1, 0, 0
                    data_tables.append(table)
                    data_bytes += table.nbytes
                    data_frames_in_file += n

                    ep_stats = {k: lstats.vector_stats(columns[k]) for k in data_keys}
                    ep_stats.update(image_stats)
                    ep_stats_all.append(ep_stats)
                    row: dict[str, Any] = {
                        "episode_index": episode_index,
                        "tasks": [task],
                        "length": n,
                        "data/chunk_index": data_number // CHUNKS_SIZE,
                        "data/file_index": data_number % CHUNKS_SIZE,
                        "dataset_from_index": global_index,
                        "dataset_to_index": global_index + n,
                    }
                    for view in VIEWS:
                        number, segment = segments[view]
                        row[f"videos/{IMAGE_KEYS[view]}/chunk_index"] = number // CHUNKS_SIZE
                        row[f"videos/{IMAGE_KEYS[view]}/file_index"] = number % CHUNKS_SIZE
                        row[f"videos/{IMAGE_KEYS[view]}/from_timestamp"] = segment.first_frame / fps
                        row[f"videos/{IMAGE_KEYS[view]}/to_timestamp"] = (segment.first_frame + n) / fps
                    row["meta/episodes/chunk_index"] = 0
                    row["meta/episodes/file_index"] = 0
                    for k, st in ep_stats.items():
                        for stat, value in lstats.to_json(st).items():
                            row[f"stats/{k}/{stat}"] = value
                    row["rtd/sequence"] = seq.name
                    row["rtd/track"] = run
                    episode_rows.append(row)
                    episodes.append(EpisodeInfo(episode_index, seq.name, run, n))
                    global_index += n
                    if progress is not None:
                        progress(len(episodes), total_episodes)
            flush_data()
        finally:
            for v in videos.values():
                v.close()

        meta = tmp / "meta"
        (meta / "episodes" / "chunk-000").mkdir(parents=True)
        pq.write_table(pa.Table.from_pylist(episode_rows), tmp / _file_path(EPISODES_PATH, 0), compression="snappy")
        _write_tasks(meta / "tasks.parquet", tasks)
        stats = {k: lstats.to_json(lstats.aggregate([e[k] for e in ep_stats_all])) for k in ep_stats_all[0]}
        (meta / "stats.json").write_text(json.dumps(stats, indent=4) + "\n")
        info: dict[str, Any] = {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": robot_type,
            "total_episodes": len(episodes),
            "total_frames": global_index,
            "total_tasks": len(tasks),
            "chunks_size": CHUNKS_SIZE,
            "data_files_size_in_mb": DATA_FILES_SIZE_IN_MB,
            "video_files_size_in_mb": VIDEO_FILES_SIZE_IN_MB,
            "fps": fps,
            "splits": {"train": f"0:{len(episodes)}"},
            "data_path": DATA_PATH,
            "video_path": VIDEO_PATH,
            "features": features,
            "stereo_calibration": {s.seq.name: _calibration_json(s.seq) for s in sources},
            "rtd": {
                "rtd_version": __version__,
                "source": str(dataset.resolve()),
                "fps": {"value": fps, "given": not rates, "nominal": rates},
                "max_stamp_offset_s": offsets,
                "episodes": [
                    {"episode_index": e.episode_index, "sequence": e.sequence, "track": e.track} for e in episodes
                ],
                "conventions": "T_a_b maps points in frame b into frame a; 4x4 row-major; camera frames are OpenCV "
                "optical frames; SI units (m, rad, ns)",
            },
        }
        (meta / "info.json").write_text(json.dumps(info, indent=4) + "\n")
    return LeRobotExport(
        path=out,
        fps=fps,
        episodes=tuple(episodes),
        total_frames=global_index,
        video_files=videos["left"].files + videos["right"].files,
        data_files=data_files,
        max_stamp_offset_s=offsets,
    )


def _calibration_json(seq: Sequence) -> dict[str, Any]:
    """A sequence's stereo calibration: both cameras (K, D, size, frame id) and ``T_right_left`` (left optical
    -> right optical, metres)."""
    rig = seq.rig()
    return {
        "left": _camera_json(rig.left),
        "right": _camera_json(rig.right),
        "T_right_left": np.asarray(rig.T_right_left, dtype=float).tolist(),
    }


def _write_tasks(path: Path, tasks: dict[str, int]) -> None:
    """``meta/tasks.parquet`` as LeRobot writes it: a pandas frame indexed by ``task`` with ``task_index``."""
    import pandas as pd

    frame = pd.DataFrame({"task_index": list(tasks.values())}, index=pd.Index(list(tasks), name="task"))
    frame.to_parquet(path)
