"""The tracker's stereo objective, compiled: Tversky loss of both views and its gradient in ``T_cam_base``.

:class:`StereoObjective` evaluates ``f = f_left + f_right`` (the paper's stereo Tversky loss) with the fused
kernel :func:`tracking._view_loss.view_loss`: one compiled call per view renders the silhouette inside the
robot's window, sums the loss and chains the boundary gradient to the view's pose analytically. It computes
the same values as the differentiable path of :mod:`tracking.silhouette` + :func:`tracking.losses.tversky_loss`
(the tests hold loss and gradient to it; that path's gradient is checked against finite differences of
supersampled renders), at a fraction of the cost: no autograd graph over pixels and vertices. With two or
more numba threads the two views are evaluated concurrently (the kernel releases the GIL).

Frames: ``T_cam_base`` maps robot-base points into the LEFT camera's optical frame; the right view is
``T_right_left @ T_cam_base``. The gradient is ``dL/dT_cam_base`` as a ``(4, 4)`` array (last row zero).
"""

from __future__ import annotations

import atexit
import threading
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, TypeVar, cast

import numba
import numpy as np

from robotrack_data.camera import StereoRig
from robotrack_data.progress import VIEWS
from robotrack_data.render.raster import cull_faces
from tracking._contour import CONTOUR_STATS, view_contour
from tracking._outline import NO_OUTLINE, OutlineTables, forget_anchor, mesh_tables, view_state
from tracking._view_loss import seg_stats, view_loss
from tracking.silhouette import _NEAR, ROI_MARGIN_PX, FaceTopology, Roi

__all__ = ["ContourSystem", "StereoObjective", "ViewRender"]

_R = TypeVar("_R")

_pool: ThreadPoolExecutor | None = None
_pool_lock = threading.Lock()


def _view_pool() -> ThreadPoolExecutor:
    """One worker thread, shared by every objective, for the second view."""
    global _pool
    with _pool_lock:
        if _pool is None:
            _pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="rtd-view")
            atexit.register(_pool.shutdown, wait=False)
        return _pool


@dataclass(frozen=True, eq=False)
class ViewRender:
    """One view's render inside its window ``roi`` of the full image.

    Attributes:
        mask: ``(h, w)`` float64 antialiased silhouette in ``[0, 1]``.
        face_id: ``(h, w)`` int32 visible robot face, -1 where empty, -2 where an occluder is visible (with the
            outline renderer the face is the visible one on the silhouette's boundary pixels and under the
            occluders' box, and 0 at the other covered pixels).
        roi: the window (the whole image when a vertex lies behind the near plane).
    """

    mask: np.ndarray
    face_id: np.ndarray
    roi: Roi

    @property
    def occluded(self) -> np.ndarray:
        """``(h, w)`` bool, True where an occluder is the visible surface."""
        return cast(np.ndarray, self.face_id == -2)


@dataclass(frozen=True, eq=False)
class ContourSystem:
    """The stereo contour Gauss–Newton system at one pose (:meth:`StereoObjective.contour`).

    ``H`` ``(6, 6)`` and ``g`` ``(6,)`` in the twist ``δ = (v, ω)`` of the LEFT camera's axes about the pivot (the
    step is ``-(H + damping)⁻¹ g``); ``H7``, ``g7``: the same with a 7th parameter, an edge bias ``β`` (pixels,
    the same in both views) added to every residual; ``loss`` the stereo Tversky loss of the same renders;
    ``stats`` per view (:data:`tracking._contour.CONTOUR_STATS`: pairs, matched, inliers, robust scale, cost,
    the weighted mean normal offset of the segmentation's edge beyond the render's, total weight, ``Σ w e``);
    ``grad`` ``(4, 4)``: the loss's gradient in ``T_cam_base``, as :meth:`StereoObjective.__call__` gives it."""

    loss: float
    grad: np.ndarray
    H: np.ndarray
    g: np.ndarray
    H7: np.ndarray
    g7: np.ndarray
    cost: float
    renders: dict[str, ViewRender]
    stats: dict[str, dict[str, float]]


