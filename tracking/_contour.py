"""Numba kernel of the tracker's contour alignment for one view: render, Tversky loss, and a Gauss–Newton system.

The Tversky loss's gradient lives on the rendered silhouette's boundary pixels and sees one pixel to either
side: far from the segmentation's edge it only says "grow" or "shrink", so a first-order optimiser needs many
small steps to close a lag of several pixels, and may stop in a poor local minimum on the way. Region- and
contour-based trackers (PWP3D, RBOT, SRT3D) instead search along lines through the model's outline for the
segmentation's edge and take Gauss–Newton steps on the distances: a capture range of the search length and
convergence in a few steps. :func:`view_contour` does that on the tracker's own render:

* every boundary pair of the render (:func:`tracking._edges.pair_crossing`: the silhouette edge ``(a, b)``
  crossed at ``t`` along the pair's axis, and ``dt / d(u, v)`` of its two vertices) searches the segmentation
  along the same axis, up to ``search_px`` pixels in and out, for the nearest place where it falls through
  0.5 going outward (``s``, linear between pixel centres);
* its residual is the normal distance ``e = (t - s) cos θ`` (``θ`` between the edge's normal and the axis),
  with ``de/dδ = cos θ · dt/dδ + (t - s) · d cos θ/dδ`` for a twist ``δ = (v, ω)`` of the view's camera frame
  about ``pivot`` (``dX = v + ω × (X - pivot)`` for every vertex ``X``);
* Tukey's biweight with scale ``1.4826 · median |e|`` (at least ``min_scale_px``) weighs the pairs, so the
  edges of false positives, holes and unmodelled occluders, far from the render's, drop out, while a lagging
  fit, whose residuals are all large, keeps them all;
* it returns ``H = Σ w J Jᵀ`` and ``g = Σ w J e`` (the step is ``-(H + damping)⁻¹ g``), ``h = Σ w J`` (with
  ``Σ w`` and ``Σ w e`` in ``stats``: the rows of an edge-bias parameter ``β``, ``de/dβ = 1``, for a joint
  solve), the robust cost, the weighted mean normal offset of the segmentation's edge beyond the render's, and
  the Tversky loss of the same render.

Conventions as in :mod:`tracking._view_loss`.
"""

from __future__ import annotations

import numba
import numpy as np

from tracking._outline import OutlineTables
from tracking._view_loss import _chain_uv, _silhouette_loss, pose_gradient, project_window, render_window

__all__ = ["CONTOUR_STATS", "view_contour"]

#: the entries of :func:`view_contour`'s ``stats``
CONTOUR_STATS = ("pairs", "matched", "inliers", "scale_px", "cost", "offset_px", "weight", "weighted_residual")


@numba.njit(cache=True, nogil=True)
def _edge_crossing(seg: np.ndarray, x: int, y: int, dx: int, dy: int, t: float, search: int) -> tuple[bool, float]:
    """The place ``s`` (pixels from ``(x, y)`` along ``(dx, dy)``, full-image coordinates) nearest ``t`` where
    ``seg`` falls through 0.5 in that direction, within ``search`` pixels; ``(False, 0)`` if there is none."""
    H, W = seg.shape
    found = False
    best = 0.0
    prev = 0.0
    for k in range(-search, search + 2):
        u = x + k * dx
        v = y + k * dy
        value = seg[v, u] if 0 <= u < W and 0 <= v < H else 0.0
        if k > -search and prev >= 0.5 > value:
            s = (k - 1) + (prev - 0.5) / (prev - value)
            if not found or abs(s - t) < abs(best - t):
                best = s
                found = True
        prev = value
    return found, best


