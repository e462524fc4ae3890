"""``rtd label``: segmentation labels for training a segmenter, rendered from a trusted pose.

Per frame of a sequence, the robot is posed with the frame's joint positions and a ``T_cam_base`` (left camera
optical <- robot base link) from a track (``tracks/<run>/poses.parquet``) or a static calibration (a JSON
``{"T_cam_base": …}`` as ``rtd calibrate`` writes it), rendered into both views (the right one through
``T_right_left @ T_cam_base``) with :func:`robotrack_data.render.rasterize`, together with the known occluders
(the tag plate on the flange: :mod:`tracking.occluders`), which hide the robot and are labelled background as a
segmenter should see them.

A sequence ingested from an ``rtd synth`` recording can instead take the synthetic truth (``synth``: the
``rtd synth`` output folder): its exact silhouettes (``silhouettes/{left,right}/``, every occluder of the scene
already applied: the tag plate, the operator) are the labels of every frame, and the truth's ``T_cam_base`` goes
into the manifest. The folder's ``truth.parquet`` must hold the sequence's frames (same count and stamps).

The gate (a frame is kept only when all hold):

* its pose is finite;
* a track's quality flag is ``converged``; a pose without a flag (imports, a static calibration) is accepted
  only through the IoU check, so it needs ``masks``; the synthetic truth is trusted;
* with ``masks`` (a segmenter's probabilities, :func:`robotrack_data.masks.open_masks`): the IoU of the
  rendered silhouette with the mask (probability > 0.5) is at least ``min_iou`` in both views.

Occluders the renderer does not know (an operator's hand, an instrument) hide robot pixels that the render
labels robot. With ``masks``, the render's robot pixels that the mask calls background in a patch at least
``occluded_px`` (default 3) deep are marked ignore (:func:`occluded_ignore`); the mask's false positives outside
the render stay background (nothing the renderer leaves out can add robot pixels).

Outputs, one folder written atomically (default ``SEQDIR/labels/<run>/``)::

    OUT/left/NNNNNN.png  OUT/right/NNNNNN.png   8-bit labels of the kept frames: 0 background, 1 robot,
                                                255 ignore (within ignore_px of the silhouette's boundary,
                                                and where an unmodelled occluder may hide the robot)
    OUT/labels.parquet                          the manifest, every frame (schemas/labels.json)
    OUT/labels.json                             the parameters, the source and its sha256, the robot, counts

Images are not copied: the manifest names each view's video and the ``frame_index`` to decode (the sequence's
videos are the source of truth; decoded PNG copies would multiply the dataset's size).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import cv2
import numpy as np
import pyarrow as pa

from robotrack_data import __version__
from robotrack_data.atomic import atomic_dir, check_output
from robotrack_data.progress import ProgressFn
from robotrack_data.robot import RobotModel
from robotrack_data.sequence import VIEWS, Sequence
from robotrack_data.sidecars import write_sidecar
from robotrack_data.tables import write_table
from robotrack_data.tables.schema import arrow_type
from tracking.errors import LabelError

if TYPE_CHECKING:  # for annotations only: _scene imports tracking.occluders where it needs it
    from tracking.occluders import Occluder

__all__ = [
    "DEFAULT_MIN_IOU",
    "DEFAULT_OCCLUDED_PX",
    "IGNORE",
    "LabelError",
    "LabelResult",
    "label_image",
    "occluded_ignore",
    "render_labels",
    "write_labels",
]

DEFAULT_MIN_IOU = 0.85
#: with masks: the least depth (px) of a render-robot patch the masks call background for it to be ignored as
#: hidden by an unmodelled occluder (README, "Training a segmenter": the evidence)
DEFAULT_OCCLUDED_PX = 3
MASK_THRESHOLD = 0.5
BACKGROUND, ROBOT, IGNORE = 0, 1, 255
REASONS = ("no_pose", "lagging", "lost", "unflagged", "low_iou")


@dataclass(frozen=True)
class LabelResult:
    """What :func:`write_labels` wrote: the folder, its manifest, and per-frame counts (``dropped``: reason ->
    frames)."""

    out: Path
    manifest: Path
    frames: int
    kept: int
    dropped: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0


def render_labels(
    robot: RobotModel, q: np.ndarray, T_view_base: np.ndarray, camera: Any, occluders: tuple[Occluder, ...] = ()
) -> np.ndarray:
    """``(H, W)`` bool: where the robot at joints ``q`` is the visible surface in ``camera`` (pinhole), with
    ``occluders`` (:class:`tracking.occluders.Occluder`) hiding it. ``T_view_base`` maps base points into the
    camera's optical frame."""
    return _visible(_scene(robot, q, occluders), T_view_base, camera)


