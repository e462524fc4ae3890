"""Z-buffered triangle rasterisation in the OpenCV optical camera frame.

Conventions
-----------
* Camera frame: OpenCV optical (x right, y down, z forward), metres.
* Pinhole intrinsics ``K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` (``s`` is the skew, normally 0),
  no distortion: ``u = fx * x / z + s * y / z + cx``, ``v = fy * y / z + cy``.
* Pixel centres are at integer coordinates: pixel ``(row v, col u)`` has its centre at ``(u, v)``.
  A pixel is covered by a triangle iff its centre lies inside the projected triangle; centres exactly
  on an edge follow a top-left fill rule, so two triangles sharing an edge never both cover and never
  both miss a centre on that edge (watertight). Edge functions are evaluated with the edge's end
  points in a canonical order, so the two triangles sharing an edge compute bit-identical values.
* Depth is perspective-correct camera ``z`` (``1/z`` is interpolated linearly in screen space).
* Triangles crossing the near plane ``z = near`` are clipped in camera space; triangles fully behind
  it are skipped. The z-test is strict (``<``, on float32 depths) and faces are drawn in index order,
  so on exact depth ties the lowest face index wins; the output is deterministic.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from robotrack_data.errors import RenderError

__all__ = ["Raster", "cull_faces", "project_points", "rasterize"]

_MAX_SIDE = 1 << 15
_SPAN_MIN_WIDTH = 1  # bounding boxes at least this wide (+1 pixel) get per-row spans (measured: all of them pay)
_SPAN_EPS = 1e-3  # conservative widening (pixels) of the analytic row span; exact test follows


@dataclass(frozen=True, eq=False)
class Raster:
    """Result of :func:`rasterize`.

    Attributes:
        depth: ``(H, W)`` float32 camera ``z`` in metres of the nearest surface, ``+inf`` where empty.
        face_id: ``(H, W)`` int32 index into ``faces`` of the visible face, ``-1`` where empty.
        bary: ``(H, W, 3)`` float32 perspective-correct barycentric coordinates of the pixel centre
            with respect to the visible face's three vertices ``faces[face_id]`` (camera-space
            weights, summing to 1), zeros where empty; ``None`` unless requested.
    """

    depth: np.ndarray
    face_id: np.ndarray
    bary: np.ndarray | None = None

    @property
    def height(self) -> int:
        """Image height ``H`` in pixels."""
        return int(self.depth.shape[0])

    @property
    def width(self) -> int:
        """Image width ``W`` in pixels."""
        return int(self.depth.shape[1])

    @property
    def mask(self) -> np.ndarray:
        """``(H, W)`` bool, True where some face is visible."""
        return self.face_id >= 0


# ----------------------------------------------------------------------------------------------
# validation


def _as_points(verts: object, name: str) -> np.ndarray:
    """Return ``verts`` as a C-contiguous ``(N, 3)`` float64 array of finite values."""
    arr = np.asarray(verts)
    if arr.dtype.kind not in "fiu" or arr.dtype == np.bool_:
        raise RenderError(f"{name} must be a real numeric array, got dtype {arr.dtype}")
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise RenderError(f"{name} must have shape (N, 3), got {arr.shape}")
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    if not np.isfinite(arr).all():
        raise RenderError(f"{name} contains non-finite values")
    return arr


def _as_faces(faces: object, n_verts: int) -> np.ndarray:
    """Return ``faces`` as a C-contiguous ``(F, 3)`` int64 array of valid vertex indices."""
    arr = np.asarray(faces)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise RenderError(f"faces must have shape (F, 3), got {arr.shape}")
    if arr.dtype.kind not in "iu":
        raise RenderError(f"faces must be an integer array, got dtype {arr.dtype}")
    if arr.shape[0] >= np.iinfo(np.int32).max:
        raise RenderError(f"too many faces for int32 face ids: {arr.shape[0]}")
    arr = np.ascontiguousarray(arr, dtype=np.int64)
    if arr.size and (arr.min() < 0 or arr.max() >= n_verts):
        raise RenderError(f"face indices must lie in [0, {n_verts}), got range [{arr.min()}, {arr.max()}]")
    return arr


def _intrinsics(K: object) -> tuple[float, float, float, float, float]:
    """Validate a pinhole matrix and return ``(fx, skew, cx, fy, cy)``."""
    arr = np.asarray(K)
    if arr.shape != (3, 3) or arr.dtype.kind not in "fiu" or arr.dtype == np.bool_:
        raise RenderError(f"K must be a real (3, 3) matrix, got shape {arr.shape} dtype {arr.dtype}")
    arr = arr.astype(np.float64)
    if not np.isfinite(arr).all():
        raise RenderError("K contains non-finite values")
    if arr[1, 0] != 0.0 or arr[2, 0] != 0.0 or arr[2, 1] != 0.0 or arr[2, 2] != 1.0:
        raise RenderError(f"K must have the form [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {arr.tolist()}")
    if arr[0, 0] <= 0.0 or arr[1, 1] <= 0.0:
        raise RenderError(f"focal lengths must be positive, got fx={arr[0, 0]}, fy={arr[1, 1]}")
    return float(arr[0, 0]), float(arr[0, 1]), float(arr[0, 2]), float(arr[1, 1]), float(arr[1, 2])


def _image_side(value: object, name: str) -> int:
    """Validate an image dimension in pixels."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise RenderError(f"{name} must be an int, got {type(value).__name__}")
    if not 1 <= int(value) <= _MAX_SIDE:
        raise RenderError(f"{name} must lie in [1, {_MAX_SIDE}], got {value}")
    return int(value)


