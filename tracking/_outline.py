"""Numba kernels of the outline renderer: the window's exact z-buffer coverage from the mesh's outline edges.

The tracker's objective needs three things of a view's render (:mod:`tracking._view_loss`): the coverage of every
pixel of the robot's window, the visible face at the covered pixel of every boundary pair (where the
antialiasing walk starts, :func:`tracking._edges.pair_crossing`), and which pixels a known occluder (the tag
plate) hides. A z-buffer of every triangle gives all three at a cost that grows with the triangle count (the
real LBR Med 7 has 73k, most of them inside the silhouette or behind it). :func:`outline_window` gives the same
three, to the pixel, at a cost that grows with the outline:

* **Coverage from the outline.** The z-buffer covers a pixel centre ``p`` iff some live triangle (in front of the
  near plane, not culled, not degenerate) contains it by the top-left rule, which is the exact test at the point
  ``p + (ε, ε²)``. The number ``N(p)`` of live triangles containing that point is a sum over their edges of
  signed crossings of the ray from it to ``+x``. An edge shared by two live triangles wound the same way on
  screen cancels, so only the edges with a nonzero *net coefficient* ``Σ sgn(f) · dir(f, e)`` over their faces
  remain: the contour edges between a face drawn and one culled or turned away, and the mesh's open borders.
  Per row, these crossings (found with the z-buffer's own canonical edge functions, so they agree with it bit
  for bit) are sorted and swept from the right: ``N`` for every pixel, covered iff ``N > 0``.
* **Visible faces on the boundary.** For a boundary pair (covered ``p_in``, uncovered ``p_out``) every live
  triangle containing ``p_in`` belongs to a surface that ends between the two centres, so it is reached by
  walking from a crossing edge of the segment back toward ``p_in`` across edges of triangles wound the same
  way. The walk's finds are checked with the z-buffer's inside test; when they number ``N(p_in)`` they are all,
  and the nearest by the z-buffer's own float32 depth (the first in face order on a tie) is the face the
  z-buffer shows. Where the walks fall short (a degenerate sliver in the way, a non-manifold edge), every live
  face of the blocks whose box holds the pixel is tested instead, with the same count check; where that fails
  too the caller renders with the z-buffer, so the result is never an approximation.
* **Occluders.** In the pixel box of the occluders' triangles (one pixel wider), the z-buffer is run on the
  occluders and on the robot's triangles of the blocks (:func:`block_layout`: up to 64 nearby faces of one
  rigid part each, :func:`block_spheres`: a bounding sphere per frame) whose projected sphere touches that box:
  there the face ids are the z-buffer's.

Besides the loops over the vertices, the faces' orientations and the edges' coefficients (a few operations
each), the work grows with the outline's length, the covered pixels it fills and the occluders' box. Exactness
holds to the z-buffer's own rules except where a vertex projects exactly onto a pixel row (a tie of measure
zero).

Conventions as in :mod:`tracking._view_loss`: window pixel coordinates, pixel centres at integers.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from robotrack_data.render.kernels import _edge_setup, _pixel_box, _signed_area, raster_band, setup_triangles
from tracking._edges import _exit_edge, shared_edge

__all__ = [
    "BLOCK_FACES",
    "NO_OUTLINE",
    "OutlineTables",
    "block_layout",
    "block_spheres",
    "edge_table",
    "mesh_tables",
    "outline_window",
    "scene_tables",
]

#: the outline renderer's tables of one scene: :func:`edge_table`'s four arrays, :func:`block_layout`'s two and
#: the frame's :func:`block_spheres` (:func:`scene_tables`)
OutlineTables = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]

#: the tables that switch the outline renderer off (:func:`tracking._view_loss.render_window`: the z-buffer alone)
NO_OUTLINE: OutlineTables = (
    np.zeros((0, 2), dtype=np.int64),
    np.zeros(1, dtype=np.int64),
    np.zeros(0, dtype=np.int64),
    np.zeros(0, dtype=np.int8),
    np.zeros(1, dtype=np.int64),
    np.zeros(0, dtype=np.int64),
    np.zeros((0, 4)),
)

#: the most faces in a block of :func:`block_layout`
BLOCK_FACES = 64
#: faces a boundary walk may cross from a crossing edge back to the covered pixel
_WALK_STEPS = 32
#: faces that may contain one pixel centre before the walk gives up (the caller falls back)
_MAX_LAYERS = 16


def edge_table(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The undirected edges of ``faces`` ``(F, 3)`` and the faces that use each one.

    Returns ``(edges, ptr, face, direction)``: ``(E, 2)`` int64 vertex pairs ``a < b``; ``(E + 1,)`` int64 offsets
    into ``face`` ``(3F,)`` int64 and ``direction`` ``(3F,)`` int8 (+1 where the face runs ``a -> b``, -1 where it
    runs ``b -> a``). Every face of an edge is listed (non-manifold edges too).
    """
    f = np.ascontiguousarray(faces, dtype=np.int64)
    n = f.shape[0]
    a = f.reshape(-1)
    b = f[:, [1, 2, 0]].reshape(-1)
    lo = np.minimum(a, b)
    hi = np.maximum(a, b)
    key = lo * (int(f.max(initial=0)) + 1) + hi
    order = np.argsort(key, kind="stable")
    ks = key[order]
    start = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]]) if n else np.zeros(0, dtype=np.int64)
    edges = np.stack([lo[order][start], hi[order][start]], axis=1) if n else np.zeros((0, 2), dtype=np.int64)
    ptr = np.append(start, 3 * n).astype(np.int64)
    face = (order // 3).astype(np.int64)
    direction = np.where(a[order] < b[order], 1, -1).astype(np.int8)
    return np.ascontiguousarray(edges, dtype=np.int64), ptr, face, direction


def block_layout(verts: np.ndarray, faces: np.ndarray, n_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """Blocks of at most :data:`BLOCK_FACES` nearby faces among the first ``n_faces`` of ``faces`` ``(F, 3)``, each
    within one connected part of the mesh (rigid in every pose: a link's mesh moves as one), in the order of the
    Morton code of their centroids in ``verts`` ``(V, 3)`` (any pose). Returns ``(ptr (B + 1,), face (n_faces,))``
    int64: block ``b`` is ``face[ptr[b]:ptr[b + 1]]``."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    f = np.asarray(faces[:n_faces], dtype=np.int64)
    if n_faces == 0:
        return np.zeros(1, dtype=np.int64), np.zeros(0, dtype=np.int64)
    n_v = int(f.max()) + 1
    rows = np.repeat(np.arange(n_faces), 3)
    graph = coo_matrix((np.ones(3 * n_faces), (rows, f.reshape(-1))), shape=(n_faces, n_v)).tocsr()
    _, label = connected_components(graph @ graph.T, directed=False)
    centre = np.asarray(verts, dtype=np.float64)[f].mean(axis=1)
    code = np.zeros(n_faces, dtype=np.int64)
    for part in np.unique(label):
        sel = np.flatnonzero(label == part)
        c = centre[sel]
        lo, span = c.min(axis=0), np.ptp(c, axis=0).max()
        q = np.clip(((c - lo) / (span if span > 0 else 1.0) * 1023).astype(np.int64), 0, 1023)
        m = np.zeros(len(sel), dtype=np.int64)
        for bit in range(10):
            for axis in range(3):
                m |= ((q[:, axis] >> bit) & 1) << (3 * bit + axis)
        code[sel] = m
    order = np.lexsort((code, label))
    starts = [0]
    lab = label[order]
    for i in range(1, n_faces + 1):
        if i == n_faces or lab[i] != lab[i - 1] or i - starts[-1] == BLOCK_FACES:
            starts.append(i)
    return np.asarray(starts, dtype=np.int64), order.astype(np.int64)


@numba.njit(cache=True, nogil=True)
def block_spheres(verts: np.ndarray, faces: np.ndarray, ptr: np.ndarray, face: np.ndarray) -> np.ndarray:
    """``(B, 4)``: per block of :func:`block_layout`, a sphere ``(x, y, z, r)`` holding its faces' vertices
    ``verts`` ``(V, 3)`` (the centre of their box, the largest distance, widened by a relative 1e-9)."""
    nb = ptr.shape[0] - 1
    out = np.zeros((nb, 4))
    for b in range(nb):
        lo = np.full(3, np.inf)
        hi = np.full(3, -np.inf)
        for j in range(ptr[b], ptr[b + 1]):
            f = face[j]
            for k in range(3):
                i = faces[f, k]
                for c in range(3):
                    lo[c] = min(lo[c], verts[i, c])
                    hi[c] = max(hi[c], verts[i, c])
        cx = 0.5 * (lo[0] + hi[0])
        cy = 0.5 * (lo[1] + hi[1])
        cz = 0.5 * (lo[2] + hi[2])
        r2 = 0.0
        for j in range(ptr[b], ptr[b + 1]):
            f = face[j]
            for k in range(3):
                i = faces[f, k]
                dx = verts[i, 0] - cx
                dy = verts[i, 1] - cy
                dz = verts[i, 2] - cz
                r2 = max(r2, dx * dx + dy * dy + dz * dz)
        out[b, 0] = cx
        out[b, 1] = cy
        out[b, 2] = cz
        out[b, 3] = math.sqrt(r2) * (1.0 + 1e-9) + 1e-9
    return out


def mesh_tables(verts: np.ndarray, faces: np.ndarray, n_faces: int) -> tuple[np.ndarray, ...]:
    """What the outline renderer needs of a mesh once: :func:`edge_table` of ``faces`` and :func:`block_layout`
    of its first ``n_faces`` (the robot's; ``verts`` any pose of it)."""
    return (*edge_table(faces), *block_layout(verts, faces, n_faces))


def scene_tables(mesh: tuple[np.ndarray, ...], verts: np.ndarray, faces: np.ndarray) -> OutlineTables:
    """The outline renderer's tables of one frame: the :func:`mesh_tables` and the blocks' spheres for the posed
    vertices ``verts`` ``(V, 3)``."""
    edges, ptr, face, direction, block_ptr, block_face = mesh
    return edges, ptr, face, direction, block_ptr, block_face, block_spheres(verts, faces, block_ptr, block_face)


@numba.njit(cache=True, nogil=True)
def _culled(cam: np.ndarray, faces: np.ndarray, f: int) -> bool:
    """:func:`~robotrack_data.render.kernels.setup_triangles`'s back-face test of face ``f`` (same operations)."""
    i0 = faces[f, 0]
    i1 = faces[f, 1]
    i2 = faces[f, 2]
    z0 = cam[i0, 2]
    ex = cam[i1, 0] - cam[i0, 0]
    ey = cam[i1, 1] - cam[i0, 1]
    ez = cam[i1, 2] - z0
    gx = cam[i2, 0] - cam[i0, 0]
    gy = cam[i2, 1] - cam[i0, 1]
    gz = cam[i2, 2] - z0
    nx = ey * gz - ez * gy
    ny = ez * gx - ex * gz
    nz = ex * gy - ey * gx
    facing: float = nx * cam[i0, 0] + ny * cam[i0, 1] + nz * z0
    return facing >= 0.0


@numba.njit(cache=True, nogil=True)
def _face_signs(cam: np.ndarray, uv: np.ndarray, faces: np.ndarray, n_faces: int, cull: np.ndarray) -> np.ndarray:
    """Per face ``f < n_faces``: +1 / -1 by the sign of its screen area as the z-buffer computes it, 0 where the
    z-buffer skips it (culled as facing away by :func:`~robotrack_data.render.kernels.setup_triangles`'s test, or
    degenerate). All vertices are in front of the near plane."""
    sgn = np.zeros(n_faces, dtype=np.int8)
    for f in range(n_faces):
        i0 = faces[f, 0]
        i1 = faces[f, 1]
        i2 = faces[f, 2]
        if cull[f] and _culled(cam, faces, f):
            continue
        area = _signed_area(uv[i0, 0], uv[i0, 1], uv[i1, 0], uv[i1, 1], uv[i2, 0], uv[i2, 1])
        if area > 0.0:
            sgn[f] = 1
        elif area < 0.0:
            sgn[f] = -1
    return sgn


@numba.njit(cache=True, nogil=True)
def _left_of(px: float, py: float, dxc: float, dyc: float, x: float, y: float) -> bool:
    """Whether ``(x, y) + (ε, ε²)`` lies left of the canonical edge (``dyc != 0``), by the z-buffer's edge function."""
    w: float = dxc * (y - py) - dyc * (x - px)
    return w > 0.0 if dyc > 0.0 else w < 0.0


@numba.njit(cache=True, nogil=True)
def _raster_depth(
    cam: np.ndarray, uv: np.ndarray, faces: np.ndarray, f: int, x: float, y: float
) -> tuple[bool, np.float32]:
    """Whether the z-buffer's triangle of face ``f`` (every vertex in front of the near plane) covers the pixel
    centre ``(x, y)``, and its float32 depth there, computed as :func:`~robotrack_data.render.kernels.raster_band`
    does (same vertex order, edge setup and operations)."""
    i0 = faces[f, 0]
    i1 = faces[f, 1]
    i2 = faces[f, 2]
    area = _signed_area(uv[i0, 0], uv[i0, 1], uv[i1, 0], uv[i1, 1], uv[i2, 0], uv[i2, 1])
    if area < 0.0:
        i1, i2 = i2, i1
    ax, ay, za = uv[i0, 0], uv[i0, 1], 1.0 / cam[i0, 2]
    bx, by, zb = uv[i1, 0], uv[i1, 1], 1.0 / cam[i1, 2]
    cx, cy, zc = uv[i2, 0], uv[i2, 1], 1.0 / cam[i2, 2]
    p0x, p0y, d0x, d0y, s0, o0 = _edge_setup(bx, by, cx, cy)
    p1x, p1y, d1x, d1y, s1, o1 = _edge_setup(cx, cy, ax, ay)
    p2x, p2y, d2x, d2y, s2, o2 = _edge_setup(ax, ay, bx, by)
    r0 = d0x * (y - p0y)
    r1 = d1x * (y - p1y)
    r2 = d2x * (y - p2y)
    w0 = s0 * (r0 - d0y * (x - p0x))
    w1 = s1 * (r1 - d1y * (x - p1x))
    w2 = s2 * (r2 - d2y * (x - p2x))
    inside = ((w0 > 0.0) | ((w0 == 0.0) & o0)) & ((w1 > 0.0) | ((w1 == 0.0) & o1)) & ((w2 > 0.0) | ((w2 == 0.0) & o2))
    if not inside:
        return False, np.float32(np.inf)
    q0 = w0 * za
    q1 = w1 * zb
    q2 = w2 * zc
    qs = q0 + q1 + q2
    return True, np.float32((w0 + w1 + w2) / qs)


@numba.njit(cache=True, nogil=True)
def _contour_edges(
    edges: np.ndarray, ptr: np.ndarray, face: np.ndarray, direction: np.ndarray, sgn: np.ndarray, n_faces: int
) -> tuple[np.ndarray, np.ndarray, int]:
    """The edges with a nonzero net coefficient ``Σ sgn(f) dir(f, e)`` over their faces (``f < n_faces``), and
    their coefficients; ``(index, coefficient, count)``."""
    n_e = edges.shape[0]
    idx = np.empty(n_e, dtype=np.int64)
    coef = np.empty(n_e, dtype=np.int64)
    n = 0
    for e in range(n_e):
        c = 0
        for j in range(ptr[e], ptr[e + 1]):
            f = face[j]
            if f < n_faces:
                c += sgn[f] * direction[j]
        if c != 0:
            idx[n] = e
            coef[n] = c
            n += 1
    return idx, coef, n


@numba.njit(cache=True, nogil=True)
def _crossing_offsets(uv: np.ndarray, edges: np.ndarray, idx: np.ndarray, n_c: int, axis: int, n: int) -> np.ndarray:
    """``(n + 1,)`` offsets of the crossings of the contour edges ``idx[:n_c]`` with the pixel rows (``axis`` 1:
    their ``y``) or columns (``axis`` 0: their ``x``) ``0 … n - 1``, grouped by row or column: the integer lines
    ``ceil(min) … ceil(max) - 1`` of the edge's end points' coordinate."""
    count = np.zeros(n + 1, dtype=np.int64)
    for i in range(n_c):
        e = idx[i]
        a = uv[edges[e, 0], axis]
        b = uv[edges[e, 1], axis]
        lo = max(math.ceil(min(a, b)), 0)
        hi = min(math.ceil(max(a, b)) - 1, n - 1)
        for k in range(lo, hi + 1):
            count[k + 1] += 1
    for k in range(n):
        count[k + 1] += count[k]
    return count


@numba.njit(cache=True, nogil=True)
def _row_crossings(
    uv: np.ndarray, edges: np.ndarray, idx: np.ndarray, coef: np.ndarray, n_c: int, w: int, h: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every crossing of a contour edge with a pixel row, as ``(row_ptr (h + 1,), col, value, edge)`` sorted by row
    and, within a row, by column: ``col`` is the last column whose centre lies left of the crossing (the pair
    ``(col, col + 1)`` straddles it; -1 if none in the window), ``value`` what it adds to ``N`` of the pixels
    ``u <= col`` of the row, ``edge`` the edge's index."""
    count = _crossing_offsets(uv, edges, idx, n_c, 1, h)
    n = count[h]
    col = np.empty(n, dtype=np.int64)
    val = np.empty(n, dtype=np.int64)
    eid = np.empty(n, dtype=np.int64)
    fill = count[:h].copy()
    for i in range(n_c):
        e = idx[i]
        a = edges[e, 0]
        b = edges[e, 1]
        ax, ay, bx, by = uv[a, 0], uv[a, 1], uv[b, 0], uv[b, 1]
        if ay == by:
            continue
        px, py, dxc, dyc, _, _ = _edge_setup(ax, ay, bx, by)
        value = coef[i] if by > ay else -coef[i]
        r0 = max(math.ceil(min(ay, by)), 0)
        r1 = min(math.ceil(max(ay, by)) - 1, h - 1)
        slope = (bx - ax) / (by - ay)
        for v in range(r0, r1 + 1):
            y = float(v)
            xs = ax + (y - ay) * slope
            u = math.ceil(xs) - 1 if abs(xs) < 1e9 else (w if xs > 0 else -1)
            u = min(max(u, -1), w - 1)
            while u + 1 <= w - 1 and _left_of(px, py, dxc, dyc, float(u + 1), y):
                u += 1
            while u >= 0 and not _left_of(px, py, dxc, dyc, float(u), y):
                u -= 1
            k = fill[v]
            fill[v] += 1
            # insertion into the row's sorted run
            while k > count[v] and col[k - 1] > u:
                col[k] = col[k - 1]
                val[k] = val[k - 1]
                eid[k] = eid[k - 1]
                k -= 1
            col[k] = u
            val[k] = value
            eid[k] = e
    return count, col, val, eid


@numba.njit(cache=True, nogil=True)
def _column_crossings(
    uv: np.ndarray, edges: np.ndarray, idx: np.ndarray, n_c: int, w: int, h: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every crossing of a contour edge with a pixel column, as ``(col_ptr (w + 1,), row, edge)`` grouped by column:
    ``row`` is ``floor`` of the crossing's ``y`` (candidates only: the walks check what they find)."""
    count = _crossing_offsets(uv, edges, idx, n_c, 0, w)
    row = np.empty(count[w], dtype=np.int64)
    eid = np.empty(count[w], dtype=np.int64)
    fill = count[:w].copy()
    for i in range(n_c):
        e = idx[i]
        a = edges[e, 0]
        b = edges[e, 1]
        ax, ay, bx, by = uv[a, 0], uv[a, 1], uv[b, 0], uv[b, 1]
        if ax == bx:
            continue
        c0 = max(math.ceil(min(ax, bx)), 0)
        c1 = min(math.ceil(max(ax, bx)) - 1, w - 1)
        slope = (by - ay) / (bx - ax)
        for x in range(c0, c1 + 1):
            ys = ay + (float(x) - ax) * slope
            k = fill[x]
            fill[x] += 1
            row[k] = math.floor(ys) if abs(ys) < 1e9 else -2
            eid[k] = e
    return count, row, eid


@numba.njit(cache=True, nogil=True)
def _occluder_box(
    cam: np.ndarray, uv: np.ndarray, faces: np.ndarray, n_silhouette_faces: int, cull: np.ndarray, w: int, h: int
) -> tuple[int, int, int, int]:
    """The pixel box ``(u0, u1, v0, v1)`` (inclusive) of the occluders' live triangles, one pixel wider, in the
    window; ``u0 > u1`` if they cover no pixel centre."""
    bu0, bu1, bv0, bv1 = w, -1, h, -1
    for f in range(n_silhouette_faces, faces.shape[0]):
        i0 = faces[f, 0]
        i1 = faces[f, 1]
        i2 = faces[f, 2]
        if cull[f] and _culled(cam, faces, f):
            continue
        u0, u1, v0, v1 = _pixel_box(uv[i0, 0], uv[i0, 1], uv[i1, 0], uv[i1, 1], uv[i2, 0], uv[i2, 1], w, h)
        if u0 > u1 or v0 > v1:
            continue
        bu0 = min(bu0, u0)
        bu1 = max(bu1, u1)
        bv0 = min(bv0, v0)
        bv1 = max(bv1, v1)
    if bu0 > bu1:
        return 1, 0, 1, 0
    return max(bu0 - 1, 0), min(bu1 + 1, w - 1), max(bv0 - 1, 0), min(bv1 + 1, h - 1)


@numba.njit(cache=True, nogil=True)
def _block_boxes(blocks: np.ndarray, M: np.ndarray, K: np.ndarray, u0w: int, v0w: int, near: float) -> np.ndarray:
    """``(B, 4)``: a window pixel box ``(u_lo, u_hi, v_lo, v_hi)`` (floats, one pixel wider) holding each block's
    projected sphere (``M``: base frame -> the view's camera); unbounded where the sphere reaches the near plane."""
    fx, skew, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2] - u0w, K[1, 1], K[1, 2] - v0w
    out = np.empty((blocks.shape[0], 4))
    for b in range(blocks.shape[0]):
        sx, sy, sz, r = blocks[b, 0], blocks[b, 1], blocks[b, 2], blocks[b, 3]
        X = M[0, 0] * sx + M[0, 1] * sy + M[0, 2] * sz + M[0, 3]
        Y = M[1, 0] * sx + M[1, 1] * sy + M[1, 2] * sz + M[1, 3]
        Z = M[2, 0] * sx + M[2, 1] * sy + M[2, 2] * sz + M[2, 3]
        if Z - r > near:
            xl = min((X - r) / (Z - r), (X - r) / (Z + r))
            xh = max((X + r) / (Z - r), (X + r) / (Z + r))
            yl = min((Y - r) / (Z - r), (Y - r) / (Z + r))
            yh = max((Y + r) / (Z - r), (Y + r) / (Z + r))
            out[b, 0] = fx * xl + min(skew * yl, skew * yh) + cx - 1.0
            out[b, 1] = fx * xh + max(skew * yl, skew * yh) + cx + 1.0
            out[b, 2] = fy * yl + cy - 1.0
            out[b, 3] = fy * yh + cy + 1.0
        else:
            out[b, 0] = -np.inf
            out[b, 1] = np.inf
            out[b, 2] = -np.inf
            out[b, 3] = np.inf
    return out


@numba.njit(cache=True, nogil=True)
def _occluder_region(
    cam: np.ndarray,
    uv: np.ndarray,
    K: np.ndarray,
    u0w: int,
    v0w: int,
    faces: np.ndarray,
    n_silhouette_faces: int,
    cull: np.ndarray,
    boxes: np.ndarray,
    block_ptr: np.ndarray,
    block_face: np.ndarray,
    near: float,
    box: tuple[int, int, int, int],
    fid2: np.ndarray,
) -> None:
    """Z-buffer the occluders and the robot's faces of the blocks whose ``boxes`` (:func:`_block_boxes`) meet
    ``box`` (window pixels, inclusive) into ``fid2``'s ``box``, exactly as
    :func:`tracking._view_loss.rasterise_window` would there."""
    h, w = fid2.shape
    bu0, bu1, bv0, bv1 = box
    fx, skew, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2] - u0w, K[1, 1], K[1, 2] - v0w
    n_occ = faces.shape[0] - n_silhouette_faces
    pick = np.empty(faces.shape[0], dtype=np.int64)
    n = 0
    for b in range(boxes.shape[0]):
        if boxes[b, 1] < bu0 or boxes[b, 0] > bu1 or boxes[b, 3] < bv0 or boxes[b, 2] > bv1:
            continue
        for j in range(block_ptr[b], block_ptr[b + 1]):
            pick[n] = block_face[j]
            n += 1
    pick[:n] = np.sort(pick[:n])  # the z-buffer's order: ties of depth go to the first face
    for j in range(n_occ):
        pick[n] = n_silhouette_faces + j
        n += 1
    sub = np.empty((n, 3), dtype=np.int64)
    sub_cull = np.empty(n, dtype=np.bool_)
    for i in range(n):
        for k in range(3):
            sub[i, k] = faces[pick[i], k]
        sub_cull[i] = cull[pick[i]]
    txy, tbox, tface, tbary, n_tri = setup_triangles(cam, uv, sub, fx, skew, cx, fy, cy, near, w, h, sub_cull, False)
    for t in range(n_tri):
        tbox[t, 0] = max(tbox[t, 0], bu0)
        tbox[t, 1] = min(tbox[t, 1], bu1)
        tbox[t, 2] = max(tbox[t, 2], bv0)
        tbox[t, 3] = min(tbox[t, 3], bv1)
        tface[t] = pick[tface[t]]
    depth = np.empty((h, w), dtype=np.float32)
    for v in range(bv0, bv1 + 1):
        for u in range(bu0, bu1 + 1):
            depth[v, u] = np.inf
            fid2[v, u] = -1
    no_bary = np.zeros((1, 1, 3), dtype=np.float32)
    raster_band(txy, tbox, tface, tbary, n_tri, 0, 1, False, depth, fid2, no_bary)


@numba.njit(cache=True, nogil=True)
def _visible_in_blocks(
    cam: np.ndarray,
    uv: np.ndarray,
    faces: np.ndarray,
    sgn: np.ndarray,
    boxes: np.ndarray,
    block_ptr: np.ndarray,
    block_face: np.ndarray,
    x: float,
    y: float,
    need: int,
) -> int:
    """The face the z-buffer shows at the centre ``(x, y)``, from every live face of the blocks whose box holds it
    (all the faces that can contain it); -1 unless exactly ``need`` contain it."""
    best = -1
    z_best = np.float32(np.inf)
    n = 0
    for b in range(boxes.shape[0]):
        if not (boxes[b, 0] <= x <= boxes[b, 1] and boxes[b, 2] <= y <= boxes[b, 3]):
            continue
        for j in range(block_ptr[b], block_ptr[b + 1]):
            f = block_face[j]
            if sgn[f] == 0:
                continue
            inside, z = _raster_depth(cam, uv, faces, f, x, y)
            if inside:
                n += 1
                if z < z_best or (z == z_best and f < best):  # of equal depths the z-buffer keeps the first face
                    z_best = z
                    best = f
    return best if n == need else -1


@numba.njit(cache=True, nogil=True)
def _row_count(row_ptr: np.ndarray, col: np.ndarray, val: np.ndarray, v: int, u: int) -> int:
    """``N`` at pixel ``(u, v)``: the values of row ``v``'s crossings right of it."""
    n = 0
    for k in range(row_ptr[v], row_ptr[v + 1]):
        if col[k] >= u:
            n += val[k]
    return n


@numba.njit(cache=True, nogil=True)
def _resolve(
    p_in: int,
    p_out: int,
    axis: int,
    w: int,
    cam: np.ndarray,
    uv: np.ndarray,
    faces: np.ndarray,
    nbr: np.ndarray,
    sgn: np.ndarray,
    n_silhouette_faces: int,
    edges: np.ndarray,
    ptr: np.ndarray,
    face: np.ndarray,
    row_ptr: np.ndarray,
    col: np.ndarray,
    val: np.ndarray,
    reid: np.ndarray,
    col_ptr: np.ndarray,
    crow: np.ndarray,
    ceid: np.ndarray,
    need: int,
    found: np.ndarray,
) -> int:
    """The face the z-buffer shows at the covered centre ``p_in`` of a boundary pair (see the module docstring),
    or -1 if the walks do not find all ``need`` (``N(p_in)``) faces that contain it."""
    if need <= 0 or need > _MAX_LAYERS:
        return -1
    x_in = float(p_in % w)
    y_in = float(p_in // w)
    x_out = float(p_out % w)
    y_out = float(p_out // w)
    n_found = 0
    best = -1
    z_best = np.float32(np.inf)
    if axis == 0:
        v = p_in // w
        c = min(p_in % w, p_out % w)
        k0, k1 = row_ptr[v], row_ptr[v + 1]
    else:
        c = min(p_in // w, p_out // w)
        x = p_in % w
        k0, k1 = col_ptr[x], col_ptr[x + 1]
    for k in range(k0, k1):
        if axis == 0:
            if col[k] != c:
                continue
            e = reid[k]
        else:
            if abs(crow[k] - c) > 1:
                continue
            e = ceid[k]
        ea = edges[e, 0]
        eb = edges[e, 1]
        for j in range(ptr[e], ptr[e + 1]):
            g = face[j]
            if g >= n_silhouette_faces or sgn[g] == 0:
                continue
            s = sgn[g]
            skip = shared_edge(faces, g, ea, eb)
            f = g
            for _ in range(_WALK_STEPS):
                inside, z = _raster_depth(cam, uv, faces, f, x_in, y_in)
                if inside:
                    dup = False
                    for i in range(n_found):
                        if found[i] == f:
                            dup = True
                    if not dup:
                        if n_found == _MAX_LAYERS:
                            return -1
                        found[n_found] = f
                        n_found += 1
                        if z < z_best or (z == z_best and f < best):  # the z-buffer keeps the first of equals
                            z_best = z
                            best = f
                    break
                kx, _t = _exit_edge(uv, faces, f, float(s), x_out, y_out, x_in, y_in, skip)
                if kx < 0:
                    break
                g2 = nbr[f, kx]
                if g2 < 0 or g2 >= n_silhouette_faces or sgn[g2] != s:
                    break
                skip = shared_edge(faces, g2, faces[f, kx], faces[f, (kx + 1) % 3])
                f = g2
    return best if n_found == need else -1


@numba.njit(cache=True, nogil=True)
def outline_window(
    cam: np.ndarray,
    uv: np.ndarray,
    M: np.ndarray,
    K: np.ndarray,
    u0: int,
    v0: int,
    w: int,
    h: int,
    faces: np.ndarray,
    nbr: np.ndarray,
    n_silhouette_faces: int,
    cull: np.ndarray,
    near: float,
    edges: np.ndarray,
    ptr: np.ndarray,
    face: np.ndarray,
    direction: np.ndarray,
    block_ptr: np.ndarray,
    block_face: np.ndarray,
    blocks: np.ndarray,
) -> tuple[bool, np.ndarray, int]:
    """The window's face ids ``(h, w)`` int32 by the outline (see the module docstring): -1 empty, an occluder's
    face where it is visible, the visible robot face at the covered pixel of every boundary pair and under the
    occluders' box, and 0 at the other covered pixels (their face is not needed). ``uv``: the window's pixel
    coordinates; every vertex in front of the near plane; ``block_ptr``, ``block_face``: :func:`block_layout` of
    the robot's faces, ``blocks`` their spheres in this frame (:func:`block_spheres`). Returns
    ``(ok, fid2, n_block)``, ``n_block`` the boundary pixels whose face came from the blocks rather than a walk;
    where ``ok`` is False the caller renders with the z-buffer instead."""
    fid2 = np.full((h, w), -1, dtype=np.int32)
    sgn = _face_signs(cam, uv, faces, n_silhouette_faces, cull)
    idx, coef, n_c = _contour_edges(edges, ptr, face, direction, sgn, n_silhouette_faces)
    row_ptr, col, val, reid = _row_crossings(uv, edges, idx, coef, n_c, w, h)
    for v in range(h):
        k = row_ptr[v + 1] - 1
        n = 0
        u_hi = w - 1
        while k >= row_ptr[v]:
            c = col[k]
            if n < 0:
                return False, fid2, 0
            if n > 0:
                for u in range(c + 1, u_hi + 1):
                    fid2[v, u] = 0
            while k >= row_ptr[v] and col[k] == c:
                n += val[k]
                k -= 1
            u_hi = c
        if n != 0:  # every row's crossings sum to zero: the window holds the whole outline
            return False, fid2, 0
    boxes = _block_boxes(blocks, M, K, u0, v0, near)
    bu0, bu1, bv0, bv1 = 1, 0, 1, 0
    if faces.shape[0] > n_silhouette_faces:
        bu0, bu1, bv0, bv1 = _occluder_box(cam, uv, faces, n_silhouette_faces, cull, w, h)
        if bu0 <= bu1:
            _occluder_region(
                cam,
                uv,
                K,
                u0,
                v0,
                faces,
                n_silhouette_faces,
                cull,
                boxes,
                block_ptr,
                block_face,
                near,
                (bu0, bu1, bv0, bv1),
                fid2,
            )
    col_ptr, crow, ceid = _column_crossings(uv, edges, idx, n_c, w, h)
    # the pairs that may straddle the outline: each row crossing's, and each column crossing's (a row either side)
    n_cand = row_ptr[h] + 3 * crow.shape[0]
    cand = np.empty((n_cand, 3), dtype=np.int64)
    n = 0
    for v in range(h):
        for i in range(row_ptr[v], row_ptr[v + 1]):
            u = col[i]
            if 0 <= u < w - 1:
                cand[n, 0], cand[n, 1], cand[n, 2] = v * w + u, v * w + u + 1, 0
                n += 1
    for x in range(w):
        for i in range(col_ptr[x], col_ptr[x + 1]):
            for y in range(crow[i] - 1, crow[i] + 2):
                if 0 <= y < h - 1:
                    cand[n, 0], cand[n, 1], cand[n, 2] = y * w + x, (y + 1) * w + x, 1
                    n += 1
    done = np.zeros(h * w, dtype=np.bool_)
    found = np.empty(_MAX_LAYERS, dtype=np.int64)
    fid = fid2.reshape(-1)
    n_block = 0
    for i in range(n):
        p, q = cand[i, 0], cand[i, 1]
        cp = 0 <= fid[p] < n_silhouette_faces
        if cp == (0 <= fid[q] < n_silhouette_faces):
            continue
        p_in, p_out = (p, q) if cp else (q, p)
        if done[p_in]:
            continue
        done[p_in] = True
        vi = p_in // w
        ui = p_in % w
        if bv0 <= vi <= bv1 and bu0 <= ui <= bu1:
            continue  # the z-buffer's own face
        need = _row_count(row_ptr, col, val, vi, ui)
        f = _resolve(
            p_in, p_out, cand[i, 2], w, cam, uv, faces, nbr, sgn, n_silhouette_faces, edges, ptr, face,
            row_ptr, col, val, reid, col_ptr, crow, ceid, need, found,
        )  # fmt: skip
        if f < 0:
            f = _visible_in_blocks(cam, uv, faces, sgn, boxes, block_ptr, block_face, float(ui), float(vi), need)
            if f < 0:
                return False, fid2, 0
            n_block += 1
        fid[p_in] = f
    return True, fid2, n_block
