"""Benchmark of the CPU differentiable silhouette renderer + Tversky loss (one stereo tracker iteration).

Places the robot about 1.6 m in front of a ZED-2i-like stereo pair (``look_at`` from 1.6 m at 0.65 m height to
the robot's middle), renders both views with :func:`tracking.silhouette.render_silhouette`, evaluates the Tversky
loss against a segmentation (the hard silhouette of a slightly perturbed pose) and back-propagates to a 6-DoF
pose increment. Times, after a JIT warm-up, the median of ``--repeats`` runs of:

* ``stereo_fwd_bwd_ms``: the end-to-end stereo iteration (both views, forward + backward);
* a per-view breakdown: ``pose_ms`` (se3_exp + transform in torch), ``rasterise_ms`` (numba z-buffer),
  ``boundary_ms`` (boundary pixel pairs), ``antialias_ms`` (projection + edge crossings),
  ``loss_ms`` (Tversky forward), ``backward_ms`` (loss + antialias + projection backward).

``iterations_per_s = 1000 / stereo_fwd_bwd_ms``. Robots: the built-in Med 7 and, when present, the real
LBR Med 7 (``$RTD_MED7_DIR/lbr_med7.urdf``). Writes ``bench/results/silhouette.json`` and prints a table.

Usage: ``python bench/silhouette.py [--out bench/results/silhouette.json] [--repeats N] [--threads T]``
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numba
import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from robotrack_data.camera import zed2i_like  # noqa: E402
from robotrack_data.geometry.se3_torch import se3_exp  # noqa: E402
from robotrack_data.robot import load_robot  # noqa: E402
from robotrack_data.synth.motion import look_at  # noqa: E402
from tracking import _edges  # noqa: E402
from tracking.losses import tversky_loss  # noqa: E402
from tracking.silhouette import (  # noqa: E402
    antialias,
    coverage,
    mesh_roi,
    neighbours,
    project_torch,
    render_silhouette,
    shift_intrinsics,
)

RESOLUTIONS = ((960, 540), (1920, 1080))
REAL_URDF = Path(os.environ.get("RTD_MED7_DIR", REPO.parent / "shared/robots/lbr_med7")) / "lbr_med7.urdf"
Q = np.array([0.4, 0.5, 0.0, -1.1, 0.0, 0.9, 0.0])


def _scene(robot: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Base-frame vertices (V, 3), faces (F, 3) int64 and T_cam_base (4, 4) with the robot ~1.6 m away."""
    pm = robot.posed_mesh(Q)
    centre = 0.5 * (pm.vertices.min(axis=0) + pm.vertices.max(axis=0))
    eye = centre + np.array([1.6 * np.cos(0.5), 1.6 * np.sin(0.5), 0.0])
    eye[2] = 0.65
    T_base_cam = look_at(eye, centre)
    return pm.vertices, pm.faces.astype(np.int64), np.linalg.inv(T_base_cam)


def _posed(xi: torch.Tensor, T_cam_base: torch.Tensor, p_base: torch.Tensor) -> torch.Tensor:
    return _apply(se3_exp(xi) @ T_cam_base, p_base)


