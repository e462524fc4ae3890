"""The numba kernels of the z-buffer rasteriser, shared by :func:`robotrack_data.render.raster.rasterize` and the
tracker's compiled objective (:mod:`tracking._view_loss`), which rasterises a window of a view inside its own
kernel. Conventions (camera frame, pixel centres, the top-left fill rule, the strict float32 z-test) are those
of :mod:`robotrack_data.render.raster`; inputs are not checked here (:func:`~robotrack_data.render.raster.rasterize`
validates them).

* :func:`project_kernel`: camera-frame points to ``(N, 2)`` pixels, NaN in front of the near plane.
* :func:`setup_triangles`: back-face culling, near-plane clipping, projection, orientation and the pixel
  box of every face, as screen triangles ``(txy, tbox, tface, tbary, n)``.
* :func:`raster_band`: the z-test and coverage of the rows ``row0 (mod rstep)``.
* :func:`raster_parallel`: interleaved, disjoint bands of rows in parallel.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["project_kernel", "raster_band", "raster_parallel", "setup_triangles"]

_SPAN_MIN_WIDTH = 1  # bounding boxes at least this wide (+1 pixel) get per-row spans (measured: all of them pay)
_SPAN_EPS = 1e-3  # conservative widening (pixels) of the analytic row span; exact test follows


@numba.njit(cache=True)
def project_kernel(
    verts: np.ndarray, fx: float, skew: float, cx: float, fy: float, cy: float, z_min: float
) -> np.ndarray:
    """Project ``(N, 3)`` camera points to ``(N, 2)`` pixels; NaN where ``z < z_min``."""
    n = verts.shape[0]
    out = np.empty((n, 2), dtype=np.float64)
    for i in range(n):
        z = verts[i, 2]
        if z < z_min or z <= 0.0:
            out[i, 0] = np.nan
            out[i, 1] = np.nan
        else:
            xn = verts[i, 0] / z
            yn = verts[i, 1] / z
            out[i, 0] = fx * xn + skew * yn + cx
            out[i, 1] = fy * yn + cy
    return out


@numba.njit(cache=True)
def _edge_setup(ax: float, ay: float, bx: float, by: float) -> tuple[float, float, float, float, float, bool]:
    """Canonical edge ``a -> b``: returns ``(px, py, dxc, dyc, sign, owns)``.

    The edge function of the directed edge at ``(x, y)`` is
    ``sign * (dxc * (y - py) - dyc * (x - px))`` with ``(px, py)`` the lexicographically smaller end
    point, so both triangles sharing an edge evaluate bit-identical magnitudes. ``owns`` is the
    top-left rule for a triangle whose interior has positive edge functions.
    """
    if ax < bx or (ax == bx and ay <= by):
        px, py, qx, qy, sign = ax, ay, bx, by, 1.0
    else:
        px, py, qx, qy, sign = bx, by, ax, ay, -1.0
    dxc = qx - px
    dyc = qy - py
    dx = sign * dxc
    dy = sign * dyc
    owns = dy < 0.0 or (dy == 0.0 and dx > 0.0)
    return px, py, dxc, dyc, sign, owns


@numba.njit(cache=True)
def _span_bound(row_term: float, sign: float, dyc: float, px: float, lo: float, hi: float) -> tuple[float, float]:
    """Narrow the column interval ``[lo, hi]`` to where one edge function is >= 0 on a row."""
    b = sign * dyc
    a = sign * row_term
    if b > 0.0:
        hi = min(hi, px + a / b + _SPAN_EPS)
    elif b < 0.0:
        lo = max(lo, px + a / b - _SPAN_EPS)
    elif a < 0.0:
        hi = lo - 1.0
    return lo, hi


@numba.njit(cache=True)
def _pixel_box(
    ax: float, ay: float, bx: float, by: float, cx: float, cy: float, width: int, height: int
) -> tuple[int, int, int, int]:
    """Inclusive pixel-centre bounding box ``(u0, u1, v0, v1)`` of a screen triangle, clamped."""
    xmin = max(min(ax, bx, cx), -1.0)
    xmax = min(max(ax, bx, cx), float(width))
    ymin = max(min(ay, by, cy), -1.0)
    ymax = min(max(ay, by, cy), float(height))
    u0 = max(int(np.ceil(xmin)), 0)
    u1 = min(int(np.floor(xmax)), width - 1)
    v0 = max(int(np.ceil(ymin)), 0)
    v1 = min(int(np.floor(ymax)), height - 1)
    return u0, u1, v0, v1


@numba.njit(cache=True)
def _signed_area(ax: float, ay: float, bx: float, by: float, cx: float, cy: float) -> float:
    """Twice the signed area (edge function of ``a -> b`` at ``c``); > 0 means interior-positive."""
    px, py, dxc, dyc, sign, _ = _edge_setup(ax, ay, bx, by)
    return sign * (dxc * (cy - py) - dyc * (cx - px))


@numba.njit(cache=True)
def _emit_clipped(
    verts: np.ndarray,
    uv: np.ndarray,
    faces: np.ndarray,
    f: int,
    fx: float,
    skew: float,
    cx: float,
    fy: float,
    cy: float,
    near: float,
    width: int,
    height: int,
    want_bary: bool,
    txy: np.ndarray,
    tbox: np.ndarray,
    tface: np.ndarray,
    tbary: np.ndarray,
    n: int,
    poly: np.ndarray,
) -> int:
    """Append the screen triangles of face ``f`` (not culled, some vertex in front of the near plane) at row ``n``
    of the outputs of :func:`setup_triangles`: the face clipped at ``z = near`` (a polygon of up to 4 vertices),
    fanned from its first vertex. Returns the new row count. Any face takes this path correctly;
    :func:`setup_triangles` takes it only for faces that cross the near plane. ``poly`` ``(4, 6)`` float64:
    scratch for the clipped polygon (per vertex pixel x, y, 1 / z and the weights w.r.t. the face's vertices)."""
    px = poly[:, 0]  # clipped polygon: pixel x
    py = poly[:, 1]  # pixel y
    pw = poly[:, 2]  # 1 / z
    pb = poly[:, 3:]  # weights w.r.t. the face's three vertices
    m = 0
    for k in range(3):
        a = faces[f, k]
        kb = (k + 1) % 3
        b = faces[f, kb]
        a_in = verts[a, 2] >= near
        if a_in:
            px[m] = uv[a, 0]
            py[m] = uv[a, 1]
            pw[m] = 1.0 / verts[a, 2]
            if want_bary:
                pb[m, 0] = 0.0
                pb[m, 1] = 0.0
                pb[m, 2] = 0.0
                pb[m, k] = 1.0
            m += 1
        if a_in != (verts[b, 2] >= near):
            # intersection with z = near, always computed from the in-front end point
            if a_in:
                fi, fo, ki, ko = a, b, k, kb
            else:
                fi, fo, ki, ko = b, a, kb, k
            t = (near - verts[fi, 2]) / (verts[fo, 2] - verts[fi, 2])
            xn = (verts[fi, 0] + t * (verts[fo, 0] - verts[fi, 0])) / near
            yn = (verts[fi, 1] + t * (verts[fo, 1] - verts[fi, 1])) / near
            px[m] = fx * xn + skew * yn + cx
            py[m] = fy * yn + cy
            pw[m] = 1.0 / near
            if want_bary:
                pb[m, 0] = 0.0
                pb[m, 1] = 0.0
                pb[m, 2] = 0.0
                pb[m, ki] = 1.0 - t
                pb[m, ko] = t
            m += 1
    for j in range(1, m - 1):
        ia, ib, ic = 0, j, j + 1
        u0, u1, v0, v1 = _pixel_box(px[ia], py[ia], px[ib], py[ib], px[ic], py[ic], width, height)
        if u0 > u1 or v0 > v1:  # no pixel centre in the box (most sub-pixel triangles)
            continue
        area = _signed_area(px[ia], py[ia], px[ib], py[ib], px[ic], py[ic])
        if not (area > 0.0 or area < 0.0):  # degenerate (or NaN)
            continue
        if area < 0.0:
            ib, ic = ic, ib
        slots = (ia, ib, ic)
        for s in range(3):
            txy[n, 3 * s] = px[slots[s]]
            txy[n, 3 * s + 1] = py[slots[s]]
            txy[n, 3 * s + 2] = pw[slots[s]]
            if want_bary:
                for q in range(3):
                    tbary[n, s, q] = pb[slots[s], q]
        tbox[n, 0] = u0
        tbox[n, 1] = u1
        tbox[n, 2] = v0
        tbox[n, 3] = v1
        tface[n] = f
        n += 1
    return n


@numba.njit(cache=True)
def setup_triangles(
    verts: np.ndarray,
    uv: np.ndarray,
    faces: np.ndarray,
    fx: float,
    skew: float,
    cx: float,
    fy: float,
    cy: float,
    near: float,
    width: int,
    height: int,
    cull: np.ndarray,
    want_bary: bool,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """Cull, near-clip, project and orient every face into screen triangles, in face order.

    ``cull`` ``(F,)`` bool: faces that are skipped when they face away from the camera.

    Returns ``(txy, tbox, tface, tbary, n)``: the first ``n`` rows are live. ``txy[t]`` holds
    ``(x, y, 1/z)`` of the three vertices (pixels, 1/metres) ordered so the interior has positive
    edge functions; ``tbox[t]`` the inclusive pixel box ``(u0, u1, v0, v1)``; ``tface[t]`` the face;
    ``tbary[t, j]`` the weights of vertex ``j`` w.r.t. the face's vertices (only if ``want_bary``).
    A face crossing the near plane yields up to two triangles (fan of the clipped quad,
    :func:`_emit_clipped`); a face wholly in front of it, the common case, takes a direct path with the same
    operations in the same order (so the same bits).
    """
    n_faces = faces.shape[0]
    cap = 2 * n_faces
    txy = np.empty((cap, 9), dtype=np.float64)
    tbox = np.empty((cap, 4), dtype=np.int32)
    tface = np.empty(cap, dtype=np.int64)
    tbary = np.zeros((cap if want_bary else 1, 3, 3), dtype=np.float64)
    poly = np.zeros((4, 6), dtype=np.float64)  # _emit_clipped's scratch
    n = 0
    for f in range(n_faces):
        i0 = faces[f, 0]
        i1 = faces[f, 1]
        i2 = faces[f, 2]
        z0 = verts[i0, 2]
        z1 = verts[i1, 2]
        z2 = verts[i2, 2]
        in0 = z0 >= near
        in1 = z1 >= near
        in2 = z2 >= near
        if not (in0 or in1 or in2):
            continue
        if cull[f]:
            ex = verts[i1, 0] - verts[i0, 0]
            ey = verts[i1, 1] - verts[i0, 1]
            ez = z1 - z0
            gx = verts[i2, 0] - verts[i0, 0]
            gy = verts[i2, 1] - verts[i0, 1]
            gz = z2 - z0
            nx = ey * gz - ez * gy
            ny = ez * gx - ex * gz
            nz = ex * gy - ey * gx
            if nx * verts[i0, 0] + ny * verts[i0, 1] + nz * z0 >= 0.0:
                continue
        if not (in0 and in1 and in2):
            n = _emit_clipped(verts, uv, faces, f, fx, skew, cx, fy, cy, near, width, height, want_bary,
                              txy, tbox, tface, tbary, n, poly)  # fmt: skip
            continue
        ax, ay, bx, by, qx, qy = uv[i0, 0], uv[i0, 1], uv[i1, 0], uv[i1, 1], uv[i2, 0], uv[i2, 1]
        u0, u1, v0, v1 = _pixel_box(ax, ay, bx, by, qx, qy, width, height)
        if u0 > u1 or v0 > v1:  # no pixel centre in the box (most sub-pixel triangles)
            continue
        area = _signed_area(ax, ay, bx, by, qx, qy)
        if not (area > 0.0 or area < 0.0):  # degenerate (or NaN)
            continue
        wa, wb, wq = 1.0 / z0, 1.0 / z1, 1.0 / z2
        jb, jq = 1, 2
        if area < 0.0:  # the interior on the positive side: swap the last two vertices
            bx, by, wb, qx, qy, wq = qx, qy, wq, bx, by, wb
            jb, jq = 2, 1
        txy[n, 0] = ax
        txy[n, 1] = ay
        txy[n, 2] = wa
        txy[n, 3] = bx
        txy[n, 4] = by
        txy[n, 5] = wb
        txy[n, 6] = qx
        txy[n, 7] = qy
        txy[n, 8] = wq
        if want_bary:  # tbary starts at zero: the unit weights of the (reordered) face vertices
            tbary[n, 0, 0] = 1.0
            tbary[n, 1, jb] = 1.0
            tbary[n, 2, jq] = 1.0
        tbox[n, 0] = u0
        tbox[n, 1] = u1
        tbox[n, 2] = v0
        tbox[n, 3] = v1
        tface[n] = f
        n += 1
    return txy, tbox, tface, tbary, n


@numba.njit(cache=True)
def raster_band(
    txy: np.ndarray,
    tbox: np.ndarray,
    tface: np.ndarray,
    tbary: np.ndarray,
    n: int,
    row0: int,
    rstep: int,
    want_bary: bool,
    depth: np.ndarray,
    face_id: np.ndarray,
    bary: np.ndarray,
) -> None:
    """Z-buffer the first ``n`` screen triangles, in order, into image rows ``row0 (mod rstep)``."""
    for t in range(n):
        v0 = tbox[t, 2]
        v1 = tbox[t, 3]
        if rstep > 1:
            v0 += (row0 - v0) % rstep
            if v0 > v1:
                continue
        u0 = tbox[t, 0]
        u1 = tbox[t, 1]
        ax, ay, za = txy[t, 0], txy[t, 1], txy[t, 2]
        bx, by, zb = txy[t, 3], txy[t, 4], txy[t, 5]
        cx, cy, zc = txy[t, 6], txy[t, 7], txy[t, 8]
        # edge k is opposite vertex k: e0 = b->c, e1 = c->a, e2 = a->b
        p0x, p0y, d0x, d0y, s0, o0 = _edge_setup(bx, by, cx, cy)
        p1x, p1y, d1x, d1y, s1, o1 = _edge_setup(cx, cy, ax, ay)
        p2x, p2y, d2x, d2y, s2, o2 = _edge_setup(ax, ay, bx, by)
        face = tface[t]
        use_span = u1 - u0 >= _SPAN_MIN_WIDTH
        for v in range(v0, v1 + 1, rstep):
            y = float(v)
            r0 = d0x * (y - p0y)
            r1 = d1x * (y - p1y)
            r2 = d2x * (y - p2y)
            ulo, uhi = u0, u1
            if use_span:  # narrow the row to the analytic span (conservative; exact test below)
                lo, hi = float(u0), float(u1)
                lo, hi = _span_bound(r0, s0, d0y, p0x, lo, hi)
                lo, hi = _span_bound(r1, s1, d1y, p1x, lo, hi)
                lo, hi = _span_bound(r2, s2, d2y, p2x, lo, hi)
                if lo > hi:
                    continue
                ulo = int(np.ceil(lo))
                uhi = int(np.floor(hi))
            for u in range(ulo, uhi + 1):
                x = float(u)
                w0 = s0 * (r0 - d0y * (x - p0x))
                w1 = s1 * (r1 - d1y * (x - p1x))
                w2 = s2 * (r2 - d2y * (x - p2x))
                inside = (
                    ((w0 > 0.0) | ((w0 == 0.0) & o0))
                    & ((w1 > 0.0) | ((w1 == 0.0) & o1))
                    & ((w2 > 0.0) | ((w2 == 0.0) & o2))
                )
                if not inside:
                    continue
                q0 = w0 * za
                q1 = w1 * zb
                q2 = w2 * zc
                qs = q0 + q1 + q2
                z = np.float32((w0 + w1 + w2) / qs)
                if z < depth[v, u]:
                    depth[v, u] = z
                    face_id[v, u] = face
                    if want_bary:
                        for k in range(3):
                            bary[v, u, k] = (q0 * tbary[t, 0, k] + q1 * tbary[t, 1, k] + q2 * tbary[t, 2, k]) / qs


@numba.njit(cache=True, parallel=True)
def raster_parallel(
    txy: np.ndarray,
    tbox: np.ndarray,
    tface: np.ndarray,
    tbary: np.ndarray,
    n: int,
    n_bands: int,
    want_bary: bool,
    depth: np.ndarray,
    face_id: np.ndarray,
    bary: np.ndarray,
) -> None:
    """Run :func:`raster_band` on ``n_bands`` interleaved, disjoint row sets in parallel."""
    for band in numba.prange(n_bands):
        raster_band(txy, tbox, tface, tbary, n, band, n_bands, want_bary, depth, face_id, bary)
