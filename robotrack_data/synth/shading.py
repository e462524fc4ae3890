"""Per-pixel shading of the synthetic scene (numba): flat Lambert colours, procedural textures fixed in
the world, and exact robot link labels, in one pass over the raster."""

from __future__ import annotations

import math

import numba
import numpy as np

TEXTURE_NONE, TEXTURE_BLOTCH, TEXTURE_FLOOR = 0, 1, 2
FLOOR_TILE_M = 0.6


@numba.njit(cache=True, nogil=True)
def _modulation(x: float, y: float, z: float, kind: int) -> float:
    m = 1.0 + 0.07 * math.sin(3.1 * x + 1.7 * y + 2.3 * z) * math.sin(17.0 * x + 13.0 * z - 11.0 * y + 2.0)
    if kind == TEXTURE_FLOOR:
        fx = abs(x / FLOOR_TILE_M - round(x / FLOOR_TILE_M))
        fy = abs(y / FLOOR_TILE_M - round(y / FLOOR_TILE_M))
        if min(fx, fy) < 0.012:
            m *= 0.6
    return m


@numba.njit(cache=True, nogil=True)
def _shade_kernel(face_id, depth, face_rgb, face_texture, face_label, fx, fy, cx, cy, R, t, rgb, labels):
    h, w = face_id.shape
    for v in range(h):
        for u in range(w):
            f = face_id[v, u]
            if f < 0:
                labels[v, u] = -1
                continue
            labels[v, u] = face_label[f]
            r, g, b = face_rgb[f, 0], face_rgb[f, 1], face_rgb[f, 2]
            kind = face_texture[f]
            if kind != TEXTURE_NONE:
                z = depth[v, u]
                xc, yc = (u - cx) / fx * z, (v - cy) / fy * z
                xw = R[0, 0] * xc + R[0, 1] * yc + R[0, 2] * z + t[0]
                yw = R[1, 0] * xc + R[1, 1] * yc + R[1, 2] * z + t[1]
                zw = R[2, 0] * xc + R[2, 1] * yc + R[2, 2] * z + t[2]
                m = _modulation(xw, yw, zw, kind)
                r, g, b = r * m, g * m, b * m
            rgb[v, u, 0] = min(max(r, 0.0), 1.0)
            rgb[v, u, 1] = min(max(g, 0.0), 1.0)
            rgb[v, u, 2] = min(max(b, 0.0), 1.0)


def shade_pixels(
    face_id: np.ndarray,
    depth: np.ndarray,
    face_rgb: np.ndarray,
    face_texture: np.ndarray,
    face_label: np.ndarray,
    K: np.ndarray,
    T_world_cam: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Colour ``(H, W, 3)`` float32 and labels ``(H, W)`` int16 from a raster.

    ``face_rgb`` (F, 3) is the shaded colour of each face, ``face_texture`` (F,) its procedural texture
    kind, ``face_label`` (F,) its robot link index or -1; textures are evaluated at the pixel's world
    position, recovered from ``depth`` (optical z) through ``K`` and ``T_world_cam``.
    """
    h, w = face_id.shape
    rgb = np.zeros((h, w, 3), dtype=np.float32)
    labels = np.empty((h, w), dtype=np.int16)
    _shade_kernel(
        face_id,
        depth,
        np.ascontiguousarray(face_rgb, dtype=np.float32),
        face_texture.astype(np.int8),
        face_label.astype(np.int16),
        float(K[0, 0]),
        float(K[1, 1]),
        float(K[0, 2]),
        float(K[1, 2]),
        np.ascontiguousarray(T_world_cam[:3, :3]),
        np.ascontiguousarray(T_world_cam[:3, 3]),
        rgb,
        labels,
    )
    return rgb, labels