def _apply(T: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """``(V, 3)`` points ``p`` mapped by the ``(4, 4)`` transform ``T``."""
    return p @ T[:3, :3].T + T[:3, 3]


def _median_ms(fn: Any, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1000.0 * float(np.median(times))


def bench_robot(robot: Any, width: int, height: int, repeats: int, threads: int, use_roi: bool) -> dict[str, Any]:
    """Time one stereo iteration and its per-view stages for one robot and resolution.

    ``use_roi``: the tracker's mode: render only :func:`mesh_roi` of each view and cull back faces (the loss
    is unchanged; ``culled_mask_identical`` checks the culled coverage against the unculled one).
    """
    rig = zed2i_like(width, height)
    K = rig.left.K
    p_base_np, faces, T_cam_base_np = _scene(robot)
    topo = neighbours(faces)
    p_base = torch.as_tensor(p_base_np)
    views = [torch.as_tensor(T_cam_base_np), torch.as_tensor(rig.T_right_left @ T_cam_base_np)]
    xi_seg = torch.tensor([0.004, -0.003, 0.002, 0.01, -0.008, 0.006], dtype=torch.float64)
    segs = []
    for T in views:
        v = _posed(xi_seg, T, p_base).numpy()
        segs.append(torch.as_tensor((coverage(v, faces, K, width, height) >= 0).astype(np.float64)))

    seg_sums = [float(seg.sum()) for seg in segs]

    def iteration() -> float:
        xi = torch.zeros(6, dtype=torch.float64, requires_grad=True)
        T_inc = se3_exp(xi)  # the pose increment, shared by both views
        loss = 0.0
        for T, seg, seg_sum in zip(views, segs, seg_sums, strict=True):
            verts = _apply(T_inc @ T, p_base)
            roi = mesh_roi(verts, K, width, height) if use_roi else None
            mask = render_silhouette(verts, topo, K, width, height, roi=roi, n_threads=threads, cull_backfaces=use_roi)
            if roi is not None:
                seg = seg[roi.v0 : roi.v0 + roi.height, roi.u0 : roi.u0 + roi.width]
            loss = loss + tversky_loss(mask, seg, seg_sum=seg_sum)
        loss.backward()
        return float(loss.detach())

    for _ in range(2):
        iteration()
    total = _median_ms(iteration, repeats)

    # per-view breakdown (left view), each stage timed on its own
    T, seg = views[0], segs[0]
    xi0 = torch.zeros(6, dtype=torch.float64)
    verts = _posed(xi0, T, p_base)
    verts_np = verts.numpy()
    roi = mesh_roi(verts, K, width, height) if use_roi else None
    if roi is not None:
        seg = seg[roi.v0 : roi.v0 + roi.height, roi.u0 : roi.u0 + roi.width]
        K = shift_intrinsics(K, roi.u0, roi.v0)
        width, height = roi.width, roi.height
    roi_px = width * height
    cull = use_roi
    fid = coverage(verts_np, faces, K, width, height, n_threads=threads, cull_backfaces=cull)
    cull_exact = bool(np.array_equal(fid >= 0, coverage(verts_np, faces, K, width, height) >= 0))
    covered = fid >= 0
    pairs = _edges.boundary_pairs(covered)
    nbr = topo.nbr
    usable = verts_np[:, 2] >= 1e-3

    def stage_backward() -> None:
        xi = torch.zeros(6, dtype=torch.float64, requires_grad=True)
        v = _posed(xi, T, p_base)
        m = antialias(project_torch(v, K), fid, faces, nbr, usable)
        tversky_loss(m, seg).backward()

    def fwd_only() -> None:
        xi = torch.zeros(6, dtype=torch.float64, requires_grad=True)
        v = _posed(xi, T, p_base)
        tversky_loss(antialias(project_torch(v, K), fid, faces, nbr, usable), seg)

    stages = {
        "pose_ms": _median_ms(
            lambda: _posed(torch.zeros(6, dtype=torch.float64, requires_grad=True), T, p_base), repeats
        ),
        "rasterise_ms": _median_ms(
            lambda: coverage(verts_np, faces, K, width, height, n_threads=threads, cull_backfaces=cull), repeats
        ),
        "boundary_ms": _median_ms(lambda: _edges.boundary_pairs(covered), repeats),
        "antialias_ms": _median_ms(lambda: antialias(project_torch(verts, K), fid, faces, nbr, usable), repeats),
        "loss_ms": _median_ms(
            lambda: tversky_loss(antialias(project_torch(verts, K), fid, faces, nbr, usable), seg), repeats
        ),
    }
    stages["loss_ms"] -= stages["antialias_ms"]
    stages["backward_ms"] = _median_ms(stage_backward, repeats) - _median_ms(fwd_only, repeats)
    return {
        "robot": robot.name,
        "faces": int(faces.shape[0]),
        "width": rig.left.width,
        "height": rig.left.height,
        "roi": use_roi,
        "roi_px": roi_px,
        "cull_backfaces": cull,
        "culled_mask_identical": cull_exact,
        "covered_px": int(covered.sum()),
        "boundary_pairs": int(pairs.shape[0]),
        "stereo_fwd_bwd_ms": round(total, 3),
        "iterations_per_s": round(1000.0 / total, 1),
        "per_view": {k: round(max(v, 0.0), 3) for k, v in stages.items()},
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=REPO / "bench/results/silhouette.json")
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--threads", type=int, default=numba.get_num_threads(), help="rasteriser row bands")
    parser.add_argument("--torch-threads", type=int, default=1, help="torch intra-op threads")
    args = parser.parse_args(argv)
    # the torch ops here are small (V vertices, ROI pixels); a second torch thread only competes with the
    # rasteriser's numba threads (measured: 11.3 vs 13.5 ms per stereo iteration at 1080p, 2 cores)
    torch.set_num_threads(args.torch_threads)
    robots = [load_robot("med7")]
    skipped = None
    if REAL_URDF.is_file():
        robots.append(load_robot(REAL_URDF))
    else:
        skipped = f"real LBR Med 7 not found at {REAL_URDF}"
    rows = [
        bench_robot(r, w, h, args.repeats, args.threads, use_roi)
        for r in robots
        for (w, h) in RESOLUTIONS
        for use_roi in (False, True)
    ]
    report = {
        "what": "stereo render_silhouette + Tversky, forward + backward to a 6-DoF pose increment, CPU",
        "cpu_threads": numba.get_num_threads(),
        "raster_threads": args.threads,
        "torch_threads": torch.get_num_threads(),
        "repeats": args.repeats,
        "target_iterations_per_s_1080p": 100,
        "real_med7_skipped": skipped,
        "results": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_name(f".{args.out.name}.partial")
    tmp.write_text(json.dumps(report, indent=2) + "\n")
    tmp.replace(args.out)
    head = f"{'robot':<10}{'faces':>7}{'size':>11}{'roi px':>9}{'bnd pairs':>10}{'stereo ms':>10}{'it/s':>7}"
    stage_names = list(rows[0]["per_view"]) if rows else []
    print(head + "".join(f"{s.replace('_ms', ''):>10}" for s in stage_names) + "   (per-view stage ms)")
    for r in rows:
        line = f"{r['robot'][:9]:<10}{r['faces']:>7}{r['width']:>6}x{r['height']:<4}{r['roi_px']:>9}"
        line += f"{r['boundary_pairs']:>10}"
        line += f"{r['stereo_fwd_bwd_ms']:>10.2f}{r['iterations_per_s']:>7.1f}"
        print(line + "".join(f"{r['per_view'][s]:>10.2f}" for s in stage_names))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
