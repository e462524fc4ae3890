"""``rtd synth``: real ROS 2 bags that read back, consistent ground truth, detectable tags, determinism."""

from __future__ import annotations

import functools
import hashlib
import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from rosbags.highlevel import AnyReader
from rosbags.interfaces import QosDurability
from rosbags.typesys import Stores, get_typestore

from robotrack_data.cli.main import cli
from robotrack_data.errors import OutputExistsError, SynthError
from robotrack_data.geometry import invert
from robotrack_data.robot import load_robot
from robotrack_data.synth import SynthConfig, Topics, synthesize
from robotrack_data.synth.motion import phase_lengths
from robotrack_data.tables import column_matrices, column_vectors, read_table

TOPICS = Topics()


def _read_bag(path: Path) -> dict[str, list]:
    ts = get_typestore(Stores.ROS2_HUMBLE)
    out: dict[str, list] = {}
    with AnyReader([path], default_typestore=ts) as reader:
        for conn, stamp, raw in reader.messages():
            out.setdefault(conn.topic, []).append((conn, stamp, reader.deserialize(raw, conn.msgtype)))
    return out


def _image(msg) -> np.ndarray:
    return np.asarray(msg.data, dtype=np.uint8).reshape(msg.height, msg.width, -1)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_bag_reads_back_with_anyreader(tmp_path, storage):
    config = SynthConfig(frames=10, width=320, height=180, seed=1, storage=storage, depth=True)
    result = synthesize(tmp_path / "seq", config)
    msgs = _read_bag(result.bag_path)
    types = {topic: entries[0][0].msgtype for topic, entries in msgs.items()}
    assert types == {
        TOPICS.left_image: "sensor_msgs/msg/Image",
        TOPICS.right_image: "sensor_msgs/msg/Image",
        TOPICS.left_info: "sensor_msgs/msg/CameraInfo",
        TOPICS.right_info: "sensor_msgs/msg/CameraInfo",
        TOPICS.depth: "sensor_msgs/msg/Image",
        TOPICS.joints: "sensor_msgs/msg/JointState",
        TOPICS.tf_static: "tf2_msgs/msg/TFMessage",
    }
    counts = {topic: len(entries) for topic, entries in msgs.items()}
    assert counts[TOPICS.left_image] == counts[TOPICS.right_image] == 10
    assert counts[TOPICS.left_info] == counts[TOPICS.right_info] == counts[TOPICS.depth] == 10
    assert counts[TOPICS.joints] == 100, "joint states at 100 Hz for 10 frames at 10 Hz"
    assert counts[TOPICS.tf_static] == 1
    assert counts == result.message_counts

    conn = msgs[TOPICS.tf_static][0][0]
    assert conn.ext.offered_qos_profiles[0].durability == QosDurability.TRANSIENT_LOCAL
    tf = msgs[TOPICS.tf_static][0][2].transforms[0]
    assert (tf.header.frame_id, tf.child_frame_id) == (
        "zed_left_camera_optical_frame",
        "zed_right_camera_optical_frame",
    )
    assert tf.transform.translation.x == pytest.approx(0.12), "tf holds T_left_right: right is +x of left"

    left, right = msgs[TOPICS.left_image], msgs[TOPICS.right_image]
    for (_, _, lm), (_, _, rm) in zip(left, right, strict=True):
        assert lm.encoding == "bgra8" and (lm.width, lm.height) == (320, 180)
        assert (lm.header.stamp.sec, lm.header.stamp.nanosec) == (rm.header.stamp.sec, rm.header.stamp.nanosec)
        assert _image(lm).shape == (180, 320, 4)
    info_r = msgs[TOPICS.right_info][0][2]
    fx = info_r.k[0]
    assert info_r.p[3] == pytest.approx(-fx * 0.12)
    assert info_r.distortion_model == "plumb_bob" and np.all(info_r.d == 0)

    depth = msgs[TOPICS.depth][0][2]
    assert depth.encoding == "32FC1"
    z = np.frombuffer(np.asarray(depth.data, dtype=np.uint8).tobytes(), dtype=np.float32).reshape(180, 320)
    assert np.nanmin(z) > 0.3 and np.nanmax(z) < 20

    joints = msgs[TOPICS.joints]
    names = list(joints[0][2].name)
    assert names == [f"lbr_A{i}" for i in range(1, 8)]
    positions = np.array([m.position for _, _, m in joints])
    assert np.all(positions == positions[0]), "joints are fixed during a sequence"
    stamps = [stamp for _, stamp, _ in joints]
    assert stamps == sorted(stamps)


