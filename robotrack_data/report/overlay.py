"""``rtd overlay``: the tracked robot silhouette outline drawn over the sequence video, per view.

For every frame (or every ``every``-th), the robot is posed with the frame's joint positions (forward
kinematics of :class:`~robotrack_data.robot.RobotModel`), placed in the view by the track's ``T_cam_base``
(left camera <- robot base; the right view through ``T_right_left @ T_cam_base``) and rasterised with
:func:`robotrack_data.render.rasterize` at the image size with the calibration's ``K``. The boundary of that
silhouette (its outermost covered pixels, OpenCV pixel centres) is drawn in :data:`OUTLINE_BGR` over the decoded
image. Where ``reference.parquet`` has a valid ``T_cam_tag`` for the frame, the tag's axes (x red, y green,
z blue, one tag side long) are drawn with :func:`cv2.drawFrameAxes` (the right view through ``T_right_left``).

Outputs, next to the track (``SEQDIR/tracks/<run>/``), each written atomically:

* ``overlay_left.mp4`` / ``overlay_right.mp4`` — H.264 (:class:`robotrack_data.video.VideoWriter`, default
  :class:`~robotrack_data.video.EncoderSettings`), at the sequence's frame rate divided by ``every``;
* ``contact_sheet.png`` — up to :data:`SHEET_FRAMES` evenly sampled overlay frames, views side by side;
* ``overlay.json`` — the parameters, the robot, the frames drawn, which of them had tag axes, and the sha256
  of the ``poses.parquet`` they were drawn from (written last; :func:`overlay_is_current` compares it).
"""

from __future__ import annotations

import time
from collections.abc import Sequence as SequenceT
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from robotrack_data import __version__
from robotrack_data.atomic import atomic_path, check_output
from robotrack_data.camera import PinholeCamera
from robotrack_data.formats import OVERLAY_FORMAT, OVERLAY_FORMAT_VERSION
from robotrack_data.progress import VIEWS, ProgressFn
from robotrack_data.report.errors import ReportError
from robotrack_data.robot import PosedMesh, RobotModel
from robotrack_data.score.track_meta import TrackMeta
from robotrack_data.sequence import Sequence
from robotrack_data.sidecars import read_sidecar, write_sidecar

__all__ = [
    "OUTLINE_BGR",
    "SHEET_FRAMES",
    "OverlayResult",
    "contact_sheet",
    "draw_outline",
    "draw_tag_axes",
    "overlay_is_current",
    "overlay_outputs",
    "posed_silhouette",
    "render_silhouette",
    "robot_spec_from_track",
    "valid_tag_poses",
    "write_overlay",
]

OUTLINE_BGR = (255, 0, 255)  # magenta: distinct from the red / green / blue tag axes
SHEET_FRAMES = 8
SHEET_TILE_WIDTH = 400
CAPTION_PX = 24
DEFAULT_TAG_SIZE_M = 0.06


@dataclass(frozen=True)
class OverlayResult:
    """What :func:`write_overlay` wrote.

    ``videos`` maps each view to its mp4, ``frames`` are the sequence frame indices drawn (in video order),
    ``axes_frames`` those that had a valid reference pose (tag axes drawn).
    """

    track_dir: Path
    videos: dict[str, Path]
    contact_sheet: Path
    meta: Path
    frames: list[int]
    axes_frames: list[int]
    seconds: float


def overlay_outputs(track_dir: str | Path, views: SequenceT[str] = VIEWS) -> list[Path]:
    """The files :func:`write_overlay` writes into ``track_dir`` for ``views``."""
    track_dir = Path(track_dir)
    return [track_dir / f"overlay_{v}.mp4" for v in views] + [
        track_dir / "contact_sheet.png",
        track_dir / "overlay.json",
    ]


def robot_spec_from_track(meta: TrackMeta) -> tuple[str, str | None]:
    """``(spec, ee_link)`` for :func:`robotrack_data.robot.load_robot` from a track's ``meta.json``.

    The robot recorded by ``rtd track`` (``meta["robot"]``: ``builtin:med7`` or a URDF path that still exists)
    and its end link; ``("med7", None)`` when the track does not say (e.g. imported poses).
    """
    robot = meta.get("robot")
    if not isinstance(robot, dict):
        return "med7", None
    source = str(robot.get("source") or "")
    ee_link = robot.get("ee_link") if isinstance(robot.get("ee_link"), str) else None
    if source.startswith("builtin:"):
        return source, ee_link
    if source and Path(source).is_file():
        return source, ee_link
    return "med7", None


