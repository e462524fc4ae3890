"""rtd calibrate: ICP on SE(3), Huber weights, the global start, depth sources, and the whole command."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest
from click.testing import CliRunner

from robotrack_data.geometry import (
    axis_angle_to_matrix,
    invert,
    make_T,
    rotation_angle_deg,
    transform_points,
)
from robotrack_data.robot import load_robot
from tracking.calibrate import (
    CalibrationError,
    GlobalOptions,
    IcpOptions,
    Observation,
    backproject,
    decode_depth,
    global_start,
    icp,
    resolve_frames,
    sample_surface,
    stereo_depth,
)

Q_A = np.array([0.3, 0.6, -0.2, -1.1, 0.4, 0.8, 0.1])
Q_B = np.array([-0.5, 0.9, 0.3, -0.7, -0.2, 1.1, -0.4])
T_TRUE = make_T(axis_angle_to_matrix(np.array([2.0, 0.3, -0.5])), np.array([0.1, 0.25, 1.8]))


def _errors(T: np.ndarray, T_ref: np.ndarray) -> tuple[float, float]:
    return float(np.linalg.norm(T[:3, 3] - T_ref[:3, 3])), float(rotation_angle_deg(T[:3, :3], T_ref[:3, :3]))


@pytest.fixture(scope="module")
def robot():
    return load_robot("med7")


@pytest.fixture(scope="module")
def surfaces(robot):
    out = {}
    for name, q in (("a", Q_A), ("b", Q_B)):
        posed = robot.posed_mesh(q)
        out[name] = sample_surface(posed.vertices, posed.faces, spacing_m=0.004)
    return out


def _visible(points_base: np.ndarray, normals: np.ndarray, T_cam_base: np.ndarray) -> np.ndarray:
    camera_base = invert(T_cam_base)[:3, 3]
    return np.einsum("ij,ij->i", normals, camera_base - points_base) > 0


def _seen(surface, T_cam_base: np.ndarray, n: int, seed: int) -> np.ndarray:
    """``n`` of the model's own samples that face the camera, in the camera frame (noise-free depth)."""
    vis = np.nonzero(_visible(surface.points, surface.normals, T_cam_base))[0]
    pick = np.random.default_rng(seed).choice(vis, n, replace=False)
    return transform_points(T_cam_base, surface.points[pick])


def _fresh_points(robot, q, T_cam_base: np.ndarray, seed: int) -> np.ndarray:
    """Visible surface points drawn independently of the model's samples (camera frame)."""
    posed = robot.posed_mesh(q)
    s = sample_surface(posed.vertices, posed.faces, spacing_m=0.012, seed=seed)
    return transform_points(T_cam_base, s.points[_visible(s.points, s.normals, T_cam_base)])


def _perturb(T: np.ndarray, deg: float, m: float) -> np.ndarray:
    axis = np.array([0.6, -0.48, 0.64])
    return make_T(axis_angle_to_matrix(np.deg2rad(deg) * axis), m * np.array([0.8, -0.6, 0.0])) @ T


def test_icp_recovers_a_known_transform_exactly(surfaces):
    """Noise-free points on the model, two joint configurations (Hydra): the pose comes back to 1e-9."""
    obs = [Observation(_seen(surfaces[k], T_TRUE, 3000, seed=i), surfaces[k]) for i, k in enumerate("ab")]
    res = icp(obs, _perturb(T_TRUE, 6.0, 0.04))
    t_err, r_err = _errors(res.T_cam_base, T_TRUE)
    assert res.converged and t_err < 1e-9 and r_err < 1e-7, (t_err, r_err)
    assert res.rmse_m < 1e-9 and res.inlier_fraction == 1.0 and len(res.per_observation_rmse_m) == 2


def test_icp_on_fresh_surface_points_is_sub_tenth_millimetre(robot, surfaces):
    obs = [Observation(_fresh_points(robot, Q_A, T_TRUE, seed=7), surfaces["a"])]
    t_err, r_err = _errors(icp(obs, _perturb(T_TRUE, 5.0, 0.03)).T_cam_base, T_TRUE)
    assert t_err < 1e-4 and r_err < 0.01, (t_err, r_err)


