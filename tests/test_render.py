"""Tests of robotrack_data.render: rasteriser against a brute-force reference, fill rule, clipping,
culling, validation and shading."""

from __future__ import annotations

import numba
import numpy as np
import pytest
import trimesh

from robotrack_data.errors import RenderError
from robotrack_data.render import (
    Raster,
    face_normals,
    label_map,
    project_points,
    rasterize,
    shade_lambert,
    shade_lambert_smooth,
    vertex_normals,
)
from robotrack_data.render.kernels import _emit_clipped, setup_triangles

# ----------------------------------------------------------------------------------------------
# helpers


def pinhole(f: float, width: int, height: int) -> np.ndarray:
    """``(3, 3)`` intrinsics with the principal point at the image centre."""
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


IDENTITY_K = np.eye(3)  # with z = 1 a vertex (x, y, 1) lands exactly on pixel (u, v) = (x, y)


def reference_raster(
    verts: np.ndarray, faces: np.ndarray, K: np.ndarray, width: int, height: int
) -> tuple[np.ndarray, np.ndarray]:
    """Brute force: every pixel centre against every triangle (all vertices in front), z-buffer."""
    depth = np.full((height, width), np.inf)
    face_id = np.full((height, width), -1)
    u, v = np.meshgrid(np.arange(width, dtype=float), np.arange(height, dtype=float))
    uv = (K @ (verts / verts[:, 2:3]).T).T[:, :2]
    for f, (a, b, c) in enumerate(faces):
        (ax, ay), (bx, by), (cx, cy) = uv[a], uv[b], uv[c]
        e0 = (cx - bx) * (v - by) - (cy - by) * (u - bx)  # opposite a
        e1 = (ax - cx) * (v - cy) - (ay - cy) * (u - cx)  # opposite b
        e2 = (bx - ax) * (v - ay) - (by - ay) * (u - ax)  # opposite c
        total = e0 + e1 + e2
        inside = (((e0 >= 0) & (e1 >= 0) & (e2 >= 0)) | ((e0 <= 0) & (e1 <= 0) & (e2 <= 0))) & (total != 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_z = (e0 / verts[a, 2] + e1 / verts[b, 2] + e2 / verts[c, 2]) / total
            z = 1.0 / inv_z
        update = inside & (z < depth)
        depth[update] = z[update]
        face_id[update] = f
    return depth, face_id


def assert_matches_reference(verts: np.ndarray, faces: np.ndarray, K: np.ndarray, width: int, height: int) -> None:
    raster = rasterize(verts, faces, K, width, height)
    ref_depth, ref_face = reference_raster(verts, faces, K, width, height)
    mask, ref_mask = raster.face_id >= 0, ref_face >= 0
    assert mask.any()
    assert np.mean(mask != ref_mask) <= 1e-3
    both = mask & ref_mask
    np.testing.assert_allclose(raster.depth[both], ref_depth[both], rtol=1e-4)
    assert np.mean(raster.face_id[both] != ref_face[both]) <= 1e-3
    assert np.all(np.isinf(raster.depth[~mask]))


def coverage_count(verts: np.ndarray, faces: np.ndarray, K: np.ndarray, width: int, height: int) -> np.ndarray:
    """``(H, W)`` number of faces covering each pixel centre (one rasterisation per face)."""
    count = np.zeros((height, width), dtype=int)
    for face in faces:
        count += rasterize(verts, face[None], K, width, height).face_id >= 0
    return count


def sphere_in_front(subdivisions: int = 2, radius: float = 0.5, z: float = 2.0) -> trimesh.Trimesh:
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    mesh.apply_translation([0.05, -0.03, z])
    return mesh


# ----------------------------------------------------------------------------------------------
# agreement with the brute-force reference


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_triangle_soup_matches_reference(seed: int) -> None:
    rng = np.random.default_rng(seed)
    width, height, n_tri = 64, 48, 150
    K = pinhole(50.0, width, height)
    centres = np.column_stack(
        [rng.uniform(-1.0, 1.0, n_tri), rng.uniform(-0.8, 0.8, n_tri), rng.uniform(1.5, 4.0, n_tri)]
    )
    verts = (centres[:, None, :] + rng.normal(scale=0.25, size=(n_tri, 3, 3))).reshape(-1, 3)
    verts[:, 2] = np.maximum(verts[:, 2], 0.5)
    faces = np.arange(3 * n_tri).reshape(-1, 3)
    assert_matches_reference(verts, faces, K, width, height)


def test_sphere_and_box_match_reference() -> None:
    sphere = sphere_in_front()
    box = trimesh.creation.box(extents=[0.6, 0.4, 0.5])
    box.apply_transform(trimesh.transformations.rotation_matrix(0.6, [1, 1, 0]))
    box.apply_translation([-0.3, 0.1, 1.7])
    mesh = trimesh.util.concatenate([sphere, box])
    width, height = 80, 60
    assert_matches_reference(
        np.asarray(mesh.vertices), np.asarray(mesh.faces), pinhole(70.0, width, height), width, height
    )


# ----------------------------------------------------------------------------------------------
# fill rule and pixel-centre convention


def test_square_of_two_triangles_is_watertight_with_top_left_rule() -> None:
    # corners on pixel centres: the diagonal and all four sides pass exactly through centres
    corners = np.array([[2.0, 3.0, 1.0], [40.0, 3.0, 1.0], [40.0, 29.0, 1.0], [2.0, 29.0, 1.0]])
    width, height = 48, 36
    for faces in (np.array([[0, 1, 2], [0, 2, 3]]), np.array([[0, 1, 3], [1, 2, 3]]), np.array([[0, 2, 1], [0, 3, 2]])):
        count = coverage_count(corners, faces, IDENTITY_K, width, height)
        assert count.max() == 1
        expected = np.zeros((height, width), dtype=int)
        expected[3:29, 2:40] = 1  # top and left edges are in, bottom and right edges are out
        np.testing.assert_array_equal(count, expected)
        both = rasterize(corners, faces, IDENTITY_K, width, height)
        np.testing.assert_array_equal(both.face_id >= 0, expected == 1)


@pytest.mark.parametrize("seed", [0, 1])
def test_jittered_grid_mesh_covers_every_centre_exactly_once(seed: int) -> None:
    rng = np.random.default_rng(seed)
    nx, ny = 7, 5
    xs, ys = np.linspace(1.5, 40.5, nx), np.linspace(1.5, 28.5, ny)
    gx, gy = np.meshgrid(xs, ys)
    inner = (slice(1, -1), slice(1, -1))
    gx[inner] += rng.uniform(-2.0, 2.0, gx[inner].shape)
    gy[inner] += rng.uniform(-2.0, 2.0, gy[inner].shape)
    snap = rng.random(gx.shape) < 0.5  # many interior vertices exactly on pixel centres
    gx[inner] = np.where(snap[inner], np.round(gx[inner]), gx[inner])
    gy[inner] = np.where(snap[inner], np.round(gy[inner]), gy[inner])
    verts = np.column_stack([gx.ravel(), gy.ravel(), np.ones(gx.size)])
    faces = []
    for j in range(ny - 1):
        for i in range(nx - 1):
            a, b, c, d = j * nx + i, j * nx + i + 1, (j + 1) * nx + i + 1, (j + 1) * nx + i
            faces += [[a, b, c], [a, c, d]] if (i + j) % 2 else [[a, b, d], [b, c, d]]
    faces = np.array(faces)
    count = coverage_count(verts, faces, IDENTITY_K, 44, 32)
    expected = np.zeros_like(count)
    expected[2:29, 2:41] = 1  # centres strictly inside [1.5, 40.5] x [1.5, 28.5]
    np.testing.assert_array_equal(count, expected)


def test_projected_point_lands_on_the_marked_pixel() -> None:
    rng = np.random.default_rng(3)
    width, height = 96, 64
    K = np.array([[83.0, 0.0, 47.2], [0.0, 79.0, 30.9], [0.0, 0.0, 1.0]])
    angles = np.array([np.pi / 2, np.pi / 2 + 2 * np.pi / 3, np.pi / 2 + 4 * np.pi / 3])
    ring = np.column_stack([np.cos(angles), np.sin(angles)])
    for _ in range(20):
        p = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3), rng.uniform(1.0, 3.0)])
        ((u, v),) = project_points(p[None], K)
        np.testing.assert_allclose([u, v], [K[0, 0] * p[0] / p[2] + K[0, 2], K[1, 1] * p[1] / p[2] + K[1, 2]])
        # fronto-parallel triangle whose image contains the disc of radius 0.75 px around (u, v)
        offsets = 1.5 * ring * p[2] / np.array([K[0, 0], K[1, 1]])
        tri = np.column_stack([p[0] + offsets[:, 0], p[1] + offsets[:, 1], np.full(3, p[2])])
        raster = rasterize(tri, [[0, 1, 2]], K, width, height)
        row, col = int(np.round(v)), int(np.round(u))
        assert raster.face_id[row, col] == 0
        assert raster.depth[row, col] == pytest.approx(p[2], rel=1e-6)
        rows, cols = np.nonzero(raster.face_id >= 0)
        assert np.all(np.hypot(cols - u, rows - v) <= 1.5)