def render_silhouette(robot: RobotModel, q: np.ndarray, T_cam_base: np.ndarray, camera: PinholeCamera) -> np.ndarray:
    """``(H, W)`` bool silhouette of ``robot`` at joints ``q`` (J,) seen by ``camera`` (pinhole, no distortion).

    ``T_cam_base`` (4, 4) maps robot base points into this camera's optical frame.
    """
    return posed_silhouette(robot.posed_mesh(q), T_cam_base, camera)


def posed_silhouette(posed: PosedMesh, T_cam_base: np.ndarray, camera: PinholeCamera) -> np.ndarray:
    """The silhouette of an already posed robot (:meth:`RobotModel.posed_mesh`): pose once, render each view."""
    from robotrack_data.render import rasterize

    T = np.asarray(T_cam_base, dtype=np.float64)
    verts_cam = posed.vertices @ T[:3, :3].T + T[:3, 3]
    return rasterize(verts_cam, posed.faces, camera.K, camera.width, camera.height).mask


def outline_thickness(height: int) -> int:
    """Outline width in pixels for an image ``height`` px high: 2 up to 540 p, 3 at 1080 p."""
    return max(2, round(height / 360))


def draw_outline(image: np.ndarray, mask: np.ndarray, *, color: tuple[int, int, int] = OUTLINE_BGR) -> np.ndarray:
    """Draw the boundary of ``mask`` (H, W) bool over ``image`` (H, W, 3) BGR uint8, in place; returns ``image``.

    The contours follow the outermost covered pixels (inner boundary, holes included), widened to
    :func:`outline_thickness` pixels about them.
    """
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    if contours:
        cv2.drawContours(image, contours, -1, color, outline_thickness(image.shape[0]), lineType=cv2.LINE_8)
    return image


def draw_tag_axes(image: np.ndarray, camera: PinholeCamera, T_view_tag: np.ndarray, length_m: float) -> bool:
    """Draw the tag frame's axes (x red, y green, z blue, ``length_m`` long) in place; False if behind the camera."""
    T = np.asarray(T_view_tag, dtype=np.float64)
    if T[2, 3] <= 0:
        return False
    rvec, _ = cv2.Rodrigues(T[:3, :3])
    thickness = max(1, outline_thickness(image.shape[0]) - 1)
    cv2.drawFrameAxes(image, camera.K, camera.D, rvec, T[:3, 3].reshape(3, 1), float(length_m), thickness)
    return True


def _label(image: np.ndarray, text: str) -> None:
    scale = max(0.4, image.shape[0] / 900)
    thick = max(1, round(scale * 1.5))
    (w, h), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thick)
    cv2.rectangle(image, (0, 0), (w + 8, h + base + 8), (0, 0, 0), thickness=-1)
    cv2.putText(image, text, (4, h + 4), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), thick, cv2.LINE_AA)


