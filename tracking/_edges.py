"""Numba kernels of the silhouette antialiasing step (see :mod:`tracking.silhouette`).

Pixels are addressed by their flat index ``p = v * W + u`` in an ``(H, W)`` image; the centre of pixel
``p`` is at ``(u, v)`` (OpenCV convention). A *boundary pair* is two horizontally (axis 0) or vertically
(axis 1) adjacent pixels of which exactly one is covered.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = [
    "antialias_backward",
    "antialias_forward",
    "boundary_pairs",
    "face_neighbours",
    "pair_crossing",
    "shared_edge",
]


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


def face_neighbours(faces: np.ndarray) -> np.ndarray:
    """``(F, 3)`` int64: the face across edge ``k`` (vertices ``faces[f, k] -> faces[f, (k + 1) % 3]``), -1 if none.

    Non-manifold edges (more than two faces) link consecutive faces in sorted order; good enough for the
    silhouette walk, which only uses neighbours to step over interior edges.
    """
    faces = np.asarray(faces, dtype=np.int64)
    n = faces.shape[0]
    a = faces.reshape(-1)
    b = faces[:, [1, 2, 0]].reshape(-1)
    key = np.minimum(a, b) * (int(a.max(initial=0)) + 1) + np.maximum(a, b)
    order = np.argsort(key, kind="stable")
    ks = key[order]
    nbr = np.full(3 * n, -1, dtype=np.int64)
    same = np.flatnonzero(ks[1:] == ks[:-1])
    lo, hi = order[same], order[same + 1]
    nbr[lo] = hi // 3
    nbr[hi] = lo // 3
    return nbr.reshape(n, 3)


@numba.njit(cache=True)
def _orientation(uv: np.ndarray, faces: np.ndarray, f: int) -> float:
    """+1 / -1 by the sign of the projected face's signed area, 0 if degenerate or non-finite."""
    j0 = faces[f, 0]
    j1 = faces[f, 1]
    j2 = faces[f, 2]
    area = (uv[j1, 0] - uv[j0, 0]) * (uv[j2, 1] - uv[j0, 1]) - (uv[j1, 1] - uv[j0, 1]) * (uv[j2, 0] - uv[j0, 0])
    if area > 0.0:
        return 1.0
    if area < 0.0:
        return -1.0
    return 0.0


@numba.njit(cache=True)
def _exit_edge(
    uv: np.ndarray, faces: np.ndarray, f: int, sgn: float, x0: float, y0: float, x1: float, y1: float, skip: int
) -> tuple[int, float]:
    """Local edge ``k`` (not ``skip``) through which the segment ``c_in -> c_out`` leaves face ``f``, and its ``t``.

    ``(-1, 2.0)`` if no edge separates ``c_out`` from the face.
    """
    best = 2.0
    kbest = -1
    for k in range(3):
        if k == skip:
            continue
        a = faces[f, k]
        b = faces[f, (k + 1) % 3]
        ax, ay = uv[a, 0], uv[a, 1]
        ex = uv[b, 0] - ax
        ey = uv[b, 1] - ay
        w_in = sgn * (ex * (y0 - ay) - ey * (x0 - ax))
        w_out = sgn * (ex * (y1 - ay) - ey * (x1 - ax))
        if w_out < 0.0:
            tk = max(w_in, 0.0) / (max(w_in, 0.0) - w_out)
            if tk < best:
                best = tk
                kbest = k
    return kbest, best


@numba.njit(cache=True)
def shared_edge(faces: np.ndarray, g: int, a: int, b: int) -> int:
    """The local index ``k`` of face ``g``'s edge ``faces[g, k] -> faces[g, (k + 1) % 3]`` between vertices ``a``
    and ``b`` (either way round), -1 if it has none (the last one if it has several)."""
    k = -1
    for kk in range(3):
        ga = faces[g, kk]
        gb = faces[g, (kk + 1) % 3]
        if (ga == a and gb == b) or (ga == b and gb == a):
            k = kk
    return k


