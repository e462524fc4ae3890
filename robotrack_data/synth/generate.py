"""``rtd synth``: a synthetic stereo recording as a real ROS 2 bag, with exact ground truth.

Output folder (written to a temporary sibling and renamed when complete)::

    OUT/
      <name>/                       the ROS 2 bag (metadata.yaml + .mcap or .db3); not with images=False
      truth.parquet                 per-frame ground truth (schemas/truth.json)
      synth.json                    every parameter, T_ee_tag, the joints, the seed
      masks/{left,right}/NNNNNN.png noisy segmentation probabilities (8-bit, 255 = robot)
      silhouettes/{left,right}/NNNNNN.png  exact visible-robot labels (0 = not robot, k+1 = link k)

Randomness comes from ``numpy.random.default_rng([seed, stream, ...])`` per purpose and frame, so the
same config gives the same bytes.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from robotrack_data import __version__
from robotrack_data.atomic import atomic_dir
from robotrack_data.camera import PinholeCamera, StereoRig, zed2i_like
from robotrack_data.errors import SynthError
from robotrack_data.geometry import invert
from robotrack_data.progress import VIEWS, ProgressFn
from robotrack_data.robot import load_robot
from robotrack_data.sidecars import write_sidecar
from robotrack_data.synth.bag import SynthBagWriter
from robotrack_data.synth.config import SynthConfig
from robotrack_data.synth.noise import MaskEpochs, segmentation_probabilities, sensor_image
from robotrack_data.synth.scene import CellScene
from robotrack_data.synth.setup import choose_setup
from robotrack_data.synth.structures import attached_structures
from robotrack_data.tables import write_table

_PNG = [cv2.IMWRITE_PNG_COMPRESSION, 1]

# random streams
_SCENE, _MOTION, _IMAGE, _MASK, _TIMING, _MASK_PERSISTENT, _STRUCTURES, _MASK_BIAS = range(8)
_JOINT_LATENCY_NS = 1_000_000


@dataclass(frozen=True)
class SynthResult:
    """What ``synthesize`` wrote."""

    out_dir: Path
    bag_path: Path | None  # None: images=False wrote no bag
    truth_path: Path
    n_frames: int
    message_counts: dict[str, int]
    tag_visible_fraction: float
    seconds: float


def T_ee_tag_for(config: SynthConfig) -> np.ndarray:
    """The tag mount: tag face ``plate_thickness`` in front of the flange, z along the flange normal."""
    yaw = np.deg2rad(config.tag_yaw_deg)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]]
    T[2, 3] = config.tag.plate_thickness_m
    return T


def _body_pose(i: int, phase: tuple[str, ...], robot_xy: np.ndarray, camera_xy: np.ndarray) -> np.ndarray | None:
    """Severe occlusion: the operator walks across between camera and robot during the moving frames."""
    moving = [k for k, p in enumerate(phase) if not p.startswith("static")]
    if not moving or i < moving[0] or i > moving[-1]:
        return None
    s = (i - moving[0]) / max(1, moving[-1] - moving[0])
    view = camera_xy - robot_xy
    side = np.array([-view[1], view[0]]) / np.linalg.norm(view)
    xy = robot_xy + 0.25 * view + side * (-1.4 + 2.8 * s)
    T = np.eye(4)
    T[:2, 3] = xy
    return T


def _write_frame_messages(
    bag: SynthBagWriter,
    config: SynthConfig,
    stamp: int,
    recv: int,
    images: dict[str, np.ndarray],
    depth_left: np.ndarray | None,
    rig: StereoRig,
    projections: tuple[np.ndarray, np.ndarray],
    joint_names: list[str],
    q: np.ndarray,
) -> None:
    """One frame's messages, in receive-time order: the joints received before the images, the images,
    camera infos and depth (received at ``recv``), then the joints received after."""
    topics = config.topics.to_dict()
    period_ns = round(1e9 / config.fps)
    joint_period_ns = round(1e9 / config.joint_rate_hz)
    joint_stamps = [stamp + k * joint_period_ns for k in range(period_ns // joint_period_ns)]
    names = list(joint_names)
    zeros = np.zeros(len(q))
    for js in (t for t in joint_stamps if t + _JOINT_LATENCY_NS < recv):
        bag.write_joint_state(js, js + _JOINT_LATENCY_NS, names, q, zeros, zeros)
    for view, P, cam in (("left", projections[0], rig.left), ("right", projections[1], rig.right)):
        bag.write_image(topics[f"{view}_image"], stamp, recv, cam.frame_id, images[view], "bgra8")
        bag.write_camera_info(topics[f"{view}_info"], stamp, recv, cam, P)
    if depth_left is not None:
        bag.write_image(topics["depth"], stamp, recv, rig.left.frame_id, depth_left, "32FC1")
    for js in (t for t in joint_stamps if t + _JOINT_LATENCY_NS >= recv):
        bag.write_joint_state(js, js + _JOINT_LATENCY_NS, names, q, zeros, zeros)


def _write_png(path: Path, image: np.ndarray) -> None:
    if not cv2.imwrite(str(path), image, _PNG):
        raise SynthError(f"could not write {path}")


def synthesize(
    out_dir: str | Path, config: SynthConfig, *, force: bool = False, progress: ProgressFn | None = None
) -> SynthResult:
    """Write a synthetic sequence into ``out_dir`` (refused if it exists, unless ``force``)."""
    t_start = time.perf_counter()
    out_dir = Path(out_dir)
    name = config.name or out_dir.name
    if not name or "/" in name:
        raise SynthError(f"bad sequence name {name!r}")
    robot = load_robot(config.robot, package_paths=config.package_paths)
    rig = zed2i_like(config.width, config.height, fx_1080p=config.fx_1080p, baseline_m=config.baseline_m)
    T_left_right = invert(rig.T_right_left)
    T_ee_tag = T_ee_tag_for(config)
    setup = choose_setup(
        robot,
        rig,
        T_ee_tag,
        config.tag.size_m,
        config.frames,
        config.kind,
        np.random.default_rng([config.seed, _MOTION]),
        motion_scale=config.motion_scale,
        profile=config.motion,
        fps=config.fps,
    )
    plan = setup.plan
    structures = (
        attached_structures(
            robot, setup.q, config.mask.fp_structures, np.random.default_rng([config.seed, _STRUCTURES])
        )
        if config.mask.fp_structures > 0
        else []
    )
    lo, hi = config.mask.edge_bias_px
    edge_bias = float(lo if lo == hi else np.random.default_rng([config.seed, _MASK_BIAS]).uniform(lo, hi))
    robot_xy = plan.base_params[0, :2]
    camera_xy = plan.eye[0, :2]
    scene = CellScene(
        robot,
        setup.q,
        config.tag,
        T_ee_tag,
        setup.cart_height_m,
        np.random.default_rng([config.seed, _SCENE]),
        robot_xy=robot_xy,
        camera_xy=camera_xy,
        operator=config.occlusion,
        structures=structures,
    )
    P_left, P_right = rig.projection_matrices()
    cams: dict[str, PinholeCamera] = {"left": rig.left, "right": rig.right}
    period_ns = round(1e9 / config.fps)
    timing_rng = np.random.default_rng([config.seed, _TIMING])
    truth: dict[str, list[Any]] = {
        k: []
        for k in (
            "frame_index",
            "stamp_ns",
            "phase",
            "T_cam_base",
            "T_cam_tag",
            "T_world_cam",
            "T_world_base",
            "tag_corners_left",
            "tag_corners_right",
            "tag_visible_left",
            "tag_visible_right",
            "robot_pixels_left",
            "robot_pixels_right",
            "occluded_fraction_left",
            "occluded_fraction_right",
        )
    }

    with atomic_dir(out_dir, force=force) as tmp:
        for view in VIEWS:
            (tmp / "masks" / view).mkdir(parents=True)
            (tmp / "silhouettes" / view).mkdir(parents=True)
        writer = (
            SynthBagWriter(tmp / name, config.storage, config.topics, depth=config.depth)
            if config.images
            else contextlib.nullcontext(None)
        )
        with writer as bag:
            t0 = config.start_ns
            if bag is not None:
                bag.write_tf_static(t0, t0, rig.left.frame_id, rig.right.frame_id, T_left_right)
            joint_names = list(robot.joint_names)
            epochs = {view: MaskEpochs(config.mask) for view in VIEWS}
            for i in range(config.frames):
                stamp = t0 + i * period_ns
                T_world_base = plan.T_world_base(i)
                T_world_cam = {"left": plan.T_world_cam(i)}
                T_world_cam["right"] = T_world_cam["left"] @ T_left_right
                body = _body_pose(i, plan.phase, robot_xy, camera_xy) if config.occlusion == "severe" else None
                T_cam_base = invert(T_world_cam["left"]) @ T_world_base
                row: dict[str, Any] = {}
                images: dict[str, np.ndarray] = {}
                depth_left: np.ndarray | None = None
                for v, view in enumerate(VIEWS):
                    cam = cams[view]
                    render = scene.render(cam, T_world_cam[view], T_world_base, body, shade=config.images)
                    if render.rgb is not None:
                        images[view] = sensor_image(
                            render.rgb, np.random.default_rng([config.seed, _IMAGE, i, v]), config.sensor
                        )
                    silhouette = render.labels >= 0
                    prob = segmentation_probabilities(
                        silhouette | render.structure,  # what the segmenter takes for robot
                        np.random.default_rng([config.seed, _MASK, i, v]),
                        config.mask,
                        np.random.default_rng([config.seed, _MASK_PERSISTENT, v, epochs[view].update(silhouette)]),
                        edge_bias_px=edge_bias,
                    )
                    _write_png(tmp / "masks" / view / f"{i:06d}.png", prob)
                    _write_png(tmp / "silhouettes" / view / f"{i:06d}.png", (render.labels + 1).astype(np.uint8))
                    T_view_base = T_cam_base if view == "left" else rig.T_right_left @ T_cam_base
                    visible, corners = scene.tag_visible(cam, T_view_base, render.face_id)
                    pixels = int(np.count_nonzero(silhouette))
                    occluded = 0.0
                    if config.occlusion != "none":
                        full = scene.robot_pixels_unoccluded(cam, T_world_cam[view], T_world_base)
                        occluded = 1.0 - pixels / full if full else 0.0
                    row[f"tag_corners_{view}"] = corners.reshape(-1)
                    row[f"tag_visible_{view}"] = visible
                    row[f"robot_pixels_{view}"] = pixels
                    row[f"occluded_fraction_{view}"] = max(0.0, occluded)
                    if view == "left" and config.depth and bag is not None:
                        depth_left = np.where(np.isfinite(render.depth), render.depth, np.nan).astype(np.float32)

                if bag is not None:
                    recv = stamp + config.image_latency_ns + int(timing_rng.integers(0, 5_000_000))
                    _write_frame_messages(
                        bag, config, stamp, recv, images, depth_left, rig, (P_left, P_right), joint_names, setup.q
                    )

                truth["frame_index"].append(i)
                truth["stamp_ns"].append(stamp)
                truth["phase"].append(plan.phase[i])
                truth["T_cam_base"].append(T_cam_base)
                truth["T_cam_tag"].append(T_cam_base @ scene.T_base_tag)
                truth["T_world_cam"].append(T_world_cam["left"])
                truth["T_world_base"].append(T_world_base)
                for key, value in row.items():
                    truth[key].append(value)
                if progress is not None:
                    progress(i + 1, config.frames)
            counts = dict(bag.counts) if bag is not None else {}

        write_table(
            tmp / "truth.parquet",
            "truth",
            {k: np.asarray(v) if k.startswith(("T_", "tag_corners")) else v for k, v in truth.items()},
        )
        meta = {
            "rtd_version": __version__,
            "generator": "rtd synth",
            "config": config.to_dict(),
            "name": name,
            "bag": name if config.images else None,
            "images": config.images,
            "mask_edge_bias_px": edge_bias,
            "mask_resolution": list(config.mask.resolution or (config.width, config.height)),
            "structures": [
                {"kind": st.kind, "radius_m": st.radius_m, "centre_line_base": st.centre_line.tolist()}
                for st in structures
            ],
            "motion_peaks": plan.peaks(config.fps),
            "robot": robot.describe(),
            "joint_names": list(robot.joint_names),
            "joint_positions_rad": setup.q.tolist(),
            "cart_height_m": setup.cart_height_m,
            "T_ee_tag": T_ee_tag.tolist(),
            "T_right_left": rig.T_right_left.tolist(),
            "cameras": {
                view: {
                    "width": c.width,
                    "height": c.height,
                    "K": c.K.tolist(),
                    "D": c.D.tolist(),
                    "distortion_model": c.distortion_model,
                    "frame_id": c.frame_id,
                }
                for view, c in cams.items()
            },
            "message_counts": counts,
            "phases": {p: plan.phase.count(p) for p in dict.fromkeys(plan.phase)},
            "files": {
                "masks": "masks/{view}/{frame_index:06d}.png",
                "silhouettes": "silhouettes/{view}/{frame_index:06d}.png",
                "truth": "truth.parquet",
            },
        }
        write_sidecar(tmp / "synth.json", meta, "synth")
    visible = np.mean(np.asarray(truth["tag_visible_left"]) & np.asarray(truth["tag_visible_right"]))
    return SynthResult(
        out_dir=out_dir,
        bag_path=out_dir / name if config.images else None,
        truth_path=out_dir / "truth.parquet",
        n_frames=config.frames,
        message_counts=counts,
        tag_visible_fraction=float(visible),
        seconds=time.perf_counter() - t_start,
    )
