"""Signed-distance primitives and an iso-surface mesher, used to generate the built-in robot geometry.

Every primitive maps points ``p`` (N, 3) float64 to signed distances (N,) float64: negative inside,
positive outside, in the units of ``p`` (metres here); some are first-order estimates, all have the exact
sign. Primitives are combined with :func:`union`, :func:`intersect` and :func:`subtract`; :func:`mesh_sdf`
turns the result into a closed triangle mesh (surface nets on a regular grid, vertices projected onto the
zero level set, then decimation to a face budget).

Only numpy is needed, plus fast-simplification for the decimation step.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence

import numpy as np

from robotrack_data.robot.meshops import decimate

SDF = Callable[[np.ndarray], np.ndarray]

__all__ = [
    "SDF",
    "capped_cylinder",
    "half_space",
    "intersect",
    "lathe",
    "mesh_sdf",
    "subtract",
    "superellipse_loft",
    "union",
]


def _vec(x: Sequence[float] | np.ndarray) -> np.ndarray:
    return np.asarray(x, dtype=np.float64).reshape(3)


def _axial(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Axial coordinate ``u`` (from ``a`` towards ``b``), radial distance ``v`` and the segment length."""
    ab = b - a
    length = float(np.linalg.norm(ab))
    w = ab / length
    pa = p - a
    u = pa @ w
    v = np.sqrt(np.maximum(np.einsum("ij,ij->i", pa, pa) - u * u, 0.0))
    return u, v, length


def capped_cylinder(a: Sequence[float], b: Sequence[float], radius: float) -> SDF:
    """Solid cylinder of ``radius`` with end-face centres ``a`` and ``b`` (exact distance)."""
    a_, b_ = _vec(a), _vec(b)

    def f(p: np.ndarray) -> np.ndarray:
        u, v, length = _axial(p, a_, b_)
        dx = v - radius
        dy = np.abs(u - 0.5 * length) - 0.5 * length
        outside = np.hypot(np.maximum(dx, 0.0), np.maximum(dy, 0.0))
        return outside + np.minimum(np.maximum(dx, dy), 0.0)

    return f


def _profile_sdf_2d(u: np.ndarray, v: np.ndarray, profile: np.ndarray) -> np.ndarray:
    """Signed distance of half-plane points (u, v >= 0) to the region bounded by the open polyline
    ``profile`` (K, 2) (first and last point on the axis v = 0) and the axis; negative inside.

    The axis segment closing the outline is not a surface (the solid continues across the axis), so it
    counts for the inside test only, where rays at v > 0 never cross it.
    """
    d2 = np.full(u.shape, np.inf)
    inside = np.zeros(u.shape, dtype=bool)
    for (u0, v0), (u1, v1) in itertools.pairwise(profile):
        eu, ev = u1 - u0, v1 - v0
        wu, wv = u - u0, v - v0
        t = np.clip((wu * eu + wv * ev) / (eu * eu + ev * ev), 0.0, 1.0)
        d2 = np.minimum(d2, (wu - t * eu) ** 2 + (wv - t * ev) ** 2)
        if ev != 0.0:
            crosses = (v0 > v) != (v1 > v)
            inside ^= crosses & (u < u0 + (v - v0) * eu / ev)
    d = np.sqrt(d2)
    return np.where(inside, -d, d)


def lathe(origin: Sequence[float], axis: Sequence[float], profile: Sequence[tuple[float, float]]) -> SDF:
    """Solid of revolution about the line through ``origin`` along ``axis`` (exact distance).

    ``profile`` lists (u, r) points of the outline: ``u`` is the distance along ``axis`` from ``origin``,
    ``r`` >= 0 the radius. The outline is closed through the axis: its first and last points must have
    r = 0.
    """
    a_ = _vec(origin)
    b_ = a_ + _vec(axis) / np.linalg.norm(_vec(axis))
    half = np.asarray(profile, dtype=np.float64)
    if half.ndim != 2 or half.shape[1] != 2 or len(half) < 3 or half[0, 1] != 0.0 or half[-1, 1] != 0.0:
        raise ValueError("lathe: profile must be (K>=3, 2) points (u, r) starting and ending at r = 0")
    if np.any(half[:, 1] < 0.0):
        raise ValueError("lathe: profile radii must be >= 0")

    def f(p: np.ndarray) -> np.ndarray:
        u, v, _ = _axial(p, a_, b_)
        return _profile_sdf_2d(u, v, half)

    return f


