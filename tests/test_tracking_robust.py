"""The robust tracker's parts: the contour system (its gradient against finite differences, Gauss-Newton
convergence), the edge-bias measurement and compensation, thin false positives, quality flags, fusion."""

from __future__ import annotations

import json
from dataclasses import replace

import cv2
import numpy as np
import pytest
import torch

from robotrack_data.camera import zed2i_like
from robotrack_data.geometry import axis_angle_to_matrix, make_T
from robotrack_data.robot import load_robot
from robotrack_data.score.poses import poses_table, read_track, write_track
from robotrack_data.synth import SynthConfig, synthesize
from robotrack_data.synth.noise import network_view
from robotrack_data.tables import column_matrices, read_table
from tracking._twist import pose
from tracking.config import PAPER, TRACKER_DEFAULTS, TrackerConfig
from tracking.edge_bias import EdgeBias, edge_residual, shift_edges
from tracking.fusion import FusionError, choose_direction, fuse_sequence_tracks
from tracking.occluders import tag_plate
from tracking.quality import summarise_quality
from tracking.thin_structures import suppress_thin
from tracking.tracker import StereoTracker

W, H = 480, 270


@pytest.fixture(scope="module")
def still(tmp_path_factory):
    """A short sequence: joints, the truth, exact silhouettes and noisy masks of its first frame."""
    seq = tmp_path_factory.mktemp("robust") / "seq"
    synthesize(seq, SynthConfig(frames=8, width=W, height=H, seed=11, images=False))
    meta = json.loads((seq / "synth.json").read_text())
    T = column_matrices(read_table(seq / "truth.parquet", "truth"), "T_cam_base")
    sil = {
        v: (cv2.imread(str(seq / "silhouettes" / v / "000000.png"), cv2.IMREAD_UNCHANGED) > 0)
        for v in ("left", "right")
    }
    masks = {v: cv2.imread(str(seq / "masks" / v / "000000.png"), cv2.IMREAD_GRAYSCALE) / 255.0 for v in sil}
    robot = load_robot("med7")
    plate = tag_plate(np.array(meta["T_ee_tag"]), robot.ee_link)
    return robot, plate, np.array(meta["joint_positions_rad"]), T, sil, masks


def _tracker(still, T_init, config=TRACKER_DEFAULTS):
    robot, plate, q, *_ = still
    tracker = StereoTracker(robot, zed2i_like(W, H), T_init, config, occluders=[plate])
    tracker.set_joints(q)
    return tracker


