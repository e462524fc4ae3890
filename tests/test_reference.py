"""``rtd reference``: detectors (corner order, pixel convention), stereo PnP, outliers, labels, T_ee_tag.

Synthetic data is generated twice per session at most: a 960x540 sequence for the fast tests and a
1920x1080 one (``slow``) for the accuracy figures, both seed 3 (tag 1.46–1.72 m from the camera).
"""

from __future__ import annotations

import csv
import functools
import json
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from robotrack_data.camera import PinholeCamera, StereoRig, zed2i_like
from robotrack_data.errors import OutputExistsError, RtdError
from robotrack_data.frames import StereoFrame
from robotrack_data.geometry import axis_angle_to_matrix, invert, make_T, rotation_angle_deg
from robotrack_data.reference import (
    ReferenceError,
    TagParams,
    available_detectors,
    compute_reference,
    estimate_T_ee_tag,
    estimate_tag_pose,
    ippe_candidates,
    make_detector,
    read_reference,
    read_T_ee_tag,
    tag_object_points,
    validate_labels,
    write_reference,
    write_T_ee_tag,
)
from robotrack_data.robot import load_robot
from robotrack_data.synth import SynthConfig, TagSpec, synthesize
from robotrack_data.synth import tag_object_points as synth_tag_object_points
from robotrack_data.tables import column_matrices, column_vectors, load_schema, read_table

SEED = 3
N_FRAMES = 20


# ------------------------------------------------------------------------------------------------
# loading a synth sequence (the ingest stage's reader does not exist yet)


@dataclass(frozen=True)
class SynthSequence:
    frames: list[StereoFrame]
    rig: StereoRig
    truth: object  # pyarrow.Table (schemas/truth.json)
    meta: dict
    tag: TagParams

    @property
    def T_cam_tag(self) -> np.ndarray:
        return column_matrices(self.truth, "T_cam_tag")

    def corners(self, view: str) -> np.ndarray:
        return column_vectors(self.truth, f"tag_corners_{view}").reshape(-1, 4, 2)

    def visible(self, view: str) -> np.ndarray:
        return np.asarray(self.truth.column(f"tag_visible_{view}").to_pylist())


def load_synth_sequence(out_dir: Path) -> SynthSequence:
    """StereoFrames (bgra8 -> BGR) from the synth bag, the rig from synth.json, and the truth table."""
    meta = json.loads((out_dir / "synth.json").read_text())
    topics = meta["config"]["topics"]
    views = {topics["left_image"]: "left", topics["right_image"]: "right"}
    images: dict[str, list[np.ndarray]] = {"left": [], "right": []}
    stamps: list[int] = []
    ts = get_typestore(Stores.ROS2_HUMBLE)
    with AnyReader([out_dir / meta["bag"]], default_typestore=ts) as reader:
        conns = [c for c in reader.connections if c.topic in views]
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            assert msg.encoding == "bgra8"
            bgra = np.asarray(msg.data, dtype=np.uint8).reshape(msg.height, msg.width, 4)
            view = views[conn.topic]
            images[view].append(cv2.cvtColor(bgra, cv2.COLOR_BGRA2BGR))
            if view == "left":
                stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
    cams = meta["cameras"]
    rig = zed2i_like(cams["left"]["width"], cams["left"]["height"])
    np.testing.assert_allclose(rig.left.K, cams["left"]["K"])
    np.testing.assert_allclose(rig.right.K, cams["right"]["K"])
    np.testing.assert_allclose(rig.T_right_left, meta["T_right_left"])
    frames = [
        StereoFrame(i, s, l, r) for i, (s, l, r) in enumerate(zip(stamps, images["left"], images["right"], strict=True))
    ]
    tag = meta["config"]["tag"]
    truth = read_table(out_dir / "truth.parquet", "truth")
    return SynthSequence(frames, rig, truth, meta, TagParams(tag["family"], tag["tag_id"], tag["size_m"]))


