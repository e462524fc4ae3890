"""Benchmark ``rtd calibrate``: error of the static registration against the truth, with no prior pose.

Synthesises ``--kinds`` sequences (calibrate–move–calibrate, registered depth on) at ``--resolution``,
ingests them, and calibrates the static start and end (``--static-count`` frames each) from the depth topic
and from SGBM stereo depth. For each run: the translation / rotation error of ``T_cam_base`` against
``truth.parquet`` after the global start, after ICP and after the stereo refinement, the mean IoU per
view, and the timings. Synthetic depth is exact (the renderer's z-buffer), so the topic-depth ICP figure
is a best case; stereo depth (SGBM on the noisy rendered images) is the realistic one.

    .venv/bin/python bench/calibrate.py [--resolution 960x540] [--frames 60] [--static-count 6]
        [--kinds robot,camera] [--depths topic,stereo] [--work DIR] [--out bench/results/calibrate.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from robotrack_data.atomic import write_json_atomic  # noqa: E402
from robotrack_data.geometry import rotation_angle_deg  # noqa: E402
from robotrack_data.ingest import ingest_bag  # noqa: E402
from robotrack_data.robot import load_robot  # noqa: E402
from robotrack_data.sequence import Sequence  # noqa: E402
from robotrack_data.synth import SynthConfig, synthesize  # noqa: E402
from robotrack_data.tables import column_matrices, read_table  # noqa: E402
from tracking.calibrate import CalibrationConfig, calibrate_sequence, resolve_frames  # noqa: E402
from tracking.occluders import tag_plate  # noqa: E402


def errors(T: np.ndarray, T_true: np.ndarray) -> dict[str, float]:
    return {
        "trans_mm": round(float(np.linalg.norm(T[:3, 3] - T_true[:3, 3]) * 1000), 3),
        "rot_deg": round(float(rotation_angle_deg(T[:3, :3], T_true[:3, :3])), 4),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--resolution", default="960x540")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--static-count", type=int, default=6)
    ap.add_argument("--kinds", default="robot,camera")
    ap.add_argument("--depths", default="topic,stereo")
    ap.add_argument("--ends", default="start,end")
    ap.add_argument("--depth-weight", type=float, default=None, help="Override the refinement's depth weight.")
    ap.add_argument("--depth-term", default="auto", choices=["auto", "on", "off"])
    ap.add_argument("--no-plate", dest="plate", action="store_false", help="do not model the tag plate")
    ap.add_argument("--work", type=Path, default=None, help="Keep synthetic data here (reused when present).")
    ap.add_argument("--out", type=Path, default=REPO / "bench/results/calibrate.json")
    args = ap.parse_args()
    width, height = (int(x) for x in args.resolution.lower().split("x"))
    work = args.work or Path(tempfile.mkdtemp(prefix="rtd-bench-calibrate-"))
    robot = load_robot("med7")
    runs: list[dict[str, Any]] = []
    for seed, kind in enumerate(args.kinds.split(","), start=2):
        raw = work / f"{kind}_{width}x{height}_s{seed}"
        seqdir = work / "sequences" / raw.name
        if not (raw / "truth.parquet").is_file():
            synth_config = SynthConfig(frames=args.frames, width=width, height=height, seed=seed, kind=kind, depth=True)
            synthesize(raw, synth_config)
        if not (seqdir / "meta.json").is_file():
            ingest_bag(raw / raw.name, seqdir)
        seq = Sequence.open(seqdir)
        T_truth = column_matrices(read_table(raw / "truth.parquet", "truth"), "T_cam_base")
        for end in args.ends.split(","):
            frames = resolve_frames(end, len(seq), args.static_count)
            T_true = T_truth[frames[0]]
            assert all(np.allclose(T_truth[i], T_true) for i in frames), "frames are not static"
            for depth in args.depths.split(","):
                config = CalibrationConfig(depth=depth, depth_term=args.depth_term)  # type: ignore[arg-type]
                if args.depth_weight is not None and config.refine is not None:
                    config = replace(config, refine=replace(config.refine, depth_weight=args.depth_weight))
                t0 = time.perf_counter()
                meta = json.loads((raw / "synth.json").read_text())
                occluders = (tag_plate(np.array(meta["T_ee_tag"]), robot.ee_link),) if args.plate else ()
                res = calibrate_sequence(seq, raw / "masks", robot, frames, config, occluders=occluders)
                wall = time.perf_counter() - t0
                assert res.refined is not None
                run = {
                    "sequence": raw.name,
                    "kind": kind,
                    "end": end,
                    "frames": list(res.frames),
                    "depth": depth,
                    "tag_plate": args.plate,
                    "refinement_depth_term": res.depth_term_used,
                    "global_start": errors(res.T_cam_base_global, T_true),
                    "icp": errors(res.icp.T_cam_base, T_true),
                    "refined": errors(res.T_cam_base, T_true),
                    "icp_rmse_mm": round(res.icp.rmse_m * 1000, 3),
                    "icp_inlier_fraction": round(res.icp.inlier_fraction, 4),
                    "iou_start": [round(float(x), 4) for x in res.refined.iou_start.mean(axis=0)],
                    "iou_final": [round(float(x), 4) for x in res.refined.iou.mean(axis=0)],
                    "refine_steps": list(res.refined.steps),
                    "timings_s": {k: round(v, 2) for k, v in res.timings_s.items()},
                    "wall_s": round(wall, 2),
                }
                runs.append(run)
                print(json.dumps(run), flush=True)
    summary: dict[str, Any] = {}
    for depth in args.depths.split(","):
        sel = [r for r in runs if r["depth"] == depth]
        summary[depth] = {
            stage: {
                "max_trans_mm": max(r[stage]["trans_mm"] for r in sel),
                "max_rot_deg": max(r[stage]["rot_deg"] for r in sel),
                "mean_trans_mm": round(float(np.mean([r[stage]["trans_mm"] for r in sel])), 3),
                "mean_rot_deg": round(float(np.mean([r[stage]["rot_deg"] for r in sel])), 4),
            }
            for stage in ("global_start", "icp", "refined")
        }
        summary[depth]["median_wall_s"] = round(float(np.median([r["wall_s"] for r in sel])), 1)
    result = {
        "benchmark": "calibrate",
        "cpu_count": os.cpu_count(),
        "resolution": f"{width}x{height}",
        "frames": args.frames,
        "static_count": args.static_count,
        "depth_term": args.depth_term,
        "robot": "med7-builtin",
        "prior_pose": None,
        "note": "synthetic depth topic is exact; stereo depth is SGBM on the rendered noisy images; masks are "
        "the synthetic noisy segmentations; the machine's 2 cores were shared with other jobs (timings are upper "
        "bounds)",
        "criterion": {"trans_mm": 5.0, "rot_deg": 0.3},
        "summary": summary,
        "runs": runs,
    }
    write_json_atomic(args.out, result)
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
