"""Point-to-plane ICP on SE(3) with Huber weights, jointly over several robot configurations (Hydra-style).

Each observation is a point cloud in the LEFT camera optical frame (metres) of the robot at one joint
configuration, paired with the :class:`ModelSurface` of the robot posed at that configuration (base frame).
One ``T_cam_base`` explains them all: the camera and the robot base do not move between the observations,
only the joints do. Per iteration the observed points are mapped into the base frame by
``T_base_cam = T_cam_base⁻¹``, matched to their nearest model surface samples (a ``cKDTree``; a sample whose
outward normal faces away from the camera cannot have been seen and is skipped), and one Gauss-Newton step
on the point-to-plane residuals ``r = n · (T_base_cam p - m)`` is taken with iteratively reweighted Huber
weights: ``T_base_cam ← exp(ξ) T_base_cam``, ``ξ = (v, ω)`` (:func:`robotrack_data.geometry.se3_exp`).
The Huber threshold follows the residuals (1.345 × 1.4826 × median |r|, floored), so outliers (background
points, segmentation blobs) get weights that fall like ``δ / |r|``; correspondences farther than
``max_distance_m`` are dropped.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from robotrack_data.geometry import invert, se3_exp, transform_points
from tracking.calibrate.errors import CalibrationError

__all__ = [
    "IcpOptions",
    "IcpResult",
    "ModelSurface",
    "Observation",
    "correspondences",
    "icp",
    "inlier_matches",
    "sample_surface",
]


@dataclass(frozen=True, eq=False)
class ModelSurface:
    """Dense samples of a posed robot surface in the BASE frame.

    ``points`` ``(M, 3)`` metres and ``normals`` ``(M, 3)`` unit outward face normals; ``tree`` indexes
    ``points``.
    """

    points: np.ndarray
    normals: np.ndarray
    tree: cKDTree


@dataclass(frozen=True, eq=False)
class Observation:
    """``points_cam`` ``(N, 3)``: robot points in the left camera optical frame; ``surface``: the robot posed
    at that frame's joints (base frame)."""

    points_cam: np.ndarray
    surface: ModelSurface