def _scene(robot: RobotModel, q: np.ndarray, occluders: tuple[Occluder, ...]) -> tuple[np.ndarray, np.ndarray, int]:
    """The robot at joints ``q`` and the occluders, posed in the base frame: ``(vertices, faces, robot faces)``
    (the robot's faces first). Posed once per frame, rendered into each view by :func:`_visible`."""
    if occluders:
        from tracking.occluders import posed_with_occluders

        return posed_with_occluders(robot, q, occluders)
    posed = robot.posed_mesh(q)
    faces = np.asarray(posed.faces, np.int64)
    return np.asarray(posed.vertices, np.float64), faces, len(faces)


def _visible(scene: tuple[np.ndarray, np.ndarray, int], T_view_base: np.ndarray, camera: Any) -> np.ndarray:
    from robotrack_data.render import rasterize

    verts, faces, n_robot = scene
    T = np.asarray(T_view_base, dtype=np.float64)
    face_id = rasterize(verts @ T[:3, :3].T + T[:3, 3], faces, camera.K, camera.width, camera.height).face_id
    return (face_id >= 0) & (face_id < n_robot)


def _synth_silhouette(synth: Path, view: str, i: int, camera: Any) -> np.ndarray:
    """The exact robot silhouette of frame ``i`` in ``view`` from an ``rtd synth`` folder (link labels > 0)."""
    path = synth / "silhouettes" / view / f"{i:06d}.png"
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise LabelError(f"cannot read the silhouette {path}")
    if img.shape[:2] != (camera.height, camera.width):
        raise LabelError(f"{path} is {img.shape[1]}x{img.shape[0]}, the images {camera.width}x{camera.height}")
    return img > 0


def label_image(robot_mask: np.ndarray, ignore_px: int = 0) -> np.ndarray:
    """The 8-bit label of a bool silhouette: 0 background, 1 robot, 255 where a pixel lies within ``ignore_px``
    pixels (Euclidean) of the other class (a band ``2 * ignore_px`` wide about the boundary; 0: none)."""
    mask = np.asarray(robot_mask, dtype=bool)
    out = np.where(mask, ROBOT, BACKGROUND).astype(np.uint8)
    if ignore_px > 0 and mask.any() and not mask.all():
        inside = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        outside = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        out[np.where(mask, inside, outside) <= ignore_px] = IGNORE
    return out