@pytest.fixture(scope="session")
def seq540(tmp_path_factory: pytest.TempPathFactory) -> SynthSequence:
    out = tmp_path_factory.mktemp("reference") / "seq540"
    synthesize(out, SynthConfig(frames=N_FRAMES, width=960, height=540, seed=SEED))
    return load_synth_sequence(out)


@pytest.fixture(scope="session")
def seq1080(tmp_path_factory: pytest.TempPathFactory) -> SynthSequence:
    out = tmp_path_factory.mktemp("reference") / "seq1080"
    synthesize(out, SynthConfig(frames=N_FRAMES, width=1920, height=1080, seed=SEED))
    return load_synth_sequence(out)


@pytest.fixture(scope="session")
def ref540(seq540: SynthSequence):
    return compute_reference(seq540.frames, seq540.rig, seq540.tag)


@pytest.fixture(scope="session")
def ref1080(seq1080: SynthSequence):
    return compute_reference(seq1080.frames, seq1080.rig, seq1080.tag)


def pose_errors(T_est: np.ndarray, T_true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position error (mm) and geodesic rotation error (deg) per frame."""
    pos = np.linalg.norm(T_est[:, :3, 3] - T_true[:, :3, 3], axis=1) * 1000.0
    return pos, rotation_angle_deg(T_est[:, :3, :3], T_true[:, :3, :3])


def accuracy(seq: SynthSequence, result) -> dict[str, float]:
    pos, rot = pose_errors(result.T_cam_tag, seq.T_cam_tag)
    valid = result.columns["valid"]
    out = {
        "position_median_mm": float(np.median(pos[valid])),
        "position_p95_mm": float(np.percentile(pos[valid], 95)),
        "rotation_median_deg": float(np.median(rot[valid])),
    }
    for view in ("left", "right"):
        visible = seq.visible(view)
        out[f"detection_rate_{view}"] = float(np.mean(result.columns[f"detected_{view}"][visible]))
    return out


# ------------------------------------------------------------------------------------------------
# a tag rendered here at arbitrary poses (exact anti-aliased edges by super-sampling the tag plane)


def render_tag(
    camera: PinholeCamera, T_cam_tag: np.ndarray, spec: TagSpec, supersample: int = 8, blur_px: float = 0.8
) -> np.ndarray:
    """(H, W) uint8: a grey background, the white plate and the printed marker, OpenCV pixel convention.

    Each pixel near the plate averages ``supersample**2`` rays through the tag plane; a Gaussian blur of
    ``blur_px`` (a lens) follows, as edge-based corner refinement needs more than a one-pixel step.
    """
    h, w = camera.height, camera.width
    plate = tag_object_points(spec.plate_size_m) @ T_cam_tag[:3, :3].T + T_cam_tag[:3, 3]
    box = camera.project(plate)
    u0, v0 = np.maximum(np.floor(box.min(axis=0)).astype(int) - 2, 0)
    u1, v1 = np.minimum(np.ceil(box.max(axis=0)).astype(int) + 3, [w, h])
    offsets = (np.arange(supersample) + 0.5) / supersample - 0.5
    ox, oy = np.meshgrid(offsets, offsets)
    vs, us = np.mgrid[v0:v1, u0:u1]
    u = us.reshape(-1, 1) + ox.reshape(1, -1)
    v = vs.reshape(-1, 1) + oy.reshape(1, -1)
    d = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u)], axis=-1)
    origin, x_axis, y_axis, normal = T_cam_tag[:3, 3], T_cam_tag[:3, 0], T_cam_tag[:3, 1], T_cam_tag[:3, 2]
    t = (origin @ normal) / (d @ normal)
    p = d * t[..., None] - origin
    x, y = p @ x_axis, p @ y_axis
    on_plate = (np.abs(x) <= spec.plate_size_m / 2) & (np.abs(y) <= spec.plate_size_m / 2) & (t > 0)
    value = np.where(on_plate, 0.04 + 0.88 * spec.intensity(x, y), 0.45)
    image = np.full((h, w), 0.45, dtype=np.float32)
    image[v0:v1, u0:u1] = value.mean(axis=1).reshape(v1 - v0, u1 - u0)
    image = cv2.GaussianBlur(image, (0, 0), blur_px)
    return np.clip(image * 255.0 + 0.5, 0, 255).astype(np.uint8)


@functools.cache
def _rendered(yaw_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """A rendered tag (tilted 25°, 0.32 m away, ~100 px) and its true corners (4, 2), per in-plane yaw."""
    camera = PinholeCamera(480, 360, np.array([[520.0, 0, 239.5], [0, 520.0, 179.5], [0, 0, 1]]))
    spec = TagSpec()
    T_cam_tag = _tag_pose(yaw_deg, tilt_deg=25.0, distance_m=0.32)
    truth = camera.project(tag_object_points(spec.size_m) @ T_cam_tag[:3, :3].T + T_cam_tag[:3, 3])
    return render_tag(camera, T_cam_tag, spec), truth


def _tag_pose(yaw_deg: float, tilt_deg: float, distance_m: float) -> np.ndarray:
    """The tag facing the camera (z towards it), rotated in-plane by ``yaw`` and tilted about x."""
    facing = np.diag([1.0, -1.0, -1.0])  # tag x right, y up, z towards the camera
    R = (
        axis_angle_to_matrix(np.array([np.deg2rad(tilt_deg), 0.0, 0.0]))
        @ facing
        @ axis_angle_to_matrix(np.array([0.0, 0.0, np.deg2rad(yaw_deg)]))
    )
    return make_T(R, np.array([0.01, -0.015, distance_m]))


DETECTOR_CONFIGS = {
    "pupil": ("pupil", {}),
    "opencv": ("opencv", {}),
    "opencv-subpix": ("opencv", {"refine_edges": False}),
}


@pytest.mark.parametrize("config", list(DETECTOR_CONFIGS))
@pytest.mark.parametrize("yaw_deg", [10.0, 100.0, 190.0, 280.0, 33.0])  # all four in-plane orientations
def test_corner_order_and_pixel_convention_on_rendered_tag(config, yaw_deg):
    """Detected corner k is truth corner k (same index, no matching) to 0.5 px, and no global offset.

    (Edges exactly parallel to the pixel grid are avoided: pupil's edge refinement is then ~0.13 px off.)
    """
    gray, truth = _rendered(yaw_deg)
    name, options = DETECTOR_CONFIGS[config]
    dets = [d for d in make_detector(name, TagParams(), **options).detect(gray) if d.tag_id == 0]
    assert len(dets) == 1
    err = dets[0].corners - truth
    assert np.all(np.linalg.norm(err, axis=1) < 0.5), err
    # a pixel-convention slip would shift all four corners the same way: +-0.5 px in u and v
    assert np.all(np.abs(err.mean(axis=0)) < 0.1), err.mean(axis=0)
    if config in ("pupil", "opencv"):  # the sub-pixel edge fits
        assert np.all(np.linalg.norm(err, axis=1) < 0.15), err


def test_canonical_corners_match_synth_tag_frame():
    np.testing.assert_array_equal(tag_object_points(0.06), synth_tag_object_points(0.06))
    assert set(available_detectors()) >= {"pupil", "opencv"}


@pytest.mark.slow
@pytest.mark.parametrize("config", list(DETECTOR_CONFIGS))
def test_detectors_agree_with_synth_truth_corners(seq540, config):
    """Same index, no matching, on the rendered synth frames: corner k within 0.5 px of truth corner k."""
    name, options = DETECTOR_CONFIGS[config]
    det = make_detector(name, seq540.tag, **options)
    for i in (0, N_FRAMES // 2, N_FRAMES - 1):
        for view in ("left", "right"):
            image = getattr(seq540.frames[i], view)
            found = [d for d in det.detect(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)) if d.tag_id == 0]
            assert len(found) == 1
            err = np.linalg.norm(found[0].corners - seq540.corners(view)[i], axis=1)
            assert np.all(err < 0.5), (i, view, err)


# ------------------------------------------------------------------------------------------------
# the stage on synthetic sequences


@pytest.mark.slow
def test_detection_rate_and_accuracy_540p(seq540, ref540, record_testsuite_property):
    cols = ref540.columns
    for view in ("left", "right"):
        visible = seq540.visible(view)
        assert visible.sum() >= N_FRAMES - 2
        assert np.mean(cols[f"detected_{view}"][visible]) >= 0.98
        assert np.all(np.isfinite(cols[f"tag_corners_{view}"][cols[f"detected_{view}"]]))
        # the default (opencv) reports neither a decision margin nor corrected bits: NaN and -1
        assert np.all(cols[f"hamming_{view}"] == -1) and np.all(np.isnan(cols[f"decision_margin_{view}"]))
    pupil = compute_reference(seq540.frames[:3], seq540.rig, seq540.tag, detector="pupil").columns
    for view in ("left", "right"):
        assert np.all(pupil[f"detected_{view}"])
        assert np.all(pupil[f"hamming_{view}"] >= 0) and np.all(pupil[f"decision_margin_{view}"] > 0)
    summary = ref540.summary.to_dict()
    assert summary["pose_methods"]["stereo"] == N_FRAMES and summary["valid"] == N_FRAMES
    assert summary["detection_rate"]["stereo"] == 1.0
    figures = accuracy(seq540, ref540)
    for key, value in figures.items():
        record_testsuite_property(f"540p_{key}", round(value, 4))  # reported, not asserted beyond sanity
    assert figures["position_median_mm"] < 10.0


@pytest.mark.slow
def test_accuracy_1080p(seq1080, ref1080, record_testsuite_property):
    figures = accuracy(seq1080, ref1080)
    for key, value in figures.items():
        record_testsuite_property(f"1080p_{key}", round(value, 4))
    assert figures["detection_rate_left"] >= 0.98 and figures["detection_rate_right"] >= 0.98
    assert figures["position_median_mm"] <= 2.0
    assert figures["position_p95_mm"] <= 5.0
    assert figures["rotation_median_deg"] <= 0.3
    assert ref1080.summary.pose_methods["stereo"] == N_FRAMES
    assert not np.any(ref1080.columns["outlier"])
    assert np.nanmax(ref1080.columns["reproj_rms_left_px"]) < 0.5
    assert np.nanmax(ref1080.columns["row_disparity_px"]) < 0.5


@pytest.mark.slow
def test_T_ee_tag_from_rendered_images(seq1080, ref1080):
    """The real pipeline: stereo-PnP T_cam_tag on rendered 1080p frames, truth T_cam_base, FK."""
    robot = load_robot(seq1080.meta["config"]["robot"])
    T_base_ee = robot.T_base_ee(np.asarray(seq1080.meta["joint_positions_rad"]))
    valid = ref1080.columns["valid"]
    assert valid.sum() == N_FRAMES
    T_cam_base = column_matrices(seq1080.truth, "T_cam_base")[valid]
    T_ee_tag, fit = estimate_T_ee_tag(ref1080.T_cam_tag[valid], T_cam_base, T_base_ee, size_m=seq1080.tag.size_m)
    T_true = np.asarray(seq1080.meta["T_ee_tag"])
    assert np.linalg.norm(T_ee_tag[:3, 3] - T_true[:3, 3]) < 1e-3
    assert rotation_angle_deg(T_ee_tag[:3, :3], T_true[:3, :3]) < 0.2
    assert fit.n_frames == N_FRAMES and fit.to_dict()["position_error_mm"]["median"] < 2.0


def test_jobs_are_deterministic_and_report_progress(seq540, ref540):
    calls = []
    frames = seq540.frames[:6]
    threaded = compute_reference(frames, seq540.rig, seq540.tag, jobs=2, progress=lambda d, t: calls.append((d, t)))
    assert calls == [(k, 6) for k in range(1, 7)]
    for name, values in threaded.columns.items():
        expected = ref540.columns[name][:6]
        if isinstance(values, list):
            assert values == list(expected), name
        else:
            np.testing.assert_array_equal(values, expected, err_msg=name)
    # a lazy iterator (no length) works too; total is then None
    calls.clear()
    compute_reference(iter(frames[:2]), seq540.rig, seq540.tag, jobs=2, progress=lambda d, t: calls.append((d, t)))
    assert calls == [(1, None), (2, None)]


def _shift_rows(image: np.ndarray, rows: int) -> np.ndarray:
    out = np.empty_like(image)
    out[rows:] = image[:-rows]
    out[:rows] = image[:1]
    return out


def test_outliers_epipolar_none_and_monocular(seq540, ref540):
    f0 = seq540.frames[0]
    blank = np.full_like(f0.left, 128)
    frames = [
        StereoFrame(100, f0.stamp_ns, f0.left, _shift_rows(f0.right, 5)),  # wrong match: epipolar
        StereoFrame(101, f0.stamp_ns, blank, blank),  # no tag at all
        StereoFrame(102, f0.stamp_ns, f0.left, blank),  # left only
        StereoFrame(103, f0.stamp_ns, blank, f0.right),  # right only
    ]
    res = compute_reference(frames, seq540.rig, seq540.tag)
    cols = res.columns
    assert cols["pose_method"] == ["stereo", "none", "left", "right"]
    assert cols["outlier"][0] and "epipolar" in cols["outlier_reason"][0].split(";")
    assert cols["row_disparity_px"][0] == pytest.approx(5.0, abs=0.3)
    assert not cols["valid"][0]
    # no detection: identity pose, NaN corners, not valid, not an outlier
    np.testing.assert_array_equal(cols["T_cam_tag"][1], np.eye(4))
    assert np.all(np.isnan(cols["tag_corners_left"][1])) and np.isnan(cols["row_disparity_px"][1])
    assert not cols["valid"][1] and not cols["outlier"][1] and cols["outlier_reason"][1] == ""
    assert cols["hamming_left"][1] == -1 and np.isnan(cols["decision_margin_left"][1])
    # monocular fallbacks: valid, a few mm from truth (depth from the tag's size alone)
    pos, rot = pose_errors(res.T_cam_tag[2:], seq540.T_cam_tag[[0, 0]])
    assert np.all(cols["valid"][2:]) and np.all(pos < 25.0) and np.all(rot < 3.0)
    assert np.isnan(cols["reproj_rms_right_px"][2]) and np.isnan(cols["reproj_rms_left_px"][3])
    summary = res.summary.to_dict()
    assert summary["pose_methods"] == {"stereo": 1, "left": 1, "right": 1, "none": 1}
    assert summary["outlier_reasons"]["epipolar"] == 1 and summary["outliers"] == 1
    assert summary["detected"] == {"left": 2, "right": 2, "stereo": 1}
    # the stereo estimate of the clean frame is an inlier
    assert ref540.columns["outlier_reason"][0] == ""


def test_write_and_read_reference(tmp_path, ref540, seq540):
    path = write_reference(tmp_path / "reference.parquet", ref540)
    table = read_reference(path)
    assert table.num_rows == N_FRAMES
    np.testing.assert_array_equal(column_matrices(table, "T_cam_tag"), ref540.T_cam_tag)
    assert table.schema.metadata[b"rtd_schema_version"] == b"1.0.0"
    with pytest.raises(OutputExistsError):
        write_reference(path, ref540)
    # a table with a 'none' frame (identity pose, NaN corners) validates as well
    f0 = seq540.frames[0]
    blank = StereoFrame(0, 0, np.zeros_like(f0.left), np.zeros_like(f0.right))
    write_reference(path, compute_reference([blank], seq540.rig, TagSpec()), force=True)  # a synth TagSpec works
    assert read_reference(path).column("pose_method").to_pylist() == ["none"]
    assert load_schema("reference").version == "1.0.0"
    empty = compute_reference([], seq540.rig, seq540.tag)  # an empty input is an empty table
    assert empty.n_frames == 0 and empty.summary.to_dict()["detection_rate"]["stereo"] is None
    write_reference(path, empty, force=True)
    assert read_reference(path).num_rows == 0


# ------------------------------------------------------------------------------------------------
# hand labels


def _write_labels(path: Path, rows: list[tuple]) -> Path:
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["frame_index", "view", "corner", "u", "v"])
        writer.writerows(rows)
    return path


def test_validate_labels(tmp_path, seq540, ref540):
    rows = []
    for i in range(0, N_FRAMES, 2):
        for view in ("left", "right"):
            for k, (u, v) in enumerate(seq540.corners(view)[i]):
                rows.append((i, view, k, u, v))
    labels = _write_labels(tmp_path / "labels.csv", rows)
    stats = validate_labels(ref540, labels)
    assert stats.n_frames == N_FRAMES // 2 and stats.all.count == len(rows) and stats.all.missing == 0
    assert stats.per_view["left"].count == len(rows) // 2
    assert stats.all.median_px < 0.1 and stats.all.max_px < 0.5
    d = stats.to_dict()
    assert set(d["per_view"]) == {"left", "right"} and d["all"]["p95_px"] >= d["all"]["median_px"]
    # the same labels from a tool with (0, 0) at the image corner, and read from a written table
    corner = _write_labels(tmp_path / "corner.csv", [(i, v, k, u + 0.5, y + 0.5) for i, v, k, u, y in rows])
    written = write_reference(tmp_path / "reference.parquet", ref540)
    assert validate_labels(written, corner, convention="corner").all.median_px == pytest.approx(stats.all.median_px)
    assert validate_labels(ref540, corner).all.median_px > 0.6  # forgetting the convention shows
    with pytest.raises(ReferenceError, match="frame 999"):
        validate_labels(ref540, _write_labels(tmp_path / "x.csv", [(999, "left", 0, 1.0, 1.0)]))
    with pytest.raises(ReferenceError, match=r"corner must be 0\.\.3"):
        validate_labels(ref540, _write_labels(tmp_path / "y.csv", [(0, "left", 4, 1.0, 1.0)]))
    with pytest.raises(ReferenceError, match="view"):
        validate_labels(ref540, _write_labels(tmp_path / "z.csv", [(0, "top", 0, 1.0, 1.0)]))
    (tmp_path / "bad.csv").write_text("frame,u,v\n0,1,2\n")
    with pytest.raises(ReferenceError, match="lacks column"):
        validate_labels(ref540, tmp_path / "bad.csv")


# ------------------------------------------------------------------------------------------------
# stereo PnP and T_ee_tag on exact synthetic observations


def _distorted_rig() -> StereoRig:
    K = np.array([[900.0, 0, 630.0], [0, 905.0, 355.0], [0, 0, 1]])
    D = np.array([-0.12, 0.03, 0.0008, -0.0005, 0.002])
    R = axis_angle_to_matrix(np.array([0.01, -0.03, 0.005]))
    T_right_left = make_T(R, np.array([-0.12, 0.002, 0.001]))
    return StereoRig(
        PinholeCamera(1280, 720, K, D), PinholeCamera(1280, 720, K * [[1.01], [1.0], [1]], D * 0.8), T_right_left
    )


def _observe(rig: StereoRig, T_cam_tag: np.ndarray, size_m: float, noise_px: float, rng) -> tuple:
    pts = tag_object_points(size_m) @ T_cam_tag[:3, :3].T + T_cam_tag[:3, 3]
    left = rig.left.project(pts) + rng.normal(0, noise_px, (4, 2))
    pr = pts @ rig.T_right_left[:3, :3].T + rig.T_right_left[:3, 3]
    return left, rig.right.project(pr) + rng.normal(0, noise_px, (4, 2))


def test_stereo_pnp_with_distortion_and_frontal_ambiguity():
    rng = np.random.default_rng(0)
    rig = _distorted_rig()
    for yaw in (0.0, 40.0, 200.0):
        T = _tag_pose(yaw, tilt_deg=3.0, distance_m=1.6)  # nearly frontal: two IPPE solutions
        left, right = _observe(rig, T, 0.06, 0.0, rng)
        assert len(ippe_candidates(left, rig.left, 0.06)) == 2
        est = estimate_tag_pose(rig, left, right, 0.06)
        assert est.method == "stereo" and est.converged
        assert np.linalg.norm(est.T_cam_tag[:3, 3] - T[:3, 3]) < 1e-6
        assert rotation_angle_deg(est.T_cam_tag[:3, :3], T[:3, :3]) < 1e-4
        assert max(est.reproj_rms_px.values()) < 1e-6
        # with noise, and each monocular fallback
        left, right = _observe(rig, T, 0.06, 0.05, rng)
        for args, method in (((left, right), "stereo"), ((left, None), "left"), ((None, right), "right")):
            est = estimate_tag_pose(rig, *args, 0.06, loss="huber", f_scale_px=1.0)
            assert est.method == method
            tol = 0.002 if method == "stereo" else 0.02
            assert np.linalg.norm(est.T_cam_tag[:3, 3] - T[:3, 3]) < tol
    assert estimate_tag_pose(rig, None, None, 0.06) is None


def _noisy_pose(T: np.ndarray, rng, pos_sigma_m: float, rot_sigma_rad: float) -> np.ndarray:
    noise = make_T(axis_angle_to_matrix(rng.normal(0, rot_sigma_rad, 3)), rng.normal(0, pos_sigma_m, 3))
    return T @ noise


def test_estimate_T_ee_tag_from_noisy_poses(tmp_path):
    rng = np.random.default_rng(7)
    n = 20
    T_ee_tag = make_T(axis_angle_to_matrix(np.array([0.1, -0.2, 1.3])), np.array([0.01, -0.02, 0.05]))
    T_cam_base = np.stack([_noisy_pose(make_T(np.eye(3), [0.1, 0.2, 1.8]), rng, 0.2, 0.3) for _ in range(n)])
    T_base_ee = np.stack([_noisy_pose(make_T(np.eye(3), [0.3, 0.0, 0.8]), rng, 0.2, 0.8) for _ in range(n)])
    T_cam_tag = np.stack([_noisy_pose(T_cam_base[i] @ T_base_ee[i] @ T_ee_tag, rng, 0.001, 0.003) for i in range(n)])
    T_cam_tag[3] = _noisy_pose(T_cam_tag[3], rng, 0.05, 0.3)  # a gross outlier
    est, fit = estimate_T_ee_tag(T_cam_tag, T_cam_base, T_base_ee, robust=True)
    assert np.linalg.norm(est[:3, 3] - T_ee_tag[:3, 3]) < 1e-3
    assert rotation_angle_deg(est[:3, :3], T_ee_tag[:3, :3]) < 0.2
    assert not fit.inliers[3] and fit.inliers.sum() == n - 1
    plain, _ = estimate_T_ee_tag(T_cam_tag, T_cam_base, T_base_ee, robust=False)
    assert np.linalg.norm(plain[:3, 3] - T_ee_tag[:3, 3]) > np.linalg.norm(est[:3, 3] - T_ee_tag[:3, 3])
    path = write_T_ee_tag(tmp_path / "T_ee_tag.json", est, fit)
    np.testing.assert_allclose(read_T_ee_tag(path), est, atol=1e-12)
    doc = json.loads(path.read_text())
    assert len(doc["T_ee_tag"]) == 4 and doc["residuals"]["n_frames"] == n
    with pytest.raises(OutputExistsError):
        write_T_ee_tag(path, est)
    with pytest.raises(ReferenceError, match="shape"):
        estimate_T_ee_tag(T_cam_tag[:, :3], T_cam_base, T_base_ee)
    with pytest.raises(ReferenceError, match="poses"):
        estimate_T_ee_tag(T_cam_tag, T_cam_base[:5], T_base_ee)
    bad = T_cam_tag.copy()
    bad[0, 0, 0] = math.nan
    with pytest.raises(ReferenceError, match="non-finite"):
        estimate_T_ee_tag(bad, T_cam_base, T_base_ee)
    (tmp_path / "x.json").write_text('{"T_cam_base": []}')
    with pytest.raises(ReferenceError, match="T_ee_tag"):
        read_T_ee_tag(tmp_path / "x.json")
    # a static camera and a fixed robot pose may be given once for all frames
    single, _ = estimate_T_ee_tag(T_cam_tag[:1], T_cam_base[0], T_base_ee[0])
    np.testing.assert_allclose(single, invert(T_cam_base[0] @ T_base_ee[0]) @ T_cam_tag[0], atol=1e-9)


# ------------------------------------------------------------------------------------------------
# bad input


def test_bad_inputs_raise_reference_errors(seq540):
    rig, frames = seq540.rig, seq540.frames[:1]
    assert issubclass(ReferenceError, RtdError)
    cases = [
        (dict(spec={"family": "tag36h11", "tag_id": 0, "size_m": 0.0}), "size"),
        (dict(spec={"family": "tag36h11", "tag_id": 0, "size_m": -0.06}), "size"),
        (dict(spec={"family": "tag99h1", "tag_id": 0, "size_m": 0.06}), "unknown tag family"),
        (dict(spec={"family": "tag36h11", "tag_id": 5000, "size_m": 0.06}), "tag id"),
        (dict(spec={"size_m": 0.06}), "family"),
        (dict(detector="yolo"), "unknown detector 'yolo'"),
        (dict(detector_options={"quad_decimate": 0.5}), "quad_decimate"),
        (dict(detector_options={"bogus": 1}), "unknown option"),
        (dict(detector="opencv", detector_options={"corner_refinement": "magic"}), "corner_refinement"),
        (dict(jobs=0), "jobs"),
        (dict(max_reproj_px=-1.0), "max_reproj_px"),
        (dict(loss="cauchy2"), "loss"),
    ]
    for kwargs, message in cases:
        spec = kwargs.pop("spec", seq540.tag)
        with pytest.raises(ReferenceError, match=message):
            compute_reference(frames, rig, spec, **kwargs)
    with pytest.raises(ReferenceError, match="rig's camera"):
        compute_reference(frames, zed2i_like(640, 360), seq540.tag)
    twice = [frames[0], frames[0]]
    with pytest.raises(ReferenceError, match="twice"):
        compute_reference(twice, rig, seq540.tag)
    with pytest.raises(ReferenceError, match="grayscale"):
        make_detector("pupil", seq540.tag).detect(np.zeros((10, 10, 3), np.uint8))


def test_pupil_detector_lifecycle_and_options():
    """The wrapper frees pupil's native detector in the right order (pupil 1.0.4's own __del__ does not)."""
    gray, truth = _rendered(33.0)
    det = make_detector("pupil", TagParams(), decode_sharpening=0.25)
    assert det._detector.tag_detector_ptr.contents.decode_sharpening == 0.25  # pupil itself stores int(0.25)
    for _ in range(3):  # create, use and free repeatedly
        other = make_detector("pupil", TagParams())
        assert len(other.detect(gray)) == 1
        other.close()
        other.close()
    with pytest.raises(ReferenceError, match="closed"):
        other.detect(gray)
    assert np.allclose(det.detect(gray)[0].corners, truth, atol=0.15)
