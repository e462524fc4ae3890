"""The compiled stereo objective against the autograd path it replaces, and its numeric pieces against
their references (torch AdamW, the geometry module's se(3) functions)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from robotrack_data.camera import zed2i_like
from robotrack_data.geometry import axis_angle_to_matrix, make_T, se3_exp, se3_right_jacobian
from robotrack_data.masks import open_masks
from robotrack_data.robot import load_robot
from robotrack_data.synth import SynthConfig, synthesize
from robotrack_data.tables import column_matrices, read_table
from tracking._twist import pose, twist_gradient
from tracking._view_loss import hard_overlap, project_window
from tracking.objective import StereoObjective
from tracking.occluders import tag_plate
from tracking.optim import AdamW, clip_grad_norm
from tracking.tracker import StereoTracker, TrackerConfig

W, H = 480, 270


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    seq = tmp_path_factory.mktemp("objective") / "seq"
    synthesize(seq, SynthConfig(frames=8, width=W, height=H, seed=5))
    meta = json.loads((seq / "synth.json").read_text())
    T0 = column_matrices(read_table(seq / "truth.parquet", "truth"), "T_cam_base")[0]
    masks = open_masks(seq / "masks")
    segs = {v: masks.read(v, 0) for v in ("left", "right")}
    robot = load_robot("med7")
    plate = tag_plate(np.array(meta["T_ee_tag"]), robot.ee_link)
    tracker = StereoTracker(robot, zed2i_like(W, H), T0, TrackerConfig(), occluders=[plate])
    tracker.set_joints(np.array(meta["joint_positions_rad"]))
    return tracker, T0, segs


def _moved(T: np.ndarray, rng: np.random.Generator, cm: float, deg: float) -> np.ndarray:
    d, a = rng.normal(size=3), rng.normal(size=3)
    return make_T(axis_angle_to_matrix(np.deg2rad(deg) * a / np.linalg.norm(a)), 0.01 * cm * d / np.linalg.norm(d)) @ T


def _poses(T0: np.ndarray) -> list[np.ndarray]:
    rng = np.random.default_rng(3)
    poses = [_moved(T0, rng, 2.0, 1.5) for _ in range(4)]
    poses.append(make_T(np.eye(3), [0.25, 0.0, 0.0]) @ T0)  # partly out of the left image: a clipped window
    close = T0.copy()
    close[2, 3] = 0.3  # the robot reaches behind the near plane: the whole image is rendered
    poses.append(close)
    return poses


def test_compiled_objective_equals_the_autograd_path(scene):
    tracker, T0, segs = scene
    full_image_windows = 0
    for T in _poses(T0):
        T_t = torch.tensor(T, requires_grad=True)
        views, loss = tracker.render(T_t, segs)
        loss.backward()
        value, grad, renders = tracker.objective(T, segs)
        assert value == pytest.approx(float(loss.detach()), rel=1e-12, abs=1e-14)
        g_ref = T_t.grad.numpy()
        assert np.linalg.norm(grad - g_ref) <= 1e-9 * np.linalg.norm(g_ref) + 1e-15
        assert np.abs(g_ref).max() > 0
        for v in ("left", "right"):
            mask, roi = views[v]
            r = renders[v]
            if roi is None:  # the reference renders the whole image when a vertex is behind the near plane
                full_image_windows += 1
                assert (r.roi.width, r.roi.height) == (W, H)
            else:
                assert r.roi == roi
            np.testing.assert_allclose(r.mask, mask.detach().numpy(), atol=1e-12)
    assert full_image_windows >= 1


def test_views_in_parallel_equal_views_in_turn(scene):
    tracker, T0, segs = scene
    objective = tracker.objective
    T = _poses(T0)[0]
    out = {}
    for threads in (1, 2):
        objective.threads = threads
        out[threads] = objective(T, segs)
    objective.threads = None
    assert out[1][0] == out[2][0]
    np.testing.assert_array_equal(out[1][1], out[2][1])
    for v in ("left", "right"):
        np.testing.assert_array_equal(out[1][2][v].mask, out[2][2][v].mask)


def test_without_gradient_the_loss_is_the_same(scene):
    tracker, T0, segs = scene
    T = _poses(T0)[1]
    value, grad, _ = tracker.objective(T, segs, want_grad=False)
    assert value == tracker.objective(T, segs)[0]
    assert not grad.any()


def test_the_contour_system_carries_the_objectives_loss_gradient_and_renders(scene):
    """The tracker takes the AdamW step's gradient from the final contour system instead of rendering again:
    its loss, gradient and renders are the objective's at the same pose, bit for bit."""
    tracker, T0, segs = scene
    obj = tracker.objective
    sums = {v: float(s.sum()) for v, s in segs.items()}
    for T in _poses(T0):
        value, grad, views = obj(T, segs, sums, want_grad=True)
        system = obj.contour(T, segs, sums, T[:3, 3], bias_px=0.3)
        assert system.loss == value or (np.isnan(value) and np.isnan(system.loss))
        np.testing.assert_array_equal(system.grad, grad)
        assert np.abs(grad).max() > 0 or np.isnan(value)
        for v in ("left", "right"):
            np.testing.assert_array_equal(system.renders[v].mask, views[v].mask)
            np.testing.assert_array_equal(system.renders[v].face_id, views[v].face_id)
            assert system.renders[v].roi == views[v].roi