def occluded_ignore(robot_mask: np.ndarray, masked: np.ndarray, thick_px: int) -> np.ndarray:
    """``(H, W)`` bool: the robot pixels of the render (``robot_mask``) that an occluder rtd does not model may hide.

    Where the render shows the robot and the segmenter's mask (``masked``, bool) does not, either the segmenter
    missed robot pixels or something in front of the robot (a hand, an instrument, a drape) hides them. Misses
    along the outline are thin (an eroded edge, a nick) and the render is right there; an occluder leaves a
    patch. So each connected miss region whose deepest pixel lies ``thick_px`` or more from the nearest pixel
    outside it (Euclidean; a 1 px wide sliver is 1 deep, a 15 px square 8) counts as occluded, grown by
    ``thick_px`` within the render (the occluder's own outline is uncertain); thinner misses are left to the
    render. ``thick_px`` 0: nothing."""
    render = np.asarray(robot_mask, dtype=bool)
    miss = render & ~np.asarray(masked, dtype=bool)
    if thick_px <= 0 or not miss.any():
        return np.zeros_like(render)
    from scipy import ndimage

    n, comp = cv2.connectedComponents(miss.astype(np.uint8), connectivity=8)
    depth = cv2.distanceTransform(miss.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    deepest = np.asarray(ndimage.maximum(depth, comp, np.arange(1, n)), np.float64)
    thick = np.zeros(n, bool)
    thick[1:] = deepest >= thick_px
    if not thick.any():
        return np.zeros_like(render)
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * thick_px + 1, 2 * thick_px + 1))
    hidden: np.ndarray = np.asarray(cv2.dilate(thick[comp].astype(np.uint8), disk), dtype=bool) & render
    return hidden


def _check_pixels(value: object, name: str) -> None:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
        raise LabelError(f"{name} must be a non-negative integer, got {value!r}")


def _write_png(path: Path, img: np.ndarray) -> None:
    ok, png = cv2.imencode(".png", img)
    if not ok:
        raise LabelError(f"cannot encode {path}")
    path.write_bytes(png.tobytes())


def _synth_truth(seq: Sequence, synth: Path) -> np.ndarray:
    """The truth's ``T_cam_base`` per frame of ``seq`` from the ``rtd synth`` folder ``synth``, checked to be the
    sequence's own frames."""
    from robotrack_data.tables import column_matrices, read_table

    truth_path = synth / "truth.parquet"
    if not truth_path.is_file() or not (synth / "silhouettes").is_dir():
        raise LabelError(f"{synth} is not an rtd synth folder (it needs truth.parquet and silhouettes/)")
    truth = read_table(truth_path, "truth")
    stamps = np.asarray(truth.column("stamp_ns").to_numpy(), np.int64)
    if len(stamps) != len(seq) or not np.array_equal(stamps, seq.stamps_ns):
        raise LabelError(
            f"{truth_path} holds {len(stamps)} frames that are not the {len(seq)} frames of {seq.path} "
            "(a different recording, or a decimated ingest)"
        )
    return column_matrices(truth, "T_cam_base")


def _poses(
    seq: Sequence,
    track: str | None,
    static: str | os.PathLike[str] | np.ndarray | None,
    synth: Path | None = None,
) -> tuple[np.ndarray, np.ndarray, list[str | None], str, str | None, str]:
    """``(T (n, 4, 4), valid (n,), quality flags, source, source_sha256, default name)``."""
    from robotrack_data.pipeline.hashing import sha256_file
    from robotrack_data.score.poses import read_track
    from robotrack_data.score.summary import QUALITY_FLAGS
    from robotrack_data.transform_json import read_transform_json

    n = len(seq)
    if sum(x is not None for x in (track, static, synth)) != 1:
        raise LabelError(
            "give one pose source: a track (track=RUN), a static calibration (T_cam_base_static=FILE) or the "
            "synthetic truth (synth=FOLDER)"
        )
    if synth is not None:
        T = _synth_truth(seq, synth)
        return T, np.ones(n, bool), [None] * n, f"synth:{synth}", sha256_file(synth / "truth.parquet"), "synth"
    if track is not None:
        track_dir = seq.path / "tracks" / track
        t = read_track(track_dir)
        T, valid, codes = t.by_frame(n, str(track_dir / "poses.parquet"))
        flags = [QUALITY_FLAGS[c] if c >= 0 else None for c in codes.tolist()]
        return T, valid, flags, f"track:{track}", sha256_file(track_dir / "poses.parquet"), track
    if isinstance(static, np.ndarray):
        from robotrack_data.geometry import check_transform

        T0 = check_transform(static, "T_cam_base_static", error=LabelError)
        source, sha, name = "static:(in memory)", None, "static"
    else:
        path = Path(cast(str | os.PathLike[str], static))  # the one pose source: track and synth are None
        T0 = read_transform_json(path, "T_cam_base")
        source, sha, name = f"static:{path}", sha256_file(path), path.stem
    return np.repeat(T0[None], n, axis=0), np.ones(n, bool), [None] * n, source, sha, name