def test_point_on_a_pixel_centre_covers_exactly_that_pixel() -> None:
    width, height = 32, 24
    K = pinhole(40.0, width, height)
    z = 2.5
    for col, row in [(0, 0), (5, 7), (31, 23), (16, 12)]:
        centre = np.array([(col - K[0, 2]) * z / K[0, 0], (row - K[1, 2]) * z / K[1, 1], z])
        r = 0.4 * z / K[0, 0]  # 0.4 px
        tri = centre + np.array([[0.0, -r, 0.0], [r, r, 0.0], [-r, r, 0.0]])
        mask = rasterize(tri, [[0, 1, 2]], K, width, height).face_id >= 0
        expected = np.zeros((height, width), dtype=bool)
        expected[row, col] = True
        np.testing.assert_array_equal(mask, expected)


# ----------------------------------------------------------------------------------------------
# depth, near-plane clipping, culling


def test_depth_is_perspective_correct_and_barycentrics_reproject() -> None:
    mesh = sphere_in_front()
    verts, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    width, height = 80, 60
    K = pinhole(70.0, width, height)
    raster = rasterize(verts, faces, K, width, height, return_barycentric=True)
    rows, cols = np.nonzero(raster.face_id >= 0)
    bary = raster.bary[rows, cols].astype(np.float64)
    np.testing.assert_allclose(bary.sum(axis=1), 1.0, atol=1e-5)
    assert bary.min() >= -1e-6
    points = np.einsum("nk,nkd->nd", bary, verts[faces[raster.face_id[rows, cols]]])
    np.testing.assert_allclose(project_points(points, K), np.column_stack([cols, rows]), atol=2e-3)
    np.testing.assert_allclose(points[:, 2], raster.depth[rows, cols], rtol=1e-5)


