"""Benchmark ``rtd score`` at the paper's dataset size: 27,460 frames must score in under 2 s.

On synthetic arrays of ``--frames`` frames (random Med 7 joint vectors within limits, a tracker pose near a
base pose, reference tag poses with millimetre noise, 5 % invalid frames) this times

* ``fk_batched``: :meth:`RobotModel.T_base_ee` on all joint vectors in one batched call (built-in med7);
* ``frame_errors``: tracker-implied tag positions, signed errors and pose errors against a truth;
* ``statistics``: :func:`position_stats` of one run plus forward / reverse / combined statistics
  (:func:`direction_stats`, the frames split in half);
* ``errors_table``: building the validated ``errors`` table (what ``errors.parquet`` holds);

and, for comparison, the per-frame FK loop of ``reference.mount.sequence_T_base_ee`` on 2,000 frames. Each
timing is the best of ``--repeats`` runs (the machine may be shared).

    .venv/bin/python bench/score.py [--frames 27460] [--repeats 3] [--out bench/results/score.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from robotrack_data import __version__
from robotrack_data.geometry import make_T, quat_to_matrix
from robotrack_data.robot import load_robot
from robotrack_data.score import direction_stats, frame_errors, position_stats
from robotrack_data.tables import build_table

BUDGET_S = 2.0


def best_of(repeats: int, fn: Callable[[], Any]) -> tuple[float, Any]:
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def random_rotations(rng: np.random.Generator, n: int, deg: float) -> np.ndarray:
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    half = np.radians(rng.normal(scale=deg, size=n)) / 2
    return quat_to_matrix(np.concatenate([axis * np.sin(half)[:, None], np.cos(half)[:, None]], axis=1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=27_460)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "score.json")
    args = parser.parse_args()
    n = args.frames
    rng = np.random.default_rng(0)
    robot = load_robot("med7")
    lo, hi = robot.joint_limits[:, 0], robot.joint_limits[:, 1]
    q = lo + (hi - lo) * rng.uniform(0.1, 0.9, size=(n, robot.n_joints))

    t_fk, T_base_ee = best_of(args.repeats, lambda: robot.T_base_ee(q))
    m = min(n, 2000)
    t_loop, _ = best_of(1, lambda: np.stack([robot.T_base_ee(q[i]) for i in range(m)]))

    T0 = make_T(quat_to_matrix(np.array([0.7, -0.1, 0.1, 0.7])), [0.1, 0.3, 1.8])
    T_truth = np.tile(T0, (n, 1, 1))
    T_cam_base = T_truth.copy()
    T_cam_base[:, :3, :3] = random_rotations(rng, n, 0.5) @ T_truth[:, :3, :3]
    T_cam_base[:, :3, 3] += rng.normal(scale=0.01, size=(n, 3))
    T_ee_tag = make_T(np.eye(3), [0.0, 0.0, 0.05])
    T_cam_tag = T_truth @ T_base_ee @ T_ee_tag
    T_cam_tag[:, :3, 3] += rng.normal(scale=0.002, size=(n, 3))
    valid = rng.uniform(size=n) > 0.05
    frame_index = np.arange(n, dtype=np.int64)
    stamps = frame_index * 33_333_333

    def errors():
        return frame_errors(frame_index, stamps, T_cam_base, T_base_ee, T_ee_tag, T_cam_tag, valid, T_truth)

    t_err, fe = best_of(args.repeats, errors)

    def stats():
        e = fe.err[fe.valid]
        return position_stats(e), direction_stats([e[: len(e) // 2]], [e[len(e) // 2 :]])

    t_stats, (summary, _) = best_of(args.repeats, stats)
    t_table, _ = best_of(args.repeats, lambda: build_table("errors", fe.columns()))

    total = t_fk + t_err + t_stats + t_table
    result = {
        "benchmark": "score",
        "rtd_version": __version__,
        "frames": n,
        "valid_frames": int(valid.sum()),
        "repeats": args.repeats,
        "seconds": {
            "fk_batched": t_fk,
            "frame_errors": t_err,
            "statistics": t_stats,
            "errors_table": t_table,
            "total": total,
        },
        "fk_per_frame_loop": {"frames": m, "seconds": t_loop, "extrapolated_seconds": t_loop * n / m},
        "budget_s": BUDGET_S,
        "within_budget": total < BUDGET_S,
        "check_mean_3d_cm": summary["err_3d"]["mean_cm"],
        "machine": {"platform": platform.platform(), "python": platform.python_version(), "cpus": os.cpu_count()},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result["seconds"], indent=2), "within budget:", result["within_budget"])


if __name__ == "__main__":
    main()