class StereoObjective:
    """``T_cam_base -> (f_left + f_right, df/dT_cam_base, renders)`` for one stereo rig and posed scene.

    ``rig``: the cameras at the segmentation resolution. ``alpha``, ``beta``, ``eps``: Tversky parameters.
    Back faces are culled where :meth:`set_scene` says so (only closed, outward-wound meshes: see
    :func:`tracking.silhouette.closed_outward`).
    ``threads``: evaluate the views concurrently when >= 2 (``None``: numba's thread count at each call).
    ``outline``: render with the outline renderer (:mod:`tracking._outline`: the same pixels, loss and gradient
    as the z-buffer of every triangle, at a cost that grows with the outline rather than the triangles; on by
    default). False: the z-buffer of every triangle (``bench/track.py --part speed`` times both).
    """

    def __init__(
        self,
        rig: StereoRig,
        *,
        alpha: float,
        beta: float,
        eps: float,
        threads: int | None = None,
        outline: bool = True,
    ):
        self.rig = rig
        self.outline = bool(outline)
        self.alpha, self.beta, self.eps = float(alpha), float(beta), float(eps)
        self.threads = threads
        self._K = {
            "left": np.ascontiguousarray(rig.left.K, dtype=np.float64),
            "right": np.ascontiguousarray(rig.right.K, dtype=np.float64),
        }
        self._size = {"left": (rig.left.width, rig.left.height), "right": (rig.right.width, rig.right.height)}
        self._T_right_left = np.asarray(rig.T_right_left, dtype=np.float64)
        self._verts: np.ndarray | None = None
        self._topology: FaceTopology | None = None
        self._n_silhouette_faces = 0
        self._cull = np.zeros(0, dtype=bool)
        self._outline: dict[str, OutlineTables] = {view: NO_OUTLINE for view in VIEWS}
        self._mesh_tables: tuple[np.ndarray, ...] = ()
        self._mesh_tables_of: tuple[FaceTopology, int] | None = None

    def set_scene(
        self,
        verts_base: np.ndarray,
        topology: FaceTopology,
        n_silhouette_faces: int,
        cull_backfaces: bool | np.ndarray = False,
    ) -> None:
        """The posed vertices ``(V, 3)`` in the robot base frame; the first ``n_silhouette_faces`` faces of
        ``topology`` are the robot's, the rest occluders'. ``cull_backfaces``: a bool for every face or an
        ``(F,)`` bool array, True for faces of closed, outward-wound meshes (skipped when facing away)."""
        verts = np.array(verts_base, dtype=np.float64, order="C")  # a copy: the anchors belong to these values
        cull = cull_faces(cull_backfaces, topology.faces.shape[0])
        same = (
            self._verts is not None
            and self._topology is topology
            and self._n_silhouette_faces == int(n_silhouette_faces)
            and np.array_equal(self._cull, cull)
            and np.array_equal(self._verts, verts)
        )
        self._verts = verts
        self._topology = topology
        self._n_silhouette_faces = int(n_silhouette_faces)
        self._cull = cull
        if not self.outline:
            self._outline = {view: NO_OUTLINE for view in VIEWS}
            return
        if self._mesh_tables_of != (topology, self._n_silhouette_faces) or self._outline["left"] is NO_OUTLINE:
            if self._mesh_tables_of != (topology, self._n_silhouette_faces):  # once per mesh
                self._mesh_tables = mesh_tables(topology.faces)
                self._mesh_tables_of = (topology, self._n_silhouette_faces)
            self._outline = {view: view_state(self._mesh_tables, self._n_silhouette_faces) for view in VIEWS}
        elif not same:  # a new scene of the same mesh: new anchors (the arrays are reused); the same keeps its own
            for view in VIEWS:
                forget_anchor(self._outline[view])

    @staticmethod
    def seg_stats(seg: np.ndarray) -> tuple[float, int]:
        """``(|S|, pixels with S > 0.5)`` of a segmentation ``(H, W)``: the per-frame constants of the loss and
        of the hard IoU."""
        total, above = seg_stats(np.ascontiguousarray(seg, dtype=np.float64))
        return float(total), int(above)

    def segs_stats(self, segs: dict[str, np.ndarray]) -> dict[str, tuple[float, int]]:
        """:meth:`seg_stats` of both views (concurrently, like the views' evaluations)."""
        left, right = self.both_views(self.seg_stats, {v: (segs[v],) for v in VIEWS})
        return {"left": left, "right": right}

    def _threads(self) -> int:
        return numba.get_num_threads() if self.threads is None else self.threads

    def _scene_args(
        self, view: str, seg: np.ndarray, seg_sum: float
    ) -> tuple[
        int,
        int,
        np.ndarray,
        np.ndarray,
        int,
        np.ndarray,
        OutlineTables,
        np.ndarray,
        float,
        float,
        float,
        float,
    ]:
        """The kernels' common leading arguments for one view (checked: the segmentation has the view's size)."""
        assert self._verts is not None and self._topology is not None
        width, height = self._size[view]
        if seg.shape != (height, width):
            raise ValueError(f"{view} segmentation is {seg.shape[1]}x{seg.shape[0]}, the rig is {width}x{height}")
        return (
            width,
            height,
            self._topology.faces,
            self._topology.nbr,
            self._n_silhouette_faces,
            self._cull,
            self._outline[view],
            np.ascontiguousarray(seg, dtype=np.float64),
            float(seg_sum),
            self.alpha,
            self.beta,
            self.eps,
        )

    def _view_matrices(self, T_cam_base: np.ndarray) -> dict[str, np.ndarray]:
        """Each view's ``(3, 4)`` camera <- base matrix for ``T_cam_base`` (left camera <- base)."""
        T = np.asarray(T_cam_base, dtype=np.float64)
        return {"left": np.ascontiguousarray(T[:3, :]), "right": np.ascontiguousarray((self._T_right_left @ T)[:3, :])}

    def both_views(self, fn: Callable[..., _R], args: Mapping[str, tuple[Any, ...]]) -> tuple[_R, _R]:
        """``fn(*args[view])`` for the left and the right view: concurrently when numba has two threads, else one
        after the other (``fn`` should spend its time with the GIL released, as the compiled kernels, OpenCV and
        large numpy operations do)."""
        if self._threads() >= 2:
            future = _view_pool().submit(fn, *args["right"])
            left = fn(*args["left"])
            return left, future.result()
        return fn(*args["left"]), fn(*args["right"])

    def _one(
        self, view: str, M: np.ndarray, seg: np.ndarray, seg_sum: float, want_grad: bool
    ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool]:
        args = self._scene_args(view, seg, seg_sum)
        assert self._verts is not None  # checked by _scene_args
        return view_loss(self._verts, M, self._K[view], *args, bool(want_grad), _NEAR, ROI_MARGIN_PX)

    def _one_contour(
        self,
        view: str,
        M: np.ndarray,
        seg: np.ndarray,
        seg_sum: float,
        pivot: np.ndarray,
        search_px: int,
        options: tuple[float, float, float, dict[str, float]],
    ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        args = self._scene_args(view, seg, seg_sum)
        assert self._verts is not None  # checked by _scene_args
        min_scale, tukey_c, bias, scales = options
        return view_contour(
            self._verts,
            M,
            self._K[view],
            *args,
            _NEAR,
            ROI_MARGIN_PX,
            np.ascontiguousarray(pivot, dtype=np.float64),
            int(search_px),
            float(min_scale),
            float(tukey_c),
            float(bias),
            float(scales.get(view, 0.0)),
        )

    def contour(
        self,
        T_cam_base: np.ndarray,
        segs: dict[str, np.ndarray],
        seg_sums: dict[str, float],
        pivot_left: np.ndarray,
        *,
        search_px: int = 20,
        min_scale_px: float = 0.5,
        tukey_c: float = 4.685,
        bias_px: float = 0.0,
        scale_px: dict[str, float] | None = None,
    ) -> ContourSystem:
        """The stereo contour system (:mod:`tracking._contour`) at ``T_cam_base``, for twists of the left camera's
        axes about ``pivot_left`` ``(3,)`` (left camera frame); ``bias_px``: the edge bias expected in the
        segmentations (added to every residual); ``scale_px``: per view, the robust scale to use (default: each
        view's own estimate at this pose, in ``stats``)."""
        if self._verts is None:
            raise RuntimeError("StereoObjective.set_scene was not called")
        T_rl = self._T_right_left
        M = self._view_matrices(T_cam_base)
        pivots = {"left": np.asarray(pivot_left, dtype=np.float64), "right": T_rl[:3, :3] @ pivot_left + T_rl[:3, 3]}
        options = (min_scale_px, tukey_c, bias_px, scale_px or {})
        args = {v: (v, M[v], segs[v], seg_sums[v], pivots[v], search_px, options) for v in VIEWS}
        left, right = self.both_views(self._one_contour, args)
        # the right view's twist is the left one's rotated: v_r = R v, w_r = R w (B = diag(R, R))
        B = np.zeros((6, 6))
        B[:3, :3] = B[3:, 3:] = T_rl[:3, :3]
        H = left[1] + B.T @ right[1] @ B
        g = left[2] + B.T @ right[2]
        H7 = np.zeros((7, 7))
        H7[:6, :6] = H
        H7[:6, 6] = H7[6, :6] = left[3] + B.T @ right[3]
        H7[6, 6] = left[4][6] + right[4][6]
        g7 = np.append(g, left[4][7] + right[4][7])
        renders = {
            view: ViewRender(mask=out[5], face_id=out[6], roi=Roi(*(int(x) for x in out[7])))
            for view, out in (("left", left), ("right", right))
        }
        stats = {
            view: dict(zip(CONTOUR_STATS, (float(x) for x in out[4]), strict=True))
            for view, out in (("left", left), ("right", right))
        }
        cost = float(left[4][4] + right[4][4])
        grad = np.zeros((4, 4))
        grad[:3, :] = left[8] + T_rl[:3, :3].T @ right[8]  # as __call__ chains the views' dL/dM
        return ContourSystem(float(left[0] + right[0]), grad, H, g, H7, g7, cost, renders, stats)

    def __call__(
        self,
        T_cam_base: np.ndarray,
        segs: dict[str, np.ndarray],
        seg_sums: dict[str, float] | None = None,
        *,
        want_grad: bool = True,
    ) -> tuple[float, np.ndarray, dict[str, ViewRender]]:
        """Loss, ``(4, 4)`` gradient (zeros unless ``want_grad``) and both views' renders.

        ``segs``: ``(H, W)`` probabilities per view at the rig's resolution; ``seg_sums``: their sums, if known.
        """
        if self._verts is None:
            raise RuntimeError("StereoObjective.set_scene was not called")
        M = self._view_matrices(T_cam_base)
        sums = {v: float(segs[v].sum()) for v in VIEWS} if seg_sums is None else seg_sums
        left, right = self.both_views(self._one, {v: (v, M[v], segs[v], sums[v], want_grad) for v in VIEWS})
        grad = np.zeros((4, 4))
        grad[:3, :] = left[1] + self._T_right_left[:3, :3].T @ right[1]  # M_right = R_rl M_left + [0 | t_rl]
        renders = {
            view: ViewRender(mask=out[2], face_id=out[3], roi=Roi(*(int(x) for x in out[4])))
            for view, out in (("left", left), ("right", right))
        }
        return float(left[0] + right[0]), grad, renders
