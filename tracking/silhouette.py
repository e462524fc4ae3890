"""Differentiable silhouette rendering on the CPU: exact hard coverage plus edge antialiasing.

The forward pass is the exact coverage mask of the mesh (the numba z-buffer
:func:`robotrack_data.render.raster.rasterize`, pixel covered iff its centre is inside), followed by an
antialiasing step in the spirit of nvdiffrast's ``antialias``: for every horizontally or vertically adjacent
pixel pair whose coverage differs, the silhouette edge that the segment between the two pixel centres
crosses is found (the 3 edges of the face visible at the covered pixel are tested; where the segment leaves
that face through an interior edge of the visible surface, the walk steps into the neighbouring face) and the
pair is blended by the crossing position. The result is differentiable in that edge's two projected vertices;
gradients exist only at the silhouette boundary, so the cost scales with the number of boundary pixels
(plus one pass over the ROI to find them), not with pixels x triangles.

Conventions: vertices in the OpenCV optical camera frame (x right, y down, z forward, metres); pixel
centres at integer ``(u, v)``; ``K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]``, no distortion.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, cast

import numpy as np
import torch
from torch import Tensor

from robotrack_data.errors import RenderError
from robotrack_data.render.raster import rasterize
from tracking import _edges

__all__ = [
    "FaceTopology",
    "Roi",
    "antialias",
    "closed_outward",
    "coverage",
    "crop",
    "mesh_roi",
    "neighbours",
    "project_torch",
    "render_occluded_silhouette",
    "render_silhouette",
    "shift_intrinsics",
    "supersampled_coverage",
]

_NEAR = 1e-3
ROI_MARGIN_PX = 2  # the window of mesh_roi reaches this far beyond the projected vertices


@dataclass(frozen=True)
class Roi:
    """A pixel window ``[u0, u0 + width) x [v0, v0 + height)`` of the full image (integers)."""

    u0: int
    v0: int
    width: int
    height: int


def crop(image: Any, roi: Roi | None) -> Any:
    """The ``roi`` window of an ``(H, W)`` array or tensor (``None``: the whole image, uncopied)."""
    return image if roi is None else image[roi.v0 : roi.v0 + roi.height, roi.u0 : roi.u0 + roi.width]


def _as_roi(roi: Any, width: int, height: int) -> Roi:
    """``None`` (full image), a :class:`Roi`, or ``(u0, v0, width, height)``."""
    if roi is None:
        return Roi(0, 0, int(width), int(height))
    r = roi if isinstance(roi, Roi) else Roi(*(int(x) for x in roi))
    if r.width < 1 or r.height < 1:
        raise RenderError(f"roi must have a positive size, got {r}")
    return r


def mesh_roi(
    verts_cam: np.ndarray | Tensor, K: np.ndarray, width: int, height: int, margin: int = ROI_MARGIN_PX
) -> Roi | None:
    """Smallest window holding every projected vertex (plus ``margin`` px), clamped to the image.

    Outside it the silhouette is exactly 0, so rendering only this window (``render_silhouette(..., roi=...)``)
    changes no loss value; it makes the per-pixel work scale with the robot's image size. Returns ``None``
    (render the full image) if a vertex lies behind the near plane; an empty window gives a 1 x 1 ROI.
    ``verts_cam`` ``(V, 3)`` in the camera optical frame.
    """
    v = verts_cam.detach().cpu().numpy() if isinstance(verts_cam, Tensor) else np.asarray(verts_cam)
    if v.shape[0] == 0 or v[:, 2].min() < _NEAR:
        return None
    Kd = np.asarray(K, dtype=np.float64)
    xn = v[:, 0] / v[:, 2]
    yn = v[:, 1] / v[:, 2]
    u = Kd[0, 0] * xn + Kd[0, 1] * yn + Kd[0, 2]
    w = Kd[1, 1] * yn + Kd[1, 2]
    u0 = int(np.clip(np.floor(u.min()) - margin, 0, width - 1))
    u1 = int(np.clip(np.ceil(u.max()) + margin, 0, width - 1))
    v0 = int(np.clip(np.floor(w.min()) - margin, 0, height - 1))
    v1 = int(np.clip(np.ceil(w.max()) + margin, 0, height - 1))
    return Roi(u0, v0, max(u1 - u0 + 1, 1), max(v1 - v0 + 1, 1))


def shift_intrinsics(K: np.ndarray, u0: float, v0: float) -> np.ndarray:
    """``(3, 3)`` intrinsics of the window whose pixel ``(0, 0)`` is full-image pixel ``(u0, v0)``."""
    Ks = np.array(K, dtype=np.float64, copy=True)
    Ks[0, 2] -= u0
    Ks[1, 2] -= v0
    return Ks


def project_torch(verts_cam: Tensor, K: np.ndarray | Tensor) -> Tensor:
    """Differentiable pinhole projection.

    Args:
        verts_cam: ``(V, 3)`` points in the camera optical frame, metres.
        K: ``(3, 3)`` intrinsics.

    Returns:
        ``(V, 2)`` pixel coordinates ``(u, v)`` with the dtype of ``verts_cam``; points with
        ``z <= near`` get ``z`` clamped to ``near`` (their faces are excluded from gradients anyway).
    """
    Kt = torch.as_tensor(np.asarray(K, dtype=np.float64), dtype=verts_cam.dtype)
    z = verts_cam[:, 2].clamp_min(_NEAR)
    xn = verts_cam[:, 0] / z
    yn = verts_cam[:, 1] / z
    u = Kt[0, 0] * xn + Kt[0, 1] * yn + Kt[0, 2]
    v = Kt[1, 1] * yn + Kt[1, 2]
    return torch.stack([u, v], dim=-1)


def coverage(
    verts_cam: np.ndarray,
    faces: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    *,
    n_threads: int | None = 1,
    cull_backfaces: bool | np.ndarray = False,
) -> np.ndarray:
    """``(H, W)`` int32 visible face id per pixel (-1 where empty) of the exact hard rasteriser."""
    return rasterize(
        verts_cam, faces, K, width, height, near=_NEAR, n_threads=n_threads, cull_backfaces=cull_backfaces
    ).face_id


def supersampled_coverage(
    verts_cam: np.ndarray, faces: np.ndarray, K: np.ndarray, width: int, height: int, factor: int
) -> np.ndarray:
    """``(H, W)`` float64 area coverage: hard render at ``factor`` x resolution, box-averaged down.

    The high-resolution camera maps ``u`` to ``factor * (u + 0.5) - 0.5`` (README pixel convention).
    """
    s = int(factor)
    Ks = np.array(K, dtype=np.float64, copy=True)
    Ks[0, :] *= s
    Ks[1, :] *= s
    Ks[0, 2] += 0.5 * (s - 1)
    Ks[1, 2] += 0.5 * (s - 1)
    fid = coverage(verts_cam, faces, Ks, width * s, height * s)
    return cast(np.ndarray, (fid >= 0).reshape(height, s, width, s).mean(axis=(1, 3)))


class _Antialias(torch.autograd.Function):
    """``uv (V, 2) -> image (H, W)``; the coverage and face ids come in as fixed (non-differentiable) data."""

    @staticmethod
    def forward(
        ctx: Any, uv: Tensor, face_id: np.ndarray, faces: np.ndarray, nbr: np.ndarray, usable: np.ndarray
    ) -> Tensor:
        H, W = face_id.shape
        covered = face_id >= 0
        pairs = _edges.boundary_pairs(covered)
        image = covered.reshape(-1).astype(np.float64)
        uv_np = np.ascontiguousarray(uv.detach().cpu().numpy(), dtype=np.float64)
        fid = face_id.reshape(-1)
        pix, ia, ib, _, dt, ok = _edges.antialias_forward(image, fid, W, pairs, faces, nbr, uv_np, usable)
        passes = (image >= 0.0) & (image <= 1.0)
        np.clip(image, 0.0, 1.0, out=image)
        ctx.saved = (pix, ia, ib, dt, ok, passes, uv.shape[0])
        return torch.from_numpy(image.reshape(H, W)).to(uv.dtype)

    @staticmethod
    def backward(ctx: Any, grad_out: Tensor) -> tuple[Tensor, None, None, None, None]:
        pix, ia, ib, dt, ok, passes, n_verts = ctx.saved
        g = np.ascontiguousarray(grad_out.detach().cpu().numpy(), dtype=np.float64).reshape(-1)
        g_uv = _edges.antialias_backward(g, pix, ia, ib, dt, ok, passes, n_verts)
        return torch.from_numpy(g_uv).to(grad_out.dtype), None, None, None, None


def antialias(uv: Tensor, face_id: np.ndarray, faces: np.ndarray, nbr: np.ndarray, usable: np.ndarray) -> Tensor:
    """Antialiased silhouette ``(H, W)`` from the hard face ids ``(H, W)`` and projected vertices ``uv (V, 2)``.

    ``face_id`` is -1 where empty and -2 where an occluder is visible (the edge next to it stays hard).

    ``faces`` ``(F, 3)`` int64; ``nbr`` ``(F, 3)`` is ``neighbours(faces).nbr``; ``usable`` ``(V,)`` bool, True for
    vertices at or beyond the near plane. Differentiable in ``uv``.
    """
    # torch leaves Function.apply unannotated (its result is the Tensor that forward returns)
    return cast(Tensor, _Antialias.apply(uv, face_id, faces, nbr, usable))  # type: ignore[no-untyped-call]


@dataclass(frozen=True, eq=False)
class FaceTopology:
    """Faces prepared once per mesh for :func:`render_silhouette`.

    Attributes:
        faces: ``(F, 3)`` int64 C-contiguous vertex indices.
        nbr: ``(F, 3)`` int64 face across each edge (see :func:`tracking._edges.face_neighbours`).
    """

    faces: np.ndarray
    nbr: np.ndarray


def neighbours(faces: np.ndarray | Tensor | FaceTopology) -> FaceTopology:
    """Prepare ``(F, 3)`` integer faces (vertex indices) for repeated rendering: int64 copy plus adjacency."""
    if isinstance(faces, FaceTopology):
        return faces
    f = faces.detach().cpu().numpy() if isinstance(faces, Tensor) else np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3 or f.dtype.kind not in "iu":
        raise RenderError(f"faces must be an integer (F, 3) array, got {f.shape} {f.dtype}")
    f = np.ascontiguousarray(f, dtype=np.int64)
    return FaceTopology(faces=f, nbr=_edges.face_neighbours(f))


def closed_outward(vertices: np.ndarray, faces: np.ndarray) -> bool:
    """True if the mesh ``(V, 3)``, ``(F, 3)`` is closed and consistently wound with outward normals, so that
    back-face culling leaves its render unchanged (from a camera outside it).

    Closed and consistent: every directed edge ``a -> b`` occurs as often as ``b -> a`` (an edge where two
    parts of the surface touch, shared by four faces, is allowed: CAD meshes have them). Outward: the signed
    volume is positive. Then a ray from outside enters the solid through a front face before it can leave
    through a back face, so the nearest surface is always a front face.
    """
    f = np.asarray(faces, dtype=np.int64)
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        return False
    a = f.reshape(-1)
    b = f[:, [1, 2, 0]].reshape(-1)
    n = int(f.max()) + 1
    if not np.array_equal(np.sort(a * n + b), np.sort(b * n + a)):
        return False
    v = np.asarray(vertices, dtype=np.float64)
    p0, p1, p2 = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return bool(np.einsum("ij,ij->i", p0, np.cross(p1, p2)).sum() > 0.0)


def render_silhouette(
    verts_cam: Tensor,
    faces: np.ndarray | Tensor | FaceTopology,
    K: np.ndarray | Tensor,
    width: int,
    height: int,
    *,
    roi: Roi | tuple[int, int, int, int] | None = None,
    n_threads: int | None = 1,
    cull_backfaces: bool | np.ndarray = False,
) -> Tensor:
    """Differentiable silhouette of a triangle mesh.

    Args:
        verts_cam: ``(V, 3)`` float32/float64 vertices in the camera optical frame, metres (may require grad).
        faces: ``(F, 3)`` integer vertex indices, or their :func:`neighbours` (prepare once per mesh: building
            the adjacency costs a sort of the ``3F`` edges).
        K: ``(3, 3)`` pinhole intrinsics of the full ``width x height`` image.
        width: image width ``W``.
        height: image height ``H``.
        roi: optional window ``(u0, v0, w, h)`` (or :class:`Roi`): only that window is rendered and the
            result has shape ``(h, w)`` (pixel ``(0, 0)`` is full-image pixel ``(u0, v0)``).
        n_threads: rasteriser row bands (``None``: all numba threads); the result does not depend on it.
        cull_backfaces: skip faces whose normal ``(v1 - v0) x (v2 - v0)`` points away from the camera. For a
            closed mesh with outward normals the silhouette is unchanged and rasterising is ~2x faster; leave it
            off for meshes with open or inconsistently oriented parts, or give an ``(F,)`` bool array that culls
            only the faces of the closed parts.

    Returns:
        ``(H, W)`` (or ``(h, w)``) tensor in ``[0, 1]`` with the dtype of ``verts_cam``: 1 inside, 0 outside,
        fractional along the silhouette; gradients flow to ``verts_cam`` through the silhouette edges only.
    """
    mask, _ = _render(verts_cam, faces, K, width, height, roi, n_threads, cull_backfaces, None)
    return mask


def render_occluded_silhouette(
    verts_cam: Tensor,
    faces: np.ndarray | Tensor | FaceTopology,
    n_silhouette_faces: int,
    K: np.ndarray | Tensor,
    width: int,
    height: int,
    *,
    roi: Roi | tuple[int, int, int, int] | None = None,
    n_threads: int | None = 1,
    cull_backfaces: bool | np.ndarray = False,
) -> tuple[Tensor, np.ndarray]:
    """The silhouette of the first ``n_silhouette_faces`` faces, hidden where the other faces (occluders:
    bodies that are in the scene but not in the segmentation, like a tag plate on the flange) are in front.

    Arguments as :func:`render_silhouette`. Pixels next to a visible occluder keep a hard edge (no gradient
    there): what lies under an occluder is unknown to the segmentation, so the caller should leave the
    occluded pixels out of the loss.

    Returns:
        ``(mask, occluded)``: the silhouette ``(H, W)`` (or ``(h, w)``) and a bool array of the same shape,
        True where an occluder is the visible surface.
    """
    return _render(verts_cam, faces, K, width, height, roi, n_threads, cull_backfaces, int(n_silhouette_faces))


def _render(
    verts_cam: Tensor,
    faces: np.ndarray | Tensor | FaceTopology,
    K: np.ndarray | Tensor,
    width: int,
    height: int,
    roi: Roi | tuple[int, int, int, int] | None,
    n_threads: int | None,
    cull_backfaces: bool | np.ndarray,
    n_silhouette_faces: int | None,
) -> tuple[Tensor, np.ndarray]:
    if not isinstance(verts_cam, Tensor) or verts_cam.ndim != 2 or verts_cam.shape[1] != 3:
        raise RenderError("verts_cam must be a (V, 3) torch tensor")
    r = _as_roi(roi, width, height)
    K_np = np.asarray(K.detach().cpu().numpy() if isinstance(K, Tensor) else K, dtype=np.float64)
    K_roi = shift_intrinsics(K_np, r.u0, r.v0)
    topo = neighbours(faces)
    faces_np = topo.faces
    verts_np = verts_cam.detach().cpu().numpy().astype(np.float64)
    face_id = coverage(verts_np, faces_np, K_roi, r.width, r.height, n_threads=n_threads, cull_backfaces=cull_backfaces)
    if n_silhouette_faces is None:
        occluded = np.zeros(face_id.shape, dtype=bool)
    else:
        if not 0 <= n_silhouette_faces <= faces_np.shape[0]:
            raise RenderError(f"n_silhouette_faces {n_silhouette_faces} outside [0, {faces_np.shape[0]}]")
        occluded = face_id >= n_silhouette_faces
        face_id[occluded] = -2
    usable = verts_np[:, 2] >= _NEAR
    uv = project_torch(verts_cam, K_roi)
    return antialias(uv, face_id, faces_np, topo.nbr, usable), occluded
