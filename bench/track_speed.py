"""Phases of one view of the tracker's compiled objective, meshes of more triangles, and the speed plot.

:func:`view_phases` times the parts of :func:`tracking._view_loss.view_loss` one by one from Python, on the
same inputs and in the same order as the fused call, each the library's own kernel (``project_window``,
``setup_triangles``, ``rasterise_window``, ``hard_coverage``, ``window_pairs``,
``antialias_forward``, ``tversky_sums``, ``pose_gradient``). Each phase is warmed up and its median over many
repeats is taken; their sum is reported beside the median of the fused call, and the phases' loss and gradient
are checked against the fused call's.

The ``outline`` phase is the outline renderer (:mod:`tracking._outline`, the objective's default), timed at a
pose its anchor already holds (as every iteration but a frame's first); ``triangle_setup`` and ``rasterise`` are
the z-buffer of every triangle that it stands in for. The sum of phases counts the outline's, and
``zbuffer_phases_sum_ms`` the z-buffer's instead; ``view_loss_zbuffer_ms`` is the fused call with the z-buffer
(checked equal to the outline's loss and gradient). ``outline_anchor_ms`` is the outline renderer's full pass
that makes a new anchor (a frame's first evaluation when the joints moved).

:func:`subdivided` builds a model with more triangles and the same surface (midpoint subdivision of whole link
meshes: the silhouette is unchanged).
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from robotrack_data.render.kernels import setup_triangles
from robotrack_data.robot import RobotModel
from robotrack_data.robot.model import LinkMesh
from tracking._edges import antialias_forward
from tracking._outline import NO_OUTLINE, forget_anchor, mesh_tables, outline_window, view_state
from tracking._view_loss import (
    hard_coverage,
    pose_gradient,
    project_window,
    rasterise_window,
    tversky_sums,
    view_loss,
    window_pairs,
)
from tracking.silhouette import _NEAR, ROI_MARGIN_PX

PHASES = (
    ("project", "pose and project the vertices, their window and its pixel coordinates (project_window)"),
    ("outline", "the face ids from the outline edges, at an anchored pose (outline_window)"),
    ("triangle_setup", "instead of the outline: cull, clip, project, orient, bound (setup_triangles)"),
    ("rasterise", "instead of the outline: z-buffer allocation and rasterising (rasterise_window)"),
    ("coverage_sums", "hard coverage, |M| and |M S| (hard_coverage)"),
    ("boundary_pairs", "boundary pairs (window_pairs)"),
    ("antialias", "boundary crossings and blending (antialias_forward)"),
    ("tversky", "clamping the blended pixels, the Tversky sums and loss (tversky_sums)"),
    ("backward", "dL/dM through the boundary pairs and the projection (pose_gradient)"),
)


def _interleaved_medians(calls: dict[str, Any], reps: int, rounds: int = 5) -> dict[str, float]:
    """Median ms of each call over ``reps`` repeats, taken in ``rounds`` interleaved blocks (the machine is
    shared: its load drifts, and interleaving spreads the drift over all calls alike); 3 warm-up calls each."""
    for fn in calls.values():
        for _ in range(3):
            fn()
    times: dict[str, list[float]] = {name: [] for name in calls}
    for _ in range(rounds):
        for name, fn in calls.items():
            for _ in range(max(reps // rounds, 1)):
                t0 = time.perf_counter()
                fn()
                times[name].append(time.perf_counter() - t0)
    return {name: 1000 * float(np.median(t)) for name, t in times.items()}


def view_phases(objective: Any, M: np.ndarray, seg: np.ndarray, reps: int = 100) -> dict[str, Any]:
    """Median ms of each phase of one left-view ``view_loss`` (with the gradient) and of the fused call, with the
    outline renderer (the default) and with the z-buffer of every triangle."""
    seg = np.ascontiguousarray(seg, dtype=np.float64)
    seg_sum = float(seg.sum())
    args = objective._scene_args("left", seg, seg_sum)
    width, height, faces, nbr, n_sil, cull, _, seg, seg_sum, alpha, beta, eps = args
    mesh = mesh_tables(faces)
    outline = view_state(mesh, n_sil)
    verts, K = objective._verts, objective._K["left"]
    M = np.ascontiguousarray(M[:3, :], dtype=np.float64)

    def fused(tables: tuple[np.ndarray, ...]) -> Any:
        return view_loss(verts, M, K, width, height, faces, nbr, n_sil, cull, tables, seg, seg_sum, alpha, beta, eps,
                         True, _NEAR, ROI_MARGIN_PX)  # fmt: skip

    loss_ref, grad_ref, *_ = fused(NO_OUTLINE)
    loss_o, grad_o, *_, outlined = fused(outline)
    if loss_o != loss_ref or not np.array_equal(grad_o, grad_ref):
        raise AssertionError(f"the outline renderer disagrees with the z-buffer: loss {loss_o} vs {loss_ref}")
    # one pass through the phases, keeping each one's output as the next one's input
    cam, uv, usable, _, u0, v0, w, h = project_window(verts, M, K, _NEAR, width, height, ROI_MARGIN_PX)
    fx, skew, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    setup_args = (cam, uv, faces, fx, skew, cx - u0, fy, cy - v0, _NEAR, w, h, cull, False)
    txy, tbox, tface, tbary, n_tri = setup_triangles(*setup_args)
    outline_args = (cam, uv, M, K, u0, v0, w, h, faces, n_sil, cull, _NEAR, *outline)

    fresh = view_state(mesh, n_sil)

    def new_anchor() -> Any:
        forget_anchor(fresh)
        return outline_window(cam, uv, M, K, u0, v0, w, h, faces, n_sil, cull, _NEAR, *fresh)

    # the outline renderer's face ids and covered runs feed the phases after it, as in the fused call
    outlined_now, fid2, runs = outline_window(*outline_args)
    if not outlined_now:
        raise AssertionError("the outline renderer handed this view over to the z-buffer")
    mask0, m_sum, tp, s_hidden = hard_coverage(fid2, u0, v0, n_sil, seg, runs)
    fid = fid2.reshape(-1)
    pairs = window_pairs(fid2, runs)
    mask = mask0.copy()
    pix, ia, ib, _, dt, ok = antialias_forward(mask, fid, w, pairs, faces, nbr, uv, usable)
    blended = mask.copy()
    loss, denom, tp1, state = tversky_sums(
        mask, fid, w, u0, v0, pix, ok, seg, seg_sum, m_sum, tp, s_hidden, alpha, beta, eps
    )
    grad = pose_gradient(verts, cam, K, w, u0, v0, seg, pix, ia, ib, dt, ok, state, denom, tp1, alpha, beta)
    if not (math.isclose(loss, loss_ref, rel_tol=1e-12, abs_tol=1e-15) and np.allclose(grad, grad_ref, 1e-10, 1e-14)):
        raise AssertionError(f"phases disagree with view_loss: loss {loss} vs {loss_ref}")

    work = blended.copy()  # the Tversky phase clamps in place: time it on a copy made outside the timed call
    calls = {
        "project": lambda: project_window(verts, M, K, _NEAR, width, height, ROI_MARGIN_PX),
        "triangle_setup": lambda: setup_triangles(*setup_args),
        "rasterise": lambda: rasterise_window(txy, tbox, tface, tbary, n_tri, w, h),
        "outline": lambda: outline_window(*outline_args),
        "coverage_sums": lambda: hard_coverage(fid2, u0, v0, n_sil, seg, runs),
        "boundary_pairs": lambda: window_pairs(fid2, runs),
        # antialias_forward only adds to the image (no branch on it): repeats cost the same
        "antialias": lambda: antialias_forward(mask0, fid, w, pairs, faces, nbr, uv, usable),
        "tversky": lambda: tversky_sums(
            work, fid, w, u0, v0, pix, ok, seg, seg_sum, m_sum, tp, s_hidden, alpha, beta, eps
        ),
        "backward": lambda: pose_gradient(
            verts, cam, K, w, u0, v0, seg, pix, ia, ib, dt, ok, state, denom, tp1, alpha, beta
        ),
    }
    calls["view_loss"] = lambda: fused(outline)
    calls["view_loss_zbuffer"] = lambda: fused(NO_OUTLINE)
    calls["anchor"] = new_anchor
    medians = _interleaved_medians(calls, reps)
    total = medians.pop("view_loss")
    total_z = medians.pop("view_loss_zbuffer")
    anchor = medians.pop("anchor")
    phases = {name: round(ms, 4) for name, ms in medians.items()}
    summed = sum(v for k, v in phases.items() if k not in ("triangle_setup", "rasterise"))
    return {
        "outlined": bool(outlined),
        "faces": int(n_sil),
        "window": [int(u0), int(v0), int(w), int(h)],
        "window_px": int(w * h),
        "screen_triangles": int(n_tri),
        "boundary_pairs": int(pairs.shape[0]),
        "reps": reps,
        "phases_ms": phases,
        "sum_of_phases_ms": round(summed, 3),
        "view_loss_ms": round(total, 3),
        "sum_over_view_loss": round(summed / total, 3),
        "view_loss_zbuffer_ms": round(total_z, 3),
        "zbuffer_phases_sum_ms": round(summed - phases["outline"] + phases["triangle_setup"] + phases["rasterise"], 3),
        "outline_anchor_ms": round(anchor, 3),
    }


def subdivided(robot: RobotModel, target_faces: int) -> tuple[RobotModel, list[str]]:
    """``robot`` with the link meshes whose midpoint subdivision (4 faces for 1) brings the total closest to
    ``target_faces`` subdivided; the surface, so the silhouette, is unchanged. Returns the model and the links."""
    import trimesh.remesh

    sizes = [len(m.faces) for m in robot.meshes]
    best: tuple[int, ...] = ()
    for k in range(len(sizes) + 1):
        for subset in itertools.combinations(range(len(sizes)), k):
            if abs(robot.n_faces + 3 * sum(sizes[i] for i in subset) - target_faces) < abs(
                robot.n_faces + 3 * sum(sizes[i] for i in best) - target_faces
            ):
                best = subset
    meshes = []
    for i, m in enumerate(robot.meshes):
        if i in best:
            v, f = trimesh.remesh.subdivide(np.asarray(m.vertices), np.asarray(m.faces))
            v = np.ascontiguousarray(v, dtype=np.float64)
            f = np.ascontiguousarray(f, dtype=np.int32)
            v.flags.writeable = False
            f.flags.writeable = False
            m = LinkMesh(m.link, v, f)
        meshes.append(m)
    return replace(robot, meshes=tuple(meshes)), [robot.meshes[i].link for i in best]


def plot(scaling: list[dict[str, Any]], phases: dict[str, dict[str, Any]], path: Path) -> None:
    """Time per stereo iteration against triangles (best and worst round), and the phases per resolution."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(13.5, 4.8))
    faces = [r["faces"] for r in scaling]
    best = [1000 / r["stereo_iterations_per_s"] for r in scaling]
    worst = [1000 / r["worst_round_stereo_iterations_per_s"] for r in scaling]
    ax0.plot(faces, best, "o-", label="best round")
    ax0.plot(faces, worst, "s--", label="worst round")
    for x, y in zip(faces, best, strict=True):
        ax0.annotate(f"{y:.1f} ms", (x, y), textcoords="offset points", xytext=(4, -12), fontsize=8)
    ax0.set_xlabel("triangles (real LBR Med 7; decimated / as is / subdivided)")
    ax0.set_ylabel("ms per stereo iteration (median frame / iters)")
    ax0.set_title("960x540, paper setting, static frame")
    ax0.set_ylim(bottom=0)
    ax0.grid(alpha=0.3)
    ax0.legend()

    labels = list(phases)
    bottom = np.zeros(len(labels))
    colours = plt.get_cmap("tab10")
    for k, (name, _) in enumerate(PHASES):
        if name in ("triangle_setup", "rasterise"):  # the z-buffer's, instead of the outline: its line below
            continue
        values = np.array([phases[r]["phases_ms"][name] for r in labels])
        ax1.bar(labels, values, bottom=bottom, label=name, color=colours(k))
        bottom += values
    for i, r in enumerate(labels):
        ax1.plot([i - 0.4, i + 0.4], [phases[r]["view_loss_ms"]] * 2, "k--", lw=1)
        ax1.plot([i - 0.4, i + 0.4], [phases[r]["view_loss_zbuffer_ms"]] * 2, "r:", lw=1.5)
    ax1.plot([], [], "k--", lw=1, label="one view_loss call")
    ax1.plot([], [], "r:", lw=1.5, label="the same with the z-buffer")
    ax1.set_ylabel("ms per view (median, one thread)")
    ax1.set_title(f"phases of one view, real Med 7 ({phases[labels[0]]['faces']} triangles)")
    ax1.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
