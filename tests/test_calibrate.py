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


@pytest.mark.slow
def test_rtd_calibrate_end_to_end_is_usable_by_track_and_score(sequence_with_depth, tmp_path):
    """From no prior pose: within 5 mm and 0.3° of the truth on the static start; read by track and score, and
    its edge-bias estimate by rtd track --init."""
    from robotrack_data.cli.main import cli
    from robotrack_data.score.stage import read_static_ref
    from robotrack_data.tables import column_matrices, read_table
    from tracking.run import read_edge_bias, read_init

    synth, seqdir = sequence_with_depth
    out = tmp_path / "calib.json"
    masks = synth.out_dir / "masks"
    args = ["calibrate", str(seqdir), "--masks", str(masks), "--static-count", "2", "--out", str(out)]
    plate = tmp_path / "ee_tag.json"  # the tag plate on the flange, rendered as an occluder in the refinement
    T_ee_tag = json.loads((synth.out_dir / "synth.json").read_text())["T_ee_tag"]
    plate.write_text(json.dumps({"T_ee_tag": T_ee_tag, "ee_link": "lbr_link_ee"}))
    res = CliRunner().invoke(cli, [*args, "--tag-plate", str(plate)])
    assert res.exit_code == 0, res.output
    assert "edge bias" in res.output
    doc = json.loads(out.read_text())
    assert doc["frames"] == [0, 1] and doc["method"]["depth"] == "topic"
    assert doc["edge_bias"]["mode"] == "auto" and doc["edge_bias"]["resolution"] == [320, 180]
    assert isinstance(doc["edge_bias_px"], float) and abs(doc["edge_bias_px"]) < 0.5  # the masks are unbiased
    assert read_edge_bias(out) == (doc["edge_bias_px"], doc["edge_bias"]["resolution"][0])
    assert "edge-bias" in doc["method"]["refinement"] and doc["method"]["refinement_depth_term"] is True
    assert doc["contour"]["steps"] and "refine" not in doc  # the torch refinement is off by default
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


@pytest.mark.slow
def test_stereo_depth_calibration_without_refinement(sequence_with_depth, robot):
    """SGBM depth instead of the topic, ICP only: a start for the refinement (measured 3.1 cm / 3.9° here: at
    320x180 the disparity of the robot is ~12 px, so stereo depth is coarse; bench/calibrate.py has 960x540)."""
    from robotrack_data.sequence import Sequence
    from robotrack_data.tables import column_matrices, read_table
    from tracking.calibrate import CalibrationConfig, calibrate_sequence, calibration_document

    synth, seqdir = sequence_with_depth
    config = CalibrationConfig(depth="stereo", refine=None, contour=None)
    res = calibrate_sequence(Sequence.open(seqdir), synth.out_dir / "masks", robot, [0, 1], config)
    T_true = column_matrices(read_table(synth.truth_path, "truth"), "T_cam_base")[0]
    t_err, r_err = _errors(res.T_cam_base, T_true)
    assert t_err < 0.05 and r_err < 6.0, (t_err, r_err)
    doc = calibration_document(res)
    assert doc["method"]["depth"] == "stereo" and doc["method"]["refinement"] is None and "iou" not in doc
    assert "edge_bias_px" not in doc and res.edge_bias_px is None