def test_floor_quad_crossing_the_camera_plane_is_clipped_not_dropped() -> None:
    width, height, near = 80, 60, 0.05
    K = pinhole(60.0, width, height)
    quad = np.array([[-2.0, 0.5, -3.0], [2.0, 0.5, -3.0], [2.0, 0.5, 6.0], [-2.0, 0.5, 6.0]])
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    clipped = quad.copy()
    clipped[:2, 2] = near
    raster = rasterize(quad, faces, K, width, height, near=near)
    by_hand = rasterize(clipped, faces, K, width, height, near=near)
    mask, hand_mask = raster.face_id >= 0, by_hand.face_id >= 0
    assert hand_mask.sum() > 0.3 * width * height
    assert np.mean(mask != hand_mask) <= 1e-3
    both = mask & hand_mask
    np.testing.assert_allclose(raster.depth[both], by_hand.depth[both], rtol=1e-4)
    assert raster.depth[mask].min() >= near
    # the bottom image row sees the floor close to the camera: z = fy * 0.5 / (v - cy)
    v = height - 1
    np.testing.assert_allclose(raster.depth[v, mask[v]], K[1, 1] * 0.5 / (v - K[1, 2]), rtol=1e-5)


def test_triangle_with_two_vertices_behind_matches_hand_clipped() -> None:
    width, height, near = 64, 48, 0.1
    K = pinhole(50.0, width, height)
    tri = np.array([[0.0, 0.0, 3.0], [-1.0, 0.6, -1.0], [1.0, 0.4, -2.0]])
    cut = tri.copy()
    for k in (1, 2):
        t = (near - tri[0, 2]) / (tri[k, 2] - tri[0, 2])
        cut[k] = tri[0] + t * (tri[k] - tri[0])
    raster = rasterize(tri, [[0, 1, 2]], K, width, height, near=near)
    by_hand = rasterize(cut, [[0, 1, 2]], K, width, height, near=near)
    assert (by_hand.face_id >= 0).sum() > 50
    assert np.mean((raster.face_id >= 0) != (by_hand.face_id >= 0)) <= 1e-3
    both = (raster.face_id >= 0) & (by_hand.face_id >= 0)
    np.testing.assert_allclose(raster.depth[both], by_hand.depth[both], rtol=1e-4)