def test_truth_is_consistent(synth_small):
    result, config = synth_small
    truth = read_table(result.truth_path, "truth")
    assert truth.num_rows == config.frames
    T_cam_base = column_matrices(truth, "T_cam_base")
    T_world_cam = column_matrices(truth, "T_world_cam")
    T_world_base = column_matrices(truth, "T_world_base")
    np.testing.assert_allclose(T_cam_base, invert(T_world_cam) @ T_world_base, atol=1e-12)

    meta = json.loads((result.out_dir / "synth.json").read_text())
    T_ee_tag = np.array(meta["T_ee_tag"])
    robot = load_robot("med7")
    q = np.array(meta["joint_positions_rad"])
    np.testing.assert_allclose(
        column_matrices(truth, "T_cam_tag"), T_cam_base @ robot.T_base_ee(q) @ T_ee_tag, atol=1e-12
    )

    phases = truth.column("phase").to_pylist()
    n_static, *_ = phase_lengths(config.frames)
    assert phases[:n_static] == ["static_start"] * n_static
    assert phases[-n_static:] == ["static_end"] * n_static
    assert "fast" in phases and "slow" in phases
    start = T_cam_base[:n_static]
    assert np.all(start == start[0]), "the start is static"
    assert not np.allclose(T_cam_base[0], T_cam_base[-1]), "the robot moved between the static ends"

    for view in ("left", "right"):
        masks = sorted((result.out_dir / "masks" / view).glob("*.png"))
        sils = sorted((result.out_dir / "silhouettes" / view).glob("*.png"))
        assert [p.name for p in masks] == [f"{i:06d}.png" for i in range(config.frames)]
        assert len(sils) == config.frames
        pixels = truth.column(f"robot_pixels_{view}").to_pylist()
        for i in (0, config.frames // 2):
            sil = cv2.imread(str(sils[i]), cv2.IMREAD_UNCHANGED)
            mask = cv2.imread(str(masks[i]), cv2.IMREAD_UNCHANGED)
            assert sil.dtype == np.uint8 and mask.dtype == np.uint8 and mask.shape == sil.shape
            assert np.count_nonzero(sil) == pixels[i]
            robot = sil > 0
            # the noisy mask agrees with the silhouette on most pixels, but is not identical
            agree = np.mean((mask > 127) == robot)
            assert 0.9 < agree < 1.0
            assert mask[robot].mean() > 180 and mask[~robot].mean() < 20


def test_silhouette_matches_pinhole_projection(synth_small):
    """The projected robot mesh and the rendered silhouette share their bounding box (unoccluded view)."""
    result, _ = synth_small
    truth = read_table(result.truth_path, "truth")
    meta = json.loads((result.out_dir / "synth.json").read_text())
    robot = load_robot("med7")
    mesh = robot.posed_mesh(np.array(meta["joint_positions_rad"]))
    K = np.array(meta["cameras"]["left"]["K"])
    T = column_matrices(truth, "T_cam_base")[0]
    p = mesh.vertices @ T[:3, :3].T + T[:3, 3]
    uv = (p[:, :2] / p[:, 2:]) * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    sil = cv2.imread(str(result.out_dir / "silhouettes/left/000000.png"), cv2.IMREAD_UNCHANGED) > 0
    vs, us = np.nonzero(sil)
    # pixel centres inside the projection lie within [min, max] of the projected vertices, and reach it
    assert us.min() >= np.floor(uv[:, 0].min()) and us.max() <= np.ceil(uv[:, 0].max())
    assert vs.min() >= np.floor(uv[:, 1].min()) and vs.max() <= np.ceil(uv[:, 1].max())
    assert abs(us.min() - uv[:, 0].min()) < 1.5 and abs(us.max() - uv[:, 0].max()) < 1.5
    assert abs(vs.max() - uv[:, 1].max()) < 1.5


@pytest.mark.slow
def test_pupil_finds_the_rendered_tag(tmp_path):
    # through rtd's wrapper: pupil-apriltags' own Detector.__del__ can segfault (see reference/detect.py)
    from robotrack_data.reference import TagParams, make_detector

    config = SynthConfig(frames=8, width=1920, height=1080, seed=5)
    result = synthesize(tmp_path / "hd", config)
    truth = read_table(result.truth_path, "truth")
    msgs = _read_bag(result.bag_path)
    detector = make_detector("pupil", TagParams(), quad_decimate=1.0)
    checked = 0
    for view, topic in (("left", TOPICS.left_image), ("right", TOPICS.right_image)):
        corners_truth = column_vectors(truth, f"tag_corners_{view}").reshape(-1, 4, 2)
        visible = truth.column(f"tag_visible_{view}").to_pylist()
        for i, (_, _, msg) in enumerate(msgs[topic]):
            if not visible[i]:
                continue
            gray = cv2.cvtColor(_image(msg), cv2.COLOR_BGRA2GRAY)
            dets = [d for d in detector.detect(gray) if d.tag_id == 0]
            assert len(dets) == 1, f"{view} frame {i}: tag not found"
            errors = np.linalg.norm(dets[0].corners - corners_truth[i], axis=1)  # canonical order, OpenCV pixels
            assert errors.max() < 0.5, f"{view} frame {i}: corner error {errors}"
            checked += 1
    assert checked >= 12, "the tag faces the camera in most frames"


def test_same_seed_same_bytes(tmp_path):
    def digest(root: Path) -> dict[str, str]:
        return {
            str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*"))
            if p.is_file()
        }

    config = SynthConfig(frames=8, width=160, height=90, seed=11, occlusion="mild")
    a = digest(synthesize(tmp_path / "a" / "seq", config).out_dir)
    b = digest(synthesize(tmp_path / "b" / "seq", config).out_dir)
    assert a == b
    c = digest(
        synthesize(
            tmp_path / "c" / "seq", SynthConfig(frames=8, width=160, height=90, seed=12, occlusion="mild")
        ).out_dir
    )
    assert c["truth.parquet"] != a["truth.parquet"]


def test_occluders_hide_part_of_the_robot(tmp_path):
    for level in ("mild", "severe"):
        result = synthesize(
            tmp_path / level, SynthConfig(frames=10, width=320, height=180, seed=2, occlusion=level, kind="camera")
        )
        truth = read_table(result.truth_path, "truth")
        occluded = np.array(truth.column("occluded_fraction_left").to_pylist())
        assert occluded.max() > 0.01, level
        assert np.all((occluded >= 0) & (occluded < 1))


def test_bad_parameters_and_existing_output(tmp_path):
    with pytest.raises(SynthError, match="at least 8"):
        SynthConfig(frames=3)
    with pytest.raises(SynthError, match="kind"):
        SynthConfig(kind="sideways")  # type: ignore[arg-type]
    out = tmp_path / "seq"
    out.mkdir()
    with pytest.raises(OutputExistsError):
        synthesize(out, SynthConfig(frames=8, width=160, height=90))


def test_cli_writes_and_reports(tmp_path):
    runner = CliRunner()
    out = tmp_path / "cli_seq"
    res = runner.invoke(cli, ["synth", str(out), "--frames", "8", "--resolution", "160x90", "--storage", "sqlite3"])
    assert res.exit_code == 0, res.output
    assert "truth" in res.output and (out / "cli_seq" / "metadata.yaml").is_file()
    res = runner.invoke(cli, ["synth", str(out), "--frames", "8", "--resolution", "160x90"])
    assert res.exit_code == 1 and res.output.strip().startswith("error:") and "--force" in res.output
    res = runner.invoke(cli, ["synth", str(out), "--resolution", "big"])
    assert res.exit_code == 1 and "WIDTHxHEIGHT" in res.output
    res = runner.invoke(cli, ["synth", str(tmp_path / "x"), "--frames", "2"])
    assert res.exit_code == 1 and "at least 8" in res.output


def test_cli_renders_any_urdf(tmp_path, med7_dir):
    runner = CliRunner()
    urdf = str(med7_dir / "lbr_med7.urdf")
    res = runner.invoke(
        cli, ["synth", str(tmp_path / "real"), "--frames", "8", "--resolution", "160x90", "--urdf", urdf]
    )
    assert res.exit_code == 0, res.output
    meta = json.loads((tmp_path / "real" / "synth.json").read_text())
    assert meta["config"]["robot"] == urdf
    assert meta["robot"]["n_faces"] == 73020
    res = runner.invoke(cli, ["synth", str(tmp_path / "x"), "--robot", "ur5"])
    assert res.exit_code == 1 and "--urdf" in res.output


def test_mask_noise_is_coherent_over_time_on_a_still_scene():
    from robotrack_data.synth.noise import MaskNoise, segmentation_probabilities

    sil = np.zeros((270, 480), dtype=bool)
    cv2.ellipse(sil.view(np.uint8), (240, 135), (60, 100), 20, 0, 360, 1, -1)

    def soft_iou(params: MaskNoise) -> float:
        a, b = (
            segmentation_probabilities(
                sil, np.random.default_rng([1, i]), params, np.random.default_rng([1, 99])
            ).astype(np.float64)
            for i in (0, 1)
        )
        return float(np.minimum(a, b).sum() / np.maximum(a, b).sum())

    assert soft_iou(MaskNoise()) >= 0.995, "a still robot: consecutive masks nearly identical (stable regime)"
    assert soft_iou(MaskNoise(temporal_coherence=0.0)) < 0.98, "independent noise flickers"
    with pytest.raises(ValueError, match="temporal_coherence"):
        MaskNoise(temporal_coherence=1.5)


def test_mask_noise_epochs_follow_the_robots_motion():
    from robotrack_data.synth.noise import MaskEpochs, MaskNoise

    epochs = MaskEpochs(MaskNoise(refresh_shift=0.01, refresh_area=0.03))
    sil = np.zeros((100, 200), dtype=bool)
    sil[40:60, 50:70] = True
    assert [epochs.update(sil) for _ in range(3)] == [0, 0, 0], "still: one epoch"
    assert epochs.update(np.roll(sil, 1, axis=1)) == 0, "under 1 % of the diagonal"
    assert epochs.update(np.roll(sil, 4, axis=1)) == 1, "moved by 4 px (1.8 % of the diagonal)"
    grown = sil.copy()
    grown[40:61, 54:74] = True
    assert epochs.update(grown) == 2, "area changed by 5 %"
    assert epochs.update(np.zeros_like(sil)) == 2, "an empty frame keeps the epoch"


# -- segmentation noise knobs, presets, motion profiles, --masks-only ---------------------------------------


def _digest(root: Path, skip: tuple[str, ...] = ()) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.name not in skip
    }


