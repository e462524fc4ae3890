"""The CPU differentiable silhouette renderer: forward coverage, edge gradients vs supersampled finite differences."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from robotrack_data.errors import RenderError
from robotrack_data.geometry.se3_torch import se3_exp
from robotrack_data.render.raster import rasterize
from robotrack_data.robot import load_robot
from tracking._edges import boundary_pairs, face_neighbours
from tracking._outline import _needed_table
from tracking._view_loss import all_rows, hard_coverage, window_pairs
from tracking.losses import tversky_loss
from tracking.silhouette import closed_outward, mesh_roi, neighbours, render_silhouette, supersampled_coverage

W, H = 160, 120
K = np.array([[150.0, 0.0, 79.5], [0.0, 150.0, 59.5], [0.0, 0.0, 1.0]])
T_RIGHT_LEFT = np.array([[1.0, 0, 0, -0.12], [0, 1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]])


def _ellipsoid(n_lat: int = 12, n_lon: int = 18, radii: tuple[float, float, float] = (0.12, 0.08, 0.1)):
    """A closed UV ellipsoid (V, 3), (F, 3) centred at the origin."""
    verts = [(0.0, 0.0, radii[2])]
    for i in range(1, n_lat):
        th = np.pi * i / n_lat
        for j in range(n_lon):
            ph = 2 * np.pi * j / n_lon
            verts.append(
                (radii[0] * np.sin(th) * np.cos(ph), radii[1] * np.sin(th) * np.sin(ph), radii[2] * np.cos(th))
            )
    verts.append((0.0, 0.0, -radii[2]))
    faces = []
    for j in range(n_lon):
        faces.append((0, 1 + j, 1 + (j + 1) % n_lon))
    for i in range(n_lat - 2):
        r0 = 1 + i * n_lon
        r1 = r0 + n_lon
        for j in range(n_lon):
            j1 = (j + 1) % n_lon
            faces.append((r0 + j, r1 + j, r1 + j1))
            faces.append((r0 + j, r1 + j1, r0 + j1))
    last = len(verts) - 1
    base = 1 + (n_lat - 2) * n_lon
    for j in range(n_lon):
        faces.append((base + j, last, base + (j + 1) % n_lon))
    return np.array(verts), np.array(faces, dtype=np.int64)


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def _random_pose(rng: np.random.Generator, depth: float = 0.8) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = _random_rotation(rng)
    T[:3, 3] = [rng.uniform(-0.08, 0.08), rng.uniform(-0.06, 0.06), depth + rng.uniform(-0.1, 0.1)]
    return T


def _apply(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ T[:3, :3].T + T[:3, 3]


def _posed(xi: torch.Tensor, T_cam_obj: np.ndarray, p_obj: np.ndarray) -> torch.Tensor:
    """verts_cam = T_cam_obj @ exp(xi) @ p_obj (increment in the object frame)."""
    T = torch.as_tensor(T_cam_obj, dtype=torch.float64) @ se3_exp(xi)
    p = torch.as_tensor(p_obj, dtype=torch.float64)
    return p @ T[:3, :3].T + T[:3, 3]


def _brute_force_mask(verts_cam: np.ndarray, faces: np.ndarray, K: np.ndarray, w: int, h: int) -> np.ndarray:
    """Reference coverage: pixel centre strictly inside any projected triangle (all-pixels x all-faces)."""
    uv = verts_cam[:, :2] / verts_cam[:, 2:3] * K[[0, 1], [0, 1]] + K[:2, 2]
    uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    out = np.zeros((h, w), dtype=bool)
    for a, b, c in faces:
        pa, pb, pc = uv[a], uv[b], uv[c]

        def e(p, q):
            return (q[0] - p[0]) * (vv - p[1]) - (q[1] - p[1]) * (uu - p[0])

        e0, e1, e2 = e(pa, pb), e(pb, pc), e(pc, pa)
        out |= ((e0 > 0) & (e1 > 0) & (e2 > 0)) | ((e0 < 0) & (e1 < 0) & (e2 < 0))
    return out


def test_forward_coverage_matches_rasterisers():
    rng = np.random.default_rng(0)
    for _ in range(5):
        p_obj, faces = _ellipsoid()
        p_obj = p_obj * rng.uniform(0.6, 1.4, size=3) + rng.normal(scale=0.005, size=p_obj.shape)
        v = _apply(_random_pose(rng), p_obj)
        out = render_silhouette(torch.as_tensor(v), faces, K, W, H).numpy()
        assert out.shape == (H, W) and out.min() >= 0.0 and out.max() <= 1.0
        hard = rasterize(v, faces, K, W, H).face_id >= 0
        brute = _brute_force_mask(v, faces, K, W, H)
        assert np.mean((out >= 0.5) != hard) <= 0.005
        assert np.mean((out >= 0.5) != brute) <= 0.005
        assert np.mean(hard != brute) <= 0.002
        # only boundary pixels are fractional
        frac = (out > 0) & (out < 1)
        near_boundary = np.zeros_like(hard)
        for p_in, p_out, _ in boundary_pairs(hard):
            near_boundary.flat[p_in] = near_boundary.flat[p_out] = True
        assert not (frac & ~near_boundary).any()


def test_forward_roi_is_crop_and_float32():
    p_obj, faces = _ellipsoid()
    v = _apply(_random_pose(np.random.default_rng(1)), p_obj)
    full = render_silhouette(torch.as_tensor(v), faces, K, W, H).numpy()
    crop = render_silhouette(torch.as_tensor(v, dtype=torch.float32), faces, K, W, H, roi=(30, 20, 90, 70))
    assert crop.dtype == torch.float32 and crop.shape == (70, 90)
    inner = full[21:89, 31:119]
    np.testing.assert_allclose(crop.numpy()[1:-1, 1:-1], inner, atol=1e-3)  # float32 vertices


def _grad_and_fd(T_cam_obj, p_obj, faces, target, Kc, factor=8, h_rot=1e-3, h_trans=1e-3):
    xi = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    mask = render_silhouette(_posed(xi, T_cam_obj, p_obj), faces, Kc, W, H)
    tversky_loss(mask, target).backward()
    g = xi.grad.numpy().copy()
    fd = np.zeros(6)
    for k in range(6):
        step = h_trans if k < 3 else h_rot
        vals = []
        for sgn in (1.0, -1.0):
            e = torch.zeros(6, dtype=torch.float64)
            e[k] = sgn * step
            v = _posed(e, T_cam_obj, p_obj).numpy()
            m = torch.as_tensor(supersampled_coverage(v, faces, Kc, W, H, factor))
            vals.append(float(tversky_loss(m, target)))
        fd[k] = (vals[0] - vals[1]) / (2 * step)
    return g, fd


def _cos(a: np.ndarray, b: np.ndarray) -> float:
    return float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b) + 1e-300))


@pytest.mark.parametrize("mesh", ["ellipsoid", "robot"])
def test_gradient_matches_supersampled_finite_differences(mesh):
    rng = np.random.default_rng(2)
    if mesh == "robot":
        robot = load_robot("med7", max_faces_per_link=400)
        pm = robot.posed_mesh(np.array([0.3, 0.6, 0.0, -1.0, 0.2, 0.8, 0.0]))
        p_obj, faces = pm.vertices - pm.vertices.mean(axis=0), pm.faces.astype(np.int64)
        n_poses, depth = 4, 2.2
    else:
        p_obj, faces = _ellipsoid()
        n_poses, depth = 6, 0.8
    cosines = []
    for _ in range(n_poses):
        T_cam_obj = _random_pose(rng, depth)
        # the target: the same object at a slightly different pose (a few pixels away)
        xi_t = np.concatenate([rng.normal(scale=0.01, size=3), rng.normal(scale=0.03, size=3)])
        for view in ("left", "right"):
            T_view = T_cam_obj if view == "left" else T_RIGHT_LEFT @ T_cam_obj
            v_t = _posed(torch.as_tensor(xi_t), T_view, p_obj).numpy()
            target = torch.as_tensor(supersampled_coverage(v_t, faces, K, W, H, 4))
            g, fd = _grad_and_fd(T_view, p_obj, faces, target, K)
            cosines.append(_cos(g, fd))
    assert min(cosines) >= 0.95, cosines


def test_zero_gradient_far_from_any_difference():
    p_obj, faces = _ellipsoid()
    T = _random_pose(np.random.default_rng(4))
    xi = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    mask = render_silhouette(_posed(xi, T, p_obj), faces, K, W, H)
    # a target that is constant around the silhouette: the loss sum(mask * target) has no edge gradient
    target = torch.zeros(H, W, dtype=torch.float64)
    target[:3, :3] = 1.0
    torch.sum(mask * target).backward()
    assert torch.count_nonzero(xi.grad) == 0
    # mesh entirely off-screen: empty image, zero gradient
    xi2 = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    T_off = T.copy()
    T_off[0, 3] = 5.0
    m2 = render_silhouette(_posed(xi2, T_off, p_obj), faces, K, W, H)
    assert float(m2.detach().sum()) == 0.0
    m2.sum().backward()
    assert torch.count_nonzero(xi2.grad) == 0


def test_sign_of_area_gradient():
    """Moving the object towards the camera grows the silhouette: d(sum mask)/d z < 0, ~ -2 area / z."""
    p_obj, faces = _ellipsoid()
    T = np.eye(4)
    T[2, 3] = 0.8
    t = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    v = torch.as_tensor(p_obj) + torch.as_tensor(T[:3, 3]) + t
    mask = render_silhouette(v, faces, K, W, H)
    area = mask.sum()
    area.backward()
    dz = float(t.grad[2])
    assert dz < 0
    assert abs(dz - (-2 * area.item() / 0.8)) < 0.15 * abs(dz)
    # shifting right moves mass right: d(sum u * mask)/d x > 0
    t2 = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    m2 = render_silhouette(torch.as_tensor(p_obj) + torch.as_tensor(T[:3, 3]) + t2, faces, K, W, H)
    (m2 * torch.arange(W, dtype=torch.float64)).sum().backward()
    assert float(t2.grad[0]) > 0


def test_deterministic():
    p_obj, faces = _ellipsoid()
    v = torch.as_tensor(_apply(_random_pose(np.random.default_rng(5)), p_obj))
    grads = []
    for _ in range(2):
        vv = v.clone().requires_grad_(True)
        m = render_silhouette(vv, faces, K, W, H)
        (m * torch.linspace(0, 1, W, dtype=torch.float64)).sum().backward()
        grads.append(vv.grad.clone())
    assert torch.equal(grads[0], grads[1])


def test_mesh_roi_render_gives_the_full_image_loss_and_gradient():
    p_obj, faces = _ellipsoid()
    T = _random_pose(np.random.default_rng(6))
    seg = torch.as_tensor(supersampled_coverage(_apply(T, p_obj * 1.05), faces, K, W, H, 2))
    results = []
    for use_roi in (False, True):
        xi = torch.zeros(6, dtype=torch.float64, requires_grad=True)
        v = _posed(xi, T, p_obj)
        roi = mesh_roi(v, K, W, H) if use_roi else None
        mask = render_silhouette(v, faces, K, W, H, roi=roi, cull_backfaces=use_roi)
        s = seg if roi is None else seg[roi.v0 : roi.v0 + roi.height, roi.u0 : roi.u0 + roi.width]
        if use_roi:
            assert mask.numel() < 0.5 * W * H
        loss = tversky_loss(mask, s, seg_sum=float(seg.sum()))
        loss.backward()
        results.append((loss.item(), xi.grad.clone()))
    assert results[0][0] == pytest.approx(results[1][0], abs=1e-12)
    torch.testing.assert_close(results[0][1], results[1][1], rtol=1e-9, atol=1e-12)


def test_window_pairs_are_the_boundary_pairs():
    """The objective's one-pass ``window_pairs`` of a face-id image gives ``boundary_pairs`` of its coverage, in
    the same order, on random images of every density (its buffer grows past its first guess) and sizes."""
    rng = np.random.default_rng(0)
    for _ in range(200):
        h, w = (int(x) for x in rng.integers(1, 60, 2))
        covered = rng.random((h, w)) < rng.random()
        fid2 = np.where(covered, rng.integers(0, 5, (h, w)), -1 - rng.integers(0, 2, (h, w))).astype(np.int32)
        np.testing.assert_array_equal(window_pairs(fid2, all_rows(h)), boundary_pairs(covered))


def _runs(covered: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The maximal runs of ``covered`` ``(h, w)`` as ``CoverageRuns``' ``(run_ptr, runs)``."""
    ptr, runs = [0], []
    for row in covered:
        padded = np.concatenate([[False], row, [False]]).astype(np.int8)
        d = np.diff(padded)
        runs += list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1) - 1, strict=True))
        ptr.append(len(runs))
    return np.array(ptr, dtype=np.int64), np.array(runs, dtype=np.int64).reshape(-1, 2)