def superellipse_loft(
    z: Sequence[float],
    yc: Sequence[float],
    a: Sequence[float],
    b_lo: Sequence[float],
    b_hi: Sequence[float],
    n: Sequence[float],
) -> SDF:
    """Solid lofted through horizontal superellipse sections, mirror-symmetric in x.

    At height ``z[i]`` (increasing) the section is ``|x/a|^n + |(y - yc)/b|^n <= 1`` with
    ``b = b_lo`` for ``y < yc`` and ``b = b_hi`` above: an egg-like outline whose two halves may differ.
    Parameters are interpolated linearly in z between the knots; the loft is capped flat at the first and
    last knot. The distance is a first-order estimate within the section (exact sign).
    """
    knots = np.asarray(z, dtype=np.float64)
    table = np.stack([np.asarray(v, dtype=np.float64) for v in (yc, a, b_lo, b_hi, n)])
    if table.shape != (5, len(knots)) or len(knots) < 2 or np.any(np.diff(knots) <= 0):
        raise ValueError("superellipse_loft: need >= 2 increasing knots and one value per knot")
    if np.any(table[1:4] <= 0) or np.any(table[4] < 1.0):
        raise ValueError("superellipse_loft: semi-axes must be > 0 and exponents >= 1")

    def f(p: np.ndarray) -> np.ndarray:
        zz = np.clip(p[:, 2], knots[0], knots[-1])
        yc_, a_, blo, bhi, n_ = (np.interp(zz, knots, row) for row in table)
        Y = p[:, 1] - yc_
        b = np.where(Y < 0.0, blo, bhi)
        u = np.abs(p[:, 0]) / a_
        w = np.abs(Y) / b
        rho = np.maximum((u**n_ + w**n_) ** (1.0 / n_), 1e-12)
        scale = rho ** (1.0 - n_)
        gx = scale * u ** (n_ - 1.0) / a_
        gy = scale * w ** (n_ - 1.0) / b
        d_sec = (rho - 1.0) / np.maximum(np.hypot(gx, gy), 1e-12)
        d_cap = np.maximum(knots[0] - p[:, 2], p[:, 2] - knots[-1])
        outside = np.hypot(np.maximum(d_sec, 0.0), np.maximum(d_cap, 0.0))
        return outside + np.minimum(np.maximum(d_sec, d_cap), 0.0)

    return f


def half_space(point: Sequence[float] | np.ndarray, normal: Sequence[float] | np.ndarray) -> SDF:
    """Points on the side of the plane through ``point`` opposite to ``normal`` are inside."""
    c = _vec(point)
    n = _vec(normal)
    n = n / np.linalg.norm(n)

    def f(p: np.ndarray) -> np.ndarray:
        return (p - c) @ n

    return f


def union(*parts: SDF) -> SDF:
    """Sharp union (minimum)."""

    def f(p: np.ndarray) -> np.ndarray:
        return np.min(np.stack([g(p) for g in parts]), axis=0)

    return f


def intersect(*parts: SDF) -> SDF:
    """Sharp intersection (maximum)."""

    def f(p: np.ndarray) -> np.ndarray:
        return np.max(np.stack([g(p) for g in parts]), axis=0)

    return f


def subtract(base: SDF, *cuts: SDF) -> SDF:
    """``base`` with the ``cuts`` removed."""

    def f(p: np.ndarray) -> np.ndarray:
        d = base(p)
        for g in cuts:
            d = np.maximum(d, -g(p))
        return d

    return f


_GRID_SHIFT = 0.3719

# Quad corners (cell offsets in the two axes other than the edge axis), counter-clockwise seen from the
# positive edge axis, for edges along x, y and z.
_QUADS = {
    0: ((0, -1, -1), (0, 0, -1), (0, 0, 0), (0, -1, 0)),
    1: ((-1, 0, -1), (-1, 0, 0), (0, 0, 0), (0, 0, -1)),
    2: ((-1, -1, 0), (0, -1, 0), (0, 0, 0), (-1, 0, 0)),
}