def test_huber_weights_resist_twenty_percent_outliers(robot, surfaces):
    """20 % of the points are an occluder 1-4 cm in front of the robot: Huber recovers, least squares does not."""
    pts = _fresh_points(robot, Q_A, T_TRUE, seed=11)
    rng = np.random.default_rng(0)
    n_out = len(pts) // 4  # 20 % of all points
    src = pts[rng.choice(len(pts), n_out)]
    outliers = src * (1 - rng.uniform(0.01, 0.04, (n_out, 1)) / np.linalg.norm(src, axis=1, keepdims=True))
    obs = [Observation(np.concatenate([pts, outliers]), surfaces["a"])]
    start = _perturb(T_TRUE, 4.0, 0.03)
    robust = icp(obs, start)
    least_squares = icp(obs, start, IcpOptions(huber_delta_m=10.0))
    t_err, r_err = _errors(robust.T_cam_base, T_TRUE)
    assert t_err < 5e-4 and r_err < 0.05, (t_err, r_err)
    assert _errors(least_squares.T_cam_base, T_TRUE)[0] > 4 * t_err
    assert 0.75 < robust.inlier_fraction < 0.9


def test_global_start_from_no_prior_pose(robot, surfaces):
    """No initial pose at all: the global start lands in ICP's basin, ICP finishes the job."""
    obs = [Observation(_fresh_points(robot, q, T_TRUE, seed=3), surfaces[k]) for k, q in (("a", Q_A), ("b", Q_B))]
    start = global_start(obs, options=GlobalOptions(points=500, keep=2))
    t0, r0 = _errors(start.T_cam_base, T_TRUE)
    assert t0 < 0.02 and r0 < 3.0, (t0, r0)
    t_err, r_err = _errors(icp(obs, start.T_cam_base).T_cam_base, T_TRUE)
    assert t_err < 1e-4 and r_err < 0.01, (t_err, r_err)
    with pytest.raises(CalibrationError):
        icp([Observation(np.zeros((0, 3)), surfaces["a"])], T_TRUE)


def test_depth_decoding_backprojection_and_stereo():
    depth = np.array([[1.0, np.nan], [2.0, 0.0]], dtype="<f4")
    msg = SimpleNamespace(encoding="32FC1", is_bigendian=0, height=2, width=2, step=8, data=depth.tobytes())
    np.testing.assert_array_equal(np.isnan(decode_depth(msg)), [[False, True], [False, True]])
    mm = np.array([[1500, 0]], dtype=">u2")
    msg16 = SimpleNamespace(encoding="16UC1", is_bigendian=1, height=1, width=2, step=4, data=mm.tobytes())
    assert decode_depth(msg16)[0, 0] == pytest.approx(1.5) and np.isnan(decode_depth(msg16)[0, 1])
    with pytest.raises(CalibrationError):
        decode_depth(SimpleNamespace(encoding="bgr8", is_bigendian=0, height=1, width=1, step=3, data=b"abc"))

    K = np.array([[500.0, 0, 40], [0, 500, 30], [0, 0, 1]])
    pts = backproject(np.full((60, 80), 2.0), K)
    assert pts.shape == (4800, 3)
    np.testing.assert_allclose(pts[0], [(0 - 40) / 500 * 2, (0 - 30) / 500 * 2, 2.0])

    from robotrack_data.camera import zed2i_like

    rig = zed2i_like(320, 180)
    rng = np.random.default_rng(0)
    texture = (rng.random((180, 400)) * 255).astype(np.uint8)
    import cv2

    texture = cv2.GaussianBlur(texture, (3, 3), 0)
    d = 24  # a fronto-parallel plane at z = fx b / d
    left = cv2.cvtColor(texture[:, :320], cv2.COLOR_GRAY2BGR)  # left pixel u sees what right pixel u - d sees
    right = cv2.cvtColor(texture[:, d : d + 320], cv2.COLOR_GRAY2BGR)
    z = stereo_depth(left, right, rig)
    expected = rig.left.fx * rig.baseline_m / d
    inner = z[20:-20, 80:-20]
    assert np.isfinite(inner).mean() > 0.9
    assert np.nanmedian(inner) == pytest.approx(expected, rel=0.01)


def test_frame_specs():
    assert resolve_frames("start", 100, 3) == [0, 1, 2]
    assert resolve_frames("end", 100, 3) == [97, 98, 99]
    assert resolve_frames("0-2, 50,50", 100) == [0, 1, 2, 50]
    for bad in ("5-2", "x", "100"):
        with pytest.raises(CalibrationError):
            resolve_frames(bad, 100)


