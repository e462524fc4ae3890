"""Numba kernels of the outline renderer: the window's exact z-buffer face ids from the mesh's outline edges.

The tracker's objective needs three things of a view's render (:mod:`tracking._view_loss`): the coverage of every
pixel of the robot's window, the visible face at the covered pixel of every boundary pair (where the
antialiasing walk starts, :func:`tracking._edges.pair_crossing`), and which pixels a known occluder (the tag
plate) hides. A z-buffer of every triangle gives all three at a cost that grows with the triangle count (the
real LBR Med 7 has 73k, most of them inside the silhouette or behind it). :func:`outline_window` gives the same
three, to the pixel:

* **Coverage from the outline.** The z-buffer covers a pixel centre ``p`` iff some live triangle (in front of the
  near plane, not culled, not degenerate) contains it by the top-left rule, which is the exact test at the point
  ``p + (ε, ε²)``. The number ``N(p)`` of live triangles containing that point is a sum over their edges of
  signed crossings of the ray from it to ``+x``. An edge shared by two live triangles wound the same way on
  screen cancels, so only the edges with a nonzero *net coefficient* ``Σ sgn(f) · dir(f, e)`` over their faces
  remain: the contour edges between a face drawn and one culled or turned away, and the mesh's open borders.
  Per row, these crossings (found with the z-buffer's own canonical edge functions, so they agree with it bit
  for bit) are sorted and swept from the right: ``N`` for every pixel, covered iff ``N > 0``. The sweep also
  returns the covered pixels as maximal runs per row (:data:`CoverageRuns`), from which the pixels below and
  the objective's coverage sums and boundary pairs (:func:`tracking._view_loss.hard_coverage`,
  :func:`tracking._view_loss.window_pairs`) are found without visiting every pixel of the window.
* **The faces where they are read, by a z-buffer of few triangles.** The pixels whose face the objective reads
  (the covered pixel of every boundary pair, and the occluders' pixel box, one pixel wider) are found from the
  runs (their ends, and their columns the row above or below does not cover) and counted in a summed-area
  table; every live robot face whose pixel box meets one of them, and the occluders' faces, are
  z-buffered in face order. Every triangle that contains such a pixel is among them, so there the depth test
  sees what the full z-buffer sees and keeps the same face (the first of equal depths). Off the silhouette and
  the plate, that is about one triangle in seven of those on screen.
* **Face signs that carry over between iterations.** A face's sign (drawn, and wound which way on screen) can
  only change when the camera centre crosses the face's plane, or comes so near it that the z-buffer's own
  float tests could round the other way. Each view keeps an *anchor* (:func:`view_state`): the pose of the
  last full pass, every face's sign there, the edges' net coefficients, and the faces to test again: those
  whose plane passes within :data:`ANCHOR_RADIUS_M` of the anchor's camera centre, plus a margin (a thousandfold
  over the rounding of the facing test, the frame's departure from a rigid motion, and a floor on the screen
  area, so that slivers are always tested). While the camera centre stays within that radius of the anchor's (and
  the window coordinates within twice their size there: the area test's rounding grows with them),
  only those faces (2-3 % of the real Med 7's) are tested again, and their edges' coefficients updated; further
  away, or for a non-rigid pose, a full pass makes a new anchor. A new posed scene (vertices, faces or
  culling) needs a new anchor too (:func:`forget_anchor`; the caller knows when its scene changes, and no pass
  over the faces checks it at every call). The face's facing value at the new pose differs from the anchor's
  by at most ``|n| r`` (``n`` its normal, ``r`` the distance the camera centre moved), and its screen area is
  ``fx fy`` times the facing value over the product of its vertices' depths, so both keep their signs.

The work that still grows with the triangle count is the vertices' projection and one pass that compares each
face's pixel box with the summed-area table; the rest grows with the outline's length, the covered pixels and the
occluders' box. Where it cannot vouch for a pixel (a count it cannot explain, a face the small z-buffer does not
confirm) it returns ``ok = False`` and the caller renders with the z-buffer, so the result is never an
approximation. Exactness holds to the z-buffer's own rules except where a vertex projects exactly onto a pixel
row (a tie of measure zero).

Conventions as in :mod:`tracking._view_loss`: window pixel coordinates, pixel centres at integers; camera
matrices ``M`` ``(3, 4)`` map base-frame points into the view's camera (OpenCV optical frame).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from robotrack_data.render.kernels import _edge_setup, _pixel_box, _signed_area, raster_band, setup_triangles

__all__ = [
    "ANCHOR_RADIUS_M",
    "INFO_SLOT",
    "NO_OUTLINE",
    "SIGNS_SLOT",
    "CoverageRuns",
    "OutlineTables",
    "all_rows",
    "edge_table",
    "forget_anchor",
    "mesh_tables",
    "outline_window",
    "view_state",
]

#: the outline renderer's tables of one view of one scene: :func:`mesh_tables`' three arrays and the eight of
#: :func:`view_state` (the anchor's pose ``[:3]`` and the window coordinates' size it vouches within ``[3, 0]``,
#: its counts, the face signs, the faces to test again with their vertices and culling, the edges' net
#: coefficients, the contour edges, their places in that list, and that list's end vertices and coefficients:
#: the kernels of every call read these lists in order, not the mesh's tables at random)
OutlineTables = tuple[
    np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
    np.ndarray, np.ndarray,
]  # fmt: skip

#: the covered pixels of a window ``(h, w)`` as runs: ``(run_ptr (h + 1,), runs (n, 2), d0, d1)``, row ``v``'s
#: maximal runs of covered columns ``[a, b]`` (inclusive, left to right) in ``runs[run_ptr[v]:run_ptr[v + 1]]``,
#: except the rows ``d0 … d1`` (none if ``d0 > d1``), which are read from the face ids; with an empty ``run_ptr``
#: every row is (``d0 = 0``, ``d1 = h - 1``)
CoverageRuns = tuple[np.ndarray, np.ndarray, int, int]

#: where :func:`view_state`'s counts (``info``) and face signs lie in :data:`OutlineTables`
INFO_SLOT, SIGNS_SLOT = 4, 5

#: :func:`view_state`'s own eight arrays (the anchor), as the kernels that keep it take them
AnchorState = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]

#: how far (metres) a view's camera centre may move from its anchor's before a full pass makes a new anchor
ANCHOR_RADIUS_M = 0.03
#: the least screen area (px², twice the triangle's) of a face the anchor may vouch for: a thousandfold over
#: the rounding of the z-buffer's area test in window coordinates
_AREA_FLOOR_PX2 = 1e-6
#: relative rounding margin of a face's facing test (a thousandfold over float64's)
_FACING_ROUNDING = 1e-12
#: the area test's rounding margin per squared window coordinate (px²/px², a thousandfold over float64's)
_AREA_ROUNDING = 1e-12

# the slots of view_state's info array: an anchor is held; faces to test again; contour edges; anchors made
# for this scene
_VALID, _N_RETEST, _N_CONTOUR, _N_ANCHORS = 0, 1, 2, 3


NO_OUTLINE: OutlineTables = (
    np.zeros((0, 2), dtype=np.int64),
    np.zeros((0, 3), dtype=np.int64),
    np.zeros((0, 3), dtype=np.int8),
    np.zeros((4, 4)),
    np.zeros(4, dtype=np.int64),
    np.zeros(0, dtype=np.int8),
    np.zeros((0, 5), dtype=np.int32),
    np.zeros(0, dtype=np.int64),
    np.zeros(0, dtype=np.int64),
    np.zeros(0, dtype=np.int64),
    np.zeros((0, 3), dtype=np.int32),
)
"""The tables that switch the outline renderer off (:func:`tracking._view_loss.render_window`: the z-buffer
alone)."""


@numba.njit(cache=True, nogil=True)
def all_rows(h: int) -> CoverageRuns:
    """:data:`CoverageRuns` that read every row of an ``h``-row window from its face ids."""
    return np.zeros(0, dtype=np.int64), np.zeros((0, 2), dtype=np.int64), 0, h - 1


def edge_table(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The undirected edges of ``faces`` ``(F, 3)`` and the faces that use each one.

    Returns ``(edges, ptr, face, direction)``: ``(E, 2)`` int64 vertex pairs ``a < b``; ``(E + 1,)`` int64 offsets
    into ``face`` ``(3F,)`` int64 and ``direction`` ``(3F,)`` int8 (+1 where the face runs ``a -> b``, -1 where it
    runs ``b -> a``). Every face of an edge is listed (non-manifold edges too).
    """
    return _edge_table(*_half_edge_order(np.ascontiguousarray(faces, dtype=np.int64)))