def contact_sheet(
    tiles: SequenceT[SequenceT[np.ndarray]], labels: SequenceT[str], *, tile_width: int = SHEET_TILE_WIDTH
) -> np.ndarray:
    """A grid image of sampled frames: each sample is its views side by side under a caption; two samples a row."""
    if not tiles:
        raise ReportError("a contact sheet needs at least one frame")
    cells = []
    for views, text in zip(tiles, labels, strict=True):
        scaled = []
        for img in views:
            h = round(img.shape[0] * tile_width / img.shape[1])
            scaled.append(cv2.resize(img, (tile_width, h), interpolation=cv2.INTER_AREA))
        row = np.concatenate(scaled, axis=1)
        caption = np.full((CAPTION_PX, row.shape[1], 3), 32, np.uint8)
        cv2.putText(caption, text, (6, CAPTION_PX - 7), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
        cells.append(np.concatenate([caption, row], axis=0))
    cell_h = max(c.shape[0] for c in cells)
    cell_w = max(c.shape[1] for c in cells)
    per_row = 2 if len(cells) > 1 else 1
    rows = -(-len(cells) // per_row)
    gap = 4
    sheet = np.full((rows * cell_h + (rows - 1) * gap, per_row * cell_w + (per_row - 1) * gap, 3), 32, np.uint8)
    for k, cell in enumerate(cells):
        r, c = divmod(k, per_row)
        y, x = r * (cell_h + gap), c * (cell_w + gap)
        sheet[y : y + cell.shape[0], x : x + cell.shape[1]] = cell
    return sheet


def valid_tag_poses(seq: Sequence) -> tuple[dict[int, np.ndarray], float]:
    """The valid reference ``T_cam_tag`` (left camera optical <- tag) by frame index (none without a
    reference), and the tag's side in metres (from ``reference_summary.json``, else the default)."""
    if not seq.has_reference:
        return {}, DEFAULT_TAG_SIZE_M
    T, valid = seq.reference_poses()
    size = DEFAULT_TAG_SIZE_M
    summary = seq.path / "reference_summary.json"
    if summary.is_file():
        tag = read_sidecar(summary, "reference_summary", error=ReportError).get("tag") or {}
        size = float(tag.get("size_m", DEFAULT_TAG_SIZE_M))
    return {int(i): T[i] for i in np.flatnonzero(valid)}, size


def _check_views(views: SequenceT[str]) -> tuple[str, ...]:
    out = tuple(dict.fromkeys(views))
    if not out or any(v not in VIEWS for v in out):
        raise ReportError(f"views must be some of {', '.join(VIEWS)}, got {', '.join(views) or 'none'}")
    return out


def _poses_sha256(track_dir: Path) -> str | None:
    from robotrack_data.pipeline.hashing import sha256_file

    path = track_dir / "poses.parquet"
    return sha256_file(path) if path.is_file() else None


def overlay_is_current(track_dir: str | Path) -> bool:
    """Whether the overlay in ``track_dir`` was drawn from the run's current ``poses.parquet`` (its
    ``overlay.json`` holds the same sha256); ``False`` for a missing or unreadable ``overlay.json`` and for
    one written before rtd recorded the hash."""
    track_dir = Path(track_dir)
    if not (track_dir / "overlay.json").is_file():
        return False
    try:
        meta = read_sidecar(track_dir / "overlay.json", "overlay", error=ReportError)
    except ReportError:  # unreadable, of a newer rtd or not an overlay.json: drawn again
        return False
    recorded = meta.get("poses_sha256")
    return recorded is not None and recorded == _poses_sha256(track_dir)


def write_overlay(
    seq: Sequence,
    run: str,
    robot: RobotModel,
    *,
    views: SequenceT[str] = VIEWS,
    every: int = 1,
    axes: bool = True,
    force: bool = False,
    progress: ProgressFn | None = None,
) -> OverlayResult:
    """Draw track ``run`` of ``seq`` over its videos into ``seq/tracks/<run>/`` (see the module docstring).

    ``every`` draws frames 0, every, 2 every, …; ``axes`` draws the reference tag axes where valid.
    ``progress(done, total)`` is called after each frame. Refuses existing outputs unless ``force``.
    """
    from robotrack_data.score.poses import read_track
    from robotrack_data.video import VideoReader, VideoWriter

    t0 = time.perf_counter()
    views = _check_views(views)
    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise ReportError(f"every must be a positive integer, got {every!r}")
    track_dir = seq.path / "tracks" / run
    poses_sha256 = _poses_sha256(track_dir)  # the track's own errors (ScoreError) name its folder
    track = read_track(track_dir)
    outputs = overlay_outputs(track_dir, views)
    for path in outputs:  # refused if one exists (unless force), or cannot be written: before any frame is drawn
        check_output(path, force=force)
    rig = seq.rig()
    cams = seq.pinhole_cameras(views, doing="overlays")
    n = len(seq)
    poses = dict(zip(track.frame_index.tolist(), track.T_cam_base, strict=True))
    missing = [i for i in range(n) if i not in poses]
    if missing:
        raise ReportError(f"track {run!r} has no pose for {len(missing)} frames of {seq.name} (first: {missing[:5]})")
    regimes = dict(zip(track.frame_index.tolist(), track.table.column("regime").to_pylist(), strict=True))
    q = seq.joint_positions_for(robot.joint_names)
    reference, tag_size = valid_tag_poses(seq) if axes else ({}, DEFAULT_TAG_SIZE_M)
    frames = list(range(0, n, every))
    sample = set(np.unique(np.linspace(0, len(frames) - 1, min(SHEET_FRAMES, len(frames))).round().astype(int)))
    sheet_tiles: list[list[np.ndarray]] = []
    sheet_labels: list[str] = []
    axes_frames: list[int] = []

    readers = {v: VideoReader(seq.path / "video" / f"{v}.mp4") for v in views}
    writers: dict[str, Any] = {}
    try:
        fps = readers[views[0]].fps / every
        for v in views:
            r = readers[v]
            if (r.width, r.height) != (cams[v].width, cams[v].height):
                raise ReportError(
                    f"{r.path} is {r.width}x{r.height} but its calibration says {cams[v].width}x{cams[v].height}"
                )
            if r.n_frames != n:
                raise ReportError(f"{r.path} has {r.n_frames} frames, frames.parquet {n}: re-ingest the sequence")
            writers[v] = VideoWriter(track_dir / f"overlay_{v}.mp4", r.width, r.height, fps)
        for k, i in enumerate(frames):
            T_cam_base = poses[i]
            T_ref = reference.get(i)
            posed = robot.posed_mesh(q[i])
            drawn = []
            for v in views:
                image = readers[v].read(i)
                T_view = T_cam_base if v == "left" else rig.T_right_left @ T_cam_base
                draw_outline(image, posed_silhouette(posed, T_view, cams[v]))
                has_axes = False
                if T_ref is not None:
                    T_view_tag = T_ref if v == "left" else rig.T_right_left @ T_ref
                    has_axes = draw_tag_axes(image, cams[v], T_view_tag, tag_size)
                regime = regimes.get(i)
                _label(image, f"{run} {v} frame {i}" + (f" {regime}" if regime else "") + (" +tag" if has_axes else ""))
                writers[v].write(image)
                drawn.append(image)
            if T_ref is not None:
                axes_frames.append(i)
            if k in sample:
                sheet_tiles.append(drawn)
                sheet_labels.append(f"{run} frame {i}" + (f" ({regimes[i]})" if regimes.get(i) else ""))
            if progress is not None:
                progress(k + 1, len(frames))
        for w in writers.values():
            w.close()
    except BaseException:
        for w in writers.values():
            w.abort()
        raise
    finally:
        for r in readers.values():
            r.close()
    sheet_path = track_dir / "contact_sheet.png"
    ok, png = cv2.imencode(".png", contact_sheet(sheet_tiles, sheet_labels))
    if not ok:
        raise ReportError(f"cannot encode {sheet_path}")
    with atomic_path(sheet_path) as tmp:
        tmp.write_bytes(png.tobytes())
    seconds = time.perf_counter() - t0
    meta_path = track_dir / "overlay.json"
    write_sidecar(
        meta_path,
        {
            "format": OVERLAY_FORMAT,
            "format_version": OVERLAY_FORMAT_VERSION,
            "rtd_version": __version__,
            "sequence": seq.name,
            "track": run,
            "views": list(views),
            "every": every,
            "fps": str(fps),
            "frames": frames,
            "axes_frames": axes_frames,
            "tag_size_m": tag_size if axes else None,
            "outline_bgr": list(OUTLINE_BGR),
            "robot": {"name": robot.name, "source": robot.source, "ee_link": robot.ee_link},
            "videos": {v: f"overlay_{v}.mp4" for v in views},
            "contact_sheet": "contact_sheet.png",
            "poses_sha256": poses_sha256,
            "seconds": round(seconds, 3),
        },
        "overlay",
    )
    return OverlayResult(
        track_dir=track_dir,
        videos={v: track_dir / f"overlay_{v}.mp4" for v in views},
        contact_sheet=sheet_path,
        meta=meta_path,
        frames=frames,
        axes_frames=axes_frames,
        seconds=seconds,
    )