@pytest.fixture(scope="module")
def sequence_with_depth(synth_small, tmp_path_factory):
    """The shared 12-frame 320x180 synthetic recording with depth, ingested."""
    from robotrack_data.ingest import ingest_bag

    result, _ = synth_small
    out = tmp_path_factory.mktemp("calibrate") / "seq"
    ingest_bag(result.bag_path, out)
    return result, out


def test_rtd_calibrate_end_to_end_is_usable_by_track_and_score(sequence_with_depth, tmp_path):
    """From no prior pose: within 5 mm and 0.3° of the truth on the static start; read by track and score."""
    from robotrack_data.cli.main import cli
    from robotrack_data.score.stage import read_static_ref
    from robotrack_data.tables import column_matrices, read_table
    from tracking.run import read_init

    synth, seqdir = sequence_with_depth
    out = tmp_path / "calib.json"
    masks = synth.out_dir / "masks"
    args = ["calibrate", str(seqdir), "--masks", str(masks), "--static-count", "2", "--out", str(out)]
    plate = tmp_path / "ee_tag.json"  # the tag plate on the flange, rendered as an occluder in the refinement
    T_ee_tag = json.loads((synth.out_dir / "synth.json").read_text())["T_ee_tag"]
    plate.write_text(json.dumps({"T_ee_tag": T_ee_tag, "ee_link": "lbr_link_ee"}))
    res = CliRunner().invoke(cli, [*args, "--iters", "60", "--polish-iters", "40", "--tag-plate", str(plate)])
    assert res.exit_code == 0, res.output
    doc = json.loads(out.read_text())
    assert doc["frames"] == [0, 1] and doc["method"]["depth"] == "topic"
    assert [o["name"] for o in doc["occluders"]] == ["tag_plate"] and doc["occluders"][0]["link"] == "lbr_link_ee"
    assert {"left", "right"} <= set(doc["iou_mean"]) and doc["iou_mean"]["left"] > 0.6
    T_true = column_matrices(read_table(synth.truth_path, "truth"), "T_cam_base")[0]
    T = read_init(out)
    t_err, r_err = _errors(T, T_true)
    assert t_err < 0.005 and r_err < 0.3, (t_err, r_err)
    np.testing.assert_allclose(read_static_ref(out), T)

    again = CliRunner().invoke(cli, args)
    assert again.exit_code == 1 and "exists" in again.output
    track = CliRunner().invoke(cli, ["track", str(seqdir), "--masks", str(masks), "--init", str(out), "--iters", "2"])
    assert track.exit_code == 0, track.output

    no_bag = CliRunner().invoke(cli, [*args, "--force", "--depth", "topic", "--bag", str(tmp_path)])
    assert no_bag.exit_code == 1 and "error:" in no_bag.output


def test_stereo_depth_calibration_without_refinement(sequence_with_depth, robot):
    """SGBM depth instead of the topic, ICP only: a start for the refinement (measured 3.1 cm / 3.9° here: at
    320x180 the disparity of the robot is ~12 px, so stereo depth is coarse; bench/calibrate.py has 960x540)."""
    from robotrack_data.sequence import Sequence
    from robotrack_data.tables import column_matrices, read_table
    from tracking.calibrate import CalibrationConfig, calibrate_sequence, calibration_document

    synth, seqdir = sequence_with_depth
    config = CalibrationConfig(depth="stereo", refine=None)
    res = calibrate_sequence(Sequence.open(seqdir), synth.out_dir / "masks", robot, [0, 1], config)
    T_true = column_matrices(read_table(synth.truth_path, "truth"), "T_cam_base")[0]
    t_err, r_err = _errors(res.T_cam_base, T_true)
    assert t_err < 0.05 and r_err < 6.0, (t_err, r_err)
    doc = calibration_document(res)
    assert doc["method"]["depth"] == "stereo" and doc["method"]["refinement"] is None and "iou" not in doc