@numba.njit(cache=True)
def pair_crossing(
    face_id: np.ndarray,
    width: int,
    p_in: int,
    p_out: int,
    axis: int,
    faces: np.ndarray,
    nbr: np.ndarray,
    uv: np.ndarray,
    usable: np.ndarray,
) -> tuple[int, int, float, float, float, float, float]:
    """The silhouette edge that one boundary pair crosses (see :func:`antialias_forward`).

    Returns ``(ka, kb, t, d0, d1, d2, d3)``: the edge's vertex indices, the crossing ``t`` in ``[0, 1]`` and
    ``dt / d(u_a, v_a, u_b, v_b)``; ``ka = -1`` if the pair is not blended (next to an occluder, degenerate
    face, an edge with a vertex in front of the near plane, or an edge handled by the other pair direction).
    """
    f = face_id[p_in]
    if f < 0 or face_id[p_out] < -1:  # an occluder hides c_out: a hard edge, no gradient
        return -1, -1, 0.0, 0.0, 0.0, 0.0, 0.0
    x0 = float(p_in % width)
    y0 = float(p_in // width)
    x1 = float(p_out % width)
    y1 = float(p_out // width)
    sgn = _orientation(uv, faces, f)
    if sgn == 0.0:
        return -1, -1, 0.0, 0.0, 0.0, 0.0, 0.0
    k, t = _exit_edge(uv, faces, f, sgn, x0, y0, x1, y1, -1)
    if k < 0:
        return -1, -1, 0.0, 0.0, 0.0, 0.0, 0.0
    for _ in range(8):
        g = nbr[f, k]
        if g < 0 or _orientation(uv, faces, g) != sgn:
            break
        skip = shared_edge(faces, g, faces[f, k], faces[f, (k + 1) % 3])
        k2, t2 = _exit_edge(uv, faces, g, sgn, x0, y0, x1, y1, skip)
        if k2 < 0 or t2 < t:
            break
        f, k, t = g, k2, t2
    ka = faces[f, k]
    kb = faces[f, (k + 1) % 3]
    if not (usable[ka] and usable[kb]):
        return -1, -1, 0.0, 0.0, 0.0, 0.0, 0.0
    t = min(max(t, 0.0), 1.0)
    ax, ay = uv[ka, 0], uv[ka, 1]
    bx, by = uv[kb, 0], uv[kb, 1]
    # each edge is handled by the pairs it crosses most steeply (rows for a mostly vertical edge,
    # columns for a mostly horizontal one): the other direction would count its motion twice
    if (axis == 0) != (abs(by - ay) >= abs(bx - ax)):
        return -1, -1, 0.0, 0.0, 0.0, 0.0, 0.0
    if axis == 0:  # crossing x* = ax + (y0 - ay) * m on row y0; t = (x* - x0) * d
        d = x1 - x0
        s = (y0 - ay) / (by - ay)
        m = (bx - ax) / (by - ay)
        return ka, kb, t, d * (1.0 - s), -d * m * (1.0 - s), d * s, -d * m * s
    # crossing y* = ay + (x0 - ax) * m on column x0; t = (y* - y0) * d
    d = y1 - y0
    s = (x0 - ax) / (bx - ax)
    m = (by - ay) / (bx - ax)
    return ka, kb, t, -d * m * (1.0 - s), d * (1.0 - s), -d * m * s, d * s


@numba.njit(cache=True)
def antialias_forward(
    image: np.ndarray,
    face_id: np.ndarray,
    width: int,
    pairs: np.ndarray,
    faces: np.ndarray,
    nbr: np.ndarray,
    uv: np.ndarray,
    usable: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Blend every boundary pair by the position where the silhouette edge crosses it, and say where.

    For a pair with covered centre ``c_in`` and uncovered centre ``c_out`` (one pixel apart), the face
    ``f`` visible at ``c_in`` contains ``c_in`` and not ``c_out``; the segment leaves ``f`` through one of
    its 3 edges. If the face across that edge faces the same way on screen (an interior edge of the
    visible surface), the walk continues into it (at most 8 faces); it stops at a contour edge (the
    neighbour faces the other way) or a boundary edge: that is the silhouette edge ``(a, b)``, crossed at
    ``t`` in ``[0, 1]`` (distance from ``c_in``, pixels). Seen as unit pixel boxes along the pair's axis,
    ``c_in``'s box is covered up to ``t``: if ``t < 1/2`` the covered pixel loses ``1/2 - t``, else the
    uncovered one gains ``t - 1/2``. In both cases the changed pixel moves by ``t - 1/2`` and its derivative
    with respect to ``t`` is 1. An edge is blended only across the pairs it crosses most steeply
    (horizontal pairs for ``|dv| >= |du|``, vertical pairs otherwise): counting both directions would
    double the area change of a moving edge. This also bounds ``|dt / d(u, v)|`` by 1.

    Args:
        image: ``(H * W,)`` float64 hard coverage (0/1), modified in place (not yet clamped).
        face_id: ``(H * W,)`` int32 visible face per pixel, -1 where empty, -2 where an occluder (a surface
            that is not part of the silhouette) is visible; pairs next to an occluder stay hard.
        width: image width ``W``.
        pairs: ``(N, 3)`` from :func:`boundary_pairs`.
        faces: ``(F, 3)`` int64 vertex indices.
        nbr: ``(F, 3)`` from :func:`face_neighbours`.
        uv: ``(V, 2)`` float64 projected vertices, pixels.
        usable: ``(V,)`` bool, False for vertices in front of the near plane (their faces get no gradient).

    Returns:
        ``(pix, ia, ib, t, dt, ok)``: per pair the flat pixel that changed, the edge's vertex indices, the
        crossing ``t``, the ``(N, 4)`` derivatives ``dt / d(u_a, v_a, u_b, v_b)`` and whether the pair was used
        (:func:`pair_crossing`'s results, which the contour system reads again).
    """
    n = pairs.shape[0]
    pix = np.zeros(n, dtype=np.int64)
    ia = np.zeros(n, dtype=np.int64)
    ib = np.zeros(n, dtype=np.int64)
    tt = np.zeros(n, dtype=np.float64)
    dt = np.zeros((n, 4), dtype=np.float64)
    ok = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        p_in = pairs[i, 0]
        p_out = pairs[i, 1]
        ka, kb, t, d0, d1, d2, d3 = pair_crossing(face_id, width, p_in, p_out, pairs[i, 2], faces, nbr, uv, usable)
        if ka < 0:
            continue
        target = p_in if t < 0.5 else p_out
        image[target] += t - 0.5
        pix[i] = target
        ia[i] = ka
        ib[i] = kb
        tt[i] = t
        dt[i, 0] = d0
        dt[i, 1] = d1
        dt[i, 2] = d2
        dt[i, 3] = d3
        ok[i] = True
    return pix, ia, ib, tt, dt, ok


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
