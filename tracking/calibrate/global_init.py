"""A coarse global start for ICP, so that no prior pose is needed.

Candidates: every rotation of a near-uniform set over SO(3) (the 60 rotations of the icosahedral group;
with ``offsets`` each also turned by ``offset_deg`` about the 3 axes of a fixed frame, 240 in all), with
the translation that aligns the model's centroid with the observed points' centroid. Each candidate gets a
short ICP on a subsample of the points against a sparser model surface, with a wide correspondence radius;
the best few (by the truncated-distance score of :class:`tracking.calibrate.icp.IcpResult`) get a longer
one, and the best of those is returned. The candidates are scored on all observations jointly; the stereo
refinement that follows checks the silhouettes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import cast

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from robotrack_data.geometry import axis_angle_to_matrix, make_T
from robotrack_data.progress import ProgressFn
from tracking.calibrate.errors import CalibrationError
from tracking.calibrate.icp import IcpOptions, IcpResult, ModelSurface, Observation, icp

__all__ = ["GlobalOptions", "GlobalResult", "candidate_rotations", "global_start"]


@dataclass(frozen=True)
class GlobalOptions:
    """Global-start settings: ``points`` observed points used per candidate (subsampled over all
    observations), ``coarse_iterations`` ICP steps per candidate with correspondences up to
    ``coarse_distance_m``, then ``keep`` best candidates get ``fine_iterations`` more."""

    offsets: bool = False
    offset_deg: float = 20.0
    points: int = 800
    surface_points: int = 15000
    coarse_iterations: int = 10
    coarse_distance_m: float = 0.25
    keep: int = 4
    fine_iterations: int = 30
    fine_distance_m: float = 0.1
    seed: int = 0


@dataclass(frozen=True)
class GlobalResult:
    """The best start, its ICP result on the subsample, and every candidate's score (lower is better)."""

    T_cam_base: np.ndarray
    best: IcpResult
    scores: np.ndarray
    n_candidates: int


def candidate_rotations(offsets: bool = True, offset_deg: float = 20.0) -> np.ndarray:
    """``(C, 3, 3)`` rotations covering SO(3): the icosahedral group (60), and with ``offsets`` each of them
    also composed with a turn of ``offset_deg`` about x, y and z (240 in all)."""
    base = Rotation.create_group("I").as_matrix()
    if not offsets:
        return cast(np.ndarray, base)  # scipy is untyped
    turns = [np.eye(3)] + [axis_angle_to_matrix(np.deg2rad(offset_deg) * e) for e in np.eye(3)]
    return np.concatenate([base @ t for t in turns])


def _coarse_surface(surface: ModelSurface, n: int, rng: np.random.Generator) -> ModelSurface:
    if len(surface.points) <= n:
        return surface
    keep = rng.choice(len(surface.points), n, replace=False)
    return ModelSurface(surface.points[keep], surface.normals[keep], cKDTree(surface.points[keep]))


def _subsample(observations: Sequence[Observation], opts: GlobalOptions, rng: np.random.Generator) -> list[Observation]:
    """A few hundred points per observation and a sparser model surface (the same one for a shared surface)."""
    total = sum(len(o.points_cam) for o in observations)
    coarse: dict[int, ModelSurface] = {}
    out = []
    for o in observations:
        k = max(8, round(opts.points * len(o.points_cam) / total))
        pts = o.points_cam[rng.choice(len(o.points_cam), k, replace=False)] if k < len(o.points_cam) else o.points_cam
        if id(o.surface) not in coarse:
            coarse[id(o.surface)] = _coarse_surface(o.surface, opts.surface_points, rng)
        out.append(Observation(pts, coarse[id(o.surface)]))
    return out


def global_start(
    observations: Sequence[Observation],
    icp_options: IcpOptions | None = None,
    options: GlobalOptions | None = None,
    *,
    progress: ProgressFn | None = None,
) -> GlobalResult:
    """Search the candidates and return the best ``T_cam_base`` (4, 4) start for a full ICP."""
    opts = options or GlobalOptions()
    base_icp = icp_options or IcpOptions()
    if not observations:
        raise CalibrationError("the global start needs at least one observation")
    rng = np.random.default_rng(opts.seed)
    sub = _subsample(observations, opts, rng)
    obs_all = np.concatenate([o.points_cam for o in sub])
    c_obs = obs_all.mean(axis=0)
    c_model = np.mean([o.surface.points.mean(axis=0) for o in sub], axis=0)
    rotations = candidate_rotations(opts.offsets, opts.offset_deg)
    coarse = replace(base_icp, max_iterations=opts.coarse_iterations, max_distance_m=opts.coarse_distance_m)
    n_total = len(rotations) + opts.keep
    results: list[IcpResult | None] = []
    scores = np.full(len(rotations), np.inf)
    for k, R in enumerate(rotations):
        T0 = make_T(R, c_obs - R @ c_model)
        try:
            res: IcpResult | None = icp(sub, T0, coarse)
        except CalibrationError:
            res = None
        results.append(res)
        if res is not None and np.isfinite(res.score):
            scores[k] = res.score
        if progress is not None:
            progress(k + 1, n_total)
    order = np.argsort(scores)[: opts.keep]
    if not np.isfinite(scores[order[0]]):
        raise CalibrationError("global start: no candidate pose matched the observed points to the robot")
    fine = replace(base_icp, max_iterations=opts.fine_iterations, max_distance_m=opts.fine_distance_m)
    best: IcpResult | None = None
    for j, k in enumerate(order):
        start = results[k]
        if start is not None and np.isfinite(scores[k]):
            try:
                res = icp(sub, start.T_cam_base, fine)
            except CalibrationError:
                res = None
            if res is not None and (best is None or res.score < best.score):
                best = res
        if progress is not None:
            progress(len(rotations) + j + 1, n_total)
    if best is None:
        raise CalibrationError("global start: ICP lost the robot from every candidate")
    return GlobalResult(T_cam_base=best.T_cam_base, best=best, scores=scores, n_candidates=len(rotations))