@functools.lru_cache(maxsize=8)
def _coverage_ellipse(shape: tuple[int, int], centre, axes, angle: float, *, hard: bool, ss: int = 8) -> np.ndarray:
    """Area coverage (8x8 supersampled) of an ellipse, or its hard map (coverage ≥ 0.5, as a rasteriser gives)."""
    h, w = shape
    ys, xs = ((np.arange(n * ss) + 0.5) / ss - 0.5 for n in (h, w))
    x, y = np.meshgrid(xs - centre[0], ys - centre[1])
    c, s = np.cos(angle), np.sin(angle)
    inside = ((c * x + s * y) / axes[0]) ** 2 + ((c * y - s * x) / axes[1]) ** 2 <= 1.0
    cov = inside.reshape(h, ss, w, ss).mean(axis=(1, 3)).astype(np.float32)
    return (cov >= 0.5).astype(np.float32) if hard else cov


def _ellipse_perimeter(a: float, b: float) -> float:
    h = ((a - b) / (a + b)) ** 2
    return float(np.pi * (a + b) * (1 + 3 * h / (10 + np.sqrt(4 - 3 * h))))  # Ramanujan


def _boundary_offset(area0: float, area: float, perimeter: float) -> float:
    """How far a convex outline moved outward: Steiner's A(b) = A + P b + π b², solved for b."""
    return (-perimeter + np.sqrt(perimeter**2 + 4 * np.pi * (area - area0))) / (2 * np.pi)