def test_covered_runs_give_the_pixels_pairs_and_sums():
    """``window_pairs`` and ``hard_coverage`` from the outline renderer's covered runs (the rows they hold; the
    others, where occluders may be visible, read from the face ids) equal the same from the face ids alone, pair for
    pair and bit for bit, on random images with runs at the window's edges, one-pixel runs and gaps, and
    occluder faces in the rows read from the face ids."""
    rng = np.random.default_rng(1)
    n_sil = 5
    for trial in range(300):
        h, w = (int(x) for x in rng.integers(1, 50, 2))
        covered = rng.random((h, w)) < rng.random()
        if trial % 3 == 0:  # long runs, as a silhouette's
            covered = np.cumsum(rng.random((h, w)) < 0.1, axis=1) % 2 == 1
        fid2 = np.where(covered, rng.integers(0, n_sil, (h, w)), -1).astype(np.int32)
        d0, d1 = sorted(int(x) for x in rng.integers(0, h, 2)) if trial % 2 else (1, 0)
        if d0 <= d1:  # occluders (faces >= n_sil) only in the rows read from the face ids
            rows = fid2[d0 : d1 + 1]
            rows[rng.random(rows.shape) < 0.2] = n_sil + 1
        runs_cov = covered.copy()
        runs_cov[d0 : d1 + 1] = False  # what the runs say there does not matter: it is read from the ids
        ptr, ab = _runs(runs_cov)
        seg = rng.random((h + 7, w + 9))
        ref_fid = fid2.copy()
        ref = hard_coverage(ref_fid, 3, 4, n_sil, seg, all_rows(h))
        new_fid = fid2.copy()
        new = hard_coverage(new_fid, 3, 4, n_sil, seg, (ptr, ab, d0, d1))
        np.testing.assert_array_equal(new[0], ref[0])
        assert new[1:] == ref[1:]
        np.testing.assert_array_equal(new_fid, ref_fid)
        np.testing.assert_array_equal(window_pairs(new_fid, (ptr, ab, d0, d1)), window_pairs(ref_fid, all_rows(h)))


