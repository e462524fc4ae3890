"""Numba kernel of the tracker's objective for one view: render, Tversky loss and its pose gradient, fused.

:func:`view_loss` does in one compiled call (the GIL released) what :mod:`tracking.silhouette` and
:func:`tracking.losses.tversky_loss` do through torch autograd: pose the vertices into the view's camera, find
the robot's window (ROI), z-buffer it, antialias the silhouette boundary, sum the Tversky terms against the
segmentation, and, with ``want_grad``, chain ``dL/dM`` through the antialiased boundary pixels and the pinhole
projection to the view's ``3 x 4`` pose ``[R | t]`` analytically. Only the boundary carries gradient, so the
backward pass costs a loop over the boundary pairs, not a graph over every pixel and vertex.

Conventions: ``M`` maps robot-base points into the view's OpenCV optical camera frame (``X = R p + t``,
metres); pixel centres at integer ``(u, v)``; the same near plane, ROI margin, fill rule and boundary
blending as :func:`tracking.silhouette.render_occluded_silhouette` and :func:`tracking.silhouette.mesh_roi`.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from robotrack_data.render.kernels import raster_band, setup_triangles
from tracking._edges import antialias_forward
from tracking._outline import SIGNS_SLOT, CoverageRuns, OutlineTables, all_rows, outline_window

__all__ = ["hard_overlap", "seg_stats", "view_loss"]


@numba.njit(cache=True, nogil=True, fastmath={"reassoc"})
def seg_stats(seg: np.ndarray) -> tuple[float, int]:
    """``(|S|, number of pixels with S > 0.5)`` of an ``(H, W)`` segmentation, in one pass (the sum is
    reassociated into SIMD lanes, like numpy's pairwise sum: as fast, and as exact to rounding)."""
    total = 0.0
    above = 0
    for v in range(seg.shape[0]):
        for u in range(seg.shape[1]):
            s = seg[v, u]
            total += s
            if s > 0.5:
                above += 1
    return total, above


@numba.njit(cache=True, nogil=True)
def hard_overlap(mask: np.ndarray, seg: np.ndarray, u0: int, v0: int) -> tuple[int, int]:
    """``(|mask > 0.5|, |mask > 0.5 and seg > 0.5|)`` of a window render ``mask`` ``(h, w)`` whose window starts
    at ``(u0, v0)`` of the full-image segmentation ``seg``, in one pass (no thresholded copies)."""
    h, w = mask.shape
    n_mask = 0
    inter = 0
    for v in range(h):
        for u in range(w):
            if mask[v, u] > 0.5:
                n_mask += 1
                if seg[v0 + v, u0 + u] > 0.5:
                    inter += 1
    return n_mask, inter


@numba.njit(cache=True, nogil=True)
def _roi(
    umin: float, umax: float, vmin: float, vmax: float, empty: bool, width: int, height: int, margin: int
) -> tuple[int, int, int, int]:
    """The window ``(u0, v0, w, h)`` of :func:`tracking.silhouette.mesh_roi` from the full-image pixel bounds of
    the vertices; the whole image where there are none or one is behind the near plane (``empty``)."""
    if empty:
        return 0, 0, width, height
    u0 = int(min(max(math.floor(umin) - margin, 0), width - 1))
    u1 = int(min(max(math.ceil(umax) + margin, 0), width - 1))
    v0 = int(min(max(math.floor(vmin) - margin, 0), height - 1))
    v1 = int(min(max(math.ceil(vmax) + margin, 0), height - 1))
    return u0, v0, max(u1 - u0 + 1, 1), max(v1 - v0 + 1, 1)


@numba.njit(cache=True, nogil=True)
def project_window(
    verts_base: np.ndarray, M: np.ndarray, K: np.ndarray, near: float, width: int, height: int, margin: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool, int, int, int, int]:
    """Vertices posed into the view's camera ``(V, 3)``, the robot's window ``(u0, v0, w, h)`` (:func:`_roi`) and
    the vertices' pixel coordinates in it ``(V, 2)`` (z clamped to the near plane), whether each is in front of
    the near plane, and whether everything is finite: ``(cam, uv, usable, finite, u0, v0, w, h)``.

    One pass poses and projects (``a = fx x/z + skew y/z``, ``b = fy y/z``); a second bounds them and checks that
    everything is finite (kept apart, the first pass has no reduction to carry from one vertex to the next); a
    third adds the window's principal point, ``u = a + (cx - u0)``, ``v = b + (cy - v0)``: the same operations,
    bit for bit, as projecting with the window's intrinsics, and the bounds of ``a + cx`` are those of ``a``
    plus ``cx`` (adding a constant is monotonic in floating point)."""
    n_v = verts_base.shape[0]
    cam = np.empty((n_v, 3))
    uv = np.empty((n_v, 2))
    usable = np.empty(n_v, dtype=np.bool_)
    fx, skew, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    for i in range(n_v):
        px, py, pz = verts_base[i, 0], verts_base[i, 1], verts_base[i, 2]
        x = M[0, 0] * px + M[0, 1] * py + M[0, 2] * pz + M[0, 3]
        y = M[1, 0] * px + M[1, 1] * py + M[1, 2] * pz + M[1, 3]
        z = M[2, 0] * px + M[2, 1] * py + M[2, 2] * pz + M[2, 3]
        cam[i, 0] = x
        cam[i, 1] = y
        cam[i, 2] = z
        usable[i] = z >= near
        zc = max(z, near)
        xn = x / zc
        yn = y / zc
        uv[i, 0] = fx * xn + skew * yn
        uv[i, 1] = fy * yn
    # zero times a finite value is zero, times an infinity or a NaN it is NaN: `nonfinite` stays 0 iff all are
    nonfinite = 0.0
    z_min = np.inf
    a_min, a_max, b_min, b_max = np.inf, -np.inf, np.inf, -np.inf
    for i in range(n_v):
        a = uv[i, 0]
        b = uv[i, 1]
        z = cam[i, 2]
        nonfinite += (cam[i, 0] * 0.0 + cam[i, 1] * 0.0) + (z * 0.0 + a * 0.0 + b * 0.0)
        z_min = min(z_min, z)
        a_min = min(a_min, a)
        a_max = max(a_max, a)
        b_min = min(b_min, b)
        b_max = max(b_max, b)
    finite = nonfinite == 0.0
    empty = n_v == 0 or z_min < near
    u0, v0, w, h = _roi(a_min + cx, a_max + cx, b_min + cy, b_max + cy, empty, width, height, margin)
    cxr = cx - u0
    cyr = cy - v0
    for i in range(n_v):
        uv[i, 0] = uv[i, 0] + cxr
        uv[i, 1] = uv[i, 1] + cyr
    return cam, uv, usable, finite, u0, v0, w, h


@numba.njit(cache=True, nogil=True)
def rasterise_window(
    txy: np.ndarray, tbox: np.ndarray, tface: np.ndarray, tbary: np.ndarray, n_tri: int, w: int, h: int
) -> np.ndarray:
    """The z-buffered face ids ``(h, w)`` int32 (-1 empty) of the window's triangles from
    :func:`robotrack_data.render.kernels.setup_triangles`."""
    depth = np.full((h, w), np.inf, dtype=np.float32)
    fid2 = np.full((h, w), -1, dtype=np.int32)
    no_bary = np.zeros((1, 1, 3), dtype=np.float32)
    raster_band(txy, tbox, tface, tbary, n_tri, 0, 1, False, depth, fid2, no_bary)
    return fid2


@numba.njit(cache=True, nogil=True)
def zbuffer_window(
    cam: np.ndarray,
    uv: np.ndarray,
    K: np.ndarray,
    u0: int,
    v0: int,
    w: int,
    h: int,
    faces: np.ndarray,
    cull: np.ndarray,
    near: float,
) -> np.ndarray:
    """The z-buffered face ids ``(h, w)`` int32 (-1 empty) of the window ``(u0, v0, w, h)``; ``uv``: the window's
    pixel coordinates of the camera-frame vertices ``cam``."""
    if faces.shape[0] == 0:
        return np.full((h, w), -1, dtype=np.int32)
    fx, skew, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    txy, tbox, tface, tbary, n_tri = setup_triangles(
        cam, uv, faces, fx, skew, cx - u0, fy, cy - v0, near, w, h, cull, False
    )
    return rasterise_window(txy, tbox, tface, tbary, n_tri, w, h)


@numba.njit(cache=True, nogil=True)
def render_window(
    cam: np.ndarray,
    uv: np.ndarray,
    usable: np.ndarray,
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
    outline: OutlineTables,
) -> tuple[np.ndarray, bool, CoverageRuns]:
    """The face ids ``(h, w)`` int32 (-1 empty) of the window ``(u0, v0, w, h)`` (:func:`project_window`: ``cam``,
    ``uv`` the window's pixel coordinates, ``usable``), whether the outline renderer made them, and the covered
    pixels as runs where it did (:data:`tracking._outline.CoverageRuns`; else :func:`all_rows`).

    ``outline``: the view's :func:`tracking._outline.view_state`, or :data:`tracking._outline.NO_OUTLINE` for
    the z-buffer alone. The outline renderer (:func:`tracking._outline.outline_window`) is used where every
    vertex is in front of the near plane; its ids equal the z-buffer's wherever the objective reads them, and
    where it cannot vouch for that it hands over to the z-buffer.
    """
    if outline[0].shape[0] > 0 and outline[SIGNS_SLOT].shape[0] == n_silhouette_faces > 0 and usable.all():
        ok, fid2, runs = outline_window(cam, uv, M, K, u0, v0, w, h, faces, n_silhouette_faces, cull, near, *outline)
        if ok:
            return fid2, True, runs
    return zbuffer_window(cam, uv, K, u0, v0, w, h, faces, cull, near), False, all_rows(h)


@numba.njit(cache=True, nogil=True)
def _chain_uv(
    gu: float, gv: float, x: float, y: float, z: float, fx: float, skew: float, fy: float
) -> tuple[float, float, float]:
    """``dq/dX`` of ``q = gu u + gv v`` at a camera-frame point ``X = (x, y, z)`` (``z >= near``), through the
    pinhole projection ``u = (fx x + skew y) / z + cx``, ``v = fy y / z + cy``."""
    iz = 1.0 / z
    return gu * fx * iz, (gu * skew + gv * fy) * iz, -(gu * (fx * x + skew * y) + gv * fy * y) * iz * iz


@numba.njit(cache=True, nogil=True)
def hard_coverage(
    fid2: np.ndarray, u0: int, v0: int, n_silhouette_faces: int, seg: np.ndarray, runs: CoverageRuns
) -> tuple[np.ndarray, float, float, float]:
    """The hard coverage of a window render ``fid2`` ``(h, w)`` (modified: occluder pixels become -2): the
    ``(h * w,)`` mask (1 where a silhouette face is visible), ``|M|``, ``|M S|`` and the segmentation that the
    occluders hide (out of the loss). ``runs`` (:data:`tracking._outline.CoverageRuns`): the covered pixels of
    the rows it holds, where no occluder is visible (:func:`all_rows`: read every row from ``fid2``); the sums
    run over the same pixels in the same (raster) order either way."""
    h, w = fid2.shape
    run_ptr, ab, d0, d1 = runs
    fid = fid2.reshape(-1)
    mask = np.zeros(h * w)
    m_sum = 0.0
    tp = 0.0
    s_hidden = 0.0
    for v in range(h):
        if run_ptr.shape[0] and not d0 <= v <= d1:
            for r in range(run_ptr[v], run_ptr[v + 1]):
                for u in range(ab[r, 0], ab[r, 1] + 1):
                    mask[v * w + u] = 1.0
                    m_sum += 1.0
                    tp += seg[v0 + v, u0 + u]
            continue
        for u in range(w):
            p = v * w + u
            f = fid[p]
            s = seg[v0 + v, u0 + u]
            if f >= n_silhouette_faces:
                fid[p] = -2
                s_hidden += s
            elif f >= 0:
                mask[p] = 1.0
                m_sum += 1.0
                tp += s
    return mask, m_sum, tp, s_hidden


@numba.njit(cache=True, nogil=True)
def _row_pairs(fid: np.ndarray, v: int, w: int, last: bool, out: np.ndarray, n: int) -> int:
    """Write row ``v``'s boundary pairs (with the row below unless ``last``) into ``out`` from row ``n``; returns
    the new count (``out`` has room for ``2 w`` more)."""
    for u in range(w):
        p = v * w + u
        c = fid[p] >= 0
        if u + 1 < w and (fid[p + 1] >= 0) != c:
            out[n, 0], out[n, 1] = (p, p + 1) if c else (p + 1, p)
            out[n, 2] = 0
            n += 1
        if not last and (fid[p + w] >= 0) != c:
            out[n, 0], out[n, 1] = (p, p + w) if c else (p + w, p)
            out[n, 2] = 1
            n += 1
    return n


@numba.njit(cache=True, nogil=True)
def _toggle(ab: np.ndarray, r0: int, k: int) -> int:
    """The ``k``-th column where the coverage of the maximal runs ``ab[r0:]`` changes: ``a`` of a run (covered
    from there), then ``b + 1`` (uncovered from there), of each run in turn."""
    r = r0 + k // 2
    return int(ab[r, 0]) if k % 2 == 0 else int(ab[r, 1]) + 1


@numba.njit(cache=True, nogil=True)
def _run_pairs(
    v: int, w: int, last: bool, ab: np.ndarray, r0: int, r1: int, s0: int, s1: int, out: np.ndarray, n: int
) -> int:
    """:func:`_row_pairs` of row ``v`` from its maximal covered runs ``ab[r0:r1]`` and those of the row below,
    ``ab[s0:s1]`` (unless ``last``): the same pairs in the same order, from the columns where either row's
    coverage changes instead of from every pixel. Between two such columns both rows' coverage is constant, so
    the only horizontal pair is at the stretch's last column (where this row's coverage changes next), and a
    vertical pair is at each of its columns or at none."""
    base = v * w
    n_a = 2 * (r1 - r0)
    n_b = 0 if last else 2 * (s1 - s0)
    k_a = k_b = 0
    c_a = c_b = False  # this row's and the row below's coverage on the stretch from x
    x = 0
    while x < w:
        t_a = _toggle(ab, r0, k_a) if k_a < n_a else w
        t_b = _toggle(ab, s0, k_b) if k_b < n_b else w
        y = min(t_a, t_b, w)
        flips = y < w and t_a == y  # this row's coverage changes between y - 1 and y
        vertical = not last and c_a != c_b
        if vertical:
            for u in range(x, y):
                p = base + u
                if flips and u == y - 1:
                    out[n, 0], out[n, 1] = (p, p + 1) if c_a else (p + 1, p)
                    out[n, 2] = 0
                    n += 1
                out[n, 0], out[n, 1] = (p, p + w) if c_a else (p + w, p)
                out[n, 2] = 1
                n += 1
        elif flips and y > x:
            p = base + y - 1
            out[n, 0], out[n, 1] = (p, p + 1) if c_a else (p + 1, p)
            out[n, 2] = 0
            n += 1
        if t_a == y:
            c_a = not c_a
            k_a += 1
        if t_b == y:
            c_b = not c_b
            k_b += 1
        x = y
    return n


@numba.njit(cache=True, nogil=True)
def window_pairs(fid2: np.ndarray, runs: CoverageRuns) -> np.ndarray:
    """The boundary pairs of the covered pixels of ``fid2`` in raster order (:func:`tracking._edges.boundary_pairs`,
    in one pass); ``runs`` (:data:`tracking._outline.CoverageRuns`) gives the covered pixels of the rows it holds
    (:func:`all_rows`: read every row from ``fid2``)."""
    h, w = fid2.shape
    run_ptr, ab, d0, d1 = runs
    fid = fid2.reshape(-1)
    out = np.empty((4 * (h + w) + 2 * w, 3), dtype=np.int64)
    n = 0
    for v in range(h):
        if out.shape[0] - n < 2 * w:  # room for a row's pairs
            grown = np.empty((2 * out.shape[0] + 2 * w, 3), dtype=np.int64)
            grown[:n] = out[:n]
            out = grown
        last = v + 1 == h
        # a pair of row v reads row v + 1 too: both must be in the runs
        if run_ptr.shape[0] and not d0 <= v <= d1 and (last or not d0 <= v + 1 <= d1):
            s0 = run_ptr[v + 1]
            s1 = run_ptr[v + 2] if not last else s0
            n = _run_pairs(v, w, last, ab, run_ptr[v], run_ptr[v + 1], s0, s1, out, n)
        else:
            n = _row_pairs(fid, v, w, last, out, n)
    return out[:n]


@numba.njit(cache=True, nogil=True)
def tversky_sums(
    mask: np.ndarray,
    fid: np.ndarray,
    w: int,
    u0: int,
    v0: int,
    pix: np.ndarray,
    ok: np.ndarray,
    seg: np.ndarray,
    seg_sum: float,
    m_sum: float,
    tp: float,
    s_hidden: float,
    alpha: float,
    beta: float,
    eps: float,
) -> tuple[float, float, float, np.ndarray]:
    """The blended pixels ``pix`` of ``mask`` clamped to [0, 1] (once each, in place; a clamped pixel passes no
    gradient), ``|M|`` and ``|M S|`` updated by them, and the Tversky loss. Returns ``(loss, denom, tp, state)``:
    the loss, its denominator, the true positives and each pixel's state (0 untouched, 1 blended, 2 clamped)."""
    state = np.zeros(mask.shape[0], dtype=np.int8)
    for i in range(pix.shape[0]):
        p = pix[i]
        if not ok[i] or state[p] != 0:
            continue
        raw = mask[p]
        value = min(max(raw, 0.0), 1.0)
        state[p] = 1 if value == raw else 2
        base = 1.0 if fid[p] >= 0 else 0.0
        s = seg[v0 + p // w, u0 + p % w]
        m_sum += value - base
        tp += (value - base) * s
        mask[p] = value
    s_total = seg_sum - s_hidden
    denom = tp + alpha * (m_sum - tp) + beta * (s_total - tp) + eps
    return 1.0 - tp / denom, denom, tp, state


#: :func:`_silhouette_loss`'s results: three floats and nine arrays
_A = np.ndarray
SilhouetteLoss = tuple[float, float, float, _A, _A, _A, _A, _A, _A, _A, _A, _A]


@numba.njit(cache=True, nogil=True)
def _silhouette_loss(
    fid2: np.ndarray,
    runs: CoverageRuns,
    u0: int,
    v0: int,
    n_silhouette_faces: int,
    faces: np.ndarray,
    nbr: np.ndarray,
    uv: np.ndarray,
    usable: np.ndarray,
    seg: np.ndarray,
    seg_sum: float,
    alpha: float,
    beta: float,
    eps: float,
) -> SilhouetteLoss:
    """Coverage, boundary blending and the Tversky loss of one window render ``fid2`` (modified: occluder pixels
    become -2) and its covered ``runs`` (:func:`render_window`). Returns ``(loss, denom, tp, mask, pix, ia, ib, dt,
    ok, state, pairs, t)``: the loss, its denominator and true positives, the blended ``(h * w,)`` mask, the
    blended pairs of :func:`tracking._edges.antialias_forward`, each pixel's state (0 untouched, 1 blended, 2
    clamped), and the boundary pairs (:func:`window_pairs`) with their crossings ``t``."""
    w = fid2.shape[1]
    mask, m_sum, tp, s_hidden = hard_coverage(fid2, u0, v0, n_silhouette_faces, seg, runs)
    fid = fid2.reshape(-1)
    # boundary pairs in raster order, each blended by its crossing
    pairs = window_pairs(fid2, runs)
    pix, ia, ib, t, dt, ok = antialias_forward(mask, fid, w, pairs, faces, nbr, uv, usable)
    loss, denom, tp, state = tversky_sums(
        mask, fid, w, u0, v0, pix, ok, seg, seg_sum, m_sum, tp, s_hidden, alpha, beta, eps
    )
    return loss, denom, tp, mask, pix, ia, ib, dt, ok, state, pairs, t


@numba.njit(cache=True, nogil=True)
def pose_gradient(
    verts_base: np.ndarray,
    cam: np.ndarray,
    K: np.ndarray,
    w: int,
    u0: int,
    v0: int,
    seg: np.ndarray,
    pix: np.ndarray,
    ia: np.ndarray,
    ib: np.ndarray,
    dt: np.ndarray,
    ok: np.ndarray,
    state: np.ndarray,
    denom: float,
    tp: float,
    alpha: float,
    beta: float,
) -> np.ndarray:
    """``dL/dM`` ``(3, 4)`` of the Tversky loss ``L = 1 - tp / D``, ``D = (1 - a - b) tp + a |M| + b |S| + eps``,
    through the blended (unclamped) boundary pixels of :func:`tversky_sums` and the pinhole projection of the
    base-frame vertices ``verts_base`` ``(V, 3)`` (``cam``: posed into the view's camera)."""
    fx, skew, fy = K[0, 0], K[0, 1], K[1, 1]
    grad = np.zeros((3, 4))
    dl_dtp = -1.0 / denom + tp * (1.0 - alpha - beta) / (denom * denom)
    dl_dm = tp * alpha / (denom * denom)
    for i in range(pix.shape[0]):
        p = pix[i]
        if not ok[i] or state[p] != 1:
            continue
        g = dl_dtp * seg[v0 + p // w, u0 + p % w] + dl_dm
        if g == 0.0:
            continue
        for j in range(2):
            a = ia[i] if j == 0 else ib[i]
            gx, gy, gz = _chain_uv(
                g * dt[i, 2 * j], g * dt[i, 2 * j + 1], cam[a, 0], cam[a, 1], cam[a, 2], fx, skew, fy
            )
            pa0, pa1, pa2 = verts_base[a, 0], verts_base[a, 1], verts_base[a, 2]
            grad[0, 0] += gx * pa0
            grad[0, 1] += gx * pa1
            grad[0, 2] += gx * pa2
            grad[0, 3] += gx
            grad[1, 0] += gy * pa0
            grad[1, 1] += gy * pa1
            grad[1, 2] += gy * pa2
            grad[1, 3] += gy
            grad[2, 0] += gz * pa0
            grad[2, 1] += gz * pa1
            grad[2, 2] += gz * pa2
            grad[2, 3] += gz
    return grad


@numba.njit(cache=True, nogil=True)
def view_loss(
    verts_base: np.ndarray,
    M: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    faces: np.ndarray,
    nbr: np.ndarray,
    n_silhouette_faces: int,
    cull: np.ndarray,
    outline: OutlineTables,
    seg: np.ndarray,
    seg_sum: float,
    alpha: float,
    beta: float,
    eps: float,
    want_grad: bool,
    near: float,
    margin: int,
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:
    """Tversky loss of one view and its gradient with respect to the view's pose.

    Args:
        verts_base: ``(V, 3)`` float64 posed robot (and occluder) vertices in the robot base frame.
        M: ``(3, 4)`` float64 ``[R | t]``, base frame -> the view's camera optical frame.
        K: ``(3, 3)`` float64 intrinsics of the full ``width x height`` image.
        width: image width.
        height: image height.
        faces: ``(F, 3)`` int64; the first ``n_silhouette_faces`` are the robot's, the rest occluders'.
        nbr: ``(F, 3)`` int64 face adjacency (:func:`tracking._edges.face_neighbours`).
        n_silhouette_faces: see ``faces``.
        cull: ``(F,)`` bool, the faces to skip when they face away (those of closed, outward-wound meshes).
        outline: the outline renderer's tables (:func:`render_window`), or empty arrays for the z-buffer alone.
        seg: ``(H, W)`` float64 segmentation probabilities of the full image.
        seg_sum: ``|S|`` of ``seg``.
        alpha: Tversky weight of false positives.
        beta: Tversky weight of false negatives.
        eps: Tversky constant.
        want_grad: also compute the gradient (otherwise it is zeros).
        near: near plane (metres).
        margin: ROI margin (pixels) around the projected vertices.

    Returns:
        ``(loss, grad, mask, face_id, roi, outlined)``: the loss; ``(3, 4)`` ``dloss/dM``; the antialiased
        silhouette of the window ``(h, w)`` float64; its face ids ``(h, w)`` int32 (-1 empty, -2 an occluder is
        visible, else a robot face: the visible one on the silhouette's boundary pixels, and everywhere if not
        ``outlined``); ``roi`` ``(4,)`` int64 ``(u0, v0, w, h)``; whether the outline renderer drew it.
    """
    cam, uv, usable, finite, u0, v0, w, h = project_window(verts_base, M, K, near, width, height, margin)
    if not finite:  # a non-finite pose: no render, a NaN loss
        empty = np.full((1, 1), -1, np.int32)
        return np.nan, np.zeros((3, 4)), np.zeros((1, 1)), empty, np.array([0, 0, 1, 1]), False
    fid2, outlined, runs = render_window(
        cam, uv, usable, M, K, u0, v0, w, h, faces, nbr, n_silhouette_faces, cull, near, outline
    )
    loss, denom, tp, mask, pix, ia, ib, dt, ok, state, _, _ = _silhouette_loss(
        fid2, runs, u0, v0, n_silhouette_faces, faces, nbr, uv, usable, seg, seg_sum, alpha, beta, eps
    )
    if want_grad and pix.shape[0]:
        grad = pose_gradient(verts_base, cam, K, w, u0, v0, seg, pix, ia, ib, dt, ok, state, denom, tp, alpha, beta)
    else:
        grad = np.zeros((3, 4))
    roi = np.array([u0, v0, w, h], dtype=np.int64)
    return loss, grad, mask.reshape(h, w), fid2, roi, outlined