ELLIPSES = [
    ((160.37, 90.21), (40.3, 40.3), 0.0),
    ((158.8, 91.6), (50.2, 27.7), 0.4),
    ((161.2, 88.9), (60.0, 15.0), 0.785),
]


@pytest.mark.parametrize("hard", [False, True], ids=["coverage", "hard"])
@pytest.mark.parametrize("bias", [-1.0, -0.5, 0.5, 1.0])
def test_edge_bias_moves_the_boundary_by_its_pixels(bias, hard):
    """A dilation (> 0) or erosion (< 0) of b px moves the boundary by b ± 0.1 px (area change / perimeter),
    on area-averaged maps (what a lower network resolution gives) and on hard, point-sampled ones."""
    from robotrack_data.synth.noise import network_view

    for centre, axes, angle in ELLIPSES:
        cov = _coverage_ellipse((180, 320), centre, axes, angle, hard=hard)
        prob = network_view(cov, None, bias)
        assert prob.dtype == np.float32 and prob.min() >= 0.0 and prob.max() <= 1.0
        moved = _boundary_offset(float(cov.sum()), float(prob.sum()), _ellipse_perimeter(*axes))
        assert moved == pytest.approx(bias, abs=0.1), (axes, angle)
    np.testing.assert_array_equal(network_view(cov, None, 0.0), cov)  # no bias: the map itself