def sample_surface(vertices: np.ndarray, faces: np.ndarray, *, spacing_m: float = 0.003, seed: int = 0) -> ModelSurface:
    """Area-uniform random samples of a triangle mesh, about one per ``spacing_m²``, with face normals.

    ``vertices`` ``(V, 3)`` (base frame), ``faces`` ``(F, 3)`` counter-clockwise seen from outside (the
    normals point out). Every face gets at least one sample (its centroid); degenerate faces none.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise CalibrationError(f"need (V, 3) vertices and (F, 3) faces, got {v.shape} and {f.shape}")
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    cross = np.cross(b - a, c - a)
    area2 = np.linalg.norm(cross, axis=1)
    keep = area2 > 1e-14
    a, b, c, cross, area2 = a[keep], b[keep], c[keep], cross[keep], area2[keep]
    normals = cross / area2[:, None]
    rng = np.random.default_rng(seed)
    expected = 0.5 * area2 / spacing_m**2
    counts = np.floor(expected + rng.random(len(expected))).astype(np.int64)
    face = np.repeat(np.arange(len(a)), counts)
    r1, r2 = rng.random(len(face)), rng.random(len(face))
    s = np.sqrt(r1)
    w0, w1, w2 = 1 - s, s * (1 - r2), s * r2
    pts = w0[:, None] * a[face] + w1[:, None] * b[face] + w2[:, None] * c[face]
    centroids = (a + b + c) / 3.0
    points = np.concatenate([centroids, pts])
    all_normals = np.concatenate([normals, normals[face]])
    return ModelSurface(points=points, normals=all_normals, tree=cKDTree(points))


@dataclass(frozen=True)
class IcpOptions:
    """ICP settings (metres). ``huber_delta_m`` fixed, or ``None``: adaptive (``1.345 σ``, ``σ = 1.4826 MAD``,
    at least ``min_delta_m``). ``visibility``: skip model samples facing away from the camera (needs outward
    normals; turn it off for meshes with inconsistent winding)."""

    max_iterations: int = 60
    max_distance_m: float = 0.05
    huber_delta_m: float | None = None
    min_delta_m: float = 5e-4
    visibility: bool = True
    neighbours: int = 4
    tolerance: float = 1e-7
    inlier_m: float = 0.01

    def __post_init__(self) -> None:
        if self.max_iterations < 1 or self.max_distance_m <= 0 or self.min_delta_m <= 0 or self.neighbours < 1:
            raise CalibrationError(f"bad ICP options {self}")


@dataclass(frozen=True)
class IcpResult:
    """``T_cam_base`` (4, 4) and how well it explains the points.

    ``rmse_m``: RMS point-to-plane residual of the inliers (point-to-point distance ≤ ``inlier_m``);
    ``inlier_fraction``: inliers / all observed points; ``score``: mean truncated squared distance
    ``min(d², inlier_m²)`` over all points (unmatched points count ``inlier_m²``; lower is better);
    ``per_observation_rmse_m``: ``rmse_m`` of each observation.
    """

    T_cam_base: np.ndarray
    iterations: int
    converged: bool
    rmse_m: float
    inlier_fraction: float
    score: float
    huber_delta_m: float
    n_points: int
    per_observation_rmse_m: tuple[float, ...]


def correspondences(
    points_base: np.ndarray, surface: ModelSurface, camera_base: np.ndarray | None, options: IcpOptions
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest usable model sample of each point (base frame): ``(index (N,), distance (N,), ok (N,) bool)``.

    A sample is usable within ``max_distance_m`` and, with ``camera_base`` (the camera centre in the base
    frame) and ``options.visibility``, when its normal faces the camera. Of the ``neighbours`` nearest samples
    the first usable one is taken.
    """
    k = options.neighbours
    dist, idx = _query(surface.tree, points_base, k, options.max_distance_m)
    M = len(surface.points)
    ok = idx < M
    if camera_base is not None and options.visibility:
        safe = np.where(ok, idx, 0)
        to_cam = camera_base[None, None, :] - surface.points[safe]
        ok &= np.einsum("nkj,nkj->nk", surface.normals[safe], to_cam) > 0
    first = np.argmax(ok, axis=1)
    rows = np.arange(len(points_base))
    found = ok[rows, first]
    return np.where(found, idx[rows, first], 0), np.where(found, dist[rows, first], np.inf), found


def _query(tree: cKDTree, points: np.ndarray, k: int, upper: float) -> tuple[np.ndarray, np.ndarray]:
    """``cKDTree.query`` returning ``(N, k)`` arrays for any ``k`` (missing neighbours: index ``n``, inf)."""
    dist, idx = tree.query(points, k=k, distance_upper_bound=upper, workers=1)
    if k == 1:
        dist, idx = dist[:, None], idx[:, None]
    return dist, idx


def _huber_weights(r: np.ndarray, delta: float) -> np.ndarray:
    a = np.abs(r)
    return np.where(a <= delta, 1.0, delta / np.maximum(a, 1e-300))


