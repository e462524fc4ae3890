"""Numba kernels of the silhouette antialiasing step (see :mod:`tracking.silhouette`).

Pixels are addressed by their flat index ``p = v * W + u`` in an ``(H, W)`` image; the centre of pixel
``p`` is at ``(u, v)`` (OpenCV convention). A *boundary pair* is two horizontally (axis 0) or vertically
(axis 1) adjacent pixels of which exactly one is covered.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["antialias_backward", "antialias_forward", "boundary_pairs"]


@numba.njit(cache=True)
def _count_pairs(covered: np.ndarray) -> int:
    """Number of boundary pairs of an ``(H, W)`` bool coverage image."""
    H, W = covered.shape
    n = 0
    for v in range(H):
        for u in range(W):
            c = covered[v, u]
            if u + 1 < W and covered[v, u + 1] != c:
                n += 1
            if v + 1 < H and covered[v + 1, u] != c:
                n += 1
    return n


@numba.njit(cache=True)
def _fill_pairs(covered: np.ndarray, out: np.ndarray) -> None:
    """Write the boundary pairs ``(p_in, p_out, axis)`` in raster order into ``out`` ``(N, 3)``."""
    H, W = covered.shape
    n = 0
    for v in range(H):
        for u in range(W):
            c = covered[v, u]
            p = v * W + u
            if u + 1 < W and covered[v, u + 1] != c:
                if c:
                    out[n, 0], out[n, 1] = p, p + 1
                else:
                    out[n, 0], out[n, 1] = p + 1, p
                out[n, 2] = 0
                n += 1
            if v + 1 < H and covered[v + 1, u] != c:
                if c:
                    out[n, 0], out[n, 1] = p, p + W
                else:
                    out[n, 0], out[n, 1] = p + W, p
                out[n, 2] = 1
                n += 1


def boundary_pairs(covered: np.ndarray) -> np.ndarray:
    """Boundary pixel pairs of a coverage mask.

    Args:
        covered: ``(H, W)`` bool, True where the mesh covers the pixel centre.

    Returns:
        ``(N, 3)`` int64 rows ``(p_in, p_out, axis)``: flat index of the covered pixel, of its uncovered
        neighbour, and 0 for a horizontal pair (same row), 1 for a vertical pair (same column); raster order.
    """
    covered = np.ascontiguousarray(covered, dtype=np.bool_)
    out = np.empty((_count_pairs(covered), 3), dtype=np.int64)
    _fill_pairs(covered, out)
    return out


@numba.njit(cache=True)
def antialias_forward(
    image: np.ndarray,
    face_id: np.ndarray,
    width: int,
    pairs: np.ndarray,
    faces: np.ndarray,
    uv: np.ndarray,
    usable: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Blend every boundary pair by the position where the covering face's edge crosses it.

    For a pair with covered centre ``c_in`` and uncovered centre ``c_out`` (one pixel apart), the face
    ``f`` visible at ``c_in`` contains ``c_in`` and not ``c_out``; the segment leaves ``f`` through one
    edge ``(a, b)`` at parameter ``t`` in ``[0, 1]`` (distance from ``c_in``, pixels). Seen as unit pixel
    boxes along the pair's axis, ``c_in``'s box is covered up to ``t``: if ``t < 1/2`` the covered pixel
    loses ``1/2 - t``, else the uncovered one gains ``t - 1/2``. In both cases the changed pixel moves by
    ``t - 1/2`` and its derivative with respect to ``t`` is 1.

    Args:
        image: ``(H * W,)`` float64 hard coverage (0/1), modified in place (not yet clamped).
        face_id: ``(H * W,)`` int32 visible face per pixel, -1 where empty.
        width: image width ``W``.
        pairs: ``(N, 3)`` from :func:`boundary_pairs`.
        faces: ``(F, 3)`` int64 vertex indices.
        uv: ``(V, 2)`` float64 projected vertices, pixels.
        usable: ``(V,)`` bool, False for vertices in front of the near plane (their faces get no gradient).

    Returns:
        ``(pix, ia, ib, dt, ok)``: per pair the flat pixel that changed, the edge's vertex indices, the
        ``(N, 4)`` derivatives ``dt / d(u_a, v_a, u_b, v_b)`` and whether the pair was used.
    """
    n = pairs.shape[0]
    pix = np.zeros(n, dtype=np.int64)
    ia = np.zeros(n, dtype=np.int64)
    ib = np.zeros(n, dtype=np.int64)
    dt = np.zeros((n, 4), dtype=np.float64)
    ok = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        p_in = pairs[i, 0]
        p_out = pairs[i, 1]
        axis = pairs[i, 2]
        f = face_id[p_in]
        if f < 0:
            continue
        j0 = faces[f, 0]
        j1 = faces[f, 1]
        j2 = faces[f, 2]
        if not (usable[j0] and usable[j1] and usable[j2]):
            continue
        x0 = float(p_in % width)
        y0 = float(p_in // width)
        x1 = float(p_out % width)
        y1 = float(p_out // width)
        # orientation of the projected face: interior has sgn * E > 0
        area = (uv[j1, 0] - uv[j0, 0]) * (uv[j2, 1] - uv[j0, 1]) - (uv[j1, 1] - uv[j0, 1]) * (uv[j2, 0] - uv[j0, 0])
        if area == 0.0 or not np.isfinite(area):
            continue
        sgn = 1.0 if area > 0.0 else -1.0
        best = 2.0
        ka = -1
        kb = -1
        for k in range(3):
            a = faces[f, k]
            b = faces[f, (k + 1) % 3]
            ax, ay = uv[a, 0], uv[a, 1]
            ex = uv[b, 0] - ax
            ey = uv[b, 1] - ay
            w_in = sgn * (ex * (y0 - ay) - ey * (x0 - ax))
            w_out = sgn * (ex * (y1 - ay) - ey * (x1 - ax))
            if w_out < 0.0 and w_in >= -1e-9 * (abs(ex) + abs(ey)):
                tk = max(w_in, 0.0) / (max(w_in, 0.0) - w_out)
                if tk < best:
                    best = tk
                    ka = a
                    kb = b
        if ka < 0:
            continue
        t = min(max(best, 0.0), 1.0)
        ax, ay = uv[ka, 0], uv[ka, 1]
        bx, by = uv[kb, 0], uv[kb, 1]
        if axis == 0:  # crossing x* = ax + (y0 - ay) * m on row y0; t = (x* - x0) * d
            d = x1 - x0
            s = (y0 - ay) / (by - ay)
            m = (bx - ax) / (by - ay)
            dt[i, 0] = d * (1.0 - s)
            dt[i, 1] = -d * m * (1.0 - s)
            dt[i, 2] = d * s
            dt[i, 3] = -d * m * s
        else:  # crossing y* = ay + (x0 - ax) * m on column x0; t = (y* - y0) * d
            d = y1 - y0
            s = (x0 - ax) / (bx - ax)
            m = (by - ay) / (bx - ax)
            dt[i, 0] = -d * m * (1.0 - s)
            dt[i, 1] = d * (1.0 - s)
            dt[i, 2] = -d * m * s
            dt[i, 3] = d * s
        target = p_in if t < 0.5 else p_out
        image[target] += t - 0.5
        pix[i] = target
        ia[i] = ka
        ib[i] = kb
        ok[i] = True
    return pix, ia, ib, dt, ok


@numba.njit(cache=True)
def antialias_backward(
    grad_image: np.ndarray,
    pix: np.ndarray,
    ia: np.ndarray,
    ib: np.ndarray,
    dt: np.ndarray,
    ok: np.ndarray,
    passes: np.ndarray,
    n_verts: int,
) -> np.ndarray:
    """Scatter ``dL/dimage`` at the changed pixels to ``(V, 2)`` ``dL/d(u, v)`` of the edge vertices.

    ``grad_image`` ``(H * W,)``; ``passes`` ``(H * W,)`` bool, False where the output was clamped to
    ``[0, 1]`` (no gradient). Serial, in pair order: deterministic.
    """
    g_uv = np.zeros((n_verts, 2), dtype=np.float64)
    for i in range(pix.shape[0]):
        if not ok[i]:
            continue
        p = pix[i]
        if not passes[p]:
            continue
        g = grad_image[p]
        if g == 0.0:
            continue
        a = ia[i]
        b = ib[i]
        g_uv[a, 0] += g * dt[i, 0]
        g_uv[a, 1] += g * dt[i, 1]
        g_uv[b, 0] += g * dt[i, 2]
        g_uv[b, 1] += g * dt[i, 3]
    return g_uv