@pytest.mark.parametrize("bias", [-1.0, -0.5, 0.0, 0.5, 1.0])
def test_edge_bias_is_in_pixels_of_the_mask_resolution(bias):
    """At half the image resolution a bias of b moves the upsampled mask's boundary by 2b full-resolution px
    (± 0.2: 0.1 px at the network's resolution); without bias, downsampling and upsampling move nothing."""
    from robotrack_data.synth.noise import mask_preset, segmentation_probabilities

    params = mask_preset("clean", (320, 180), resolution=(160, 90))
    for centre, axes, angle in ELLIPSES:
        sil = _coverage_ellipse((180, 320), centre, axes, angle, hard=True) > 0
        mask = segmentation_probabilities(sil, np.random.default_rng(0), params, edge_bias_px=bias)
        assert mask.shape == sil.shape and mask.dtype == np.uint8
        area = float(mask.astype(np.float64).sum() / 255.0)
        moved = _boundary_offset(float(sil.sum()), area, _ellipse_perimeter(*axes))
        assert moved == pytest.approx(2 * bias, abs=0.2), (axes, angle)


def test_temporal_coherence_zero_gives_independent_masks():
    """The noise residual (mask minus the mean mask) of two consecutive frames of a still scene: correlated
    as the coherence c says: ≈ 0 for c = 0, ≈ 0.5 for 0.5, ≈ 1 for the default 0.998."""
    from robotrack_data.synth.noise import MaskNoise, segmentation_probabilities

    sil = np.zeros((180, 320), dtype=bool)
    cv2.ellipse(sil.view(np.uint8), (160, 90), (50, 70), 20, 0, 360, 1, -1)

    def frame(params: MaskNoise, i: int, sequence: int) -> np.ndarray:
        rng, persistent = np.random.default_rng([1, i]), np.random.default_rng([1, sequence])
        return segmentation_probabilities(sil, rng, params, persistent).astype(np.float64) / 255.0

    # the noise's distribution does not depend on c (the persistent and fresh parts add up to the same)
    mean = np.mean([frame(MaskNoise(temporal_coherence=0.0), 1000 + k, 1000 + k) for k in range(32)], axis=0)

    def correlation(c: float) -> float:
        params = MaskNoise(temporal_coherence=c)
        pairs = [(frame(params, 2 * k, 7 + k) - mean, frame(params, 2 * k + 1, 7 + k) - mean) for k in range(12)]
        return float(np.mean([np.corrcoef(a.ravel(), b.ravel())[0, 1] for a, b in pairs]))

    assert abs(correlation(0.0)) < 0.12, "c = 0: independent from frame to frame"
    assert 0.35 < correlation(0.5) < 0.65
    assert correlation(MaskNoise().temporal_coherence) > 0.98, "the default: nearly frozen on a still scene"


