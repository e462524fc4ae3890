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
from robotrack_data.render.kernels import project_kernel, raster_band, raster_parallel, setup_triangles

__all__ = ["Raster", "cull_faces", "project_points", "rasterize"]

_MAX_SIDE = 1 << 15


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
    return project_kernel(pts, fx, skew, cx, fy, cy, 0.0)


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
        uv = project_kernel(verts, fx, skew, cx, fy, cy, z_near)
        txy, tbox, tface, tbary, n = setup_triangles(
            verts, uv, tri, fx, skew, cx, fy, cy, z_near, W, H, cull, bool(return_barycentric)
        )
        want = bool(return_barycentric)
        if bands == 1:
            raster_band(txy, tbox, tface, tbary, n, 0, 1, want, depth, face_id, bary)
        else:
            raster_parallel(txy, tbox, tface, tbary, n, bands, want, depth, face_id, bary)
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