def _near_plane(near: object) -> float:
    """Validate the near-plane distance in metres."""
    try:
        value = float(near)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise RenderError(f"near must be a number, got {near!r}") from exc
    if not np.isfinite(value) or value <= 0.0:
        raise RenderError(f"near must be finite and > 0, got {near!r}")
    return value


# ----------------------------------------------------------------------------------------------
# kernels


@numba.njit(cache=True)
def _project_kernel(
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
def _setup_triangles(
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
    A face crossing the near plane yields up to two triangles (fan of the clipped quad).
    """
    n_faces = faces.shape[0]
    cap = 2 * n_faces
    txy = np.empty((cap, 9), dtype=np.float64)
    tbox = np.empty((cap, 4), dtype=np.int32)
    tface = np.empty(cap, dtype=np.int64)
    tbary = np.zeros((cap if want_bary else 1, 3, 3), dtype=np.float64)
    px = np.empty(4, dtype=np.float64)  # clipped polygon: pixel x
    py = np.empty(4, dtype=np.float64)  # pixel y
    pw = np.empty(4, dtype=np.float64)  # 1 / z
    pb = np.zeros((4, 3), dtype=np.float64)  # weights w.r.t. the face's three vertices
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
    return txy, tbox, tface, tbary, n


@numba.njit(cache=True)
def _raster_band(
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
def _raster_parallel(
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
    """Run :func:`_raster_band` on ``n_bands`` interleaved, disjoint row sets in parallel."""
    for band in numba.prange(n_bands):
        _raster_band(txy, tbox, tface, tbary, n, band, n_bands, want_bary, depth, face_id, bary)


# ----------------------------------------------------------------------------------------------
# public API


def project_points(verts_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Project camera-frame points with the pinhole model.

    Args:
        verts_cam: ``(N, 3)`` points in the OpenCV optical camera frame, metres.
        K: ``(3, 3)`` intrinsics ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``.

    Returns:
        ``(N, 2)`` float64 pixel coordinates ``(u, v)`` (integer values are pixel centres);
        NaN for points with ``z <= 0``.
    """
    pts = _as_points(verts_cam, "verts_cam")
    fx, skew, cx, fy, cy = _intrinsics(K)
    return _project_kernel(pts, fx, skew, cx, fy, cy, 0.0)


def rasterize(
    verts_cam: np.ndarray,
    faces: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    *,
    near: float = 1e-3,
    cull_backfaces: bool | np.ndarray = False,
    return_barycentric: bool = False,
    n_threads: int | None = 1,
) -> Raster:
    """Z-buffer a triangle mesh given in the camera frame.

    Args:
        verts_cam: ``(V, 3)`` vertices in the OpenCV optical camera frame, metres.
        faces: ``(F, 3)`` integer vertex indices.
        K: ``(3, 3)`` pinhole intrinsics (see module docstring).
        width: image width ``W`` in pixels.
        height: image height ``H`` in pixels.
        near: near-plane distance in metres; triangles crossing ``z = near`` are clipped.
        cull_backfaces: skip faces whose right-handed normal ``(v1 - v0) x (v2 - v0)`` points away
            from the camera (or is perpendicular to the viewing ray); otherwise both sides are drawn.
            A bool for every face, or an ``(F,)`` bool array per face (cull the closed parts of a mesh only).
        return_barycentric: also fill :attr:`Raster.bary` (a little slower).
        n_threads: number of interleaved row bands rasterised in parallel with numba threads
            (``None``: ``numba.get_num_threads()``). The default 1 runs serially, which is safe to
            call from several Python threads and from forked processes; parallel runs use numba's
            threading layer (GNU OpenMP is not fork-safe). The output does not depend on it.

    Returns:
        :class:`Raster` with ``(H, W)`` ``depth`` and ``face_id`` (and ``(H, W, 3)`` ``bary`` if asked).

    Raises:
        RenderError: on malformed shapes, dtypes, non-finite values, bad indices or camera parameters.
    """
    verts = _as_points(verts_cam, "verts_cam")
    tri = _as_faces(faces, verts.shape[0])
    fx, skew, cx, fy, cy = _intrinsics(K)
    W = _image_side(width, "width")
    H = _image_side(height, "height")
    z_near = _near_plane(near)
    cull = cull_faces(cull_backfaces, tri.shape[0])
    bands = _bands(n_threads, H)
    depth = np.full((H, W), np.inf, dtype=np.float32)
    face_id = np.full((H, W), -1, dtype=np.int32)
    bary = np.zeros((H, W, 3) if return_barycentric else (1, 1, 3), dtype=np.float32)
    if tri.shape[0]:
        uv = _project_kernel(verts, fx, skew, cx, fy, cy, z_near)
        txy, tbox, tface, tbary, n = _setup_triangles(
            verts, uv, tri, fx, skew, cx, fy, cy, z_near, W, H, cull, bool(return_barycentric)
        )
        want = bool(return_barycentric)
        if bands == 1:
            _raster_band(txy, tbox, tface, tbary, n, 0, 1, want, depth, face_id, bary)
        else:
            _raster_parallel(txy, tbox, tface, tbary, n, bands, want, depth, face_id, bary)
    return Raster(depth=depth, face_id=face_id, bary=bary if return_barycentric else None)


def cull_faces(cull_backfaces: bool | np.ndarray, n_faces: int) -> np.ndarray:
    """``(F,)`` bool per-face culling flags from a bool (every face) or a per-face array (checked)."""
    if isinstance(cull_backfaces, (bool, np.bool_)):
        return np.full(n_faces, bool(cull_backfaces))
    arr = np.asarray(cull_backfaces)
    if arr.dtype != np.bool_ or arr.shape != (n_faces,):
        raise RenderError(f"cull_backfaces must be a bool or a ({n_faces},) bool array, got {arr.dtype} {arr.shape}")
    return np.ascontiguousarray(arr)


def _bands(n_threads: int | None, height: int) -> int:
    """Number of interleaved row bands to rasterise in parallel."""
    if n_threads is None:
        n_threads = numba.get_num_threads()
    if isinstance(n_threads, bool) or not isinstance(n_threads, (int, np.integer)) or n_threads < 1:
        raise RenderError(f"n_threads must be a positive int, got {n_threads!r}")
    return max(1, min(int(n_threads), numba.get_num_threads(), height))