def _moved(T: np.ndarray, cm: float, deg: float, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    d, a = rng.normal(size=3), rng.normal(size=3)
    return make_T(axis_angle_to_matrix(np.deg2rad(deg) * a / np.linalg.norm(a)), 0.01 * cm * d / np.linalg.norm(d)) @ T


def test_contour_gradient_matches_finite_differences(still):
    """g (and g7's bias entry) is the gradient of the robust contour cost at a fixed scale."""
    *_, T, _sil, masks = still
    tracker = _tracker(still, T[0])
    segs = {v: masks[v].astype(np.float64) for v in masks}
    sums = {v: float(segs[v].sum()) for v in segs}
    T0 = _moved(T[0], 0.5, 0.3)
    centre = T0[:3, :3] @ tracker._centre_base + T0[:3, 3]
    base = tracker.objective.contour(T0, segs, sums, centre, bias_px=0.2)
    scales = {v: s["scale_px"] for v, s in base.stats.items()}
    P = np.eye(4)
    P[:3, 3] = centre
    numeric = np.zeros(7)
    for j in range(7):
        h = 1e-6 if j < 6 else 1e-5
        costs = []
        for sign in (1.0, -1.0):
            delta = np.zeros(6)
            bias = 0.2
            if j < 6:
                delta[j] = sign * h
            else:
                bias += sign * h
            Tj = pose(delta, P, np.linalg.inv(P) @ T0)
            costs.append(tracker.objective.contour(Tj, segs, sums, centre, bias_px=bias, scale_px=scales).cost)
        numeric[j] = (costs[0] - costs[1]) / (2 * h)
    np.testing.assert_allclose(base.g7, numeric, rtol=2e-3, atol=1e-3 * np.abs(numeric).max())
    assert np.allclose(base.H7, base.H7.T) and np.all(np.linalg.eigvalsh(base.H) > 0)


def test_contour_alignment_converges_on_exact_silhouettes(still):
    *_, q, T, sil, _masks = still
    start = _moved(T[0], 2.0, 1.0, seed=1)
    tracker = _tracker(still, start)
    segs = [sil[v].astype(np.float64) for v in ("left", "right")]
    first = tracker.step(*segs, q)
    assert np.linalg.norm(first.T_cam_base[:3, 3] - T[0][:3, 3]) < 0.006, "2 cm off -> within 6 mm in one frame"
    assert first.contour_steps >= 2 and first.quality == "converged"
    second = tracker.step(*segs, q)
    assert np.linalg.norm(second.T_cam_base[:3, 3] - T[0][:3, 3]) < 0.002
    paper = _tracker(still, start, PAPER)
    for _ in range(4):
        slow = paper.step(*segs, q)
    assert np.linalg.norm(slow.T_cam_base[:3, 3] - T[0][:3, 3]) > 0.02, "4 x 5 AdamW steps are still 2 cm off"


def test_shift_edges_moves_soft_and_hard_edges_by_the_bias():
    yy, xx = np.mgrid[0:200, 0:300]
    disc = ((xx - 150.3) ** 2 / 80**2 + (yy - 100.2) ** 2 / 50**2 <= 1).astype(np.float64)
    perimeter = np.pi * (3 * (80 + 50) - np.sqrt((3 * 80 + 50) * (80 + 3 * 50)))
    for b in (-1.0, -0.4, 0.5, 1.0):
        for seg in (network_view(disc, None, b).astype(np.float64), disc):
            moved = (disc.sum() - shift_edges(seg, b).sum()) / perimeter if seg is disc else None
            if seg is disc:
                assert moved == pytest.approx(b, abs=0.1), f"a hard edge moved by {moved:.3f} px for {b}"
            else:
                back = shift_edges(seg, b)
                assert (back.sum() - disc.sum()) / perimeter == pytest.approx(0.0, abs=0.1)
    assert shift_edges(disc, 0.0) is disc


def test_edge_residual_measures_a_dilation_against_the_render():
    yy, xx = np.mgrid[0:200, 0:300]
    render = ((xx - 150.3) ** 2 / 80**2 + (yy - 100.2) ** 2 / 50**2 <= 1).astype(np.float64)
    for b in (-0.75, 0.5, 1.0):
        seg = network_view(render, None, b).astype(np.float64)
        r = edge_residual(render, seg)
        assert r is not None and r.px == pytest.approx(b, abs=0.15)
    assert edge_residual(np.zeros((50, 50)), np.zeros((50, 50))) is None


def test_the_bias_estimate_recovers_a_synthetic_dilation(tmp_path):
    """Tracked from the truth on masks dilated by 0.6 px (no other noise): the estimate within 0.15 px."""
    seq = tmp_path / "biased"
    clean = replace(
        SynthConfig().mask,
        edge_jitter_px=0.0,
        edge_softness_px=0.0,
        fp_blobs=0.0,
        holes=0.0,
        prob_noise=0.0,
        edge_bias_px=(0.6, 0.6),
    )
    synthesize(seq, SynthConfig(frames=24, width=W, height=H, seed=4, kind="camera", images=False, mask=clean))
    meta = json.loads((seq / "synth.json").read_text())
    T = column_matrices(read_table(seq / "truth.parquet", "truth"), "T_cam_base")
    robot = load_robot("med7")
    tracker = StereoTracker(
        robot, zed2i_like(W, H), T[0], occluders=[tag_plate(np.array(meta["T_ee_tag"]), robot.ee_link)]
    )
    q = np.array(meta["joint_positions_rad"])
    for i in range(len(T)):
        segs = [
            cv2.imread(str(seq / "masks" / v / f"{i:06d}.png"), cv2.IMREAD_GRAYSCALE) / 255.0 for v in ("left", "right")
        ]
        r = tracker.step(*segs, q)
    assert r.edge_bias_px == pytest.approx(0.6, abs=0.15)
    assert np.linalg.norm(r.T_cam_base[:3, 3] - T[-1][:3, 3]) < 0.01
    fixed = EdgeBias(0.3, adapt=False)
    fixed.update_joint(0.5, 100.0)
    assert fixed.px == 0.3, "a bias that is not adapted stays put"


def test_a_large_bias_is_measured_on_the_first_frame_not_put_into_the_pose(still):
    """Masks dilated by 1 px at 480 px wide (2 px at 960), exact otherwise, tracked from the truth: the first
    frame's joint solve takes the bias into its estimate instead of bringing the robot nearer (with the former
    0.2 px floor on the bias prior it took 0.49 px and moved the robot 1 cm)."""
    *_, q, T, sil, _masks = still
    segs = [network_view(sil[v], None, 1.0).astype(np.float64) for v in ("left", "right")]
    r = _tracker(still, T[0]).step(*segs, q)
    assert r.edge_bias_px == pytest.approx(1.0, abs=0.1)
    assert np.linalg.norm(r.T_cam_base[:3, 3] - T[0][:3, 3]) < 0.002


def test_a_new_joint_configuration_is_a_new_view_for_the_edge_bias():
    """A segmenter's errors persist while the robot's image does: an update counts once the robot moved
    against the camera, or once its joints moved a point of its surface, by 1.5 cm."""
    T = np.eye(4)
    points = np.array([[0.0, 0.0, 0.5], [0.3, 0.0, 1.0]])
    bias = EdgeBias()
    assert bias.is_new_view(T, points), "the first frame counts"
    bias.seen(T, points)
    assert not bias.is_new_view(T, points)
    assert not bias.is_new_view(T, points + np.array([0.0, 0.0, 0.01])), "1 cm is the same view"
    bent = points.copy()
    bent[1] += np.array([0.0, 0.02, 0.0])  # the arm turned at a joint: its far end moved 2 cm, the base did not
    assert bias.is_new_view(T, bent)
    assert not bias.is_new_view(T), "without the points only the pose is compared"
    assert bias.is_new_view(make_T(np.eye(3), [0.02, 0.0, 0.0]), points), "the robot moved against the camera"
    assert bias.is_new_view(make_T(axis_angle_to_matrix(np.deg2rad([0.0, 2.0, 0.0])), [0, 0, 0]), points)


def test_the_tracker_updates_the_edge_bias_when_only_the_joints_move(still):
    """A still camera and base, an arm that moves: every new joint configuration is evidence for the bias."""
    *_, q, T, sil, _masks = still
    tracker = _tracker(still, T[0])
    tracker.step(sil["left"].astype(float), sil["right"].astype(float), q)
    tracker.step(sil["left"].astype(float), sil["right"].astype(float), q)
    assert tracker.edge_bias.updates == 1, "the same view twice is one piece of evidence"
    bent = np.array(q, dtype=float)
    bent[1] += np.deg2rad(10.0)
    tracker.set_joints(bent)
    views, _ = tracker.render(torch.as_tensor(T[0]))
    segs = [tracker.full_image(*views[v], v) for v in ("left", "right")]
    tracker.step(*segs, bent)
    assert tracker.edge_bias.updates == 2


def test_the_start_is_held_while_the_masks_do_not_show_the_robot_moved(still):
    """A still robot under noisy masks, tracked from its true pose: the masks' own optimum lies most of a
    centimetre away (mostly in depth), and fitted to them alone every frame goes there; the held start stays
    near the given pose, and says so."""
    *_, q, T, _sil, masks = still
    segs = [masks[v] for v in ("left", "right")]

    def errors_mm(config):  # of the robot's centre, in the left camera frame
        tracker = _tracker(still, T[0], config)
        runs = [tracker.step(*segs, q) for _ in range(3)]
        c = tracker._centre_base
        true = T[0][:3, :3] @ c + T[0][:3, 3]
        return [1000 * np.linalg.norm(r.T_cam_base[:3, :3] @ c + r.T_cam_base[:3, 3] - true) for r in runs], runs

    held, runs = errors_mm(TRACKER_DEFAULTS)
    free, free_runs = errors_mm(replace(TRACKER_DEFAULTS, start_sigma_m=None))
    assert all(r.start_held for r in runs) and not any(r.start_held for r in free_runs)
    assert max(held) < 0.5 * min(free), (held, free)
    assert min(free) > 5.0, "the masks alone put the robot more than 5 mm off: the test needs that"


def test_a_start_the_masks_contradict_is_dropped_in_the_first_frame(still):
    """Exact silhouettes and a start 1 cm off sideways, or 1° off: the masks' own optimum is far beyond the
    noise of real masks, so the first frame drops the held start and converges as without it."""
    *_, q, T, sil, _masks = still
    segs = [sil[v].astype(np.float64) for v in ("left", "right")]
    sideways = T[0].copy()
    sideways[0, 3] += 0.01
    for start in (sideways, _moved(T[0], 0.0, 1.0, seed=2)):
        tracker = _tracker(still, start)
        first = tracker.step(*segs, q)
        assert not first.start_held and tracker.start_hold is None
        free = _tracker(still, start, replace(TRACKER_DEFAULTS, start_sigma_m=None)).step(*segs, q)
        np.testing.assert_allclose(first.T_cam_base, free.T_cam_base, atol=1e-9)
        assert np.linalg.norm(first.T_cam_base[:3, 3] - T[0][:3, 3]) < 0.008
    paper = _tracker(still, T[0], PAPER)
    assert paper.start_hold is None, "the paper's tracker has no contour alignment to hold it in"


def test_the_cli_sets_the_held_start():
    from robotrack_data.cli.track import tracker_config

    def config(preset="robust", **options):
        return tracker_config(preset, "adaptive", 0.5, 0.5, None, **options)

    assert config().start_sigma_m == TRACKER_DEFAULTS.start_sigma_m
    assert config(start_hold=False).start_sigma_m is None
    assert config(start_sigma_mm=2.0, start_sigma_deg=0.5).start_sigma_m == pytest.approx(0.002)
    assert config(start_sigma_deg=0.5).start_sigma_deg == 0.5
    assert config("paper").start_sigma_m is None
    assert config("paper", start_hold=True).start_sigma_m == TRACKER_DEFAULTS.start_sigma_m


def test_thin_structures_are_opened_away_but_not_near_the_render():
    seg = np.zeros((120, 200))
    cv2.circle(seg, (60, 60), 30, 1.0, -1)
    cv2.line(seg, (90, 60), (190, 20), 1.0, 3)  # a thin cable from the robot
    out = suppress_thin(seg, None, radius_px=3)
    assert out[30:90, 30:90].sum() == pytest.approx(seg[30:90, 30:90].sum(), rel=0.02), "the wide part stays"
    assert out[:, 120:].sum() < 0.02 * seg[:, 120:].sum(), "the cable goes"
    assert suppress_thin(seg, None, radius_px=0) is seg
    own = seg.copy()
    assert suppress_thin(own, None, radius_px=3, in_place=True) is own, "in place: the caller's own copy, opened"
    np.testing.assert_array_equal(own, out)
    assert seg[:, 120:].sum() > 0, "without in_place the input stays as it was"


def test_empty_masks_are_lost_and_warned_about(still):
    *_, q, T, _sil, masks = still
    tracker = _tracker(still, T[0])
    empty = np.zeros((H, W))
    r = tracker.step(empty, empty, q)
    assert r.quality == "lost" and r.held and r.start == "held" and set(r.empty_views) == {"left", "right"}
    np.testing.assert_array_equal(r.T_cam_base, T[0])
    ok = tracker.step(masks["left"], masks["right"], q)
    assert ok.quality in ("converged", "lagging") and not ok.held
    one = tracker.step(masks["left"], empty, q)
    assert one.empty_views == ("right",) and not one.held
    summary = summarise_quality([0, 1, 2], [r, ok, one])
    assert summary.counts["lost"] == 1 and summary.empty_frames == {"left": [0], "right": [0, 2]}
    warnings = summary.warnings()
    assert any("right segmentation is empty in 2 of 3 frames" in w for w in warnings)
    assert any("1 of 3 frames are lost" in w for w in warnings)


def test_bad_robust_configs_are_refused():
    for bad in (
        {"iters": 0, "contour_iters": 0},
        {"contour_iters": -1},
        {"regime_cue": "eyes"},
        {"min_iters": 5, "max_iters": 2},
        {"budget_ms": 0.0},
        {"edge_bias_px": 4.0},
        {"thin_radius_px": -1},
        {"start_sigma_m": 0.0},
        {"start_sigma_deg": -1.0},
        {"start_gate": 0.0},
    ):
        with pytest.raises(ValueError):
            TrackerConfig(**bad)
    assert TrackerConfig(iters=0).cap == 0 and TrackerConfig(iters="auto").cap == TRACKER_DEFAULTS.max_iters


def test_fusion_takes_the_better_direction_per_frame(tmp_path):
    assert choose_direction(("converged", "lagging"), (0.2, 0.1)) == 0, "the flag first"
    assert choose_direction(("lagging", "lagging"), (0.2, 0.1)) == 1, "then the loss"
    assert choose_direction((None, "lost"), (None, 0.5)) == 1
    assert choose_direction(("converged", "converged"), (0.2, 0.1), (True, False)) == 0, "a held start, then the loss"
    assert choose_direction(("lagging", "converged"), (0.2, 0.1), (True, False)) == 1, "the flag before the hold"
    seq = tmp_path / "seq"
    n = 4
    T_f = np.tile(np.eye(4), (n, 1, 1))
    T_r = T_f.copy()
    T_r[:, 0, 3] = 1.0
    quality_f = ["converged", "lagging", "converged", "lost"]
    quality_r = ["converged", "converged", "converged", "converged"]
    loss_f, loss_r = [0.3, 0.1, 0.3, 0.1], [0.2, 0.2, 0.1, 0.9]  # frame 0: the held forward pose beats a lower loss
    held_f, held_r = [True, False, False, False], [False, False, False, True]
    for name, T, qual, loss, held, rev in (
        ("a", T_f, quality_f, loss_f, held_f, False),
        ("a-rev", T_r, quality_r, loss_r, held_r, True),
    ):
        table = poses_table(np.arange(n), np.arange(n) * 10, T, {"quality": qual, "loss": loss, "start_held": held})
        write_track(seq / "tracks" / name, table, {"reverse": rev, "robot": {"name": "med7"}})
    result = fuse_sequence_tracks(seq, "a", "a-rev", "a-fused")
    fused = read_track(seq / "tracks" / "a-fused")
    assert fused.table.column("fused_from").to_pylist() == ["forward", "reverse", "reverse", "reverse"]
    assert fused.table.column("start_held").to_pylist() == [True, False, False, True]
    np.testing.assert_array_equal(fused.T_cam_base[:, 0, 3], [0.0, 1.0, 1.0, 1.0])
    assert (result.from_forward, result.from_reverse) == (1, 3) and not fused.reverse
    # the same losses without the hold: the first frame goes to the reverse run's lower loss
    table = poses_table(np.arange(n), np.arange(n) * 10, T_f, {"quality": quality_f, "loss": [0.3, 0.1, 0.3, 0.1]})
    write_track(seq / "tracks" / "b", table, {"reverse": False, "robot": {"name": "med7"}})
    fuse_sequence_tracks(seq, "b", "a-rev", "b-fused")
    assert read_track(seq / "tracks" / "b-fused").table.column("fused_from").to_pylist()[0] == "reverse"
    with pytest.raises(FusionError, match="forward track with a reverse"):
        fuse_sequence_tracks(seq, "a-rev", "a", "x")


def test_a_calibrations_bias_is_scaled_to_the_render_width():
    from tracking.config import TRACKER_DEFAULTS, bias_at_render_width

    cfg = replace(TRACKER_DEFAULTS, edge_bias_px=0.6)
    assert bias_at_render_width(cfg, 1920, 960).edge_bias_px == pytest.approx(0.3)  # half the pixels
    assert bias_at_render_width(cfg, 960, 960) is cfg and bias_at_render_width(cfg, None, 960) is cfg
    assert bias_at_render_width(TRACKER_DEFAULTS, 1920, 960) is TRACKER_DEFAULTS  # no bias to scale
