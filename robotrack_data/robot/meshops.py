"""Small triangle-mesh helpers shared by the URDF loader and the built-in model."""

from __future__ import annotations

import numpy as np

__all__ = ["cluster_vertices", "decimate"]


def decimate(vertices: np.ndarray, faces: np.ndarray, max_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """Reduce a triangle mesh to at most ``max_faces`` faces.

    vertices (V, 3), faces (F, 3) -> float64 vertices, int32 faces; returned unchanged (converted) when
    F <= ``max_faces``. Quadric decimation (fast-simplification) with a gentle aggression first; on meshes
    where it stalls (CAD exports with slivers and zero-area faces; pushing the aggression then folds the
    surface) the mesh is first regularised by vertex clustering on a grid of about half the target edge
    length, then decimated again. Clustering alone to the budget is the last resort.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if len(faces) <= max_faces:
        return vertices, faces.astype(np.int32)
    from fast_simplification import simplify

    v, f = simplify(vertices, faces, target_count=max_faces, agg=3)
    if len(f) <= max_faces:
        return np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int32)
    tri = vertices[faces]
    area = 0.5 * float(np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())
    for c in (0.5, 0.7, 1.0):
        v, f = cluster_vertices(vertices, faces, c * np.sqrt(area / max_faces))
        for aggression in (3, 5):
            if len(f) <= max_faces:
                break
            v, f = simplify(v, f, target_count=max_faces, agg=aggression)
        if len(f) <= max_faces:
            return np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int32)
    v, f = _cluster_to_budget(vertices, faces, max_faces)
    return v, f.astype(np.int32)


def cluster_vertices(vertices: np.ndarray, faces: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Merge vertices that share a grid cell of size ``cell`` (to their mean); drop collapsed and
    duplicate faces. Returns (V', 3) float64 vertices and (F', 3) int64 faces."""
    keys = np.floor(vertices / cell).astype(np.int64)
    _, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    counts = np.bincount(inverse)
    merged: np.ndarray = np.stack([np.bincount(inverse, weights=vertices[:, k]) for k in range(3)], axis=1)
    merged /= counts[:, None]
    f = inverse[faces]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    _, first = np.unique(np.sort(f, axis=1), axis=0, return_index=True)
    f = f[np.sort(first)]
    used, f = np.unique(f, return_inverse=True)
    return merged[used], f.reshape(-1, 3)


def _cluster_to_budget(vertices: np.ndarray, faces: np.ndarray, max_faces: int) -> tuple[np.ndarray, np.ndarray]:
    extent = float(np.ptp(vertices, axis=0).max())
    lo, hi = extent * 1e-4, extent  # clustering with cell = extent leaves (almost) nothing
    best = cluster_vertices(vertices, faces, hi)
    for _ in range(30):
        mid = np.sqrt(lo * hi)
        v, f = cluster_vertices(vertices, faces, mid)
        if len(f) <= max_faces:
            hi, best = mid, (v, f)
        else:
            lo = mid
        if hi / lo < 1.02:
            break
    if len(best[1]) == 0:
        raise ValueError(f"cannot reduce the mesh to {max_faces} faces")
    return best
