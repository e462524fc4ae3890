"""Benchmark ``rtd synth``: frames/s at 960x540 and 1920x1080, built-in Med 7 and real Med 7 meshes.

Writes JSON (default ``bench/results/synth.json``). Steady-state frames/s is measured between the
first and the last frame's progress callback (robot loading, scene set-up and JIT warm-up excluded);
total seconds include everything.

    .venv/bin/python bench/synth.py [--frames 12] [--out bench/results/synth.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import numba

from robotrack_data import __version__
from robotrack_data.robot import load_robot
from robotrack_data.synth import SynthConfig, synthesize

MED7_URDF = (
    Path(os.environ.get("RTD_MED7_DIR", Path(__file__).resolve().parents[2] / "shared/robots/lbr_med7"))
    / "lbr_med7.urdf"
)


def run(robot: str, width: int, height: int, frames: int, workdir: Path) -> dict[str, float]:
    stamps: list[float] = []
    config = SynthConfig(frames=frames, width=width, height=height, seed=0, robot=robot)
    t0 = time.perf_counter()
    result = synthesize(
        workdir / f"seq_{width}", config, force=True, progress=lambda done, total: stamps.append(time.perf_counter())
    )
    total = time.perf_counter() - t0
    bag_bytes = sum(p.stat().st_size for p in result.bag_path.rglob("*") if p.is_file())
    shutil.rmtree(result.out_dir)
    steady = (len(stamps) - 1) / (stamps[-1] - stamps[0])
    return {
        "frames": frames,
        "total_s": round(total, 3),
        "steady_frames_per_s": round(steady, 3),
        "ms_per_frame": round(1000 / steady, 1),
        "bag_mb": round(bag_bytes / 1e6, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=12)
    parser.add_argument("--out", type=Path, default=Path("bench/results/synth.json"))
    args = parser.parse_args()
    robots = {"med7-builtin": "med7"}
    if MED7_URDF.is_file():
        robots["med7-real"] = str(MED7_URDF)
    results: dict[str, object] = {
        "benchmark": "synth",
        "rtd_version": __version__,
        "cpu_count": os.cpu_count(),
        "numba_threads": numba.get_num_threads(),
        "python": platform.python_version(),
        "runs": {},
    }
    with tempfile.TemporaryDirectory() as tmp:
        synthesize(Path(tmp) / "warmup", SynthConfig(frames=8, width=160, height=90))  # JIT warm-up
        for label, robot in robots.items():
            faces = load_robot(robot).n_faces
            for width, height in ((960, 540), (1920, 1080)):
                r = run(robot, width, height, args.frames, Path(tmp))
                r["robot_triangles"] = faces
                results["runs"][f"{label}@{width}x{height}"] = r  # type: ignore[index]
                print(
                    f"{label:13s} {width}x{height}: {r['steady_frames_per_s']:.2f} frames/s "
                    f"({r['ms_per_frame']} ms/frame, {faces} robot triangles)"
                )
    if not MED7_URDF.is_file():
        results["note"] = f"real Med 7 not found at {MED7_URDF}; only the built-in model was measured"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
