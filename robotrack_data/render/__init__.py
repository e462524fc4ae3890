"""Z-buffer rasterisation and simple shading of triangle meshes in the OpenCV camera frame.

``rasterize`` turns camera-frame vertices, faces and pinhole intrinsics into a :class:`Raster`
(``(H, W)`` depth and face ids, pixel centres at integer coordinates, watertight top-left fill rule,
near-plane clipping); ``shade_lambert`` / ``label_map`` turn a raster into an RGB image or an exact
per-label (per-link) silhouette map.
"""

from robotrack_data.render.raster import Raster, project_points, rasterize
from robotrack_data.render.shading import (
    face_normals,
    label_map,
    shade_lambert,
    shade_lambert_smooth,
    vertex_normals,
)

__all__ = [
    "Raster",
    "face_normals",
    "label_map",
    "project_points",
    "rasterize",
    "shade_lambert",
    "shade_lambert_smooth",
    "vertex_normals",
]