def test_triangles_behind_or_outside_draw_nothing() -> None:
    K = pinhole(50.0, 40, 30)
    behind = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, -1.0], [0.0, 1.0, -2.0]])
    outside = np.array([[10.0, 0.0, 1.0], [11.0, 0.0, 1.0], [10.0, 1.0, 1.0]])
    for tri in (behind, outside):
        raster = rasterize(tri, [[0, 1, 2]], K, 40, 30)
        assert not (raster.face_id >= 0).any()
        assert np.isinf(raster.depth).all()


def test_backface_culling() -> None:
    K = pinhole(50.0, 40, 30)
    verts = np.array([[-0.3, -0.3, 2.0], [0.3, -0.3, 2.0], [-0.3, 0.3, 2.0]])
    back, front = np.array([[0, 1, 2]]), np.array([[0, 2, 1]])  # (v1-v0) x (v2-v0) = +z: away from camera
    for faces in (back, front):
        assert (rasterize(verts, faces, K, 40, 30).face_id >= 0).sum() > 20
    assert not (rasterize(verts, back, K, 40, 30, cull_backfaces=True).face_id >= 0).any()
    np.testing.assert_array_equal(
        rasterize(verts, front, K, 40, 30, cull_backfaces=True).face_id, rasterize(verts, front, K, 40, 30).face_id
    )
    # closed convex mesh with outward normals: culling changes nothing; flipped, we see the far side
    mesh = sphere_in_front(subdivisions=1)
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    plain = rasterize(v, f, K, 40, 30)
    culled = rasterize(v, f, K, 40, 30, cull_backfaces=True)
    np.testing.assert_array_equal(plain.face_id, culled.face_id)
    inside = rasterize(v, f[:, ::-1], K, 40, 30, cull_backfaces=True)
    mask = plain.face_id >= 0
    assert np.array_equal(inside.face_id >= 0, mask)
    assert np.all(inside.depth[mask] > plain.depth[mask])


def test_deterministic_and_thread_count_independent() -> None:
    rng = np.random.default_rng(7)
    verts = rng.uniform([-1, -1, 1.5], [1, 1, 3], size=(300, 3))
    faces = rng.integers(0, 300, size=(400, 3))
    K = pinhole(40.0, 50, 40)
    first = rasterize(verts, faces, K, 50, 40)
    for n_threads in (1, 2, None):
        again = rasterize(verts, faces, K, 50, 40, n_threads=n_threads)
        np.testing.assert_array_equal(again.face_id, first.face_id)
        np.testing.assert_array_equal(again.depth, first.depth)
    assert first.depth.dtype == np.float32 and first.face_id.dtype == np.int32
    assert first.depth.shape == (40, 50) and isinstance(first, Raster)