def icp(observations: Sequence[Observation], T_cam_base: np.ndarray, options: IcpOptions | None = None) -> IcpResult:
    """Register ``observations`` (one or more configurations) to the robot: the ``T_cam_base`` that minimises
    the Huber-weighted point-to-plane error, starting from ``T_cam_base`` (4, 4)."""
    opts = options or IcpOptions()
    if not observations:
        raise CalibrationError("ICP needs at least one observation")
    for o in observations:
        if o.points_cam.ndim != 2 or o.points_cam.shape[1] != 3 or len(o.points_cam) == 0:
            raise CalibrationError(f"observation points must be a non-empty (N, 3) array, got {o.points_cam.shape}")
    T_base_cam = invert(np.asarray(T_cam_base, dtype=np.float64))
    delta = opts.huber_delta_m or opts.min_delta_m
    converged = False
    it = 0
    for it in range(1, opts.max_iterations + 1):  # noqa: B007
        residuals = []
        rows = []
        for o in observations:
            p = transform_points(T_base_cam, o.points_cam)
            idx, _, ok = correspondences(p, o.surface, T_base_cam[:3, 3], opts)
            p, m, n = p[ok], o.surface.points[idx[ok]], o.surface.normals[idx[ok]]
            r = np.einsum("ij,ij->i", n, p - m)
            residuals.append(r)
            rows.append(np.concatenate([n, np.cross(p, n)], axis=1))
        r = np.concatenate(residuals)
        J = np.concatenate(rows)
        if len(r) < 6:
            raise CalibrationError(
                f"ICP lost the robot: only {len(r)} points within {opts.max_distance_m * 100:g} cm of the model"
            )
        if opts.huber_delta_m is None:
            delta = max(opts.min_delta_m, 1.345 * 1.4826 * float(np.median(np.abs(r))))
        w = _huber_weights(r, delta)
        A = (J * w[:, None]).T @ J
        g = (J * w[:, None]).T @ r
        try:
            xi = -np.linalg.solve(A + 1e-12 * np.eye(6), g)
        except np.linalg.LinAlgError as err:
            raise CalibrationError(f"ICP normal equations are singular ({err})") from err
        T_base_cam = se3_exp(xi) @ T_base_cam
        if float(np.linalg.norm(xi)) < opts.tolerance:
            converged = True
            break
    T = invert(T_base_cam)
    return _evaluate(observations, T, opts, it, converged, delta)


def _evaluate(
    observations: Sequence[Observation],
    T_cam_base: np.ndarray,
    opts: IcpOptions,
    it: int,
    converged: bool,
    delta: float,
) -> IcpResult:
    T_base_cam = invert(T_cam_base)
    total, inliers, score = 0, 0, 0.0
    sq_sum = 0.0
    per_obs = []
    for o in observations:
        p = transform_points(T_base_cam, o.points_cam)
        idx, d, ok = correspondences(p, o.surface, T_base_cam[:3, 3], opts)
        inl = ok & (d <= opts.inlier_m)
        r = np.einsum("ij,ij->i", o.surface.normals[idx[inl]], p[inl] - o.surface.points[idx[inl]])
        total += len(p)
        inliers += int(inl.sum())
        sq_sum += float(np.sum(r**2))
        score += float(np.sum(np.minimum(np.where(ok, d, np.inf), opts.inlier_m) ** 2))
        per_obs.append(float(np.sqrt(np.mean(r**2))) if len(r) else float("nan"))
    return IcpResult(
        T_cam_base=T_cam_base,
        iterations=it,
        converged=converged,
        rmse_m=float(np.sqrt(sq_sum / inliers)) if inliers else float("nan"),
        inlier_fraction=inliers / total,
        score=score / total,
        huber_delta_m=float(delta),
        n_points=total,
        per_observation_rmse_m=tuple(per_obs),
    )


def inlier_matches(
    observation: Observation, T_cam_base: np.ndarray, options: IcpOptions | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The observation's inlier correspondences at ``T_cam_base``: ``(points_cam (N, 3), model points (N, 3),
    model normals (N, 3))``, the model in the base frame; inliers lie within ``inlier_m`` of their match."""
    opts = options or IcpOptions()
    T_base_cam = invert(np.asarray(T_cam_base, dtype=np.float64))
    p = transform_points(T_base_cam, observation.points_cam)
    idx, d, ok = correspondences(p, observation.surface, T_base_cam[:3, 3], opts)
    inl = ok & (d <= opts.inlier_m)
    return observation.points_cam[inl], observation.surface.points[idx[inl]], observation.surface.normals[idx[inl]]