@pytest.mark.slow
def test_frames_where_the_base_moved_are_refused_unless_told(sequence_with_depth, tmp_path):
    """The synthetic base moves after frame 1 (14 mm by frame 2, with the joints unchanged): calibrating from
    frames 0 and 2 is refused; looser thresholds let it through; with --no-still-check it runs, and the JSON
    and the output say why it is wrong."""
    from robotrack_data.cli.main import cli

    synth, seqdir = sequence_with_depth
    masks = str(synth.out_dir / "masks")
    out = tmp_path / "moved.json"
    args = ["calibrate", str(seqdir), "--masks", masks, "--frames", "0,2", "--no-refine", "--out", str(out)]
    res = CliRunner().invoke(cli, args)
    assert res.exit_code == 1 and "not still" in res.output and "frame 2" in res.output
    assert "--no-still-check" in res.output
    assert not out.exists()
    # these masks' edges are steady (edge noise at the 0.25 px floor): the thresholds shrink to a fifth, 0.3 px
    # and 0.24 %; the move shifts the outline by ~0.4 px and shrinks it by ~0.7 %
    # the robot in the left image moved by 0.43 px
    loose = ["--still-mask-shift-px", "5", "--still-mask-scale", "0.05", "--still-image-shift-px", "5"]
    loose += ["--still-image-scale", "0.05"]
    res = CliRunner().invoke(cli, [*args, *loose])
    assert res.exit_code == 0, res.output
    assert json.loads(out.read_text())["stillness"]["still"] is True
    res = CliRunner().invoke(cli, [*args, "--no-still-check", "--force"])
    assert res.exit_code == 0, res.output
    assert "warning: frame 2 has the joints of frame 0 but its robot silhouette" in res.output
    still = json.loads(out.read_text())["stillness"]
    assert still["still"] is False and still["mask_iou"][0]["frame_index"] == 2 and still["mask_iou"][0]["left"] < 0.95
    motion = still["mask_motion"][0]
    assert motion["frame_index"] == 2 and motion["shift_px"] > motion["max_shift_px"]
    assert motion["max_shift_px"] == pytest.approx(0.3) and abs(motion["left"]["scale"]) > 0.004
    res = CliRunner().invoke(cli, [*args, *loose, "--still-iou", "0.95", "--force"])  # the old IoU test, on request
    assert res.exit_code == 1 and "mask IoU" in res.output


def test_stillness_checks_on_still_moved_and_shifted_frames(sequence_with_depth, robot):
    from robotrack_data.masks import open_masks
    from robotrack_data.sequence import Sequence
    from tracking.calibrate.stillness import check_stillness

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
    assert still.mask_motion[1]["left"].shift < 0.1 and abs(still.mask_motion[1]["right"].scale) < 0.001
    assert still.background_shift_px[1] < 0.05
    image = still.image_motion[1]
    assert image is not None and image.shift < 0.05 and abs(image.scale) < 3e-4 and image.correlation > 0.99
    moved = check_stillness(frames, segs, lefts, q)
    assert not moved.still and all("frame 2" in e for e in moved.errors)
    assert any("in its left image moved" in e for e in moved.errors), "the images say so, not only the masks"
    other_joints = q.copy()
    other_joints[2] += 0.1  # another configuration: its silhouette is not compared
    assert check_stillness(frames, segs, lefts, other_joints).still
    shifted = np.roll(lefts[0], 3, axis=1)  # the camera turned: the whole image moved by 3 px
    camera = check_stillness(frames[:2], segs[:2], [lefts[0], shifted], q[:2])
    assert camera.background_shift_px[1] == pytest.approx(3.0, abs=0.3) and "did the camera move" in camera.warnings[0]


def _robot_image(scale: float = 1.0, dx: float = 0.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A 320x240 BGR image of a shaded robot-like shape on a textured background, the shape scaled about its
    centre and shifted by ``dx`` px (the background stays), with sensor noise; and the shape's mask."""
    import cv2

    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:240, 0:320].astype(np.float32)
    background = 90 + 20 * np.sin(xx / 7.0) * np.cos(yy / 11.0)
    shape = np.zeros((240, 320), np.float32)
    cv2.ellipse(shape, (160, 70), (40, 28), 0, 0, 360, 1.0, -1)
    cv2.rectangle(shape, (140, 70), (180, 200), 1.0, -1)
    shading = 200 - 0.3 * (yy - 70) + 25 * np.cos((xx - 160) / 12.0)
    A = np.float32([[scale, 0, (1 - scale) * 160 + dx], [0, scale, (1 - scale) * 130]])
    shape = cv2.warpAffine(shape, A, (320, 240), flags=cv2.INTER_LINEAR)
    shading = cv2.warpAffine(shading, A, (320, 240), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    gray = shape * shading + (1 - shape) * background + rng.normal(0, 1.5, (240, 320))
    img = np.clip(np.rint(gray), 0, 255).astype(np.uint8)
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR), shape