def write_labels(
    seq: Sequence,
    *,
    track: str | None = None,
    T_cam_base_static: str | os.PathLike[str] | np.ndarray | None = None,
    synth: str | os.PathLike[str] | None = None,
    robot: RobotModel,
    out: str | os.PathLike[str] | None = None,
    masks: str | os.PathLike[str] | None = None,
    min_iou: float = DEFAULT_MIN_IOU,
    ignore_px: int = 0,
    occluded_px: int | None = None,
    occluders: tuple[Occluder, ...] = (),
    force: bool = False,
    progress: ProgressFn | None = None,
) -> LabelResult:
    """Render and gate the labels of ``seq`` into ``out`` (default ``seq/labels/<run or static file stem>/``; see
    the module docstring). The pose comes from ``track`` (a run name under ``seq/tracks/``) or
    ``T_cam_base_static`` (a ``{"T_cam_base": …}`` JSON path, or a 4x4 array), or the labels are the exact
    silhouettes of the ``rtd synth`` folder ``synth`` the sequence was ingested from. ``masks``: a folder of the
    segmenter's probabilities for the IoU gate; with them, ``occluded_px`` > 0 (``None``:
    :data:`DEFAULT_OCCLUDED_PX` with masks, 0 without) marks ignore the robot pixels that an occluder rtd does not
    model may hide (:func:`occluded_ignore`). ``progress(done, total)`` after each frame. Refuses an existing
    ``out`` unless ``force``; checks that it can write it before rendering."""
    from robotrack_data.masks import mask_iou, open_masks

    t0 = time.perf_counter()
    _check_pixels(ignore_px, "ignore_px")
    if occluded_px is None:
        occluded_px = DEFAULT_OCCLUDED_PX if masks is not None and synth is None else 0
    _check_pixels(occluded_px, "occluded_px")
    if occluded_px > 0 and masks is None:
        raise LabelError("occluded_px needs the segmenter's masks (masks=FOLDER): they show what hides the robot")
    if occluded_px > 0 and synth is not None:
        raise LabelError("occluded_px does not apply to synth labels: their silhouettes already hold every occluder")
    if not (np.isfinite(min_iou) and 0.0 <= min_iou <= 1.0):
        raise LabelError(f"min_iou must lie in [0, 1], got {min_iou!r}")
    synth_dir = Path(synth) if synth is not None else None
    T, valid, flags, source, sha, name = _poses(seq, track, T_cam_base_static, synth_dir)
    out_dir = Path(out) if out is not None else seq.path / "labels" / name
    check_output(out_dir, force=force)
    rig = seq.rig()
    cams = seq.pinhole_cameras(doing="labels")
    q = seq.joint_positions_for(robot.joint_names)
    n = len(seq)
    # open_masks takes any path-like (it calls Path(path))
    mask_src = open_masks(masks) if masks is not None else None
    images = {v: os.path.relpath(seq.video_path(v), out_dir.absolute()) for v in VIEWS}
    rows: dict[str, list[Any]] = {
        k: [] for k in ("reason", "iou_left", "iou_right", "label_left", "label_right", "T_cam_base")
    }
    try:
        with atomic_dir(out_dir, force=force) as tmp:
            for v in VIEWS:
                (tmp / v).mkdir()
            for i in range(n):
                reason: str | None = None
                ious: dict[str, float | None] = {v: None for v in VIEWS}
                if not valid[i]:
                    reason = "no_pose"
                elif flags[i] in ("lagging", "lost"):
                    reason = flags[i]
                elif flags[i] is None and mask_src is None and synth_dir is None:
                    reason = "unflagged"
                silhouettes: dict[str, np.ndarray] = {}
                hidden: dict[str, np.ndarray] = {}
                if valid[i]:
                    scene = _scene(robot, q[i], occluders) if synth_dir is None else None
                    for v in VIEWS:
                        if scene is None:
                            # no scene: the synth folder is the pose source
                            silhouettes[v] = _synth_silhouette(cast(Path, synth_dir), v, i, cams[v])
                        else:
                            T_view = T[i] if v == "left" else rig.T_right_left @ T[i]
                            silhouettes[v] = _visible(scene, T_view, cams[v])
                        if mask_src is not None:
                            prob = mask_src.read(v, i, (cams[v].width, cams[v].height))
                            ious[v] = mask_iou(silhouettes[v], prob, MASK_THRESHOLD)
                            if occluded_px > 0:
                                hidden[v] = occluded_ignore(silhouettes[v], prob > MASK_THRESHOLD, int(occluded_px))
                    if reason is None and any(x is not None and x < min_iou for x in ious.values()):
                        reason = "low_iou"
                for v in VIEWS:
                    rel = None
                    if reason is None:
                        rel = f"{v}/{i:06d}.png"
                        img = label_image(silhouettes[v], int(ignore_px))
                        if v in hidden:
                            img[hidden[v]] = IGNORE
                        _write_png(tmp / rel, img)
                    rows[f"label_{v}"].append(rel)
                    rows[f"iou_{v}"].append(ious[v])
                rows["reason"].append(reason)
                rows["T_cam_base"].append(T[i].reshape(16).tolist() if valid[i] else None)
                if progress is not None:
                    progress(i + 1, n)
            columns = {
                "frame_index": np.arange(n, dtype=np.int64),
                "stamp_ns": seq.stamps_ns,
                "kept": [r is None for r in rows["reason"]],
                "reason": rows["reason"],
                "quality": flags,
                "iou_left": rows["iou_left"],
                "iou_right": rows["iou_right"],
                "image_left": [images["left"]] * n,
                "image_right": [images["right"]] * n,
                "label_left": rows["label_left"],
                "label_right": rows["label_right"],
                "source": [source] * n,
                "source_sha256": [sha] * n,
                "T_cam_base": pa.array(rows["T_cam_base"], type=arrow_type("transform")),
            }
            write_table(tmp / "labels.parquet", "labels", columns)
            kept = sum(r is None for r in rows["reason"])
            dropped = {r: rows["reason"].count(r) for r in REASONS if r in rows["reason"]}
            seconds = time.perf_counter() - t0
            write_sidecar(
                tmp / "labels.json",
                {
                    "format": "rtd-labels",
                    "rtd_version": __version__,
                    "sequence": str(seq.path.absolute()),
                    "source": source,
                    "source_sha256": sha,
                    "masks": str(Path(masks).absolute()) if masks is not None else None,
                    "min_iou": float(min_iou),
                    "mask_threshold": MASK_THRESHOLD,
                    "ignore_px": int(ignore_px),
                    "occluded_px": int(occluded_px),
                    "values": {"background": BACKGROUND, "robot": ROBOT, "ignore": IGNORE},
                    "robot": {"name": robot.name, "source": robot.source, "ee_link": robot.ee_link},
                    "occluders": [o.describe() for o in occluders],
                    "frames": n,
                    "kept": kept,
                    "dropped": dropped,
                    "seconds": round(seconds, 3),
                },
                "labels",
                sort_keys=False,
                allow_nan=True,
            )
    finally:
        if mask_src is not None:
            mask_src.close()
    return LabelResult(out_dir, out_dir / "labels.parquet", n, kept, dropped, seconds)