def test_empty_mesh_gives_empty_raster() -> None:
    raster = rasterize(np.zeros((0, 3)), np.zeros((0, 3), dtype=int), pinhole(10.0, 8, 6), 8, 6)
    assert raster.face_id.shape == (6, 8) and (raster.face_id == -1).all() and np.isinf(raster.depth).all()


# ----------------------------------------------------------------------------------------------
# validation


GOOD_V = np.array([[0.0, 0.0, 1.0], [0.1, 0.0, 1.0], [0.0, 0.1, 1.0]])
GOOD_F = np.array([[0, 1, 2]])
GOOD_K = pinhole(10.0, 8, 6)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"verts_cam": np.zeros((3, 2))}, "verts_cam"),
        ({"verts_cam": np.array([[0.0, 0.0, np.nan]] * 3)}, "non-finite"),
        ({"verts_cam": np.array([["a", "b", "c"]] * 3)}, "dtype"),
        ({"faces": np.array([[0, 1, 3]])}, "face indices"),
        ({"faces": np.array([[-1, 1, 2]])}, "face indices"),
        ({"faces": np.array([[0.0, 1.0, 2.0]])}, "integer"),
        ({"faces": np.array([0, 1, 2])}, "shape"),
        ({"K": np.eye(2)}, "K"),
        ({"K": np.array([[0.0, 0, 1], [0, 1, 1], [0, 0, 1]])}, "focal"),
        ({"K": np.array([[1.0, 0, 1], [0, 1, 1], [0, 0, 2]])}, "form"),
        ({"K": np.full((3, 3), np.inf)}, "non-finite"),
        ({"width": 0}, "width"),
        ({"height": 2.5}, "height"),
        ({"width": True}, "width"),
        ({"near": 0.0}, "near"),
        ({"near": float("nan")}, "near"),
        ({"n_threads": 0}, "n_threads"),
    ],
)
def test_bad_input_raises_render_error(kwargs: dict, message: str) -> None:
    args = {"verts_cam": GOOD_V, "faces": GOOD_F, "K": GOOD_K, "width": 8, "height": 6}
    args.update(kwargs)
    with pytest.raises(RenderError, match=message):
        rasterize(**args)


def test_project_points_validates_and_marks_points_behind() -> None:
    uv = project_points(np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]), GOOD_K)
    np.testing.assert_allclose(uv[0], [3.5, 2.5])
    assert np.isnan(uv[1]).all()
    with pytest.raises(RenderError):
        project_points(np.zeros((2, 4)), GOOD_K)


# ----------------------------------------------------------------------------------------------
# normals and shading


def test_face_and_vertex_normals() -> None:
    sphere = trimesh.creation.icosphere(subdivisions=2)
    verts, faces = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    fn = face_normals(verts, faces)
    np.testing.assert_allclose(np.linalg.norm(fn, axis=1), 1.0)
    centroids = verts[faces].mean(axis=1)
    assert np.all(np.einsum("ij,ij->i", fn, centroids / np.linalg.norm(centroids, axis=1)[:, None]) > 0.98)
    vn = vertex_normals(verts, faces)
    np.testing.assert_allclose(
        np.einsum("ij,ij->i", vn, verts / np.linalg.norm(verts, axis=1)[:, None]), 1.0, atol=1e-3
    )
    degenerate = face_normals(np.zeros((3, 3)), [[0, 1, 2]])
    np.testing.assert_array_equal(degenerate, 0.0)
    with pytest.raises(RenderError):
        vertex_normals(verts, faces + len(verts))


