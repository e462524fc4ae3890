"""Benchmark of robotrack_data.render on the real LBR Med 7 collision meshes.

Loads ``link_{0..7}.stl`` (modelled in the robot's zero-pose base frame, z up), places the robot
about 1.6 m in front of a pinhole camera (fx = fy = 1067 * W / 1920, principal point at the image
centre) and times rasterisation and flat Lambert shading at 960x540 and 1920x1080, after one JIT
warm-up call. Writes a JSON report; exits 0 with ``{"skipped": reason}`` if the meshes are absent.

Usage: ``python bench/render.py [--out bench/results/render.json] [--repeats N]``
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
import time
from pathlib import Path
from types import ModuleType

import numba
import numpy as np

REPO = Path(__file__).resolve().parents[1]
DEFAULT_MESHES = Path(os.environ.get("RTD_MED7_DIR", REPO.parent / "shared/robots/lbr_med7")) / "meshes/collision"
RESOLUTIONS = ((960, 540), (1920, 1080))
CAMERA_DISTANCE_M = 1.6
CAMERA_HEIGHT_M = 0.65
ROBOT_YAW_RAD = np.deg2rad(30.0)
LIGHT_DIR_CAM = np.array([0.3, -0.6, -1.0])


def _render_module() -> ModuleType:
    """Import ``robotrack_data.render``, from this checkout if the package is not installed."""
    try:
        return importlib.import_module("robotrack_data.render")
    except ModuleNotFoundError:
        sys.path.insert(0, str(REPO))
        return importlib.import_module("robotrack_data.render")


def load_robot(mesh_dir: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Concatenate the link meshes: ``(V, 3)`` base-frame vertices, ``(F, 3)`` faces, ``(F,)`` link ids."""
    import trimesh

    verts, faces, labels, offset = [], [], [], 0
    for link in range(8):
        mesh = trimesh.load(mesh_dir / f"link_{link}.stl", force="mesh")
        verts.append(np.asarray(mesh.vertices, dtype=np.float64))
        faces.append(np.asarray(mesh.faces, dtype=np.int64) + offset)
        labels.append(np.full(len(mesh.faces), link, dtype=np.int64))
        offset += len(mesh.vertices)
    return np.concatenate(verts), np.concatenate(faces), np.concatenate(labels)


def base_to_camera(verts_base: np.ndarray) -> np.ndarray:
    """Robot base frame (z up) -> OpenCV camera frame: camera 1.6 m away, looking at the robot."""
    c, s = np.cos(ROBOT_YAW_RAD), np.sin(ROBOT_YAW_RAD)
    yaw = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    # camera axes in the base frame: x_cam = -y_base, y_cam = -z_base, z_cam = +x_base
    R_cam_base = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    camera_in_base = np.array([-CAMERA_DISTANCE_M, 0.0, CAMERA_HEIGHT_M])
    return (verts_base @ yaw.T - camera_in_base) @ R_cam_base.T


def intrinsics(width: int, height: int) -> np.ndarray:
    f = 1067.0 * width / 1920.0
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


def _times_ms(fn, repeats: int) -> np.ndarray:
    out = np.empty(repeats)
    for i in range(repeats):
        t0 = time.perf_counter()
        fn()
        out[i] = (time.perf_counter() - t0) * 1e3
    return out


def _stats(samples: np.ndarray) -> dict[str, float]:
    return {
        "median": round(float(np.median(samples)), 3),
        "p90": round(float(np.percentile(samples, 90)), 3),
        "min": round(float(samples.min()), 3),
    }


def bench_resolution(
    render: ModuleType,
    verts_cam: np.ndarray,
    faces: np.ndarray,
    labels: np.ndarray,
    width: int,
    height: int,
    repeats: int,
) -> dict:
    """Time rasterisation (serial and parallel), shading and label maps at one resolution."""
    K = intrinsics(width, height)
    normals = render.face_normals(verts_cam, faces)
    albedo = np.full((len(faces), 3), 0.7)
    t0 = time.perf_counter()
    raster = render.rasterize(verts_cam, faces, K, width, height)  # JIT warm-up
    warmup_s = time.perf_counter() - t0
    render.shade_lambert(raster, normals, albedo, LIGHT_DIR_CAM)
    render.label_map(raster, labels)
    n_par = numba.get_num_threads()
    render.rasterize(verts_cam, faces, K, width, height, n_threads=n_par)
    raster_ms = _times_ms(lambda: render.rasterize(verts_cam, faces, K, width, height), repeats)
    par_ms = _times_ms(lambda: render.rasterize(verts_cam, faces, K, width, height, n_threads=n_par), repeats)
    shade_ms = _times_ms(lambda: render.shade_lambert(raster, normals, albedo, LIGHT_DIR_CAM), repeats)
    label_ms = _times_ms(lambda: render.label_map(raster, labels), repeats)
    covered = int((raster.face_id >= 0).sum())
    frame_ms = float(np.median(raster_ms) + np.median(shade_ms))
    return {
        "width": width,
        "height": height,
        "covered_pixels": covered,
        "first_call_s": round(warmup_s, 3),
        "rasterize_ms": _stats(raster_ms),
        "rasterize_parallel_ms": {**_stats(par_ms), "n_threads": n_par},
        "shading_ms": _stats(shade_ms),
        "label_map_ms": _stats(label_ms),
        "rasterize_fps": round(1e3 / float(np.median(raster_ms)), 1),
        "frames_per_s": round(1e3 / frame_ms, 1),  # rasterize + shade_lambert, serial
    }


def _summary_line(r: dict, triangles: int) -> str:
    ras, par, shade = r["rasterize_ms"], r["rasterize_parallel_ms"], r["shading_ms"]
    return (
        f"{r['width']}x{r['height']}: {triangles} tris, rasterize {ras['median']:.2f} ms "
        f"(p90 {ras['p90']:.2f}; {par['n_threads']} threads {par['median']:.2f}), "
        f"shade {shade['median']:.2f} ms, {r['frames_per_s']:.1f} frames/s, "
        f"{r['covered_pixels']} px covered"
    )


def write_json(path: Path, payload: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload, indent=2) + "\n")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "render.json")
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--mesh-dir", type=Path, default=DEFAULT_MESHES)
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error("--repeats must be >= 1")
    missing = [i for i in range(8) if not (args.mesh_dir / f"link_{i}.stl").is_file()]
    if missing:
        reason = f"robot meshes not found: {args.mesh_dir}/link_{{{','.join(map(str, missing))}}}.stl"
        print(f"render bench skipped: {reason}")
        write_json(args.out, {"skipped": reason})
        return 0
    render = _render_module()
    verts_base, faces, labels = load_robot(args.mesh_dir)
    verts_cam = base_to_camera(verts_base)
    results = [bench_resolution(render, verts_cam, faces, labels, w, h, args.repeats) for w, h in RESOLUTIONS]
    payload = {
        "triangles": len(faces),
        "vertices": len(verts_cam),
        "camera_distance_m": CAMERA_DISTANCE_M,
        "depth_range_m": [round(float(verts_cam[:, 2].min()), 3), round(float(verts_cam[:, 2].max()), 3)],
        "repeats": args.repeats,
        "numba_version": numba.__version__,
        "numpy_version": np.__version__,
        "cpu_count": os.cpu_count(),
        "numba_threads": numba.get_num_threads(),
        "threading_layer": numba.threading_layer(),
        "resolutions": {f"{r['width']}x{r['height']}": r for r in results},
    }
    write_json(args.out, payload)
    for r in results:
        print(_summary_line(r, len(faces)))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