def _surface_nets(d: np.ndarray, origin: np.ndarray, pitch: float) -> tuple[np.ndarray, np.ndarray]:
    """Surface nets on grid values ``d`` (nx, ny, nz); the grid's border must be outside (d > 0)."""
    inside = d < 0.0
    shape = np.array(d.shape)
    cell_shape = tuple(shape - 1)
    # Zero crossings on every grid edge with a sign change.
    acc = np.zeros((*cell_shape, 3))
    cnt = np.zeros(cell_shape)
    edges = []
    for axis in range(3):
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[axis] = slice(0, -1)
        hi[axis] = slice(1, None)
        d0, d1 = d[tuple(lo)], d[tuple(hi)]
        change = inside[tuple(lo)] != inside[tuple(hi)]
        idx = np.argwhere(change)
        t = d0[change] / (d0[change] - d1[change])
        pts = idx.astype(np.float64)
        pts[:, axis] += t
        edges.append((axis, idx, inside[tuple(lo)][change]))
        # Each edge touches up to four cells: offsets 0/-1 in the two other axes.
        others = [a for a in range(3) if a != axis]
        for o1 in (0, -1):
            for o2 in (0, -1):
                c = idx.copy()
                c[:, others[0]] += o1
                c[:, others[1]] += o2
                ok = np.all((c >= 0) & (c < np.array(cell_shape)), axis=1)
                np.add.at(acc, tuple(c[ok].T), pts[ok])
                np.add.at(cnt, tuple(c[ok].T), 1.0)
    active = cnt > 0
    vid = np.full(cell_shape, -1, dtype=np.int64)
    vid[active] = np.arange(int(active.sum()))
    verts = acc[active] / cnt[active][:, None] * pitch + origin
    quads = []
    for axis, idx, lower_inside in edges:
        corners = np.stack([vid[tuple((idx + np.array(off)).T)] for off in _QUADS[axis]], axis=1)
        corners[~lower_inside] = corners[~lower_inside][:, ::-1]
        quads.append(corners)
    q = np.concatenate(quads)
    faces = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
    return verts, faces


def mesh_sdf(
    sdf: SDF,
    lower: Sequence[float],
    upper: Sequence[float],
    *,
    pitch: float,
    max_faces: int,
    project_steps: int = 2,
) -> tuple[np.ndarray, np.ndarray]:
    """Closed triangle mesh of the zero level set of ``sdf`` inside the box ``lower``..``upper``.

    Returns vertices (V, 3) float64 and faces (F, 3) int32, counter-clockwise seen from outside,
    with F <= ``max_faces``. The box must contain the whole solid; a margin of two ``pitch`` is added.
    """
    # The grid is offset by an odd fraction of a cell so that no grid plane coincides with a flat face
    # of the solid (on-grid zeros make ambiguous cells and non-manifold edges).
    lo = np.asarray(lower, dtype=np.float64) - (2.0 + _GRID_SHIFT) * pitch
    hi = np.asarray(upper, dtype=np.float64) + 2.0 * pitch
    n = np.ceil((hi - lo) / pitch).astype(int) + 1
    axes = [lo[i] + pitch * np.arange(n[i]) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    d = sdf(grid).reshape(tuple(n))
    border = np.concatenate([d[[0, -1]].ravel(), d[:, [0, -1]].ravel(), d[:, :, [0, -1]].ravel()])
    if np.any(border <= 0.0):
        raise ValueError("mesh_sdf: the solid reaches the border of the box; enlarge lower/upper")
    verts, faces = _surface_nets(d, lo, pitch)
    eps = 1e-3 * pitch
    offsets = np.eye(3) * eps
    for _ in range(project_steps):
        grad = np.stack([(sdf(verts + o) - sdf(verts - o)) / (2 * eps) for o in offsets], axis=1)
        g2 = np.maximum(np.einsum("ij,ij->i", grad, grad), 1e-12)
        step = (sdf(verts) / g2)[:, None] * grad
        # Never move a vertex by more than a cell: keeps the mesh untangled at sharp features.
        norm = np.linalg.norm(step, axis=1, keepdims=True)
        verts = verts - step * np.minimum(1.0, pitch / np.maximum(norm, 1e-12))
    return decimate(verts, faces, max_faces)