def test_shade_lambert_range_background_and_values() -> None:
    K = pinhole(50.0, 40, 30)
    verts = np.array([[-0.4, -0.4, 2.0], [0.4, -0.4, 2.0], [-0.4, 0.4, 2.0]])
    faces = np.array([[0, 2, 1]])
    raster = rasterize(verts, faces, K, 40, 30)
    normals = face_normals(verts, faces)
    albedo = np.array([[0.8, 0.5, 0.2]])
    bg = (0.1, 0.2, 0.3)
    mask = raster.mask
    assert mask.sum() > 20
    facing = shade_lambert(raster, normals, albedo, [0.0, 0.0, -1.0], ambient=0.25, background=bg)
    assert facing.dtype == np.float32 and facing.shape == (30, 40, 3)
    np.testing.assert_allclose(facing[mask], np.broadcast_to(albedo, (mask.sum(), 3)), rtol=1e-6)
    np.testing.assert_allclose(facing[~mask], np.broadcast_to(bg, ((~mask).sum(), 3)), rtol=1e-6)
    grazing = shade_lambert(raster, normals, albedo, [1.0, 0.0, 0.0], ambient=0.25)
    np.testing.assert_allclose(grazing[mask], np.broadcast_to(0.25 * albedo, (mask.sum(), 3)), rtol=1e-6)
    single = shade_lambert(raster, normals, albedo[0], [0.0, 0.0, -1.0], background=bg)  # one RGB for all
    np.testing.assert_array_equal(single, facing)
    behind = shade_lambert(raster, normals, albedo, [0.0, 0.0, 5.0])  # two-sided
    np.testing.assert_allclose(behind, shade_lambert(raster, normals, albedo, [0.0, 0.0, -1.0]))
    with pytest.raises(RenderError):
        shade_lambert(raster, normals, albedo, [0.0, 0.0, 0.0])
    with pytest.raises(RenderError):
        shade_lambert(raster, normals, np.array([[1.5, 0.0, 0.0]]), [0.0, 0.0, 1.0])
    with pytest.raises(RenderError):
        shade_lambert(raster, normals[:0], albedo[:0], [0.0, 0.0, 1.0])


def test_shading_of_a_mesh_stays_in_unit_range() -> None:
    mesh = sphere_in_front()
    verts, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    width, height = 64, 48
    raster = rasterize(verts, faces, pinhole(60.0, width, height), width, height, return_barycentric=True)
    rng = np.random.default_rng(0)
    albedo = rng.uniform(0.0, 1.0, size=(len(faces), 3))
    light = np.array([0.3, -0.5, -1.0])
    flat = shade_lambert(raster, face_normals(verts, faces), albedo, light, background=(1.0, 1.0, 1.0))
    smooth = shade_lambert_smooth(
        raster, faces, vertex_normals(verts, faces), albedo, light, background=(1.0, 1.0, 1.0)
    )
    mask = raster.face_id >= 0
    for image in (flat, smooth):
        assert image.dtype == np.float32 and image.shape == (height, width, 3)
        assert image.min() >= 0.0 and image.max() <= 1.0
        np.testing.assert_array_equal(image[~mask], 1.0)
    assert np.abs(flat[mask] - smooth[mask]).mean() < 0.1
    with pytest.raises(RenderError, match="barycentric"):
        shade_lambert_smooth(
            rasterize(verts, faces, pinhole(60.0, width, height), width, height),
            faces,
            vertex_normals(verts, faces),
            albedo,
            light,
        )


