"""``rtd synth``: real ROS 2 bags that read back, consistent ground truth, detectable tags, determinism."""

from __future__ import annotations

import hashlib
import json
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
    assert res.exit_code == 2 and "WIDTHxHEIGHT" in res.output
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
