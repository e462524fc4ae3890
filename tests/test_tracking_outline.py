"""The outline renderer (tracking._outline) against the z-buffer it stands in for: the same coverage to the pixel,
the same visible faces where the objective reads them, the same loss and gradient, the same tracked poses."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from robotrack_data.camera import zed2i_like
from robotrack_data.robot import load_robot
from tests.test_tracking_render import _ellipsoid
from tracking._contour import view_contour
from tracking._edges import boundary_pairs
from tracking._outline import ANCHOR_RADIUS_M, INFO_SLOT, NO_OUTLINE, SIGNS_SLOT, edge_table, mesh_tables, view_state
from tracking._view_loss import view_loss
from tracking.occluders import tag_plate
from tracking.silhouette import _NEAR, ROI_MARGIN_PX, neighbours
from tracking.tracker import StereoTracker

W, H = 960, 540
MED7 = Path(__file__).resolve().parents[2] / "shared/robots/lbr_med7/lbr_med7.urdf"


def _look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``T_cam_world`` of an OpenCV camera at ``eye`` looking at ``target`` (world z up)."""
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ eye
    return T


def _random_view(rng: np.random.Generator) -> np.ndarray:
    ang, d = rng.uniform(0, 2 * np.pi), rng.uniform(1.2, 2.2)
    eye = np.array([d * np.cos(ang), d * np.sin(ang), rng.uniform(0.2, 1.2)])
    return _look_at(eye, np.array([0.0, 0.0, 0.5]) + rng.normal(0, 0.05, 3))


def _both(obj, T: np.ndarray, seg: np.ndarray, cull: np.ndarray):
    """``view_loss`` and ``view_contour`` of the left view with the z-buffer alone and with the outline."""
    out = {}
    for outline in (False, True):
        obj.outline = outline
        obj.set_scene(obj._verts, obj._topology, obj._n_silhouette_faces, cull)
        M = np.ascontiguousarray(T[:3, :])
        args = obj._scene_args("left", seg, float(seg.sum()))
        loss = view_loss(obj._verts, M, obj._K["left"], *args, True, _NEAR, ROI_MARGIN_PX)
        contour = view_contour(
            obj._verts, M, obj._K["left"], *args, _NEAR, ROI_MARGIN_PX, np.zeros(3), 20, 0.5, 4.685, 0.0, 0.0
        )
        out[outline] = loss, contour
    return out[False], out[True]


def _assert_same(zbuffer, outline) -> int:
    """The outline's render equals the z-buffer's where the objective reads it; returns the boundary pairs."""
    (a, ca), (b, cb) = zbuffer, outline
    assert b[5], "the outline renderer handed over to the z-buffer"
    fa, fb = a[3], b[3]
    np.testing.assert_array_equal(fa >= 0, fb >= 0)  # coverage, to the pixel
    np.testing.assert_array_equal(fa == -2, fb == -2)  # where the occluder is visible
    np.testing.assert_array_equal(a[4], b[4])  # the window
    pairs = boundary_pairs(fa >= 0)
    p_in = np.unique(pairs[:, 0])
    np.testing.assert_array_equal(fa.reshape(-1)[p_in], fb.reshape(-1)[p_in])  # where the antialiasing starts
    assert abs(a[0] - b[0]) <= 1e-9 * abs(a[0])
    assert np.abs(a[1] - b[1]).max() <= 1e-7 * np.abs(a[1]).max()
    np.testing.assert_array_equal(a[2], b[2])  # the blended silhouette
    for x, y in zip(ca[:5], cb[:5], strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-9, atol=1e-12)
    return len(pairs)