def test_fp_structures_are_in_the_masks_not_in_the_silhouettes(tmp_path):
    from robotrack_data.synth import mask_preset

    config = SynthConfig(
        frames=8, width=320, height=180, seed=4, mask=mask_preset("clean", (320, 180), fp_structures=3), images=False
    )
    result = synthesize(tmp_path / "seq", config)
    meta = json.loads((result.out_dir / "synth.json").read_text())
    structures = meta["structures"]
    assert len(structures) == 3, "an integer rate: exactly that many"
    for st in structures:
        assert st["kind"] in ("cable", "instrument") and 0.002 < st["radius_m"] < 0.008
        assert np.asarray(st["centre_line_base"]).shape[1] == 3
    extra = 0
    for i in range(config.frames):
        mask = cv2.imread(str(result.out_dir / f"masks/left/{i:06d}.png"), cv2.IMREAD_UNCHANGED)
        sil = cv2.imread(str(result.out_dir / f"silhouettes/left/{i:06d}.png"), cv2.IMREAD_UNCHANGED) > 0
        assert set(np.unique(mask)) <= {0, 255}, "clean: hard masks"
        assert np.all(mask[sil] == 255), "the robot is in the mask"
        extra += int(np.count_nonzero((mask == 255) & ~sil))
    assert extra > 8 * 20, "thin structures in the masks, outside the exact silhouettes"


def test_mask_presets():
    from robotrack_data.synth import MASK_PRESETS, MaskNoise, mask_preset

    assert set(MASK_PRESETS) == {"clean", "default", "hard"}
    assert mask_preset("default", (320, 180)) == MaskNoise()
    hard = mask_preset("hard", (321, 181))
    assert hard.edge_bias_px == (-1.0, 1.0) and hard.resolution == (160, 90), "half the image size"
    assert hard.fp_structures == 1.5 and hard.temporal_coherence == 0.5
    assert (hard.fp_blobs, hard.holes, hard.prob_noise) == (2.5, 1.5, 0.04)
    clean = mask_preset("clean", (320, 180))
    assert (clean.edge_jitter_px, clean.edge_softness_px, clean.fp_blobs, clean.holes, clean.prob_noise) == (0,) * 5
    assert clean.edge_bias_px == (0.0, 0.0) and clean.resolution is None and clean.fp_structures == 0
    over = mask_preset("hard", (320, 180), fp_structures=0.0, holes=None, resolution=(320, 180))
    assert over.fp_structures == 0.0 and over.holes == 1.5 and over.resolution == (320, 180), "None keeps the preset"
    with pytest.raises(ValueError, match="unknown noise preset"):
        mask_preset("nope", (320, 180))
    for bad, match in (
        ({"edge_bias_px": (1.0, -1.0)}, "edge_bias_px"),
        ({"edge_bias_px": (0.0, 4.0)}, "edge_bias_px"),
        ({"resolution": (8, 8)}, "resolution"),
        ({"fp_structures": -1.0}, "fp_structures"),
        ({"holes": -0.5}, "holes"),
    ):
        with pytest.raises(ValueError, match=match):
            MaskNoise(**bad)


