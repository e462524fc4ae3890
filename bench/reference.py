"""Benchmark ``rtd reference``: stereo frames/s at 1080p (jobs 1 and 2) against bare detector calls, and accuracy.

For each detector configuration the same decoded images are processed by

* ``bare``: only the detector calls, ``detect(gray)`` on both views of each frame (images converted to
  grayscale beforehand), sequentially and on two threads (one detector per thread);
* ``stage``: :func:`compute_reference` (BGR -> gray, detection, stereo PnP, checks, columns) with
  ``jobs=1`` and ``jobs=2``.

``overhead`` = stage seconds / bare seconds at the same parallelism (1.0 = no cost beyond detection).
Each timing is the best of ``--repeats`` interleaved runs (the machine may be shared). Accuracy against the
synthetic truth is reported at 1920x1080 and 960x540 (the same scene, seed 3), and, with ``--suite``, at 1920x1080
on a suite of conditions that vary what real recordings vary (:data:`SUITE`: camera motion, both moving with an
occluder, a small oblique tag far away, heavy blur and sensor noise), for the two default configurations. The
suite's figures are pooled over its frames and reported per condition.

    .venv/bin/python bench/reference.py [--frames 20] [--repeats 2] [--suite] [--out bench/results/reference.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from robotrack_data import __version__
from robotrack_data.camera import StereoRig, zed2i_like
from robotrack_data.frames import StereoFrame
from robotrack_data.geometry import rotation_angle_deg
from robotrack_data.reference import TagParams, compute_reference, make_detector
from robotrack_data.synth import SensorNoise, SynthConfig, synthesize
from robotrack_data.tables import column_matrices, read_table

CONFIGS: dict[str, tuple[str, dict[str, Any]]] = {
    "pupil(quad_decimate=1.0, default)": ("pupil", {}),
    "pupil(quad_decimate=2.0)": ("pupil", {"quad_decimate": 2.0}),
    "opencv(subpix+edges, default)": ("opencv", {}),
    "opencv(subpix only)": ("opencv", {"refine_edges": False}),
}
SEED = 3
#: ``--suite``: conditions at 1920x1080 (name -> SynthConfig overrides); each a scene of its own (seed).
SUITE: dict[str, dict[str, Any]] = {
    "robot motion": {"kind": "robot", "seed": 3},
    "camera motion": {"kind": "camera", "seed": 4},
    "both moving, mild occlusion": {"kind": "both", "occlusion": "mild", "seed": 5},
    "oblique tag (yaw 55 deg), fast motion": {"kind": "robot", "tag_yaw_deg": 55.0, "motion_scale": 2.0, "seed": 6},
    "heavy blur and noise": {
        "kind": "robot",
        "seed": 7,
        "sensor": SensorNoise(blur_sigma_px=1.6, read_noise=3.0, shot_gain=0.03),
    },
}
SUITE_CONFIGS = ("pupil(quad_decimate=1.0, default)", "opencv(subpix+edges, default)")


def load(out_dir: Path) -> tuple[list[StereoFrame], StereoRig, TagParams, Any]:
    """StereoFrames (bgra8 -> BGR) of a synth sequence, its rig, tag and truth table."""
    meta = json.loads((out_dir / "synth.json").read_text())
    topics = meta["config"]["topics"]
    views = {topics["left_image"]: "left", topics["right_image"]: "right"}
    images: dict[str, list[np.ndarray]] = {"left": [], "right": []}
    stamps: list[int] = []
    with AnyReader([out_dir / meta["bag"]], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        for conn, _, raw in reader.messages(connections=[c for c in reader.connections if c.topic in views]):
            msg = reader.deserialize(raw, conn.msgtype)
            bgra = np.asarray(msg.data, dtype=np.uint8).reshape(msg.height, msg.width, 4)
            images[views[conn.topic]].append(cv2.cvtColor(bgra, cv2.COLOR_BGRA2BGR))
            if views[conn.topic] == "left":
                stamps.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
    frames = [
        StereoFrame(i, s, left, right)
        for i, (s, left, right) in enumerate(zip(stamps, images["left"], images["right"], strict=True))
    ]
    cam = meta["cameras"]["left"]
    tag = meta["config"]["tag"]
    truth = read_table(out_dir / "truth.parquet", "truth")
    return (
        frames,
        zed2i_like(cam["width"], cam["height"]),
        TagParams(tag["family"], tag["tag_id"], tag["size_m"]),
        truth,
    )


def bare_seconds(
    grays: list[tuple[np.ndarray, np.ndarray]], name: str, options: dict, tag: TagParams, jobs: int
) -> float:
    """Wall time of only the detector calls on both views of every frame."""
    local = threading.local()

    def work(pair: tuple[np.ndarray, np.ndarray]) -> int:
        det = getattr(local, "det", None)
        if det is None:
            det = local.det = make_detector(name, tag, **options)
        return len(det.detect(pair[0])) + len(det.detect(pair[1]))

    if jobs == 1:
        det = make_detector(name, tag, **options)
        t0 = time.perf_counter()
        for left, right in grays:
            det.detect(left)
            det.detect(right)
        return time.perf_counter() - t0
    with ThreadPoolExecutor(jobs) as pool:
        list(pool.map(work, grays[:jobs]))  # create the per-thread detectors outside the timing
        t0 = time.perf_counter()
        list(pool.map(work, grays))
        return time.perf_counter() - t0


def stage_seconds(frames, rig, tag, name: str, options: dict, jobs: int):
    t0 = time.perf_counter()
    result = compute_reference(frames, rig, tag, detector=name, detector_options=options, jobs=jobs)
    return time.perf_counter() - t0, result


def accuracy(result, truth) -> dict[str, float]:
    T_true = column_matrices(truth, "T_cam_tag")
    valid = result.columns["valid"]
    pos = np.linalg.norm(result.T_cam_tag[:, :3, 3] - T_true[:, :3, 3], axis=1)[valid] * 1000.0
    rot = rotation_angle_deg(result.T_cam_tag[:, :3, :3], T_true[:, :3, :3])[valid]
    out: dict[str, float] = {}
    for view in ("left", "right"):
        visible = np.asarray(truth.column(f"tag_visible_{view}").to_pylist())
        out[f"detection_rate_{view}"] = round(float(np.mean(result.columns[f"detected_{view}"][visible])), 4)
    out["valid_fraction"] = round(float(np.mean(valid)), 4)
    if pos.size:
        out.update(
            position_median_mm=round(float(np.median(pos)), 4),
            position_p95_mm=round(float(np.percentile(pos, 95)), 4),
            position_max_mm=round(float(np.max(pos)), 4),
            rotation_median_deg=round(float(np.median(rot)), 4),
            rotation_p95_deg=round(float(np.percentile(rot, 95)), 4),
        )
    return out


def pooled(errors: list[tuple[np.ndarray, np.ndarray]], detected: list[np.ndarray]) -> dict[str, float]:
    """Median / p95 / max of position (mm) and rotation (deg) errors pooled over conditions, and detection."""
    pos = np.concatenate([p for p, _ in errors])
    rot = np.concatenate([r for _, r in errors])
    return {
        "views_with_tag_visible": int(sum(len(d) for d in detected)),
        "valid_poses": int(pos.size),
        "detection_rate": round(float(np.mean(np.concatenate(detected))), 4),
        "position_median_mm": round(float(np.median(pos)), 4),
        "position_p95_mm": round(float(np.percentile(pos, 95)), 4),
        "position_max_mm": round(float(np.max(pos)), 4),
        "rotation_median_deg": round(float(np.median(rot)), 4),
        "rotation_p95_deg": round(float(np.percentile(rot, 95)), 4),
    }


def run_suite(frames: int, tmp: Path) -> dict[str, Any]:
    """Accuracy of :data:`SUITE_CONFIGS` on every :data:`SUITE` condition at 1920x1080, and pooled."""
    out: dict[str, Any] = {"conditions": {}, "pooled": {}}
    errors: dict[str, list] = {label: [] for label in SUITE_CONFIGS}
    detected: dict[str, list] = {label: [] for label in SUITE_CONFIGS}
    for condition, overrides in SUITE.items():
        folder = tmp / f"suite_{len(out['conditions'])}"
        synthesize(folder, SynthConfig(frames=frames, width=1920, height=1080, **overrides))
        seq_frames, rig, tag, truth = load(folder)
        T_true = column_matrices(truth, "T_cam_tag")
        entry: dict[str, Any] = {}
        for label in SUITE_CONFIGS:
            name, options = CONFIGS[label]
            result = compute_reference(seq_frames, rig, tag, detector=name, detector_options=options)
            entry[label] = accuracy(result, truth)
            valid = result.columns["valid"]
            errors[label].append(
                (
                    np.linalg.norm(result.T_cam_tag[:, :3, 3] - T_true[:, :3, 3], axis=1)[valid] * 1000.0,
                    rotation_angle_deg(result.T_cam_tag[:, :3, :3], T_true[:, :3, :3])[valid],
                )
            )
            for view in ("left", "right"):
                visible = np.asarray(truth.column(f"tag_visible_{view}").to_pylist())
                detected[label].append(np.asarray(result.columns[f"detected_{view}"])[visible])
        out["conditions"][condition] = entry
    for label in SUITE_CONFIGS:
        out["pooled"][label] = pooled(errors[label], detected[label])
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--suite", action="store_true", help="also the accuracy suite at 1920x1080 (SUITE)")
    parser.add_argument("--out", type=Path, default=Path("bench/results/reference.json"))
    args = parser.parse_args()
    results: dict[str, Any] = {
        "benchmark": "reference",
        "rtd_version": __version__,
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "opencv": cv2.__version__,
        "frames": args.frames,
        "repeats": args.repeats,
        "synth": {"seed": SEED, "note": "same scene at both resolutions; tag 1.46-1.72 m from the left camera"},
        "load_average_start": os.getloadavg()[0],
        "speed_1920x1080": {},
        "accuracy": {},
    }
    with tempfile.TemporaryDirectory() as tmp:
        data = {}
        for width, height in ((1920, 1080), (960, 540)):
            out = Path(tmp) / f"seq_{width}"
            synthesize(out, SynthConfig(frames=args.frames, width=width, height=height, seed=SEED))
            data[width] = load(out)

    frames, rig, tag, truth = data[1920]
    grays = [(cv2.cvtColor(f.left, cv2.COLOR_BGR2GRAY), cv2.cvtColor(f.right, cv2.COLOR_BGR2GRAY)) for f in frames]
    n = len(frames)
    for label, (name, options) in CONFIGS.items():
        best: dict[str, float] = {}
        last = None
        for _ in range(args.repeats):  # interleaved, best of
            for jobs in (1, 2):
                b = bare_seconds(grays, name, options, tag, jobs)
                s, last = stage_seconds(frames, rig, tag, name, options, jobs)
                best[f"bare_j{jobs}"] = min(best.get(f"bare_j{jobs}", np.inf), b)
                best[f"stage_j{jobs}"] = min(best.get(f"stage_j{jobs}", np.inf), s)
        entry = {
            "bare_stereo_fps_jobs1": round(n / best["bare_j1"], 3),
            "bare_stereo_fps_jobs2": round(n / best["bare_j2"], 3),
            "stage_stereo_fps_jobs1": round(n / best["stage_j1"], 3),
            "stage_stereo_fps_jobs2": round(n / best["stage_j2"], 3),
            "overhead_jobs1": round(best["stage_j1"] / best["bare_j1"], 3),
            "overhead_jobs2": round(best["stage_j2"] / best["bare_j2"], 3),
            "stage_speedup_jobs2": round(best["stage_j1"] / best["stage_j2"], 3),
            "ms_per_stereo_frame_stage_jobs1": round(1000 * best["stage_j1"] / n, 2),
            "ms_per_stereo_frame_bare_jobs1": round(1000 * best["bare_j1"] / n, 2),
        }
        results["speed_1920x1080"][label] = entry
        results["accuracy"][f"{label}@1920x1080"] = accuracy(last, truth)
        e = entry
        print(
            f"{label:34s} 1080p stereo fps (jobs 1 / 2): stage {e['stage_stereo_fps_jobs1']:6.2f} / "
            f"{e['stage_stereo_fps_jobs2']:6.2f}, bare {e['bare_stereo_fps_jobs1']:6.2f} / "
            f"{e['bare_stereo_fps_jobs2']:6.2f}, overhead {e['overhead_jobs1']:.3f} / {e['overhead_jobs2']:.3f}"
        )
    frames, rig, tag, truth = data[960]
    for label, (name, options) in CONFIGS.items():
        result = compute_reference(frames, rig, tag, detector=name, detector_options=options)
        results["accuracy"][f"{label}@960x540"] = accuracy(result, truth)
    for key, acc in results["accuracy"].items():
        print(
            f"{key:45s} position median {acc.get('position_median_mm', float('nan')):.3f} mm, "
            f"p95 {acc.get('position_p95_mm', float('nan')):.3f} mm, rotation median "
            f"{acc.get('rotation_median_deg', float('nan')):.3f} deg, detection {acc['detection_rate_left']:.2f} / "
            f"{acc['detection_rate_right']:.2f}"
        )
    if args.suite:
        with tempfile.TemporaryDirectory() as tmp:
            results["suite_1920x1080"] = run_suite(args.frames, Path(tmp))
        for condition, entry in results["suite_1920x1080"]["conditions"].items():
            for label, acc in entry.items():
                print(
                    f"suite {condition:40s} {label:34s} position median {acc.get('position_median_mm', np.nan):.3f}"
                    f" mm, rotation median {acc.get('rotation_median_deg', np.nan):.3f} deg, detection "
                    f"{acc['detection_rate_left']:.2f} / {acc['detection_rate_right']:.2f}, valid "
                    f"{acc['valid_fraction']:.2f}"
                )
        for label, acc in results["suite_1920x1080"]["pooled"].items():
            print(f"suite pooled {label:34s} {acc}")
    results["load_average_end"] = os.getloadavg()[0]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