def test_frames_where_the_base_moved_are_refused_unless_told(sequence_with_depth, tmp_path):
    """The synthetic base moves after frame 1 (14 mm by frame 2, with the joints unchanged): calibrating from
    frames 0 and 2 is refused; with --no-still-check it runs, and the JSON and the output say why it is wrong."""
    from robotrack_data.cli.main import cli

    synth, seqdir = sequence_with_depth
    masks = str(synth.out_dir / "masks")
    out = tmp_path / "moved.json"
    args = ["calibrate", str(seqdir), "--masks", masks, "--frames", "0,2", "--no-refine", "--out", str(out)]
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 1 and "not still" in res.output and "frame 2" in res.output
    assert "--no-still-check" in res.output
    assert not out.exists()
    res = CliRunner().invoke(cli, [*args, "--still-iou", "0.9"])  # a looser threshold lets 0.94 through
    assert res.exit_code == 0, res.output
    assert json.loads(out.read_text())["stillness"]["still"] is True
    res = CliRunner().invoke(cli, [*args, "--no-still-check", "--force"])
    assert res.exit_code == 0, res.output
    assert "warning: frame 2 has the joints of frame 0 but another robot silhouette" in res.output
    still = json.loads(out.read_text())["stillness"]
    assert still["still"] is False and still["mask_iou"][0]["frame_index"] == 2 and still["mask_iou"][0]["left"] < 0.95


def test_stillness_checks_on_still_moved_and_shifted_frames(sequence_with_depth, robot):
    from robotrack_data.sequence import Sequence
    from tracking.calibrate.stillness import check_stillness
    from tracking.masks import open_masks

    synth, seqdir = sequence_with_depth
    seq = Sequence.open(seqdir)
    size = (seq.rig().left.width, seq.rig().left.height)
    source = open_masks(synth.out_dir / "masks")
    frames = [0, 1, 2]
    segs = [{v: source.read(v, i, size) for v in ("left", "right")} for i in frames]
    lefts = [seq.frame(i).left for i in frames]
    q = seq.joint_positions_for(robot.joint_names)[frames]
    still = check_stillness(frames[:2], segs[:2], lefts[:2], q[:2])
    assert still.still and not still.warnings and still.mask_iou[1]["left"] > 0.98
    assert still.background_shift_px[1] < 0.05
    moved = check_stillness(frames, segs, lefts, q)
    assert not moved.still and len(moved.errors) == 1 and "frame 2" in moved.errors[0]
    other_joints = q.copy()
    other_joints[2] += 0.1  # another configuration: its silhouette is not compared
    assert check_stillness(frames, segs, lefts, other_joints).still
    shifted = np.roll(lefts[0], 3, axis=1)  # the camera turned: the whole image moved by 3 px
    camera = check_stillness(frames[:2], segs[:2], [lefts[0], shifted], q[:2])
    assert camera.background_shift_px[1] == pytest.approx(3.0, abs=0.3) and "did the camera move" in camera.warnings[0]


def test_calibrate_from_the_depth_the_sequence_kept_needs_no_bag(synth_small, robot, tmp_path):
    """``rtd ingest --keep-depth``: the topic depth comes from the sequence (millimetre PNGs), not the bag."""
    from robotrack_data.ingest import IngestOptions, ingest_bag
    from robotrack_data.sequence import Sequence
    from robotrack_data.tables import column_matrices, read_table
    from tracking.calibrate import CalibrationConfig, calibrate_sequence, calibration_document

    synth, _ = synth_small
    ingest_bag(synth.bag_path, tmp_path / "seq", IngestOptions(keep_depth=True))
    meta_path = tmp_path / "seq" / "meta.json"
    meta = json.loads(meta_path.read_text())
    meta["source"]["path"] = str(tmp_path / "moved-away.mcap")  # the bag is not where it was ingested from
    meta_path.write_text(json.dumps(meta))
    seq = Sequence.open(tmp_path / "seq")
    res = calibrate_sequence(seq, synth.out_dir / "masks", robot, [0, 1], CalibrationConfig(refine=None))
    assert res.depth_source == "topic" and res.depth_from == "sequence"
    assert calibration_document(res)["method"]["depth_from"] == "sequence"
    T_true = column_matrices(read_table(synth.truth_path, "truth"), "T_cam_base")[0]
    t_err, r_err = _errors(res.T_cam_base, T_true)
    assert t_err < 0.001 and r_err < 0.05, (t_err, r_err)  # ICP alone on depth rounded to the millimetre