def test_cli_noise_knobs_and_masks_only(tmp_path):
    runner = CliRunner()
    base = ["--frames", "8", "--resolution", "160x90", "--masks-only"]
    out = tmp_path / "clean"
    res = runner.invoke(cli, ["synth", str(out), *base, "--noise", "clean"])
    assert res.exit_code == 0, res.output
    assert "bag " not in res.output and "masks" in res.output
    assert not list(out.rglob("metadata.yaml")) and not list(out.rglob("*.mcap"))
    for view in ("left", "right"):
        for path in sorted((out / "masks" / view).glob("*.png")):
            mask = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            sil = cv2.imread(str(out / "silhouettes" / view / path.name), cv2.IMREAD_UNCHANGED)
            np.testing.assert_array_equal(mask, np.where(sil > 0, 255, 0).astype(np.uint8))

    knobs = [
        *("--noise", "hard", "--edge-bias", "-0.5:-0.5", "--mask-resolution", "80x45", "--fp-structures", "1"),
        *("--temporal-coherence", "0", "--edge-jitter", "0.5", "--edge-softness", "0.8", "--fp-blobs", "1"),
        *("--holes", "0.5", "--prob-noise", "0.01", "--motion", "fast", "--peak-speed", "0.5", "--peak-rate", "40"),
    ]
    res = runner.invoke(cli, ["synth", str(tmp_path / "knobs"), *base, *knobs])
    assert res.exit_code == 0, res.output
    meta = json.loads((tmp_path / "knobs" / "synth.json").read_text())
    mask = meta["config"]["mask"]
    assert mask["edge_bias_px"] == [-0.5, -0.5] and mask["resolution"] == [80, 45] and mask["fp_structures"] == 1
    assert (mask["temporal_coherence"], mask["edge_jitter_px"], mask["edge_softness_px"]) == (0, 0.5, 0.8)
    assert (mask["fp_blobs"], mask["holes"], mask["prob_noise"]) == (1, 0.5, 0.01)
    assert meta["mask_edge_bias_px"] == -0.5 and meta["mask_resolution"] == [80, 45] and len(meta["structures"]) == 1
    assert meta["bag"] is None and meta["images"] is False
    assert meta["motion_peaks"]["base_speed_mps"] == pytest.approx(0.5)
    assert meta["motion_peaks"]["base_yaw_rate_dps"] == pytest.approx(40.0)

    for args, code, text in (
        (["--temporal-coherence", "1.5"], 1, "--temporal-coherence must be in [0, 1]"),
        (["--edge-bias", "5"], 1, "--edge-bias must be a range"),
        (["--mask-resolution", "8x8"], 1, "at least 16"),
        (["--mask-resolution", "4000x3000"], 1, "larger than the images"),
        (["--fp-blobs", "-1"], 1, "--fp-blobs must not be negative"),
        (["--peak-speed", "-1"], 1, "--peak-speed out of range"),
        (["--edge-bias", "1:-1"], 1, "LO:HI"),
        (["--mask-resolution", "big"], 1, "WIDTHxHEIGHT"),
        (["--noise", "nope"], 1, "clean"),
        (["--motion", "nope"], 1, "fast"),
    ):
        res = runner.invoke(cli, ["synth", str(tmp_path / "bad"), *base, *args])
        assert res.exit_code == code and text in res.output, (args, res.output)
        if code == 1:
            assert res.output.strip().startswith("error:") and "\n" not in res.output.strip(), res.output
    assert not (tmp_path / "bad").exists()


def test_cli_explicit_default_knobs_change_no_byte(tmp_path):
    """The new knobs at their defaults are the default path: the same bytes, bag included."""
    runner = CliRunner()
    base = ["--frames", "8", "--resolution", "160x90", "--seed", "7", "--name", "seq"]
    explicit = [
        *("--noise", "default", "--edge-bias", "0", "--fp-structures", "0", "--temporal-coherence", "0.998"),
        *("--edge-jitter", "1.2", "--edge-softness", "1.0", "--fp-blobs", "1.5", "--holes", "1.0"),
        *("--prob-noise", "0.02", "--motion", "default", "--mask-resolution", "160x90"),
    ]
    assert runner.invoke(cli, ["synth", str(tmp_path / "a"), *base]).exit_code == 0
    res = runner.invoke(cli, ["synth", str(tmp_path / "b"), *base, *explicit])
    assert res.exit_code == 0, res.output
    a, b = _digest(tmp_path / "a", skip=("synth.json",)), _digest(tmp_path / "b", skip=("synth.json",))
    assert a == b and any(k.endswith(".mcap") for k in a)
    meta_a, meta_b = (json.loads((tmp_path / d / "synth.json").read_text()) for d in "ab")
    assert meta_a["mask_edge_bias_px"] == 0.0 and meta_a["structures"] == [] and meta_a["mask_resolution"] == [160, 90]
    assert meta_b["config"]["mask"]["resolution"] == [160, 90], "recorded as asked; the same masks"


