"""Benchmark the stereo tracker (work in progress towards `rtd track`): accuracy per mode and speed.

Synthesises sequences (robot and camera motion, calibrate–move–calibrate), tracks them with their NOISY
masks from a start perturbed by 1 cm / 0.5° from the truth, in the modes adaptive, fixed and
fixed-aggressive, and reports translation / rotation error of T_cam_base against the truth (mean over all
frames, and at the final static frame), ms per frame and stereo iterations/s (the built-in Med 7).

    .venv/bin/python bench/track.py [--resolution 480x270] [--frames 24] [--out bench/results/track.json]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from robotrack_data.camera import zed2i_like
from robotrack_data.geometry import axis_angle_to_matrix, make_T, rotation_angle_deg
from robotrack_data.robot import load_robot
from robotrack_data.synth import SynthConfig, synthesize
from robotrack_data.tables import column_matrices, read_table
from tracking.tracker import StereoTracker, TrackerConfig

MODES = ("adaptive", "fixed", "fixed-aggressive")


def perturbed(T: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    d = rng.normal(size=3)
    axis = rng.normal(size=3)
    R = axis_angle_to_matrix(np.deg2rad(0.5) * axis / np.linalg.norm(axis))
    return make_T(R, 0.01 * d / np.linalg.norm(d)) @ T


def run(
    seq: Path,
    mode: str,
    width: int,
    height: int,
    iters: int,
    *,
    alpha: float = 0.7,
    beta: float = 0.3,
    clean: bool = False,
) -> dict[str, float]:
    meta = json.loads((seq / "synth.json").read_text())
    T_true = column_matrices(read_table(seq / "truth.parquet", "truth"), "T_cam_base")
    q = np.array(meta["joint_positions_rad"])
    tracker = StereoTracker(
        load_robot("med7"),
        zed2i_like(width, height),
        perturbed(T_true[0], np.random.default_rng(0)),
        TrackerConfig(iters=iters, mode=mode, alpha=alpha, beta=beta),
    )
    trans, rot, ms, dz = [], [], [], []
    for i, T in enumerate(T_true):
        folder = "silhouettes" if clean else "masks"
        segs = [cv2.imread(str(seq / folder / v / f"{i:06d}.png"), cv2.IMREAD_GRAYSCALE) for v in ("left", "right")]
        segs = [(s > 0).astype(np.float64) if clean else s / 255.0 for s in segs]
        r = tracker.step(segs[0], segs[1], q)
        trans.append(np.linalg.norm(r.T_cam_base[:3, 3] - T[:3, 3]))
        dz.append(r.T_cam_base[2, 3] - T[2, 3])
        rot.append(rotation_angle_deg(r.T_cam_base[:3, :3], T[:3, :3]))
        ms.append(r.ms)
    steady_ms = float(np.median(ms[1:]))
    return {
        "mean_trans_cm": round(100 * float(np.mean(trans)), 3),
        "final_trans_cm": round(100 * trans[-1], 3),
        "mean_rot_deg": round(float(np.mean(rot)), 3),
        "mean_depth_bias_cm": round(100 * float(np.mean(dz)), 3),
        "final_rot_deg": round(float(rot[-1]), 3),
        "ms_per_frame_median": round(steady_ms, 2),
        "stereo_iterations_per_s": round(1000 * iters / steady_ms, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolution", default="480x270")
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--iters", type=int, default=5)
    parser.add_argument("--modes", default=",".join(MODES))
    parser.add_argument("--kinds", default="robot,camera")
    parser.add_argument("--alpha", type=float, default=0.7, help="Tversky weight of false positives")
    parser.add_argument("--beta", type=float, default=0.3, help="Tversky weight of false negatives")
    parser.add_argument("--clean", action="store_true", help="track the exact silhouettes instead of the noisy masks")
    parser.add_argument("--out", type=Path, default=Path("bench/results/track.json"))
    args = parser.parse_args()
    width, height = (int(x) for x in args.resolution.split("x"))
    results: dict[str, object] = {
        "benchmark": "track",
        "cpu_count": os.cpu_count(),
        "resolution": args.resolution,
        "frames": args.frames,
        "iters": args.iters,
        "robot": "med7-builtin",
        "runs": {},
    }
    with tempfile.TemporaryDirectory() as tmp:
        for kind, seed in (("robot", 2), ("camera", 3)):
            if kind not in args.kinds.split(","):
                continue
            seq = Path(tmp) / kind
            synthesize(seq, SynthConfig(frames=args.frames, width=width, height=height, seed=seed, kind=kind))
            for mode in args.modes.split(","):
                t0 = time.perf_counter()
                r = run(seq, mode, width, height, args.iters, alpha=args.alpha, beta=args.beta, clean=args.clean)
                r["seconds"] = round(time.perf_counter() - t0, 2)
                results["runs"][f"{kind}/{mode}"] = r  # type: ignore[index]
                print(
                    f"{kind:6s} {mode:16s} mean {r['mean_trans_cm']:.2f} cm, final {r['final_trans_cm']:.2f} cm, "
                    f"{r['mean_rot_deg']:.2f}°, depth bias {r['mean_depth_bias_cm']:+.2f} cm, "
                    f"{r['ms_per_frame_median']:.0f} ms/frame, "
                    f"{r['stereo_iterations_per_s']} it/s"
                )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