@pytest.mark.parametrize("model", ["real", "builtin"])
def test_outline_equals_the_zbuffer_on_random_poses(model):
    """20 random views and joint states of the Med 7, back faces culled and not, half of them with the tag plate."""
    if model == "real" and not MED7.is_file():
        pytest.skip("the real Med 7 description is not here")
    robot = load_robot(str(MED7) if model == "real" else "med7")
    rig = zed2i_like(W, H)
    rng = np.random.default_rng(7)
    T_ee_tag = np.eye(4)
    T_ee_tag[2, 3] = 0.01
    trackers = {
        plate: StereoTracker(robot, rig, np.eye(4), occluders=[tag_plate(T_ee_tag, robot.ee_link)] if plate else [])
        for plate in (False, True)
    }
    hidden = pairs = 0
    for trial in range(20):
        q = rng.uniform(-1.5, 1.5, 7)
        T = _random_view(rng)
        tracker = trackers[trial % 2 == 0]
        tracker.set_joints(q)
        obj = tracker.objective
        cull = tracker.cull_faces
        seg = rng.random((H, W)) * 0.3
        seg[int(H * 0.3) : int(H * 0.7), int(W * 0.4) : int(W * 0.6)] += 0.6
        for c in (cull, np.zeros_like(cull)):
            zbuffer, outline = _both(obj, T, seg, c)
            pairs += _assert_same(zbuffer, outline)
            hidden += int((zbuffer[0][3] == -2).sum())
    assert pairs > 10_000 and hidden > 200, "the poses must show the robot, and the plate hiding some of it"


def test_open_non_manifold_and_degenerate_meshes():
    """An ellipsoid with a hole (open borders, the inside visible), a face twice over (a non-manifold edge) and a
    zero-area face: the outline still counts exactly what the z-buffer covers."""
    p, f = _ellipsoid(24, 36)
    f = np.delete(f, np.arange(100, 140), axis=0)  # a hole
    f = np.concatenate([f, f[:1], [[f[5, 0], f[5, 0], f[5, 1]]]])  # a duplicate and a degenerate face
    verts = p + np.array([0.0, 0.0, 0.6])
    topo = neighbours(f)
    K = np.array([[500.0, 0.0, 479.5], [0.0, 500.0, 269.5], [0.0, 0.0, 1.0]])
    rng = np.random.default_rng(2)
    seg = rng.random((H, W))
    verts_base = np.ascontiguousarray(verts)
    mesh = mesh_tables(topo.faces)
    tables = {cull: view_state(mesh, len(f)) for cull in (False, True)}  # one anchor per scene (culling)
    for _ in range(6):
        a = rng.normal(size=3)
        R = _rotation(a / np.linalg.norm(a) * rng.uniform(0, np.pi))
        M = np.ascontiguousarray(np.hstack([R, (np.array([0, 0, 0.6]) - R @ np.array([0, 0, 0.6]))[:, None]]))
        M[:, 3] += rng.normal(0, 0.02, 3)
        for cull in (np.zeros(len(f), bool), np.ones(len(f), bool)):
            args = (W, H, topo.faces, topo.nbr, len(f), cull)
            ref = view_loss(verts_base, M, K, *args, NO_OUTLINE, seg, seg.sum(), 0.5, 0.5, 1e-6, True, _NEAR, 2)
            new = view_loss(verts_base, M, K, *args, tables[cull[0]], seg, seg.sum(), 0.5, 0.5, 1e-6, True, _NEAR, 2)
            assert new[5]
            np.testing.assert_array_equal(ref[3] >= 0, new[3] >= 0)
            assert new[0] == ref[0] and np.array_equal(new[1], ref[1])


def _rotation(w: np.ndarray) -> np.ndarray:
    th = np.linalg.norm(w)
    k = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]) / max(th, 1e-12)
    return np.eye(3) + np.sin(th) * k + (1 - np.cos(th)) * k @ k