def test_the_needed_pixels_from_the_runs():
    """The outline renderer's needed pixels, found from the covered runs, are the covered pixels with an uncovered
    4-neighbour in the window and every pixel of the box, in raster order, and its summed-area table counts them."""
    rng = np.random.default_rng(2)
    for trial in range(300):
        h, w = (int(x) for x in rng.integers(1, 50, 2))
        covered = rng.random((h, w)) < rng.random()
        if trial % 3 == 0:
            covered = np.cumsum(rng.random((h, w)) < 0.1, axis=1) % 2 == 1
        box = (1, 0, 1, 0)
        if trial % 2:
            bu0, bu1 = sorted(int(x) for x in rng.integers(0, w, 2))
            bv0, bv1 = sorted(int(x) for x in rng.integers(0, h, 2))
            box = (bu0, bu1, bv0, bv1)
        ptr, ab = _runs(covered)
        sat, where, n = _needed_table(ptr, ab, w, h, box)
        pad = np.pad(covered, 1, constant_values=True)  # beyond the window is not "uncovered"
        open_side = ~pad[:-2, 1:-1] | ~pad[2:, 1:-1] | ~pad[1:-1, :-2] | ~pad[1:-1, 2:]
        need = covered & open_side
        need[box[2] : box[3] + 1, box[0] : box[1] + 1] = True
        np.testing.assert_array_equal(where[:n], np.flatnonzero(need.ravel()))
        expected = np.zeros((h + 1, w + 1), dtype=np.int64)
        expected[1:, 1:] = need.cumsum(0).cumsum(1)
        np.testing.assert_array_equal(sat, expected)


