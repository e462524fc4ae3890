"""Benchmark live tracking (``rtd track --follow``): latency while a recorder writes the bag at camera rate.

Synthesises a sequence and its MCAP bag, then replays the bag's bytes into a new file at the pace of its
message log times (``--rate`` times real time): each piece of the file is written when the recorder would
have written it (the log time of the last message it holds). ``tracking.live.track_live`` follows the file
with the sequence's precomputed masks (or ``--segmenter SPEC``) and writes the per-frame latency (from
the moment the later image of a pair was read to the end of its optimisation), the frames tracked and
skipped, and the translation error against the truth to ``--out`` (default ``bench/results/live.json``).

    .venv/bin/python bench/live.py [--resolution 960x540] [--frames 90] [--fps 30] [--iters 5] [--rate 1.0]
        [--max-lag none] [--segmenter masks] [--no-pipeline] [--out bench/results/live.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from robotrack_data.robot import load_robot  # noqa: E402
from robotrack_data.score.poses import read_track  # noqa: E402
from robotrack_data.synth import SynthConfig, synthesize  # noqa: E402
from robotrack_data.tables import column_matrices, read_table  # noqa: E402
from tracking.config import PAPER  # noqa: E402
from tracking.live import track_live  # noqa: E402
from tracking.segment import make_segmenter  # noqa: E402
from tracking.segment.precomputed import PrecomputedSegmenter  # noqa: E402


def record_boundaries(path: Path) -> list[tuple[int, int]]:
    """``(end offset, log time ns)`` after every top-level record that holds messages (chunks, messages)."""
    from mcap.records import Chunk, Message
    from mcap.stream_reader import StreamReader

    out = []
    with path.open("rb") as f:
        reader = StreamReader(f, emit_chunks=True)
        for record in reader.records:
            if isinstance(record, Chunk):
                out.append((f.tell(), int(record.message_end_time)))
            elif isinstance(record, Message):
                out.append((f.tell(), int(record.log_time)))
    return out


def replay(data: bytes, marks: list[tuple[int, int]], target: Path, rate: float) -> None:
    """Write ``data`` into ``target`` piece by piece, each piece when its last log time comes round."""
    t0_log = marks[0][1]
    t0 = time.monotonic()
    written = 0
    with target.open("wb") as f:
        for end, log_ns in marks:
            wait = (log_ns - t0_log) / 1e9 / rate - (time.monotonic() - t0)
            if wait > 0:
                time.sleep(wait)
            f.write(data[written:end])
            f.flush()
            written = end
        f.write(data[written:])  # summary and footer: the recorder closes the bag


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--resolution", default="960x540")
    ap.add_argument("--frames", type=int, default=90)
    ap.add_argument("--iters", type=int, default=5)
    ap.add_argument("--fps", type=float, default=30.0, help="the synthetic camera's frame rate")
    ap.add_argument("--rate", type=float, default=1.0, help="replay speed (1: the camera's own rate)")
    ap.add_argument("--max-lag", default="none", help="skip to the newest pair beyond this many waiting")
    ap.add_argument("--segmenter", default="masks", help="masks (the synthetic masks) or a segmenter SPEC")
    ap.add_argument("--no-pipeline", action="store_true", help="segment and optimise one after the other")
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "live.json")
    args = ap.parse_args()
    width, height = (int(v) for v in args.resolution.lower().split("x"))
    max_lag = None if args.max_lag == "none" else int(args.max_lag)
    with tempfile.TemporaryDirectory(prefix="rtd-bench-live-") as tmp:
        raw = Path(tmp) / "raw"
        config = SynthConfig(frames=args.frames, width=width, height=height, seed=6, fps=args.fps)
        synthesize(raw, config)
        mcap = next((raw / "raw").glob("*.mcap"))
        data = mcap.read_bytes()
        marks = record_boundaries(mcap)
        truth = read_table(raw / "truth.parquet", "truth")
        T_true = column_matrices(truth, "T_cam_base")
        meta = json.loads((raw / "synth.json").read_text())
        bag = Path(tmp) / "recording"
        bag.mkdir()
        segmenter = PrecomputedSegmenter(raw / "masks") if args.segmenter == "masks" else make_segmenter(args.segmenter)
        recorder = threading.Thread(target=replay, args=(data, marks, bag / "recording.mcap", args.rate), daemon=True)
        recorder.start()
        t0 = time.perf_counter()
        result = track_live(
            bag,
            segmenter,
            T_true[0],
            load_robot("med7"),
            replace(PAPER, iters=args.iters),
            Path(tmp) / "out",
            name="live",
            max_lag=max_lag,
            pipeline=not args.no_pipeline,
        )
        wall = time.perf_counter() - t0
        recorder.join()
        segmenter.close()
        track = read_track(result.out_dir)
        index = track.table.column("frame_index").to_numpy()
        stamps = track.table.column("stamp_ns").to_numpy()
        rows = np.searchsorted(truth.column("stamp_ns").to_numpy(), stamps)
        err = np.linalg.norm(track.T_cam_base[:, :3, 3] - T_true[rows, :3, 3], axis=1)
        latency = np.asarray(track.table.column("latency_ms").to_pylist())
        steady = (stamps - stamps[0]) > 1_000_000_000  # after the first second (the tracker's start)
        camera_fps = float(meta["config"]["fps"])
    out = {
        "what": "rtd track --follow on an MCAP bag written at camera rate while it is followed",
        "cpus": os.cpu_count(),
        "settings": {
            "resolution": [width, height],
            "frames": args.frames,
            "iters": args.iters,
            "rate": args.rate,
            "max_lag": max_lag,
            "segmenter": args.segmenter,
            "pipeline": not args.no_pipeline,
            "camera_fps": camera_fps,
        },
        "frames_tracked": len(index),
        "pairs_skipped": result.skipped,
        "closed_by_recorder": result.closed,
        "latency_ms": result.latency_ms,
        "latency_ms_after_first_second": {
            "median": float(np.median(latency[steady])) if steady.any() else None,
            "p95": float(np.percentile(latency[steady], 95)) if steady.any() else None,
        },
        "latency_ms_per_frame": [round(x, 2) for x in latency.tolist()],
        "optimise_ms_median": float(np.median(track.table.column("ms").to_numpy())),
        "segment_ms_median": float(np.median(track.table.column("segment_ms").to_numpy())),
        "decode_ms_median": float(np.median(track.table.column("decode_ms").to_numpy())),
        "mean_translation_error_cm": float(100 * err.mean()),
        "wall_s": wall,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    lat = result.latency_ms
    steady_lat = out["latency_ms_after_first_second"]
    print(
        f"camera {camera_fps:g} fps: {len(index)} frames live ({result.skipped} skipped) at {width}x{height}, "
        f"{args.iters} it: latency mean {lat['mean']:.1f} ms, median {lat['median']:.1f}, "
        f"p95 {lat['p95']:.1f}, max {lat['max']:.1f} "
        f"(after the first second: median {steady_lat['median']:.1f}, p95 {steady_lat['p95']:.1f}); "
        f"segment {out['segment_ms_median']:.1f} ms, optimise {out['optimise_ms_median']:.1f} ms "
        f"({'pipelined' if not args.no_pipeline else 'sequential'}); error {100 * err.mean():.2f} cm; wrote {args.out}"
    )


if __name__ == "__main__":
    main()
