"""Normals, Lambert shading and per-pixel labels on top of a :class:`~robotrack_data.render.raster.Raster`.

All vectors are in the frame of the vertices they were computed from; for shading pass camera-frame
normals and light directions (OpenCV optical frame: x right, y down, z forward). Face normals follow
the right-hand rule on the winding ``(v1 - v0) x (v2 - v0)``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numba
import numpy as np

from robotrack_data.errors import RenderError
from robotrack_data.render.raster import Raster, _as_faces, _as_points

__all__ = ["face_normals", "label_map", "shade_lambert", "shade_lambert_smooth", "vertex_normals"]


def _face_cross(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``(F, 3)`` un-normalised ``(v1 - v0) x (v2 - v0)`` (length = twice the face area)."""
    v0 = verts[faces[:, 0]]
    return np.cross(verts[faces[:, 1]] - v0, verts[faces[:, 2]] - v0)


def _normalise_rows(vectors: np.ndarray) -> np.ndarray:
    """Unit rows; zero rows stay zero."""
    length = np.linalg.norm(vectors, axis=1, keepdims=True)
    return np.divide(vectors, length, out=np.zeros_like(vectors), where=length > 0.0)


def face_normals(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unit face normals.

    Args:
        verts: ``(V, 3)`` vertices (any frame).
        faces: ``(F, 3)`` integer vertex indices.

    Returns:
        ``(F, 3)`` float64 unit normals ``normalise((v1 - v0) x (v2 - v0))`` in the frame of
        ``verts``; zero rows for degenerate faces.
    """
    pts = _as_points(verts, "verts")
    tri = _as_faces(faces, pts.shape[0])
    return _normalise_rows(_face_cross(pts, tri))


def vertex_normals(verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals.

    Args:
        verts: ``(V, 3)`` vertices (any frame).
        faces: ``(F, 3)`` integer vertex indices.

    Returns:
        ``(V, 3)`` float64 unit normals: the normalised sum of the area-weighted normals of the
        faces using each vertex; zero rows for vertices used by no (non-degenerate) face.
    """
    pts = _as_points(verts, "verts")
    tri = _as_faces(faces, pts.shape[0])
    cross = _face_cross(pts, tri)  # |cross| = 2 * area, so this is area weighting
    idx = tri.ravel()
    acc = np.empty((pts.shape[0], 3), dtype=np.float64)
    for k in range(3):
        acc[:, k] = np.bincount(idx, weights=np.repeat(cross[:, k], 3), minlength=pts.shape[0])
    return _normalise_rows(acc)


# ----------------------------------------------------------------------------------------------
# validation helpers


def _max_face_id(raster: Raster) -> int:
    if not isinstance(raster, Raster):
        raise RenderError(f"expected a Raster, got {type(raster).__name__}")
    return int(raster.face_id.max()) if raster.face_id.size else -1


def _per_face(values: object, n_needed: int, name: str, allow_single: bool) -> np.ndarray:
    """Validate an ``(F, 3)`` (or ``(3,)`` if ``allow_single``) float array covering the raster."""
    arr = np.asarray(values)
    if arr.dtype.kind not in "fiu" or arr.dtype == np.bool_:
        raise RenderError(f"{name} must be a real numeric array, got dtype {arr.dtype}")
    arr = arr.astype(np.float64)
    if allow_single and arr.shape == (3,):
        arr = np.broadcast_to(arr, (max(n_needed, 1), 3))
    if arr.ndim != 2 or arr.shape[1] != 3:
        shapes = "(F, 3) or (3,)" if allow_single else "(F, 3)"
        raise RenderError(f"{name} must have shape {shapes}, got {arr.shape}")
    if arr.shape[0] < n_needed:
        raise RenderError(f"{name} has {arr.shape[0]} rows but the raster references face {n_needed - 1}")
    if not np.isfinite(arr).all():
        raise RenderError(f"{name} contains non-finite values")
    return arr


def _unit_light(light_dir_cam: object) -> np.ndarray:
    light = np.asarray(light_dir_cam, dtype=np.float64)
    if light.shape != (3,) or not np.isfinite(light).all():
        raise RenderError(f"light_dir_cam must be a finite (3,) vector, got {light_dir_cam!r}")
    norm = float(np.linalg.norm(light))
    if norm == 0.0:
        raise RenderError("light_dir_cam must be non-zero")
    return light / norm


def _unit_interval(value: object, name: str) -> float:
    try:
        out = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise RenderError(f"{name} must be a number in [0, 1], got {value!r}") from exc
    if not 0.0 <= out <= 1.0:
        raise RenderError(f"{name} must lie in [0, 1], got {value!r}")
    return out


def _rgb(value: object, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,) or not np.isfinite(arr).all() or arr.min() < 0.0 or arr.max() > 1.0:
        raise RenderError(f"{name} must be an RGB triple in [0, 1], got {value!r}")
    return arr


def _albedo(albedo: object, n_needed: int) -> np.ndarray:
    arr = _per_face(albedo, n_needed, "albedo", allow_single=True)
    if arr.size and (arr.min() < 0.0 or arr.max() > 1.0):
        raise RenderError("albedo must lie in [0, 1]")
    return arr


# ----------------------------------------------------------------------------------------------
# kernels


@numba.njit(cache=True)
def _gather_rgb(face_id: np.ndarray, table: np.ndarray, background: np.ndarray) -> np.ndarray:
    """``(H, W, 3)`` float32: ``table[face_id]``, ``background`` where ``face_id < 0``."""
    height, width = face_id.shape
    out = np.empty((height, width, 3), dtype=np.float32)
    for v in range(height):
        for u in range(width):
            f = face_id[v, u]
            if f < 0:
                for k in range(3):
                    out[v, u, k] = background[k]
            else:
                for k in range(3):
                    out[v, u, k] = table[f, k]
    return out


@numba.njit(cache=True)
def _smooth_rgb(
    face_id: np.ndarray,
    bary: np.ndarray,
    faces: np.ndarray,
    normals: np.ndarray,
    albedo: np.ndarray,
    light: np.ndarray,
    ambient: float,
    background: np.ndarray,
) -> np.ndarray:
    """Per-pixel Lambert with barycentrically interpolated, re-normalised vertex normals."""
    height, width = face_id.shape
    out = np.empty((height, width, 3), dtype=np.float32)
    for v in range(height):
        for u in range(width):
            f = face_id[v, u]
            if f < 0:
                for k in range(3):
                    out[v, u, k] = background[k]
                continue
            nx = 0.0
            ny = 0.0
            nz = 0.0
            for j in range(3):
                w = bary[v, u, j]
                i = faces[f, j]
                nx += w * normals[i, 0]
                ny += w * normals[i, 1]
                nz += w * normals[i, 2]
            norm = np.sqrt(nx * nx + ny * ny + nz * nz)
            cos = 0.0
            if norm > 0.0:
                cos = min(abs(nx * light[0] + ny * light[1] + nz * light[2]) / norm, 1.0)
            gain = ambient + (1.0 - ambient) * cos
            for k in range(3):
                out[v, u, k] = albedo[f, k] * gain
    return out


# ----------------------------------------------------------------------------------------------
# public shading


def shade_lambert(
    raster: Raster,
    normals_cam: np.ndarray,
    albedo: np.ndarray,
    light_dir_cam: Sequence[float] | np.ndarray,
    ambient: float = 0.25,
    background: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0),
) -> np.ndarray:
    """Flat, two-sided Lambert shading of a raster.

    Each visible face gets ``albedo * (ambient + (1 - ambient) * |n . l|)`` with unit face normal
    ``n`` and unit light direction ``l``, so both sides are lit and the result stays in [0, 1].

    Args:
        raster: output of :func:`~robotrack_data.render.raster.rasterize`.
        normals_cam: ``(F, 3)`` face normals in the camera frame (need not be unit length).
        albedo: ``(F, 3)`` per-face RGB in [0, 1], or one ``(3,)`` RGB for every face.
        light_dir_cam: ``(3,)`` direction in the camera frame pointing FROM the surface TO the light.
        ambient: ambient fraction in [0, 1].
        background: RGB in [0, 1] for pixels with ``face_id == -1``.

    Returns:
        ``(H, W, 3)`` float32 RGB image in [0, 1].
    """
    n_needed = _max_face_id(raster) + 1
    normals = _per_face(normals_cam, n_needed, "normals_cam", allow_single=False)
    colours = _albedo(albedo, n_needed)
    if np.ndim(albedo) == 2 and colours.shape[0] != normals.shape[0]:
        raise RenderError(f"albedo has {colours.shape[0]} rows but normals_cam has {normals.shape[0]}")
    light = _unit_light(light_dir_cam)
    amb = _unit_interval(ambient, "ambient")
    bg = _rgb(background, "background")
    unit = _normalise_rows(normals[:n_needed])
    gain = amb + (1.0 - amb) * np.minimum(np.abs(unit @ light), 1.0)
    table = np.clip(colours[:n_needed] * gain[:, None], 0.0, 1.0)
    return _gather_rgb(raster.face_id, np.ascontiguousarray(table), bg)