def test_label_map_gives_exact_per_link_silhouettes() -> None:
    links = []
    for i, x in enumerate((-0.4, 0.0, 0.4)):
        box = trimesh.creation.box(extents=[0.3, 0.8, 0.3])
        box.apply_translation([x, 0.1 * i, 2.0 + 0.3 * i])
        links.append(box)
    mesh = trimesh.util.concatenate(links)
    labels = np.repeat(np.arange(3), [len(b.faces) for b in links])
    width, height = 60, 40
    K = pinhole(50.0, width, height)
    raster = rasterize(np.asarray(mesh.vertices), np.asarray(mesh.faces), K, width, height)
    labelled = label_map(raster, labels)
    assert labelled.dtype == np.int16 and labelled.shape == (height, width)
    np.testing.assert_array_equal(labelled == -1, raster.face_id == -1)
    for i, box in enumerate(links):
        alone = rasterize(np.asarray(box.vertices), np.asarray(box.faces), K, width, height).face_id >= 0
        silhouette = labelled == i
        assert silhouette.any()
        assert np.all(alone[silhouette])  # visible part of link i lies in its own silhouette
    with pytest.raises(RenderError):
        label_map(raster, labels[:5])
    with pytest.raises(RenderError):
        label_map(raster, labels.astype(float))


@numba.njit(cache=False)
def _setup_by_clipping(verts, uv, faces, fx, skew, cx, fy, cy, near, width, height, cull, want_bary):  # type: ignore[no-untyped-def]
    """setup_triangles with every face (also those wholly in front) taken through the clipping path."""
    cap = 2 * faces.shape[0]
    txy = np.empty((cap, 9))
    tbox = np.empty((cap, 4), dtype=np.int32)
    tface = np.empty(cap, dtype=np.int64)
    tbary = np.zeros((cap if want_bary else 1, 3, 3))
    poly = np.zeros((4, 6))
    n = 0
    for f in range(faces.shape[0]):
        i0, i1, i2 = faces[f, 0], faces[f, 1], faces[f, 2]
        if not (verts[i0, 2] >= near or verts[i1, 2] >= near or verts[i2, 2] >= near):
            continue
        if cull[f]:
            e = verts[i1] - verts[i0]
            g = verts[i2] - verts[i0]
            nrm = np.cross(e, g)
            if nrm[0] * verts[i0, 0] + nrm[1] * verts[i0, 1] + nrm[2] * verts[i0, 2] >= 0.0:
                continue
        n = _emit_clipped(verts, uv, faces, f, fx, skew, cx, fy, cy, near, width, height, want_bary, txy, tbox,
                          tface, tbary, n, poly)  # fmt: skip
    return txy, tbox, tface, tbary, n


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_setup_direct_path_gives_the_clipping_paths_bits(seed: int) -> None:
    """setup_triangles' direct path for faces in front of the near plane: the same triangles, bit for bit, as the
    general clipping path, on a soup of triangles in front, across and behind the near plane, culled and not."""
    rng = np.random.default_rng(seed)
    n = 400
    centres = rng.uniform([-1.0, -1.0, -0.2], [1.0, 1.0, 3.0], (n, 1, 3))
    verts = (centres + rng.normal(0.0, 0.3, (n, 3, 3))).reshape(-1, 3)
    faces = np.arange(3 * n, dtype=np.int64).reshape(n, 3)
    faces[:5] = faces[0]  # repeated and degenerate faces
    faces[5, 2] = faces[5, 1]
    K = pinhole(300.0, 320, 240)
    fx, skew, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    near = 0.05
    z = np.where(verts[:, 2] > 0, verts[:, 2], np.nan)
    uv = np.stack([fx * verts[:, 0] / z + cx, fy * verts[:, 1] / z + cy], axis=1)
    cull = rng.random(n) < 0.5
    for want_bary in (False, True):
        got = setup_triangles(verts, uv, faces, fx, skew, cx, fy, cy, near, 320, 240, cull, want_bary)
        ref = _setup_by_clipping(verts, uv, faces, fx, skew, cx, fy, cy, near, 320, 240, cull, want_bary)
        m = ref[4]
        assert got[4] == m and m > 50
        assert np.array_equal(got[0][:m], ref[0][:m])
        assert np.array_equal(got[1][:m], ref[1][:m])
        assert np.array_equal(got[2][:m], ref[2][:m])
        if want_bary:
            assert np.array_equal(got[3][:m], ref[3][:m])