@numba.njit(cache=True, nogil=True)
def view_contour(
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
    near: float,
    margin: int,
    pivot: np.ndarray,
    search_px: int,
    min_scale_px: float,
    tukey_c: float,
    bias_px: float,
    scale_px: float,
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Tversky loss and the contour Gauss–Newton system of one view (see the module docstring).

    Arguments as :func:`tracking._view_loss.view_loss`, plus ``pivot`` ``(3,)`` (the view's camera frame, the
    twist's centre), ``search_px``, ``min_scale_px``, ``tukey_c`` (Tukey's constant in units of the scale) and
    ``bias_px``, an edge bias added to every residual (``e = (t - s) cos θ + bias``: the segmentation's edge is
    expected ``bias_px`` beyond the render's), and ``scale_px``: the robust scale to use (> 0; else it is
    estimated, at least ``min_scale_px``: a fixed scale makes the costs of several poses comparable).

    Returns:
        ``(loss, H, g, h, stats, mask, face_id, roi, grad)``: the loss; ``H`` ``(6, 6)``, ``g`` and ``h`` ``(6,)``
        in the twist of the view's camera axes (``v`` metres, ``ω`` radians); ``stats`` (:data:`CONTOUR_STATS`);
        the window's blended silhouette, face ids, ``(u0, v0, w, h)`` and the loss's ``(3, 4)`` gradient
        ``dL/dM``, as :func:`tracking._view_loss.view_loss` returns them (from the same render, bit for bit).
    """
    H6 = np.zeros((6, 6))
    g6 = np.zeros(6)
    h6 = np.zeros(6)
    stats = np.zeros(8)
    cam, uv, usable, finite, u0, v0, w, h = project_window(verts_base, M, K, near, width, height, margin)
    if not finite:
        empty = np.full((1, 1), -1, np.int32)
        return np.nan, H6, g6, h6, stats, np.zeros((1, 1)), empty, np.array([0, 0, 1, 1]), np.zeros((3, 4))
    fid2, _, runs = render_window(
        cam, uv, usable, M, K, u0, v0, w, h, faces, nbr, n_silhouette_faces, cull, near, outline
    )
    loss, denom, tp, mask, pix, ia, ib, dt, ok, state, pairs, tt = _silhouette_loss(
        fid2, runs, u0, v0, n_silhouette_faces, faces, nbr, uv, usable, seg, seg_sum, alpha, beta, eps
    )
    if pix.shape[0]:  # the Tversky gradient, as view_loss gives it: the tracker's AdamW step reads it
        grad = pose_gradient(verts_base, cam, K, w, u0, v0, seg, pix, ia, ib, dt, ok, state, denom, tp, alpha, beta)
    else:
        grad = np.zeros((3, 4))
    fx, skew, fy = K[0, 0], K[0, 1], K[1, 1]

    # the boundary pairs and their silhouette crossings, as the blending found them (tracking._edges)
    n_pairs = pairs.shape[0]
    e = np.empty(n_pairs)
    off = np.empty(n_pairs)
    J = np.empty((n_pairs, 6))
    n = 0
    for i in range(n_pairs):
        if not ok[i]:
            continue
        p_in, p_out, axis = pairs[i, 0], pairs[i, 1], pairs[i, 2]
        ka, kb, t = ia[i], ib[i], tt[i]
        d0, d1, d2, d3 = dt[i, 0], dt[i, 1], dt[i, 2], dt[i, 3]
        x_in, y_in = p_in % w, p_in // w
        dx, dy = p_out % w - x_in, p_out // w - y_in
        found, s = _edge_crossing(seg, u0 + x_in, v0 + y_in, dx, dy, t, search_px)
        if not found:
            continue
        ex = uv[kb, 0] - uv[ka, 0]
        ey = uv[kb, 1] - uv[ka, 1]
        length = np.sqrt(ex * ex + ey * ey)
        if length <= 0.0:
            continue
        cos = (abs(ey) if axis == 0 else abs(ex)) / length
        e[n] = (t - s) * cos + bias_px
        off[n] = (s - t) * cos
        # d cos / d(ex, ey): the residual's normal projection turns with the edge
        l3 = length * length * length
        if axis == 0:
            dc_ex, dc_ey = -abs(ey) * ex / l3, np.sign(ey) * ex * ex / l3
        else:
            dc_ex, dc_ey = np.sign(ex) * ey * ey / l3, -abs(ex) * ey / l3
        r = t - s
        for j in range(6):
            J[n, j] = 0.0
        # de/d(u, v) of the edge's vertices: cos dt/d(u, v) + (t - s) dcos/d(u, v), ex = u_b - u_a
        for a, gu, gv in (
            (ka, cos * d0 - r * dc_ex, cos * d1 - r * dc_ey),
            (kb, cos * d2 + r * dc_ex, cos * d3 + r * dc_ey),
        ):
            gx, gy, gz = _chain_uv(gu, gv, cam[a, 0], cam[a, 1], cam[a, 2], fx, skew, fy)
            rx, ry, rz = cam[a, 0] - pivot[0], cam[a, 1] - pivot[1], cam[a, 2] - pivot[2]
            J[n, 0] += gx
            J[n, 1] += gy
            J[n, 2] += gz
            J[n, 3] += ry * gz - rz * gy  # (X - pivot) x dt/dX
            J[n, 4] += rz * gx - rx * gz
            J[n, 5] += rx * gy - ry * gx
        n += 1
    stats[0] = n_pairs
    stats[1] = n
    if n == 0:
        roi = np.array([u0, v0, w, h], dtype=np.int64)
        return loss, H6, g6, h6, stats, mask.reshape(h, w), fid2, roi, grad
    scale = scale_px if scale_px > 0 else max(1.4826 * np.median(np.abs(e[:n])), min_scale_px)
    c = tukey_c * scale
    cost = 0.0
    inliers = 0
    w_sum = 0.0
    off_sum = 0.0
    we_sum = 0.0
    for i in range(n):
        r = e[i] / c
        if abs(r) >= 1.0:
            cost += c * c / 6.0
            continue
        wt = (1.0 - r * r) ** 2
        cost += c * c / 6.0 * (1.0 - (1.0 - r * r) ** 3)
        inliers += 1
        w_sum += wt
        off_sum += wt * off[i]
        we_sum += wt * e[i]
        for j in range(6):
            g6[j] += wt * J[i, j] * e[i]
            h6[j] += wt * J[i, j]
            for k in range(j, 6):
                H6[j, k] += wt * J[i, j] * J[i, k]
    for j in range(6):
        for k in range(j):
            H6[j, k] = H6[k, j]
    stats[2] = inliers
    stats[3] = scale
    stats[4] = cost
    stats[5] = off_sum / w_sum if w_sum > 0 else 0.0
    stats[6] = w_sum
    stats[7] = we_sum
    roi = np.array([u0, v0, w, h], dtype=np.int64)
    return loss, H6, g6, h6, stats, mask.reshape(h, w), fid2, roi, grad