def test_image_motion_sees_what_the_masks_cannot():
    """The robot's image scaled by 0.5 % (a 1 cm move of the base towards the camera at 1.5-2 m) or shifted by
    0.5 px is measured to within 30 % (the static background in the region's outer band pulls it towards 0, more
    so behind this test's strong texture), over ten times the difference of two noisy images of a still
    robot (0.03 px and 0.02 %); and
    check_stillness refuses the scaled frame even where its masks are the reference's (masks too noisy to show
    it)."""
    import cv2

    from tracking.calibrate.stillness import check_stillness, image_motion

    (ref, mask), (same, _) = _robot_image(), _robot_image(seed=1)
    region = cv2.dilate((mask > 0.5).astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    gray = [cv2.cvtColor(x, cv2.COLOR_BGR2GRAY) for x in (ref, same)]
    still = image_motion(gray[0], gray[1], region)
    assert still is not None and still.shift < 0.03 and abs(still.scale) < 2e-4
    grown, _ = _robot_image(scale=1.005, seed=2)
    m = image_motion(gray[0], cv2.cvtColor(grown, cv2.COLOR_BGR2GRAY), region)
    assert m is not None and 0.0035 < m.scale < 0.0055 and m.shift < 0.15
    shifted, _ = _robot_image(dx=0.5, seed=3)
    m = image_motion(gray[0], cv2.cvtColor(shifted, cv2.COLOR_BGR2GRAY), region)
    assert m is not None and 0.35 < m.shift_px[0] < 0.65  # (the affine map also takes some of it as a scale)
    assert image_motion(np.zeros((240, 320)), np.zeros((240, 320)), region) is None, "no structure: cannot say"
    segs = [{v: mask.astype(float) for v in ("left", "right")}] * 2
    res = check_stillness([0, 1], segs, [ref, grown], np.zeros((2, 7)))
    assert not res.still and "left image changed size by +" in res.errors[0] and not res.mask_motion[1]["left"].scale
    assert check_stillness([0, 1], segs, [ref, same], np.zeros((2, 7))).still


def test_mask_motion_measures_a_known_shift_and_scale():
    """A disc-and-bar mask moved by (2.5, -1.25) px, and a disc scaled by 1 % about its centre: the fit finds
    both, either way round (the scale is about the outline's centroid)."""
    import cv2

    from tracking.calibrate.stillness import mask_motion

    def shape(dx: float, dy: float, s: float, bar: bool = True) -> np.ndarray:
        """Probabilities from the exact signed distance (px) to a disc (radius 60 s) and a 10 x 100 px bar."""
        y, x = np.mgrid[0:240, 0:320].astype(np.float64)
        x, y = x - 160.0 - dx, y - 120.0 - dy
        sd = np.hypot(x, y) - 60.0 * s
        if bar:
            qx, qy = np.abs(x) - 5.0, np.abs(y + 50.0) - 50.0
            box = np.hypot(np.maximum(qx, 0), np.maximum(qy, 0)) + np.minimum(np.maximum(qx, qy), 0)
            sd = np.minimum(sd, box)
        return cv2.GaussianBlur(np.clip(0.5 - sd, 0.0, 1.0).astype(np.float32), (0, 0), 1.0)

    m = mask_motion(shape(0, 0, 1.0), shape(2.5, -1.25, 1.0))
    assert m is not None and m.inliers > 0.95
    assert m.shift_px == pytest.approx((2.5, -1.25), abs=0.05) and abs(m.scale) < 5e-4 and abs(m.rotation_deg) < 0.05
    back = mask_motion(shape(2.5, -1.25, 1.0), shape(0, 0, 1.0))
    assert back.shift_px == pytest.approx((-2.5, 1.25), abs=0.05)
    grown = mask_motion(shape(0, 0, 1.0, bar=False), shape(0, 0, 1.01, bar=False))
    assert grown.scale == pytest.approx(0.01, abs=0.001) and grown.shift < 0.05
    assert mask_motion(shape(0, 0, 1.0), np.zeros((240, 320))) is None


@pytest.fixture(scope="module")
def flickering_masks(tmp_path_factory):
    """Masks only, 960x540: a still start (frames 0-2) with noise that flickers from frame to frame (70 % of it
    redrawn each frame, ``rtd synth --temporal-coherence 0.3``), and the same with the ``hard`` preset."""
    from robotrack_data.synth import SynthConfig, mask_preset, synthesize

    out = {}
    for name, mask in (
        ("flicker", mask_preset("default", (960, 540), temporal_coherence=0.3)),
        ("hard", mask_preset("hard", (960, 540))),
    ):
        config = SynthConfig(frames=20, width=960, height=540, seed=21, images=False, mask=mask)
        out[name] = synthesize(tmp_path_factory.mktemp("flicker") / name, config)
    return out


def _read_masks(out_dir, i: int) -> dict[str, np.ndarray]:
    import cv2

    return {
        v: cv2.imread(str(out_dir / "masks" / v / f"{i:06d}.png"), cv2.IMREAD_GRAYSCALE) / 255.0
        for v in ("left", "right")
    }


@pytest.mark.slow
def test_stillness_passes_flickering_still_masks_and_refuses_a_centimetre(flickering_masks):
    """Still frames of flickering noisy masks overlap by IoU < 0.95 (the old test refused them) but pass; the same
    frames with one frame's masks shifted as a 1 cm sideways base move would shift them are refused."""
    import cv2

    from robotrack_data.camera import zed2i_like
    from robotrack_data.tables import column_matrices, read_table
    from tracking.calibrate.stillness import check_stillness

    for name, synth in flickering_masks.items():
        frames = [0, 1, 2]
        segs = [_read_masks(synth.out_dir, i) for i in frames]
        lefts = [np.zeros((540, 960, 3), np.uint8)] * 3
        q = np.zeros((3, 7))
        res = check_stillness(frames, segs, lefts, q)
        assert res.still, (name, res.errors)
        assert min(v["left"] for v in res.mask_iou.values()) < 0.95, name
        noise = np.mean([m.shift_px[0] for m in res.mask_motion[2].values()])  # frame 2's own, still

        T = column_matrices(read_table(synth.truth_path, "truth"), "T_cam_base")[0]
        du = zed2i_like(960, 540).left.fx * 0.01 / T[2, 3]  # 1 cm sideways at the base's depth: ~2.5-3 px
        shift = np.float32([[1, 0, du], [0, 1, 0]])
        moved = {v: cv2.warpAffine(s, shift, (960, 540), flags=cv2.INTER_LINEAR) for v, s in segs[2].items()}
        res = check_stillness(frames, [segs[0], segs[1], moved], lefts, q)
        assert not res.still and "frame 2" in res.errors[0], name
        measured = np.mean([m.shift_px[0] for m in res.mask_motion[2].values()])  # the decision's mean of the views
        assert measured - noise == pytest.approx(du, abs=0.2), name


def test_edge_bias_estimate_recovers_a_dilation(tmp_path, robot):
    """Masks dilated (eroded) by 0.75 px with soft edges: the joint pose + bias fit recovers the bias within
    0.15 px and the pose within 3 mm / 0.2°; the same fit without the bias lands more than a centimetre off."""
    from robotrack_data.camera import zed2i_like
    from robotrack_data.synth import SynthConfig, mask_preset, synthesize
    from robotrack_data.tables import column_matrices, read_table
    from tracking.calibrate import CalibrationConfig, refine_static

    for bias in (0.75, -0.75):
        mask = mask_preset("clean", (480, 270), edge_bias_px=(bias, bias), edge_softness_px=1.0)
        synth = synthesize(
            tmp_path / f"b{bias}", SynthConfig(frames=8, width=480, height=270, seed=3, images=False, mask=mask)
        )
        meta = json.loads((synth.out_dir / "synth.json").read_text())
        q = np.array([meta["joint_positions_rad"]] * 2)
        T_true = column_matrices(read_table(synth.truth_path, "truth"), "T_cam_base")[0]
        segs = [_read_masks(synth.out_dir, i) for i in (0, 1)]
        start = _perturb(T_true, 0.5, 0.004)
        rig = zed2i_like(480, 270)
        fit = refine_static(rig, (480, 270), robot, q, segs, start, CalibrationConfig())
        assert fit.edge_bias_px == pytest.approx(bias, abs=0.15)
        assert fit.contour is not None and fit.contour.converged and fit.iou.min() > 0.9
        t_err, r_err = _errors(fit.T_cam_base, T_true)
        assert t_err < 0.003 and r_err < 0.2, (t_err, r_err)
        plain = refine_static(rig, (480, 270), robot, q, segs, start, CalibrationConfig(edge_bias="off"))
        assert plain.edge_bias_px is None and _errors(plain.T_cam_base, T_true)[0] > 0.01
        known = refine_static(rig, (480, 270), robot, q, segs, start, CalibrationConfig(edge_bias=bias))
        assert known.edge_bias_px == bias and _errors(known.T_cam_base, T_true)[0] < 0.003


def test_edge_bias_options_and_the_torch_refiner(robot):
    """--edge-bias values are parsed and checked; the torch refinement (still available) cannot estimate the bias."""
    from tracking.calibrate import CalibrationConfig, RefineOptions, parse_edge_bias

    assert parse_edge_bias("auto") == "auto" and parse_edge_bias(" OFF ") == "off" and parse_edge_bias("-0.5") == -0.5
    for bad in ("x", "4", "nan"):
        with pytest.raises(CalibrationError):
            parse_edge_bias(bad)
    with pytest.raises(CalibrationError, match="contour"):
        CalibrationConfig(refine=RefineOptions(), contour=None)
    assert CalibrationConfig(refine=RefineOptions(), contour=None, edge_bias="0.5").edge_bias == 0.5


def test_cli_stillness_defaults_are_the_library_defaults():
    from robotrack_data.cli.calibrate import calibrate
    from tracking.calibrate import StillOptions

    defaults = {p.name: p.default for p in calibrate.params}
    o = StillOptions()
    assert defaults["still_mask_shift_px"] == o.max_shift_px and defaults["still_mask_scale"] == o.max_scale
    assert defaults["still_shift_px"] == o.max_background_shift_px and defaults["still_iou"] is o.min_iou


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
    res = calibrate_sequence(seq, synth.out_dir / "masks", robot, [0, 1], CalibrationConfig(contour=None))
    assert res.depth_source == "topic" and res.depth_from == "sequence"
    assert calibration_document(res)["method"]["depth_from"] == "sequence"
    T_true = column_matrices(read_table(synth.truth_path, "truth"), "T_cam_base")[0]
    t_err, r_err = _errors(res.T_cam_base, T_true)
    assert t_err < 0.001 and r_err < 0.05, (t_err, r_err)  # ICP alone on depth rounded to the millimetre


def test_a_robot_mask_that_fills_the_view_leaves_no_background_shift_and_still_writes_json():
    """Masks that call almost the whole image robot (a poorly trained segmenter) give no background shift
    (NaN inside), and the calibration JSON says null rather than failing to write (found by the self-train loop)."""
    from tracking.calibrate.stillness import Stillness, StillOptions, background_shifts

    grays = [np.random.default_rng(k).integers(0, 255, (40, 60)).astype(np.uint8) for k in range(3)]
    robot = np.ones((40, 60), bool)
    robot[:2, :2] = False
    shifts = background_shifts(grays, robot)
    assert len(shifts) == 3 and all(np.isnan(s) for s in shifts)
    report = Stillness(0, {}, {}, dict(enumerate(shifts)), StillOptions())
    doc = json.loads(json.dumps(report.to_dict(), allow_nan=False))
    assert [r["shift_px"] for r in doc["background_shift_px"]] == [None, None, None]