def test_masks_only_writes_the_same_truth_masks_and_silhouettes(tmp_path):
    config = SynthConfig(frames=8, width=160, height=90, seed=11, occlusion="mild")
    full = synthesize(tmp_path / "full" / "seq", config)
    only = synthesize(tmp_path / "only" / "seq", replace(config, images=False))
    assert only.bag_path is None and only.message_counts == {}
    assert not (only.out_dir / "seq").exists()
    a, b = _digest(full.out_dir, skip=("synth.json",)), _digest(only.out_dir, skip=("synth.json",))
    assert b == {k: v for k, v in a.items() if not k.startswith("seq/")}, "no bag, the rest identical"
    assert sorted(k.split("/")[0] for k in b) == sorted(["truth.parquet"] + ["masks"] * 16 + ["silhouettes"] * 16)


def test_fast_motion_realises_its_peaks():
    """``fast`` sizes the fast segment's displacement for the sampled min-jerk profile: the realised peaks
    (frame-to-frame, at 10 Hz) are 0.7 m/s and 70°/s to rounding, whatever the sequence length (its fast
    segment lasts 1 frame at 12 frames, 10 at 120 and at most 1 s beyond); the camera pans about its
    vertical axis, in angle."""
    from robotrack_data.synth import MOTION_PRESETS
    from robotrack_data.synth.motion import _segments, plan_motion

    fast = MOTION_PRESETS["fast"]
    start = {
        "base_start": np.zeros(3),
        "eye_start": np.array([1.6, 0.3, 1.2]),
        "target_start": np.array([0.0, 0.0, 0.9]),
        "cart_height_m": 0.45,
    }
    for n in (12, 30, 120, 240):
        for kind in ("robot", "camera", "both"):
            peaks = plan_motion(n, kind, np.random.default_rng(n), profile=fast, fps=10.0, **start).peaks(10.0)
            if kind != "camera":
                assert peaks["base_speed_mps"] == pytest.approx(0.7, rel=1e-6), (n, kind)
                assert peaks["base_yaw_rate_dps"] == pytest.approx(70.0, rel=1e-6), (n, kind)
            if kind != "robot":
                assert peaks["camera_speed_mps"] == pytest.approx(0.7, rel=1e-6), (n, kind)
                assert peaks["camera_turn_rate_dps"] == pytest.approx(70.0, rel=1e-6), (n, kind)
        assert dict(_segments(n, fast.fast_fraction, 10))["fast"] <= 10
    # the default profile: as before (a quarter of the moving frames, 15-30 cm, a few cm per frame)
    default = plan_motion(120, "robot", np.random.default_rng(0), **start)
    assert np.array_equal(
        default.base_params,
        plan_motion(120, "robot", np.random.default_rng(0), profile=MOTION_PRESETS["default"], **start).base_params,
    )
    assert dict(_segments(120))["fast"] == 21
    assert 0.1 < default.peaks(10.0)["base_speed_mps"] < 0.30 * 1.875 / 2.1 + 1e-9


def test_cli_motion_fast_records_its_peaks(tmp_path):
    res = CliRunner().invoke(
        cli,
        [
            "synth",
            str(tmp_path / "fast"),
            "--frames",
            "30",
            "--resolution",
            "160x90",
            "--motion",
            "fast",
            "--masks-only",
        ],
    )
    assert res.exit_code == 0, res.output
    meta = json.loads((tmp_path / "fast" / "synth.json").read_text())
    assert meta["config"]["motion"]["peak_speed_mps"] == 0.7 and meta["config"]["motion"]["peak_rate_dps"] == 70.0
    peaks = meta["motion_peaks"]
    assert peaks["base_speed_mps"] == pytest.approx(0.7, rel=1e-6) and peaks["base_yaw_rate_dps"] == pytest.approx(70.0)
    assert peaks["camera_speed_mps"] == 0.0