def test_face_neighbours_and_prepared_topology():
    p_obj, faces = _ellipsoid()
    nbr = face_neighbours(faces)
    assert nbr.shape == faces.shape and (nbr >= 0).all()  # closed mesh: every edge has a neighbour
    for f in range(len(faces)):
        for k in range(3):
            g = nbr[f, k]
            edge = {faces[f, k], faces[f, (k + 1) % 3]}
            assert g != f and edge <= set(faces[g].tolist())
    open_nbr = face_neighbours(np.array([[0, 1, 2], [2, 1, 3]]))
    np.testing.assert_array_equal(open_nbr, [[-1, 1, -1], [0, -1, -1]])
    v = torch.as_tensor(_apply(_random_pose(np.random.default_rng(7)), p_obj))
    topo = neighbours(faces.astype(np.int32))
    assert topo.faces.dtype == np.int64
    torch.testing.assert_close(render_silhouette(v, topo, K, W, H), render_silhouette(v, faces, K, W, H))


def test_rejects_bad_input():
    _, faces = _ellipsoid()
    with pytest.raises(RenderError):
        render_silhouette(torch.zeros(5, 2), faces, K, W, H)
    with pytest.raises(RenderError):
        render_silhouette(torch.zeros(5, 3), faces.astype(np.float64), K, W, H)