def shade_lambert_smooth(
    raster: Raster,
    faces: np.ndarray,
    vertex_normals_cam: np.ndarray,
    albedo: np.ndarray,
    light_dir_cam: Sequence[float] | np.ndarray,
    ambient: float = 0.25,
    background: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0),
) -> np.ndarray:
    """Smooth (Phong-interpolated normal), two-sided Lambert shading.

    Needs a raster made with ``rasterize(..., return_barycentric=True)``. The normal at a pixel is the
    perspective-correct barycentric blend of the face's vertex normals, re-normalised; the colour is
    ``albedo * (ambient + (1 - ambient) * |n . l|)``.

    Args:
        raster: raster with :attr:`Raster.bary`.
        faces: ``(F, 3)`` the faces that were rasterised.
        vertex_normals_cam: ``(V, 3)`` vertex normals in the camera frame (e.g. :func:`vertex_normals`
            of the camera-frame vertices).
        albedo: ``(F, 3)`` per-face RGB in [0, 1], or one ``(3,)`` RGB.
        light_dir_cam: ``(3,)`` camera-frame direction FROM the surface TO the light.
        ambient: ambient fraction in [0, 1].
        background: RGB in [0, 1] for empty pixels.

    Returns:
        ``(H, W, 3)`` float32 RGB image in [0, 1].
    """
    n_needed = _max_face_id(raster) + 1
    if raster.bary is None:
        raise RenderError("shade_lambert_smooth needs rasterize(..., return_barycentric=True)")
    normals = _as_points(vertex_normals_cam, "vertex_normals_cam")
    tri = _as_faces(faces, normals.shape[0])
    if tri.shape[0] < n_needed:
        raise RenderError(f"faces has {tri.shape[0]} rows but the raster references face {n_needed - 1}")
    colours = np.ascontiguousarray(_albedo(albedo, n_needed))
    light = _unit_light(light_dir_cam)
    amb = _unit_interval(ambient, "ambient")
    bg = _rgb(background, "background")
    return _smooth_rgb(raster.face_id, raster.bary, tri, normals, colours, light, amb, bg)


def label_map(raster: Raster, face_label: np.ndarray) -> np.ndarray:
    """Per-pixel label of the visible face (e.g. the robot link index of each face).

    Args:
        raster: output of :func:`~robotrack_data.render.raster.rasterize`.
        face_label: ``(F,)`` integer label per face, values in the int16 range.

    Returns:
        ``(H, W)`` int16 labels, ``-1`` where empty; the exact silhouette of label ``i`` is
        ``label_map(...) == i``.
    """
    n_needed = _max_face_id(raster) + 1
    labels = np.asarray(face_label)
    if labels.ndim != 1 or labels.dtype.kind not in "iu":
        raise RenderError(f"face_label must be a 1-D integer array, got shape {labels.shape} dtype {labels.dtype}")
    if labels.shape[0] < n_needed:
        raise RenderError(f"face_label has {labels.shape[0]} entries but the raster references face {n_needed - 1}")
    info = np.iinfo(np.int16)
    if labels.size and (labels.min() < info.min or labels.max() > info.max):
        raise RenderError("face_label values must fit in int16")
    table = np.append(labels.astype(np.int16), np.int16(-1))  # index -1 -> the appended -1
    return np.take(table, raster.face_id)