def test_behind_the_near_plane_the_zbuffer_renders():
    """A vertex behind the near plane: the outline hands over (the whole image is the window), same result."""
    p, f = _ellipsoid()
    topo = neighbours(f)
    K = np.array([[500.0, 0.0, 479.5], [0.0, 500.0, 269.5], [0.0, 0.0, 1.0]])
    verts = np.ascontiguousarray(p + np.array([0.0, 0.0, 0.05]))  # the ellipsoid reaches behind the camera
    tables = view_state(mesh_tables(topo.faces), len(f))
    seg = np.full((H, W), 0.5)
    M = np.ascontiguousarray(np.eye(4)[:3])
    args = (W, H, topo.faces, topo.nbr, len(f), np.zeros(len(f), bool))
    ref = view_loss(verts, M, K, *args, NO_OUTLINE, seg, seg.sum(), 0.5, 0.5, 1e-6, True, _NEAR, 2)
    new = view_loss(verts, M, K, *args, tables, seg, seg.sum(), 0.5, 0.5, 1e-6, True, _NEAR, 2)
    assert not new[5] and new[0] == ref[0] and np.array_equal(new[3], ref[3])


def test_edge_table_lists_every_face_of_every_edge():
    f = np.array([[0, 1, 2], [2, 1, 3], [1, 0, 4], [0, 1, 5]])  # edge 0-1 has three faces
    edges, ptr, face, direction = edge_table(f)
    assert len(edges) == 9 and (edges[:, 0] < edges[:, 1]).all()
    e = np.flatnonzero((edges[:, 0] == 0) & (edges[:, 1] == 1))[0]
    assert sorted(face[ptr[e] : ptr[e + 1]].tolist()) == [0, 2, 3]
    assert sorted(direction[ptr[e] : ptr[e + 1]].tolist()) == [-1, 1, 1]
    assert ptr[-1] == 12


def test_tracked_poses_are_the_zbuffers():
    """Tracking a few frames with the outline renderer gives the z-buffer's poses, bit for bit."""
    robot = load_robot("med7")
    rig = zed2i_like(480, 270)
    T0 = _look_at(np.array([1.5, 0.4, 0.8]), np.array([0.0, 0.0, 0.5]))
    q = np.array([0.2, 0.6, 0.0, -1.1, 0.1, 0.7, 0.0])
    truth = StereoTracker(robot, rig, T0)
    truth.set_joints(q)
    renders = truth.objective(T0, {v: np.zeros((270, 480)) for v in ("left", "right")}, want_grad=False)[2]
    segs = []
    for view in ("left", "right"):
        full = np.zeros((270, 480))
        r = renders[view]
        full[r.roi.v0 : r.roi.v0 + r.roi.height, r.roi.u0 : r.roi.u0 + r.roi.width] = r.mask
        segs.append(full)
    start = T0.copy()
    start[:3, 3] += [0.01, -0.005, 0.01]
    poses = {}
    for outline in (False, True):
        tracker = StereoTracker(robot, rig, start)
        tracker.objective.outline = outline
        poses[outline] = [tracker.step(*segs, q).T_cam_base.copy() for _ in range(4)]
    for a, b in zip(poses[False], poses[True], strict=True):
        np.testing.assert_array_equal(a, b)


def _assert_lists_agree(tables: tuple[np.ndarray, ...], faces: np.ndarray, cull: np.ndarray) -> None:
    """The anchor's lists that the kernels read in order agree with the mesh's tables: each contour edge's ends
    and net coefficient, each face to test again's vertices and culling."""
    edges, coef, contour, ends = tables[0], tables[7], tables[8], tables[10]
    info, retest = tables[INFO_SLOT], tables[6]
    idx = contour[: info[2]]
    assert np.count_nonzero(coef) == len(idx) and np.all(coef[idx] != 0)
    np.testing.assert_array_equal(ends[: len(idx), :2], edges[idx])
    np.testing.assert_array_equal(ends[: len(idx), 2], coef[idx])
    rows = retest[: info[1]]
    np.testing.assert_array_equal(rows[:, 1:4], faces[rows[:, 0]])
    np.testing.assert_array_equal(rows[:, 4], cull[rows[:, 0]])