def _tetra() -> tuple[np.ndarray, np.ndarray]:
    """A tetrahedron with outward faces and its edge (0, 1) on the x axis."""
    p = np.array([[0.0, 0.0, 0.0], [0.04, 0.0, 0.0], [0.0, 0.04, 0.0], [0.0, 0.0, 0.04]])
    return p, np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], dtype=np.int64)


def test_closed_outward_meshes():
    p, f = _ellipsoid()
    assert closed_outward(p, f)
    assert not closed_outward(p, f[:, ::-1]), "inward normals"
    assert not closed_outward(p, f[1:]), "a hole"
    assert not closed_outward(p, np.zeros((0, 3), dtype=np.int64))
    # two tetrahedra touching along one edge (four faces on it): closed, as CAD meshes often are
    p, f = _tetra()
    turned = p[2:] * [1.0, -1.0, -1.0]  # the same tetrahedron turned 180 degrees about the x axis
    pinched = np.concatenate([p, turned])
    assert closed_outward(pinched, np.concatenate([f, np.where(f >= 2, f + 2, f)]))  # vertices 0, 1 shared


def test_per_link_culling_leaves_the_real_med7_render_unchanged():
    """The real LBR Med 7 has links whose meshes are pinched at a few edges; culling per link (every link
    closed and outward) must render exactly what drawing both sides renders."""
    urdf = Path(__file__).resolve().parents[2] / "shared/robots/lbr_med7/lbr_med7.urdf"
    if not urdf.is_file():
        pytest.skip("the real Med 7 description is not here")
    robot = load_robot(str(urdf))
    cull = np.concatenate([np.full(len(m.faces), closed_outward(m.vertices, m.faces)) for m in robot.meshes])
    assert cull.all()
    rng = np.random.default_rng(4)
    for _ in range(3):
        pm = robot.posed_mesh(rng.uniform(-1.0, 1.0, size=7))
        T = _random_pose(rng, 2.0)
        verts = _apply(T, pm.vertices - pm.vertices.mean(axis=0))
        both = rasterize(verts, pm.faces, K, W, H)
        culled = rasterize(verts, pm.faces, K, W, H, cull_backfaces=cull)
        assert (both.face_id >= 0).sum() > 500
        np.testing.assert_array_equal(culled.face_id >= 0, both.face_id >= 0)
        assert np.mean(culled.face_id != both.face_id) < 1e-3  # visible faces (ties aside)
    with pytest.raises(RenderError, match="bool array"):
        rasterize(verts, pm.faces, K, W, H, cull_backfaces=cull[:-1])
