"""Benchmark ``rtd calibrate``: error of the static registration against the truth, with no prior pose.

``--part bias`` (the default): the real LBR Med 7 mesh (``--urdf``, 73k triangles) at ``--resolution``
960x540, SGBM stereo depth, and masks with a segmenter's faults: a systematic edge bias of +0.75 and
-0.75 px, the ``hard`` preset (an edge bias drawn in -1..1 px at half resolution, thin false positives,
flicker) and flicker alone (``--temporal-coherence 0.3``). For each sequence the static start and end
(``--static-count`` frames each) are calibrated with each of ``--refiners`` (``contour``: the default joint
pose + edge-bias refinement; ``torch+contour``, ``torch``: the differentiable-rendering refinement before
it, or alone with the bias off, as before); reported: the translation / rotation error of ``T_cam_base``
against ``truth.parquet`` after ICP and after the refinement, the estimated against the true edge bias (px at
the render resolution: synth.json's ``mask_edge_bias_px`` is in px of the masks' resolution), the IoU, the
timings, and the stillness check's numbers (the static frames must pass). Then the stillness check on
moved frames: (a) calibrating from the last static frame and the first frame after it where the truth has
the base moved by at least 1 cm (the synthetic motion's direction, reported in the left camera frame), and
(b) the last static frames with one frame's masks and left image moved as a 1 cm base move sideways (a shift
of ``fx · 1 cm / z``) or towards the camera (a scale of ``z / (z - 1 cm)`` about the outline's centre) would
move them: is each refused?

``--part basic``: the built-in robot, ``--kinds`` sequences (registered depth on), topic and stereo depth,
default masks: the errors after the global start, ICP and the refinement.

    .venv/bin/python bench/calibrate.py [--part bias] [--urdf ../shared/robots/lbr_med7/lbr_med7.urdf]
        [--resolution 960x540] [--frames 24] [--static-count 4] [--refiners contour] [--work DIR]
        [--out bench/results/calibrate_bias.json]
    .venv/bin/python bench/calibrate.py --part basic [--resolution 960x540] [--frames 60] [--static-count 6]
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
from robotrack_data.masks import open_masks  # noqa: E402
from robotrack_data.robot import load_robot  # noqa: E402
from robotrack_data.sequence import Sequence  # noqa: E402
from robotrack_data.synth import SynthConfig, synthesize  # noqa: E402
from robotrack_data.tables import column_matrices, read_table  # noqa: E402
from tracking.calibrate import (  # noqa: E402
    CalibrationConfig,
    CalibrationError,
    RefineOptions,
    calibrate_sequence,
    check_stillness,
    refine_static,
    resolve_frames,
)
from tracking.occluders import tag_plate  # noqa: E402

#: --part bias: name -> rtd synth mask options (besides the resolution and seed)
BIAS_SEQUENCES = {
    "bias+0.75": {"edge_bias_px": (0.75, 0.75)},
    "bias-0.75": {"edge_bias_px": (-0.75, -0.75)},
    "hard": {"preset": "hard"},
    "flicker0.3": {"temporal_coherence": 0.3},
}
REFINERS = ("contour", "torch+contour", "torch")


def errors(T: np.ndarray, T_true: np.ndarray) -> dict[str, float]:
    return {
        "trans_mm": round(float(np.linalg.norm(T[:3, 3] - T_true[:3, 3]) * 1000), 3),
        "rot_deg": round(float(rotation_angle_deg(T[:3, :3], T_true[:3, :3])), 4),
    }


def basic(args: argparse.Namespace) -> None:
    """``--part basic``: the built-in robot, topic and stereo depth, default masks."""
    args.frames = args.frames or 60
    args.static_count = args.static_count or 6
    args.out = args.out or REPO / "bench/results/calibrate.json"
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
                if args.refiners != "contour":  # the refinement of the first refiner named
                    config = _refiner_config(config, args.refiners.split(",")[0])
                if args.depth_weight is not None and config.refine is not None:
                    config = replace(config, refine=replace(config.refine, depth_weight=args.depth_weight))
                t0 = time.perf_counter()
                meta = json.loads((raw / "synth.json").read_text())
                occluders = (tag_plate(np.array(meta["T_ee_tag"]), robot.ee_link),) if args.plate else ()
                res = calibrate_sequence(seq, raw / "masks", robot, frames, config, occluders=occluders)
                wall = time.perf_counter() - t0
                assert res.refinement is not None and res.refinement.iou is not None
                iou_start = res.refined.iou_start if res.refined is not None else res.refinement.contour.iou_start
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
                    "edge_bias_px": None if res.edge_bias_px is None else round(res.edge_bias_px, 3),
                    "iou_start": [round(float(x), 4) for x in iou_start.mean(axis=0)],
                    "iou_final": [round(float(x), 4) for x in res.refinement.iou.mean(axis=0)],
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
        "refiner": args.refiners.split(",")[0],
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


def _refiner_config(config: CalibrationConfig, refiner: str) -> CalibrationConfig:
    """``config`` with the refinement stages of ``refiner`` (the torch stage alone fits the masks as they are)."""
    if refiner not in REFINERS:
        raise SystemExit(f"unknown refiner {refiner!r}; use {', '.join(REFINERS)}")
    torch_stage = RefineOptions() if "torch" in refiner else None
    contour = config.contour if "contour" in refiner else None
    bias = config.edge_bias if contour is not None else "off"
    return replace(config, refine=torch_stage, contour=contour, edge_bias=bias)


def _synthesize_bias_sequences(args: argparse.Namespace, work: Path, width: int, height: int) -> list[tuple]:
    """``(name, raw folder, sequence folder)`` of the ``--part bias`` sequences (made once, kept in ``work``)."""
    from robotrack_data.synth import mask_preset

    out = []
    for seed, (name, spec) in enumerate(BIAS_SEQUENCES.items(), start=11):
        raw = work / f"{name}_{width}x{height}_s{seed}"
        seqdir = work / "sequences" / raw.name
        if not (raw / "truth.parquet").is_file():
            options = {k: v for k, v in spec.items() if k != "preset"}
            mask = mask_preset(spec.get("preset", "default"), (width, height), **options)
            config = SynthConfig(frames=args.frames, width=width, height=height, seed=seed, robot=args.urdf, mask=mask)
            synthesize(raw, config)
        if not (seqdir / "meta.json").is_file():
            ingest_bag(raw / raw.name, seqdir)
        out.append((name, raw, seqdir))
    return out


def _true_bias_px(meta: dict[str, Any], width: int) -> float:
    """synth.json's edge bias (px of the masks' resolution) in px of the images (the render resolution)."""
    mask_width = (meta.get("mask_resolution") or [width])[0]
    return float(meta["mask_edge_bias_px"]) * width / mask_width


def _stillness_row(still: Any) -> dict[str, Any]:
    d = still.to_dict()
    return {
        "still": d["still"],
        "image_shift_px": [r["shift_px"] for r in d["image_motion"]],
        "image_scale": [r["scale"] for r in d["image_motion"]],
        "shift_px": [r["shift_px"] for r in d["mask_motion"]],
        "scale": [r["scale"] for r in d["mask_motion"]],
        "max_shift_px": [r["max_shift_px"] for r in d["mask_motion"]],
        "max_scale": [r["max_scale"] for r in d["mask_motion"]],
        "mask_iou_min": min((min(r["left"], r["right"]) for r in d["mask_iou"]), default=None),
    }


def _moved_frame(
    segs: dict[str, np.ndarray], left: np.ndarray, kind: str, z_m: float, fx: float
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """One frame's masks and left image moved as a 1 cm base move would move them: ``side`` (a shift of
    ``fx · 1 cm / z``) or ``depth`` (towards the camera: a scale of ``z / (z - 1 cm)`` about each mask's centre
    of mass). In the image only the robot moves: its warped pixels (the moved left mask, 1 px wider) are laid
    over the frame's own background."""
    import cv2

    out, warps = {}, {}
    for view, seg in segs.items():
        if kind == "side":
            A = np.float32([[1, 0, fx * 0.01 / z_m], [0, 1, 0]])
        else:
            s = z_m / (z_m - 0.01)
            m = cv2.moments((seg > 0.5).astype(np.uint8), binaryImage=True)
            cx, cy = m["m10"] / m["m00"], m["m01"] / m["m00"]
            A = np.float32([[s, 0, (1 - s) * cx], [0, s, (1 - s) * cy]])
        out[view] = cv2.warpAffine(seg.astype(np.float32), A, seg.shape[::-1], flags=cv2.INTER_LINEAR).astype(float)
        warps[view] = A
    robot = cv2.dilate((out["left"] > 0.5).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    warped = cv2.warpAffine(left, warps["left"], left.shape[1::-1], flags=cv2.INTER_LINEAR)
    return out, np.where(robot[..., None], warped, left)


def _moved_checks(seq: Sequence, masks: Path, robot: Any, T_truth: np.ndarray, frames: list[int]) -> list[dict]:
    """The stillness check on moved frames (see the module docstring): (a) the real motion, (b) moved masks."""
    rows = []
    n = len(seq)
    last = frames[-1]
    T0 = T_truth[last]
    later = [k for k in range(last + 1, n) if np.linalg.norm(T_truth[k][:3, 3] - T0[:3, 3]) >= 0.01]
    if later:
        k = later[0]
        d = T_truth[k][:3, 3] - T0[:3, 3]
        row: dict[str, Any] = {
            "case": "synthetic motion",
            "frames": [last, k],
            "base_moved_mm": round(float(np.linalg.norm(d)) * 1000, 2),
            "base_moved_cam_mm": [round(float(x) * 1000, 2) for x in d],
            "base_turned_deg": round(float(rotation_angle_deg(T_truth[k][:3, :3], T0[:3, :3])), 3),
        }
        try:
            calibrate_sequence(seq, masks, robot, [last, k], CalibrationConfig(refine=None, contour=None))
            row["refused"] = False  # (ICP ran: the check let the frames through)
        except CalibrationError as err:
            row["refused"] = "not still" in str(err)
        rows.append(row)
    rig = seq.rig()
    size = (rig.left.width, rig.left.height)
    source = open_masks(masks)
    segs = [{v: source.read(v, i, size) for v in ("left", "right")} for i in frames]
    source.close()
    lefts = [seq.frame(i).left for i in frames]
    q = seq.joint_positions_for(robot.joint_names)[frames]
    for kind in ("side", "depth"):
        seg_moved, left_moved = _moved_frame(segs[-1], lefts[-1], kind, float(T0[2, 3]), rig.left.fx)
        still = check_stillness(frames, [*segs[:-1], seg_moved], [*lefts[:-1], left_moved], q)
        rows.append(
            {
                "case": f"robot moved 1 cm ({kind})",
                "frames": frames,
                "refused": not still.still,
                **_stillness_row(still),
            }
        )
    return rows


def _summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for refiner in dict.fromkeys(r["refiner"] for r in rows):
        sel = [r for r in rows if r["refiner"] == refiner]
        t = [r["refined"]["trans_mm"] for r in sel]
        a = [r["refined"]["rot_deg"] for r in sel]
        b = [abs(r["edge_bias_px"] - r["true_edge_bias_px"]) for r in sel if r["edge_bias_px"] is not None]
        out[refiner] = {
            "mean_trans_mm": round(float(np.mean(t)), 2),
            "max_trans_mm": round(float(np.max(t)), 2),
            "mean_rot_deg": round(float(np.mean(a)), 3),
            "max_rot_deg": round(float(np.max(a)), 3),
            "mean_abs_bias_error_px": round(float(np.mean(b)), 3) if b else None,
            "max_abs_bias_error_px": round(float(np.max(b)), 3) if b else None,
            "median_refine_s": round(float(np.median([r["refine_s"] for r in sel])), 1),
            "median_total_s": round(float(np.median([r["total_s"] for r in sel])), 1),
        }
    return out


def bias(args: argparse.Namespace) -> None:
    """``--part bias``: the real Med 7, stereo depth, biased and flickering masks (see the module docstring)."""
    args.frames = args.frames or 24
    args.static_count = args.static_count or 4
    args.out = args.out or REPO / "bench/results/calibrate_bias.json"
    width, height = (int(x) for x in args.resolution.lower().split("x"))
    work = args.work or Path(tempfile.mkdtemp(prefix="rtd-bench-calibrate-bias-"))
    robot = load_robot(args.urdf)
    refiners = args.refiners.split(",")
    runs: list[dict[str, Any]] = []
    moved: list[dict[str, Any]] = []
    still_refused = 0
    for name, raw, seqdir in _synthesize_bias_sequences(args, work, width, height):
        seq = Sequence.open(seqdir)
        meta = json.loads((raw / "synth.json").read_text())
        true_bias = _true_bias_px(meta, width)
        T_truth = column_matrices(read_table(raw / "truth.parquet", "truth"), "T_cam_base")
        occluders = (tag_plate(np.array(meta["T_ee_tag"]), robot.ee_link),)
        for end in args.ends.split(","):
            frames = resolve_frames(end, len(seq), args.static_count)
            T_true = T_truth[frames[0]]
            assert all(np.allclose(T_truth[i], T_true) for i in frames), "frames are not static"
            base = CalibrationConfig(depth="stereo")
            try:
                res = calibrate_sequence(
                    seq, raw / "masks", robot, frames, _refiner_config(base, refiners[0]), occluders=occluders
                )
            except CalibrationError as err:
                still_refused += "not still" in str(err)
                print(json.dumps({"sequence": name, "end": end, "error": str(err)}), flush=True)
                continue
            assert res.refinement is not None
            refinements = {refiners[0]: res.refinement}
            if len(refiners) > 1:
                rig = seq.rig()
                source = open_masks(raw / "masks")
                segs = [
                    {v: source.read(v, i, (rig.left.width, rig.left.height)) for v in ("left", "right")} for i in frames
                ]
                q = seq.joint_positions_for(robot.joint_names)[frames]
                for refiner in refiners[1:]:
                    r = refine_static(
                        rig,
                        source.size(),
                        robot,
                        q,
                        segs,
                        res.icp.T_cam_base,
                        _refiner_config(base, refiner),
                        occluders=occluders,
                    )
                    refinements[refiner] = r
                source.close()
            initial_s = res.timings_s["total"] - sum(res.refinement.timings_s.values())
            for refiner, r in refinements.items():
                refine_s = sum(r.timings_s.values())
                run = {
                    "sequence": name,
                    "end": end,
                    "frames": list(res.frames),
                    "refiner": refiner,
                    "depth": "stereo",
                    "icp": errors(res.icp.T_cam_base, T_true),
                    "refined": errors(r.T_cam_base, T_true),
                    "edge_bias_px": None if r.edge_bias_px is None else round(r.edge_bias_px, 3),
                    "true_edge_bias_px": round(true_bias, 3),
                    "iou_final": [round(float(x), 4) for x in r.iou.mean(axis=0)],
                    "stillness": _stillness_row(res.stillness),
                    "refine_s": round(refine_s, 2),
                    "total_s": round(initial_s + refine_s, 2),
                    "timings_s": {k: round(v, 2) for k, v in res.timings_s.items()},
                }
                runs.append(run)
                print(json.dumps(run), flush=True)
        start_frames = resolve_frames("start", len(seq), args.static_count)
        for row in _moved_checks(seq, raw / "masks", robot, T_truth, start_frames):
            moved.append({"sequence": name, **row})
            print(json.dumps(moved[-1]), flush=True)
    result = {
        "benchmark": "calibrate-bias",
        "cpu_count": os.cpu_count(),
        "resolution": f"{width}x{height}",
        "frames": args.frames,
        "static_count": args.static_count,
        "robot": str(args.urdf),
        "depth": "stereo",
        "prior_pose": None,
        "sequences": {name: spec for name, spec in BIAS_SEQUENCES.items()},
        "note": "stereo depth is SGBM on the rendered noisy images; the masks are rtd synth's with the faults "
        "named; true edge bias in px of the render resolution; timings on a 2-core machine shared with other jobs "
        "(upper bounds)",
        "criterion": {"mean_trans_mm": 5.0, "mean_rot_deg": 0.3, "still_frames_refused": 0},
        "summary": _summary(runs),
        "still_frames_refused": still_refused,
        "moved": moved,
        "moved_refused": f"{sum(bool(m['refused']) for m in moved)}/{len(moved)}",
        "runs": runs,
    }
    write_json_atomic(args.out, result)
    print(json.dumps({k: result[k] for k in ("summary", "still_frames_refused", "moved_refused")}, indent=2))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--part", choices=["bias", "basic"], default="bias")
    ap.add_argument("--resolution", default="960x540")
    ap.add_argument("--frames", type=int, default=None, help="Frames per sequence [bias: 24, basic: 60].")
    ap.add_argument("--static-count", type=int, default=None, help="Frames per calibration [bias: 4, basic: 6].")
    ap.add_argument("--urdf", default=str(REPO.parent / "shared/robots/lbr_med7/lbr_med7.urdf"), help="[bias]")
    ap.add_argument(
        "--refiners",
        default="contour",
        help=f"Comma list of {', '.join(REFINERS)} (the first one "
        "runs in the calibration, the others from its ICP pose) [basic: the first one].",
    )
    ap.add_argument("--kinds", default="robot,camera", help="[basic]")
    ap.add_argument("--depths", default="topic,stereo", help="[basic]")
    ap.add_argument("--ends", default="start,end")
    ap.add_argument("--depth-weight", type=float, default=None, help="Override the torch depth weight [basic].")
    ap.add_argument("--depth-term", default="auto", choices=["auto", "on", "off"], help="[basic]")
    ap.add_argument("--no-plate", dest="plate", action="store_false", help="do not model the tag plate [basic]")
    ap.add_argument("--work", type=Path, default=None, help="Keep synthetic data here (reused when present).")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    (bias if args.part == "bias" else basic)(args)


if __name__ == "__main__":
    main()