def test_a_non_finite_pose_gives_a_nan_loss_not_an_error(scene):
    tracker, T0, segs = scene
    T = T0.copy()
    T[0, 3] = np.nan
    value, grad, renders = tracker.objective(T, segs)
    assert np.isnan(value) and not grad.any()
    assert not (renders["left"].mask > 0).any()


def test_the_projection_flags_any_non_finite_vertex_or_pose():
    """project_window's finiteness check (a pass of its own) catches an infinity or a NaN in any one vertex or
    pose entry, and not a large finite value."""
    rng = np.random.default_rng(3)
    verts = rng.uniform(-0.3, 0.3, (50, 3))
    M = np.hstack([np.eye(3), [[0.0], [0.0], [1.5]]])
    K = zed2i_like(W, H).left.K.astype(np.float64)
    assert project_window(verts, M, K, 0.01, W, H, 2)[3]
    big = verts.copy()
    big[7] = [1e150, -1e150, 1e150]  # finite, if far
    assert project_window(big, M, K, 0.01, W, H, 2)[3]
    for bad in (np.inf, -np.inf, np.nan):
        for k in range(3):
            v = verts.copy()
            v[31, k] = bad
            assert not project_window(v, M, K, 0.01, W, H, 2)[3], (bad, k)
        for i, j in ((0, 3), (2, 1), (2, 3)):
            M_bad = M.copy()
            M_bad[i, j] = bad
            assert not project_window(verts, M_bad, K, 0.01, W, H, 2)[3], (bad, i, j)


def test_seg_stats_and_bad_segmentations(scene):
    tracker, _, segs = scene
    total, above = StereoObjective.seg_stats(segs["left"])
    assert total == pytest.approx(float(segs["left"].sum()), rel=1e-12)
    assert above == int(np.count_nonzero(segs["left"] > 0.5))
    with pytest.raises(ValueError, match="segmentation is 240x135"):
        tracker.objective(np.eye(4), {"left": segs["left"][::2, ::2], "right": segs["right"]})
    with pytest.raises(RuntimeError, match="set_scene"):
        StereoObjective(tracker.rig, alpha=0.5, beta=0.5, eps=1e-6)(np.eye(4), segs)


@pytest.mark.parametrize("scale", [0.0, 1e-4, 0.05, 0.4, 2.0])
def test_twist_pose_and_gradient_match_the_geometry_module(scale):
    rng = np.random.default_rng(int(scale * 1000))
    P = make_T(np.eye(3), rng.normal(size=3))
    S = se3_exp(rng.normal(size=6))
    G = rng.normal(size=(4, 4))
    xi = rng.normal(size=6) * scale
    np.testing.assert_allclose(pose(xi, P, S), P @ se3_exp(xi) @ S, atol=1e-13)
    E = se3_exp(xi)
    B = E.T @ P.T @ G @ S.T
    b = np.array([B[0, 3], B[1, 3], B[2, 3], B[2, 1] - B[1, 2], B[0, 2] - B[2, 0], B[1, 0] - B[0, 1]])
    np.testing.assert_allclose(twist_gradient(xi, P, S, G), se3_right_jacobian(xi).T @ b, atol=1e-12)
    # and against central differences of <G, P exp(xi) S>
    h = 1e-6
    fd = [
        (np.sum(G * (P @ se3_exp(xi + h * e) @ S)) - np.sum(G * (P @ se3_exp(xi - h * e) @ S))) / (2 * h)
        for e in np.eye(6)
    ]
    np.testing.assert_allclose(twist_gradient(xi, P, S, G), fd, rtol=1e-6, atol=1e-7)


def test_adamw_and_clipping_follow_torch():
    rng = np.random.default_rng(0)
    x = np.zeros(6)
    ours = AdamW(x, lr=5e-4, betas=(0.95, 0.999), weight_decay=1e-4)
    p = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    theirs = torch.optim.AdamW([p], lr=5e-4, betas=(0.95, 0.999), weight_decay=1e-4)
    settings = [(5e-4, (0.95, 0.999)), (2.75e-2, (0.9, 0.95)), (2.75e-2, (0.9, 0.98)), (5e-3, (0.9, 0.999))]
    for k in range(40):
        lr, betas = settings[(k // 5) % len(settings)]
        ours.lr, ours.betas = lr, betas
        for group in theirs.param_groups:
            group["lr"], group["betas"] = lr, betas
        g = rng.normal(size=6) * (3.0 if k % 3 else 0.01)
        p.grad = torch.tensor(g)
        torch.nn.utils.clip_grad_norm_([p], 0.1)
        theirs.step()
        clip_grad_norm(g, 0.1)
        np.testing.assert_allclose(g, p.grad.numpy(), rtol=1e-14, atol=1e-18)
        ours.step(g)
        np.testing.assert_allclose(x, p.detach().numpy(), rtol=1e-12, atol=1e-18)
    assert np.abs(x).max() > 1e-3
    with pytest.raises(ValueError, match="float64 vector"):
        AdamW(np.zeros(6, dtype=np.float32), lr=1e-3)


def test_hard_overlap_counts_the_window_render_against_the_full_segmentation():
    rng = np.random.default_rng(5)
    seg = rng.random((40, 60))
    for u0, v0, w, h in ((0, 0, 60, 40), (7, 3, 20, 11), (59, 39, 1, 1)):
        mask = rng.random((h, w))
        mask[0, 0] = 0.5  # the thresholds are strict: 0.5 is out
        window = seg[v0 : v0 + h, u0 : u0 + w]
        a = mask > 0.5
        assert hard_overlap(mask, seg, u0, v0) == (np.count_nonzero(a), np.count_nonzero(a & (window > 0.5)))