@pytest.mark.parametrize("model", ["real", "builtin"])
def test_the_anchor_retests_few_faces_and_stays_exact_along_a_walk(model):
    """Small steps of the camera (the iterations of a frame): after the first full pass, only the faces near
    the camera centre's path are tested again, and the render stays the z-buffer's, including steps where faces
    turn from front to back; a step beyond the anchor's radius makes a new anchor."""
    if model == "real" and not MED7.is_file():
        pytest.skip("the real Med 7 description is not here")
    robot = load_robot(str(MED7) if model == "real" else "med7")
    rig = zed2i_like(W, H)
    T_ee_tag = np.eye(4)
    T_ee_tag[2, 3] = 0.01
    tracker = StereoTracker(robot, rig, np.eye(4), occluders=[tag_plate(T_ee_tag, robot.ee_link)])
    tracker.set_joints(np.array([0.3, 0.5, -0.2, -1.2, 0.4, 0.8, 0.1]))
    obj = tracker.objective
    obj.outline = True
    obj.set_scene(obj._verts, obj._topology, obj._n_silhouette_faces, tracker.cull_faces)
    rng = np.random.default_rng(3)
    seg = rng.random((H, W)) * 0.5
    T = _random_view(np.random.default_rng(11))
    info = obj._outline["left"][INFO_SLOT]
    flips = anchors = 0
    for step in range(24):
        d = np.eye(4)
        d[:3, :3] = _rotation(rng.normal(0, 0.002, 3))
        d[:3, 3] = rng.normal(0, 0.003 if step != 12 else 2 * ANCHOR_RADIUS_M, 3)  # step 12 jumps out of the radius
        T = d @ T
        M = np.ascontiguousarray(T[:3, :])
        args = obj._scene_args("left", seg, float(seg.sum()))
        sgn_before = obj._outline["left"][SIGNS_SLOT].copy()
        new = view_loss(obj._verts, M, obj._K["left"], *args, True, _NEAR, ROI_MARGIN_PX)
        zb = list(args)
        zb[6] = NO_OUTLINE
        ref = view_loss(obj._verts, M, obj._K["left"], *zb, True, _NEAR, ROI_MARGIN_PX)
        assert new[5], "the outline renderer handed over to the z-buffer"
        np.testing.assert_array_equal(ref[3] >= 0, new[3] >= 0)
        np.testing.assert_array_equal(ref[3] == -2, new[3] == -2)
        pairs = boundary_pairs(ref[3] >= 0)
        np.testing.assert_array_equal(ref[3].reshape(-1)[pairs[:, 0]], new[3].reshape(-1)[pairs[:, 0]])
        assert new[0] == ref[0] and np.array_equal(new[1], ref[1])
        _assert_lists_agree(obj._outline["left"], obj._topology.faces, tracker.cull_faces)
        if step > 0 and info[3] == anchors:
            flips += int((obj._outline["left"][SIGNS_SLOT] != sgn_before).sum())
        anchors = int(info[3])
        if step == 0:
            assert anchors == 1 and 0 < info[1] < 0.1 * obj._n_silhouette_faces  # a few per cent to test again
    assert int(info[3]) == 2, "one new anchor, at the jump"
    assert flips > 0, "faces turned between anchored steps"
    # a new joint state is a new scene: the same arrays start afresh; the same joints again keep the anchor
    state = obj._outline["left"]
    for q, fresh in (([0.1, 0.7, -0.3, -1.0, 0.2, 0.9, 0.0], True), ([0.1, 0.7, -0.3, -1.0, 0.2, 0.9, 0.0], False)):
        tracker.set_joints(np.array(q))
        assert obj._outline["left"] is state and info[0] == (0 if fresh else 1)
        args = obj._scene_args("left", seg, float(seg.sum()))
        new = view_loss(obj._verts, M, obj._K["left"], *args, True, _NEAR, ROI_MARGIN_PX)
        zb = list(args)
        zb[6] = NO_OUTLINE
        ref = view_loss(obj._verts, M, obj._K["left"], *zb, True, _NEAR, ROI_MARGIN_PX)
        assert new[5] and new[0] == ref[0] and np.array_equal(new[1], ref[1])
        np.testing.assert_array_equal(ref[3] >= 0, new[3] >= 0)
    assert int(info[3]) == 1, "the new scene's one anchor, kept for the same joints"