def _edge_table(
    a: np.ndarray, b: np.ndarray, order: np.ndarray, start: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`edge_table` from :func:`_half_edge_order`'s arrays."""
    lo = np.minimum(a, b)[order][start]
    hi = np.maximum(a, b)[order][start]
    edges = np.stack([lo, hi], axis=1) if len(order) else np.zeros((0, 2), dtype=np.int64)
    ptr = np.append(start, len(order)).astype(np.int64)
    face = (order // 3).astype(np.int64)
    direction = np.where(a[order] < b[order], 1, -1).astype(np.int8)
    return np.ascontiguousarray(edges, dtype=np.int64), ptr, face, direction


def _half_edge_order(f: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The ``3F`` half-edges of ``f`` (face ``i``'s edge ``k`` runs from vertex ``k`` to ``k + 1``, flattened as
    ``3 i + k``): their ends ``a``, ``b``, the stable order that groups them by undirected edge, and where each
    group starts in that order."""
    a = f.reshape(-1)
    b = f[:, [1, 2, 0]].reshape(-1)
    lo = np.minimum(a, b)
    key = lo * (int(f.max(initial=0)) + 1) + np.maximum(a, b)
    order = np.argsort(key, kind="stable")
    ks = key[order]
    start = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]]) if len(ks) else np.zeros(0, dtype=np.int64)
    return a, b, order, start


def mesh_tables(faces: np.ndarray) -> tuple[np.ndarray, ...]:
    """What the outline renderer needs of a mesh ``faces`` ``(F, 3)`` once: :func:`edge_table`'s undirected edges
    ``(E, 2)``, and per face its three edges ``(F, 3)`` int64 (edge ``k`` joins vertices ``k`` and ``k + 1``, an
    index into the edges) and the face's direction along each ``(F, 3)`` int8 (+1 where it runs from the lower
    vertex index to the higher)."""
    a, b, order, start = _half_edge_order(np.ascontiguousarray(faces, dtype=np.int64))
    edges = _edge_table(a, b, order, start)[0]
    flags = np.zeros(len(order), dtype=np.int64)
    flags[start] = 1
    face_edge = np.empty(len(order), dtype=np.int64)
    face_edge[order] = np.cumsum(flags) - 1
    face_dir = np.where(a < b, 1, -1).astype(np.int8)
    return edges, face_edge.reshape(-1, 3), face_dir.reshape(-1, 3)


def view_state(mesh: tuple[np.ndarray, ...], n_faces: int) -> OutlineTables:
    """The outline renderer's tables of one view of one scene: the :func:`mesh_tables` ``mesh`` and a fresh anchor
    for the robot's ``n_faces`` faces (see the module docstring), filled in by the first :func:`outline_window`.
    The anchor belongs to one posed scene (vertices, faces and their culling): when any of them changes, start
    it afresh (:func:`forget_anchor`) or make a new one."""
    edges = mesh[0]
    n_e = edges.shape[0]
    if n_e and int(edges.max()) > np.iinfo(np.int32).max:  # the lists below hold vertex indices as int32
        raise ValueError(f"the outline renderer takes meshes of fewer than 2**31 vertices, not {int(edges.max()) + 1}")
    return (
        *mesh,
        np.zeros((4, 4)),
        np.zeros(4, dtype=np.int64),
        np.zeros(n_faces, dtype=np.int8),
        np.zeros((n_faces, 5), dtype=np.int32),
        np.zeros(n_e, dtype=np.int64),
        np.zeros(n_e, dtype=np.int64),
        np.full(n_e, -1, dtype=np.int64),
        np.zeros((n_e, 3), dtype=np.int32),
    )  # type: ignore[return-value]


def forget_anchor(tables: OutlineTables) -> None:
    """Make :func:`view_state`'s tables start afresh (for a new posed scene of the same mesh and robot faces): the
    next :func:`outline_window` makes a new anchor, filling every array again (the count of anchors starts again)."""
    tables[INFO_SLOT][:] = 0


@numba.njit(cache=True, nogil=True)
def _facing(cam: np.ndarray, faces: np.ndarray, f: int) -> tuple[float, float, float, float]:
    """Face ``f``'s facing value as :func:`~robotrack_data.render.kernels.setup_triangles`' back-face test computes
    it (same operations: culled where it is >= 0); the squared length of its normal; the L1 lengths (bounds on
    the lengths) of its edges from vertex 0, summed, and their product."""
    return _facing_of(cam, faces[f, 0], faces[f, 1], faces[f, 2])


@numba.njit(cache=True, nogil=True)
def _facing_of(cam: np.ndarray, i0: int, i1: int, i2: int) -> tuple[float, float, float, float]:
    """:func:`_facing` of the triangle of vertices ``i0``, ``i1``, ``i2``."""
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
    le = abs(ex) + abs(ey) + abs(ez)
    lg = abs(gx) + abs(gy) + abs(gz)
    return facing, nx * nx + ny * ny + nz * nz, le + lg, le * lg


@numba.njit(cache=True, nogil=True)
def _area_sign(uv: np.ndarray, faces: np.ndarray, f: int) -> int:
    """+1 / -1 by the sign of face ``f``'s screen area as the z-buffer computes it, 0 where it is degenerate."""
    return _area_sign_of(uv, faces[f, 0], faces[f, 1], faces[f, 2])


@numba.njit(cache=True, nogil=True)
def _area_sign_of(uv: np.ndarray, i0: int, i1: int, i2: int) -> int:
    """:func:`_area_sign` of the triangle of vertices ``i0``, ``i1``, ``i2``."""
    area = _signed_area(uv[i0, 0], uv[i0, 1], uv[i1, 0], uv[i1, 1], uv[i2, 0], uv[i2, 1])
    return 1 if area > 0.0 else (-1 if area < 0.0 else 0)


@numba.njit(cache=True, nogil=True)
def _face_sign(cam: np.ndarray, uv: np.ndarray, row: np.ndarray) -> int:
    """:func:`_area_sign` of a face to test again (a row of :func:`view_state`'s list of them: the face, its
    three vertices, whether it is culled when facing away), 0 where the z-buffer skips the face (culled as facing
    away, or degenerate). Every vertex is in front of the near plane."""
    if row[4] != 0 and _facing_of(cam, row[1], row[2], row[3])[0] >= 0.0:
        return 0
    return _area_sign_of(uv, row[1], row[2], row[3])


@numba.njit(cache=True, nogil=True)
def _rigid_error(M: np.ndarray) -> float:
    """The largest entry of ``R R^T - I`` of ``M``'s rotation block; infinite for a reflection (``det R < 0``)."""
    err = 0.0
    for i in range(3):
        for j in range(3):
            d = M[i, 0] * M[j, 0] + M[i, 1] * M[j, 1] + M[i, 2] * M[j, 2] - (1.0 if i == j else 0.0)
            err = max(err, abs(d))
    det = (
        M[0, 0] * (M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1])
        - M[0, 1] * (M[1, 0] * M[2, 2] - M[1, 2] * M[2, 0])
        + M[0, 2] * (M[1, 0] * M[2, 1] - M[1, 1] * M[2, 0])
    )
    return err if det > 0.0 else np.inf


@numba.njit(cache=True, nogil=True)
def _coordinate_size(uv: np.ndarray) -> float:
    """The largest magnitude of the window coordinates ``uv`` ``(V, 2)``."""
    size = 0.0
    for i in range(uv.shape[0]):
        size = max(size, abs(uv[i, 0]), abs(uv[i, 1]))
    return size


@numba.njit(cache=True, nogil=True)
def _centre_shift(M: np.ndarray, anchor: np.ndarray) -> float:
    """How far (metres) the camera centre of ``M`` lies from the anchor camera's (both ``(3, 4)`` rigid)."""
    # the centre in the base frame, c = -R^T t, then in the anchor camera's frame
    c = np.empty(3)
    for i in range(3):
        c[i] = -(M[0, i] * M[0, 3] + M[1, i] * M[1, 3] + M[2, i] * M[2, 3])
    r2 = 0.0
    for i in range(3):
        d = anchor[i, 0] * c[0] + anchor[i, 1] * c[1] + anchor[i, 2] * c[2] + anchor[i, 3]
        r2 += d * d
    return math.sqrt(r2)


@numba.njit(cache=True, nogil=True)
def _set_coefficient(
    e: int,
    value: int,
    edges: np.ndarray,
    coef: np.ndarray,
    contour: np.ndarray,
    pos: np.ndarray,
    ends: np.ndarray,
    n_c: int,
) -> int:
    """Set edge ``e``'s net coefficient, keeping ``contour[:n_c]`` the edges whose coefficient is nonzero
    (``pos``: each one's place in it, -1 for the others; ``ends``: in the same places, each one's vertices and
    coefficient); returns the new ``n_c``."""
    old = coef[e]
    coef[e] = value
    if old == 0 and value != 0:
        contour[n_c] = e
        pos[e] = n_c
        ends[n_c, 0] = edges[e, 0]
        ends[n_c, 1] = edges[e, 1]
        ends[n_c, 2] = value
        return n_c + 1
    if old != 0 and value == 0:
        last = contour[n_c - 1]
        at = pos[e]
        contour[at] = last
        pos[last] = at
        pos[e] = -1
        for k in range(3):
            ends[at, k] = ends[n_c - 1, k]
        return n_c - 1
    if value != 0:
        ends[pos[e], 2] = value
    return n_c


@numba.njit(cache=True, nogil=True)
def _anchor(
    cam: np.ndarray,
    uv: np.ndarray,
    M: np.ndarray,
    K: np.ndarray,
    faces: np.ndarray,
    n_faces: int,
    cull: np.ndarray,
    edges: np.ndarray,
    face_edge: np.ndarray,
    face_dir: np.ndarray,
    state: AnchorState,
) -> None:
    """A full pass at the pose ``M``: every face's sign, the faces to test again while the camera centre stays
    within :data:`ANCHOR_RADIUS_M`, and every edge's net coefficient (the module docstring), into ``state``."""
    anchor, info, sgn, retest, coef, contour, pos, ends = state
    radius = ANCHOR_RADIUS_M
    det = abs(K[0, 0] * K[1, 1])
    # the area test's rounding grows with the square of the window coordinates' size: the anchor vouches while
    # they stay within twice this pose's (and 1024 px more)
    coord = 2.0 * _coordinate_size(uv) + 1024.0
    area_floor = _AREA_FLOOR_PX2 + _AREA_ROUNDING * coord * coord
    reach = np.empty(cam.shape[0])  # an upper bound (L1) on each vertex's distance from the camera centre
    for i in range(cam.shape[0]):
        reach[i] = abs(cam[i, 0]) + abs(cam[i, 1]) + abs(cam[i, 2])
    n_re = 0
    for f in range(n_faces):
        facing, n2, l_sum, l_prod = _facing(cam, faces, f)
        i0 = faces[f, 0]
        i1 = faces[f, 1]
        i2 = faces[f, 2]
        sgn[f] = 0 if cull[f] and facing >= 0.0 else _area_sign(uv, faces, f)
        # the margin the facing value must keep: the tests' rounding, the frame's non-rigidity, the area floor;
        # stable: |facing| - 2 tau > |n| radius, compared squared
        far = 1.0 + reach[i0] + radius
        z_far = max(reach[i0], reach[i1], reach[i2]) + radius
        tau = max(
            _FACING_ROUNDING * far * far * (l_sum + l_prod) + 1e-8 * l_prod * far,
            area_floor * z_far * z_far * z_far / det,
        )
        margin = abs(facing) - 2.0 * tau
        if not (margin > 0.0 and margin * margin > n2 * (radius * radius) * (1.0 + 1e-8)):
            retest[n_re, 0] = f
            retest[n_re, 1] = i0
            retest[n_re, 2] = i1
            retest[n_re, 3] = i2
            retest[n_re, 4] = 1 if cull[f] else 0
            n_re += 1
    coef[:] = 0
    pos[:] = -1
    for f in range(n_faces):
        s = sgn[f]
        if s != 0:
            for k in range(3):
                coef[face_edge[f, k]] += s * face_dir[f, k]
    n_c = 0
    for e in range(coef.shape[0]):
        if coef[e] != 0:
            contour[n_c] = e
            pos[e] = n_c
            ends[n_c, 0] = edges[e, 0]
            ends[n_c, 1] = edges[e, 1]
            ends[n_c, 2] = coef[e]
            n_c += 1
    anchor[:3, :] = M
    anchor[3, 0] = coord
    info[_VALID] = 1
    info[_N_RETEST] = n_re
    info[_N_CONTOUR] = n_c
    info[_N_ANCHORS] += 1


@numba.njit(cache=True, nogil=True)
def _update_signs(
    cam: np.ndarray,
    uv: np.ndarray,
    M: np.ndarray,
    K: np.ndarray,
    faces: np.ndarray,
    n_faces: int,
    cull: np.ndarray,
    edges: np.ndarray,
    face_edge: np.ndarray,
    face_dir: np.ndarray,
    state: AnchorState,
) -> None:
    """Bring the view's face signs and contour edges to the pose ``M``: only the anchor's faces to test again,
    where its camera centre is near enough; a new anchor otherwise. The scene (vertices, faces, culling) is the
    anchor's (:func:`view_state`)."""
    anchor, info, sgn, retest, coef, contour, pos, ends = state
    rigid = _rigid_error(M) <= 1e-10
    fresh = info[_VALID] == 0 or not rigid
    if not fresh:
        fresh = _centre_shift(M, anchor) + 1e-9 > ANCHOR_RADIUS_M or _coordinate_size(uv) > anchor[3, 0]
    if fresh:
        _anchor(cam, uv, M, K, faces, n_faces, cull, edges, face_edge, face_dir, state)
        if not rigid:  # an anchor at a non-rigid pose vouches for no other
            info[_VALID] = 0
        return
    n_c = info[_N_CONTOUR]
    for j in range(info[_N_RETEST]):
        f = retest[j, 0]
        s = _face_sign(cam, uv, retest[j])
        d = s - sgn[f]
        if d != 0:
            sgn[f] = s
            for k in range(3):
                e = face_edge[f, k]
                n_c = _set_coefficient(e, coef[e] + d * face_dir[f, k], edges, coef, contour, pos, ends, n_c)
    info[_N_CONTOUR] = n_c


@numba.njit(cache=True, nogil=True)
def _left_of(px: float, py: float, dxc: float, dyc: float, x: float, y: float) -> bool:
    """Whether ``(x, y) + (ε, ε²)`` lies left of the canonical edge (``dyc != 0``), by the z-buffer's edge function."""
    w: float = dxc * (y - py) - dyc * (x - px)
    return w > 0.0 if dyc > 0.0 else w < 0.0


@numba.njit(cache=True, nogil=True)
def _crossing_offsets(uv: np.ndarray, ends: np.ndarray, n_c: int, h: int) -> np.ndarray:
    """``(h + 1,)`` offsets of the crossings of the contour edges ``ends[:n_c]`` (their end vertices in columns 0
    and 1) with the pixel rows ``0 … h - 1``, grouped by row: an edge crosses the rows ``ceil(min y) …
    ceil(max y) - 1`` of its end points."""
    count = np.zeros(h + 1, dtype=np.int64)
    for i in range(n_c):
        a = uv[ends[i, 0], 1]
        b = uv[ends[i, 1], 1]
        lo = max(math.ceil(min(a, b)), 0)
        hi = min(math.ceil(max(a, b)) - 1, h - 1)
        for k in range(lo, hi + 1):
            count[k + 1] += 1
    for k in range(h):
        count[k + 1] += count[k]
    return count


@numba.njit(cache=True, nogil=True)
def _row_crossings(
    uv: np.ndarray, ends: np.ndarray, n_c: int, w: int, h: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every crossing of a contour edge ``ends[:n_c]`` (end vertices ``a``, ``b`` and net coefficient, from
    :func:`view_state`'s list kept side by side with the edges', so that no edge table is read) with a pixel row, as
    ``(row_ptr (h + 1,), col, value)`` sorted by row and, within a row, by column: ``col`` is the last column
    whose centre lies left of the crossing (the pair ``(col, col + 1)`` straddles it; -1 if none in the window),
    ``value`` what it adds to ``N`` of the pixels ``u <= col`` of the row."""
    count = _crossing_offsets(uv, ends, n_c, h)
    n = count[h]
    col = np.empty(n, dtype=np.int64)
    val = np.empty(n, dtype=np.int64)
    fill = count[:h].copy()
    for i in range(n_c):
        a = ends[i, 0]
        b = ends[i, 1]
        ax, ay, bx, by = uv[a, 0], uv[a, 1], uv[b, 0], uv[b, 1]
        if ay == by:
            continue
        px, py, dxc, dyc, _, _ = _edge_setup(ax, ay, bx, by)
        c = ends[i, 2]
        value = c if by > ay else -c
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
                k -= 1
            col[k] = u
            val[k] = value
    return count, col, val


@numba.njit(cache=True, nogil=True)
def _coverage_sweep(
    row_ptr: np.ndarray, col: np.ndarray, val: np.ndarray, w: int, h: int, fid2: np.ndarray
) -> tuple[bool, np.ndarray, np.ndarray]:
    """Mark into ``fid2`` (all -1) the pixels with ``N > 0`` as 0, sweeping each row's crossings from the right,
    and return them as runs: ``(ok, run_ptr (h + 1,), runs (n, 2))``, row ``v``'s maximal runs of covered
    columns ``[a, b]`` (inclusive) in ``runs[run_ptr[v]:run_ptr[v + 1]]``, left to right. ``ok`` is False where a
    count goes negative or a row's crossings do not sum to zero (the window does not hold the whole outline, or
    the count cannot be explained)."""
    run_ptr = np.zeros(h + 1, dtype=np.int64)
    runs = np.empty((max(row_ptr[h], 1), 2), dtype=np.int64)  # a row has fewer runs than crossings
    n_runs = 0
    for v in range(h):
        first = n_runs
        k = row_ptr[v + 1] - 1
        n = 0
        u_hi = w - 1
        while k >= row_ptr[v]:
            c = col[k]
            if n < 0:
                return False, run_ptr, runs
            if n > 0 and c + 1 <= u_hi:
                for u in range(c + 1, u_hi + 1):
                    fid2[v, u] = 0
                if n_runs > first and runs[n_runs - 1, 0] == u_hi + 1:  # touches the run to its right
                    runs[n_runs - 1, 0] = c + 1
                else:
                    runs[n_runs, 0] = c + 1
                    runs[n_runs, 1] = u_hi
                    n_runs += 1
            while k >= row_ptr[v] and col[k] == c:
                n += val[k]
                k -= 1
            u_hi = c
        if n != 0:
            return False, run_ptr, runs
        runs[first:n_runs] = runs[first:n_runs][::-1].copy()  # found right to left
        run_ptr[v + 1] = n_runs
    return True, run_ptr, runs[:n_runs]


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
        if cull[f] and _facing(cam, faces, f)[0] >= 0.0:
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
def _difference(ab: np.ndarray, r0: int, r1: int, s0: int, s1: int, iv: np.ndarray, m: int) -> int:
    """Append to ``iv`` (from row ``m``) the intervals ``[lo, hi]`` of the columns in the runs ``ab[r0:r1]`` and
    in none of ``ab[s0:s1]`` (both sorted, disjoint); returns the new count."""
    j = s0
    for r in range(r0, r1):
        x = ab[r, 0]
        b = ab[r, 1]
        while j < s1 and ab[j, 1] < x:
            j += 1
        k = j
        while x <= b:
            if k < s1 and ab[k, 0] <= x:  # x lies in the other run k: go past it
                x = ab[k, 1] + 1
                k += 1
                continue
            end = b if k >= s1 else min(b, ab[k, 0] - 1)
            iv[m, 0] = x
            iv[m, 1] = end
            m += 1
            x = end + 1
    return m


@numba.njit(cache=True, nogil=True)
def _needed_table(
    run_ptr: np.ndarray, ab: np.ndarray, w: int, h: int, box: tuple[int, int, int, int]
) -> tuple[np.ndarray, np.ndarray, int]:
    """The pixels whose face the objective reads: the covered pixel of every boundary pair of the coverage given
    by its maximal runs (:func:`_coverage_sweep`: a covered pixel with an uncovered 4-neighbour in the window) and
    every pixel of ``box``. Returns their ``(h + 1, w + 1)`` int32 summed-area table, and their flat indices
    ``(n,)`` in raster order. Per row the needed pixels are the runs' ends, the runs' columns the row above or
    below does not cover, and the box's: found from the runs, not from every pixel."""
    bu0, bu1, bv0, bv1 = box
    sat = np.empty((h + 1, w + 1), dtype=np.int32)  # every entry is written below
    sat[0, :] = 0
    widest = 0  # the most runs in a row
    for v in range(h):
        widest = max(widest, run_ptr[v + 1] - run_ptr[v])
    iv = np.empty((8 * widest + 1, 2), dtype=np.int64)  # a row's candidate intervals (ends, differences, box)
    where = np.empty(max(4 * (h + w), 16), dtype=np.int64)
    n = 0
    for v in range(h):
        r0, r1 = run_ptr[v], run_ptr[v + 1]
        m = 0
        for r in range(r0, r1):
            a, b = ab[r, 0], ab[r, 1]
            if a > 0:
                iv[m, 0] = iv[m, 1] = a
                m += 1
            if b < w - 1:
                iv[m, 0] = iv[m, 1] = b
                m += 1
        if v > 0:
            m = _difference(ab, r0, r1, run_ptr[v - 1], run_ptr[v], iv, m)
        if v < h - 1:
            m = _difference(ab, r0, r1, run_ptr[v + 1], run_ptr[v + 2], iv, m)
        if bv0 <= v <= bv1 and bu0 <= bu1:
            iv[m, 0] = bu0
            iv[m, 1] = bu1
            m += 1
        for i in range(1, m):  # by start (insertion: a row has few)
            lo, hi = iv[i, 0], iv[i, 1]
            k = i
            while k > 0 and iv[k - 1, 0] > lo:
                iv[k, 0] = iv[k - 1, 0]
                iv[k, 1] = iv[k - 1, 1]
                k -= 1
            iv[k, 0] = lo
            iv[k, 1] = hi
        # the row of the table: the row above plus this row's running count, over the merged intervals
        prev = sat[v]
        cur = sat[v + 1]
        cur[0] = 0
        run = 0
        x = 0  # columns below x are done
        i = 0
        while i < m:
            lo, hi = iv[i, 0], iv[i, 1]
            i += 1
            while i < m and iv[i, 0] <= hi + 1:  # overlapping or touching: one interval
                hi = max(hi, iv[i, 1])
                i += 1
            lo = max(lo, x)
            if lo > hi:
                continue
            for u in range(x, lo):
                cur[u + 1] = prev[u + 1] + run
            if where.shape[0] - n < hi - lo + 1:
                grown = np.empty(2 * where.shape[0] + hi - lo + 1, dtype=np.int64)
                grown[:n] = where[:n]
                where = grown
            for u in range(lo, hi + 1):
                run += 1
                cur[u + 1] = prev[u + 1] + run
                where[n] = v * w + u
                n += 1
            x = hi + 1
        for u in range(x, w):
            cur[u + 1] = prev[u + 1] + run
    return sat, where, n


@numba.njit(cache=True, nogil=True)
def _selected_faces(
    uv: np.ndarray, faces: np.ndarray, sgn: np.ndarray, n_silhouette_faces: int, sat: np.ndarray
) -> tuple[np.ndarray, int]:
    """The faces, in face order, that can contain a needed pixel: the live robot faces whose pixel box meets one
    (``sat``, :func:`_needed_table`), then every occluder face. Returns ``(face, count)``."""
    h = sat.shape[0] - 1
    w = sat.shape[1] - 1
    pick = np.empty(faces.shape[0], dtype=np.int64)
    n = 0
    for f in range(n_silhouette_faces):
        if sgn[f] == 0:
            continue
        i0 = faces[f, 0]
        i1 = faces[f, 1]
        i2 = faces[f, 2]
        u0, u1, v0, v1 = _pixel_box(uv[i0, 0], uv[i0, 1], uv[i1, 0], uv[i1, 1], uv[i2, 0], uv[i2, 1], w, h)
        if u0 > u1 or v0 > v1:
            continue
        if sat[v1 + 1, u1 + 1] - sat[v0, u1 + 1] - sat[v1 + 1, u0] + sat[v0, u0] > 0:
            pick[n] = f
            n += 1
    for f in range(n_silhouette_faces, faces.shape[0]):
        pick[n] = f
        n += 1
    return pick, n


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
    n_silhouette_faces: int,
    cull: np.ndarray,
    near: float,
    edges: np.ndarray,
    face_edge: np.ndarray,
    face_dir: np.ndarray,
    anchor: np.ndarray,
    info: np.ndarray,
    sgn: np.ndarray,
    retest: np.ndarray,
    coef: np.ndarray,
    contour: np.ndarray,
    pos: np.ndarray,
    ends: np.ndarray,
) -> tuple[bool, np.ndarray, CoverageRuns]:
    """The window's face ids ``(h, w)`` int32 by the outline (see the module docstring): -1 empty, an occluder's
    face where it is visible, the visible robot face at the covered pixel of every boundary pair and in the
    occluders' box, and 0 at the other covered pixels (their face is not needed). ``cam``: the camera-frame
    vertices at the pose ``M`` ``(3, 4)``, ``uv`` the window's pixel coordinates (window ``(u0, v0, w, h)``),
    every vertex in front of the near plane; the tables: the view's :func:`view_state` (its anchor is updated).
    Returns ``(ok, fid2, runs)``: ``runs`` (:data:`CoverageRuns`) the covered pixels as runs, but for the rows
    of the occluders' box (they hold the occluders' pixels: read them from ``fid2``). Where ``ok`` is False the
    caller renders with the z-buffer instead."""
    fid2 = np.full((h, w), -1, dtype=np.int32)
    state = (anchor, info, sgn, retest, coef, contour, pos, ends)
    _update_signs(cam, uv, M, K, faces, n_silhouette_faces, cull, edges, face_edge, face_dir, state)
    row_ptr, col, val = _row_crossings(uv, ends, info[_N_CONTOUR], w, h)
    swept, run_ptr, runs = _coverage_sweep(row_ptr, col, val, w, h, fid2)
    if not swept:
        return False, fid2, all_rows(h)
    box = (1, 0, 1, 0)
    if faces.shape[0] > n_silhouette_faces:
        box = _occluder_box(cam, uv, faces, n_silhouette_faces, cull, w, h)
    sat, where, n_need = _needed_table(run_ptr, runs, w, h, box)
    pick, n = _selected_faces(uv, faces, sgn, n_silhouette_faces, sat)
    sub = np.empty((n, 3), dtype=np.int64)
    sub_cull = np.empty(n, dtype=np.bool_)
    for i in range(n):
        for k in range(3):
            sub[i, k] = faces[pick[i], k]
        sub_cull[i] = cull[pick[i]]
    fx, skew, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2] - u0, K[1, 1], K[1, 2] - v0
    txy, tbox, tface, tbary, n_tri = setup_triangles(cam, uv, sub, fx, skew, cx, fy, cy, near, w, h, sub_cull, False)
    for t in range(n_tri):
        tface[t] = pick[tface[t]]
    # only the needed pixels are read: the rest of the buffers is left as it comes (no pass over the window)
    depth = np.empty((h, w), dtype=np.float32)
    zfid = np.empty((h, w), dtype=np.int32)
    depth_flat = depth.reshape(-1)
    zfid_flat = zfid.reshape(-1)
    for i in range(n_need):
        depth_flat[where[i]] = np.inf
        zfid_flat[where[i]] = -1
    no_bary = np.zeros((1, 1, 3), dtype=np.float32)
    raster_band(txy, tbox, tface, tbary, n_tri, 0, 1, False, depth, zfid, no_bary)
    # the needed pixels take the small z-buffer's face, which must agree with the outline's coverage
    fid = fid2.reshape(-1)
    for i in range(n_need):
        p = where[i]
        z = zfid_flat[p]
        if box[2] <= p // w <= box[3] and box[0] <= p % w <= box[1]:
            if z < n_silhouette_faces and (fid[p] >= 0) != (z >= 0):
                return False, fid2, all_rows(h)
        elif not 0 <= z < n_silhouette_faces:
            return False, fid2, all_rows(h)
        fid[p] = z
    return True, fid2, (run_ptr, runs, box[2], box[3])
