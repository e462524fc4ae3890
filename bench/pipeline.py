"""Benchmark pipelined tracking: decode -> segment -> optimise overlapped vs sequential, on CPU threads.

Synthesises and ingests a sequence, then builds a TorchScript conv net (3 convolutions, ``--channels``) and
sizes its input (the segmenter resizes frames to it and its probabilities back) so that the whole segment
stage at the per-stage thread share costs about what one tracker frame (``--iters`` AdamW steps) costs: the
two stages are comparable, as in the paper (33 ms segmentation vs ~20 ms optimisation there).
It then tracks the sequence with that segmenter inline, alternating ``--reps`` times

* sequential (``pipeline=False``, the whole ``--threads`` budget for torch and the tracker),
* sequential at the per-stage share (``pipeline=False``, ``--threads // 2``), and
* pipelined (``pipeline=True``: decode / segment threads, torch, OpenCV and numba at ``--threads // 2`` each),

and writes the median frame rates, the per-stage times of the sequential runs (``t_dec``, ``t_seg``,
``t_opt``), the measured speedup (pipelined / sequential frames per second) and the paper's theoretical
bound ``(t_seg + t_opt) / max(t_seg, t_opt)`` (plus the bound with decoding as a third stage) to
``--out`` (default ``bench/results/pipeline.json``); also per repetition (a sequential run and the
pipelined run right after it) the speedup over that run's own bound. The poses of the modes are compared.

Two bounds are reported. ``overlap`` is the paper's measure: the stages with the same resources with and
without overlap (each at the per-stage thread share), so the bound is what perfect overlap would give. The
top-level ``bound`` takes the stage times of the full-budget sequential run; on 2 cores, where each stage
alone already keeps both cores busy (torch's intra-op threads; the tracker renders its two views
concurrently), no overlap can reach it, and the measured ``speedup`` there says whether pipelining pays at all.

    .venv/bin/python bench/pipeline.py [--resolution 640x360] [--frames 24] [--iters 5] [--reps 6]
        [--threads 2] [--out bench/results/pipeline.json]

Timings on a shared machine are noisy: the JSON records the load average before and after.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import torch  # noqa: E402

from robotrack_data.ingest import ingest_bag  # noqa: E402
from robotrack_data.robot import load_robot  # noqa: E402
from robotrack_data.score.poses import read_track  # noqa: E402
from robotrack_data.sequence import Sequence  # noqa: E402
from robotrack_data.synth import SynthConfig, synthesize  # noqa: E402
from robotrack_data.tables import column_matrices, read_table  # noqa: E402
from tracking.masks import probabilities  # noqa: E402
from tracking.run import track_sequence  # noqa: E402
from tracking.segment import make_segmenter  # noqa: E402
from tracking.tracker import TrackerConfig  # noqa: E402


class ConvNet(torch.nn.Module):
    """3x3 conv (3 -> C) -> ReLU -> 3x3 conv (C -> C) -> ReLU -> 3x3 conv (C -> 1): logits."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        torch.manual_seed(0)
        self.net = torch.nn.Sequential(
            torch.nn.Conv2d(3, channels, 3, padding=1),
            torch.nn.ReLU(),
            torch.nn.Conv2d(channels, channels, 3, padding=1),
            torch.nn.ReLU(),
            torch.nn.Conv2d(channels, 1, 3, padding=1),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


def stage_ms(model: Path, frame, net_size: tuple[int, int], image_size: tuple[int, int], threads: int) -> float:
    """Median ms of the whole segment stage (preprocess, forward, postprocess, conversion to the tracker's
    float probabilities) on ``frame`` with the net's input at ``net_size`` ``(w, h)``, at ``threads`` threads."""
    segmenter = make_segmenter(f"torchscript:{model}", size=f"{net_size[1]}x{net_size[0]}")
    old = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        times = []
        for _ in range(7):
            t0 = time.perf_counter()
            left, right = segmenter.segment(frame)
            probabilities(left, image_size), probabilities(right, image_size)
            times.append(1000 * (time.perf_counter() - t0))
    finally:
        torch.set_num_threads(old)
        segmenter.close()
    return float(np.median(times[2:]))


def sized_input(
    model: Path, frame, target_ms: float, image_size: tuple[int, int], threads: int
) -> tuple[tuple[int, int], float]:
    """The net input size (same aspect, multiples of 8) whose segment stage costs about ``target_ms``
    (the stage's cost grows about linearly with the input's area)."""
    width, height = image_size
    scale = 1.0
    size = image_size
    t = stage_ms(model, frame, size, image_size, threads)
    for _ in range(5):
        scale = float(np.clip(scale * np.sqrt(target_ms / max(t, 1e-3)), 0.1, 2.0))
        size = (max(8, round(width * scale / 8) * 8), max(8, round(height * scale / 8) * 8))
        t = stage_ms(model, frame, size, image_size, threads)
        if abs(t - target_ms) < 0.08 * target_ms:
            break
    return size, t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--resolution", default="640x360")
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--iters", type=int, default=5)
    ap.add_argument("--reps", type=int, default=6)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--channels", type=int, default=8, help="conv net width (its input size is then sized)")
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "pipeline.json")
    args = ap.parse_args()
    width, height = (int(v) for v in args.resolution.lower().split("x"))
    load_before = os.getloadavg()
    config = TrackerConfig(iters=args.iters)
    robot = load_robot("med7")

    with tempfile.TemporaryDirectory(prefix="rtd-bench-pipeline-") as tmp:
        raw = Path(tmp) / "raw"
        synthesize(raw, SynthConfig(frames=args.frames, width=width, height=height, seed=4))
        ingest_bag(raw / "raw", Path(tmp) / "seq")
        seq = Sequence.open(Path(tmp) / "seq")
        T0 = column_matrices(read_table(raw / "truth.parquet", "truth"), "T_cam_base")[0]

        # t_opt at one thread (the pipelined share), from the stored masks (no decode, no network)
        probe = track_sequence(
            seq, raw / "masks", T0, robot, config, name="probe", pipeline=False, threads=max(1, args.threads // 2)
        )
        t_opt_probe = float(np.median(read_track(probe.out_dir).table.column("ms").to_pylist()[1:]))
        model = Path(tmp) / "convnet.pt"
        torch.jit.script(ConvNet(args.channels).eval()).save(str(model))
        frame = next(iter(seq.frames(0, 1)))
        net_size, t_stage = sized_input(model, frame, t_opt_probe, (width, height), max(1, args.threads // 2))
        segmenter = make_segmenter(f"torchscript:{model}", size=f"{net_size[1]}x{net_size[0]}")

        share = max(1, args.threads // 2)
        runs: dict[str, list[dict]] = {"sequential": [], "sequential-share": [], "pipelined": []}
        poses: dict[str, np.ndarray] = {}  # the last run of each mode
        for rep in range(args.reps):
            for mode in ("sequential", "sequential-share", "pipelined"):
                res = track_sequence(
                    seq,
                    segmenter,
                    T0,
                    robot,
                    config,
                    name=f"{mode}-{rep}",
                    pipeline=mode == "pipelined",
                    threads=share if mode == "sequential-share" else args.threads,
                )
                track = read_track(res.out_dir)
                poses[mode] = track.T_cam_base
                stages = res.stages
                runs[mode].append(
                    {
                        "fps": res.loop_fps,
                        "t_dec_ms": stages["decode_ms_mean"],
                        "t_seg_ms": stages["segment_ms_mean"],
                        "t_opt_ms": stages["optimise_ms_mean"],
                        "latency_ms": stages["latency_ms_mean"],
                        "intra_op_threads": stages["intra_op_threads"],
                    }
                )

    def med(mode: str, key: str) -> float:
        return float(np.median([r[key] for r in runs[mode]]))

    t_dec, t_seg, t_opt = (med("sequential", k) for k in ("t_dec_ms", "t_seg_ms", "t_opt_ms"))
    seq_fps, pipe_fps = med("sequential", "fps"), med("pipelined", "fps")
    speedup = pipe_fps / seq_fps
    bound = (t_seg + t_opt) / max(t_seg, t_opt)
    bound_dec = (t_dec + t_seg + t_opt) / max(t_dec, t_seg, t_opt)
    paired = []
    for a, b in zip(runs["sequential"], runs["pipelined"], strict=True):
        rep_bound = (a["t_seg_ms"] + a["t_opt_ms"]) / max(a["t_seg_ms"], a["t_opt_ms"])
        paired.append({"speedup": b["fps"] / a["fps"], "bound": rep_bound, "ratio": b["fps"] / a["fps"] / rep_bound})
    # overlap efficiency (the paper's metric): the same per-stage resources with and without overlap
    s_seg, s_opt = (med("sequential-share", k) for k in ("t_seg_ms", "t_opt_ms"))
    share_fps = med("sequential-share", "fps")
    overlap_bound = (s_seg + s_opt) / max(s_seg, s_opt)
    overlap_speedup = pipe_fps / share_fps
    paired_overlap = []
    for a, b in zip(runs["sequential-share"], runs["pipelined"], strict=True):
        rep_bound = (a["t_seg_ms"] + a["t_opt_ms"]) / max(a["t_seg_ms"], a["t_opt_ms"])
        paired_overlap.append(
            {"speedup": b["fps"] / a["fps"], "bound": rep_bound, "ratio": b["fps"] / a["fps"] / rep_bound}
        )
    result = {
        "what": "rtd track with an inline TorchScript conv net, sequential vs pipelined (CPU threads)",
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "torch": torch.__version__,
            "loadavg_before": load_before,
            "loadavg_after": os.getloadavg(),
            "note": "shared machine: other jobs ran at the same time, timings are noisy",
        },
        "settings": {
            "resolution": [width, height],
            "frames": args.frames,
            "iters": args.iters,
            "reps": args.reps,
            "thread_budget": args.threads,
            "convnet_channels": args.channels,
            "net_input_size": list(net_size),
            "segment_stage_ms_at_share": t_stage,
            "t_opt_probe_ms": t_opt_probe,
        },
        "t_dec_ms": t_dec,
        "t_seg_ms": t_seg,
        "t_opt_ms": t_opt,
        "sequential_fps": seq_fps,
        "pipelined_fps": pipe_fps,
        "speedup": speedup,
        "bound": bound,
        "speedup_over_bound": speedup / bound,
        "bound_with_decode": bound_dec,
        "speedup_over_bound_with_decode": speedup / bound_dec,
        "paired_reps": paired,
        "paired_ratio_median": float(np.median([r["ratio"] for r in paired])),
        "overlap": {
            "what": "pipelined vs sequential with each stage at the pipelined per-stage thread share",
            "stage_threads": share,
            "t_seg_ms": s_seg,
            "t_opt_ms": s_opt,
            "sequential_fps": share_fps,
            "pipelined_fps": pipe_fps,
            "speedup": overlap_speedup,
            "bound": overlap_bound,
            "speedup_over_bound": overlap_speedup / overlap_bound,
            "paired_reps": paired_overlap,
            "paired_ratio_median": float(np.median([r["ratio"] for r in paired_overlap])),
        },
        "pipelined_stage_ms": {k: med("pipelined", k) for k in ("t_dec_ms", "t_seg_ms", "t_opt_ms", "latency_ms")},
        "poses_identical": all(np.array_equal(poses["sequential"], poses[m]) for m in poses),
        "max_pose_difference": float(np.abs(poses["sequential"] - poses["pipelined"]).max()),
        "runs": runs,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(
        f"t_seg {t_seg:.1f} ms, t_opt {t_opt:.1f} ms, t_dec {t_dec:.1f} ms; sequential {seq_fps:.2f} fps, "
        f"pipelined {pipe_fps:.2f} fps: speedup {speedup:.2f} of bound {bound:.2f} ({speedup / bound:.2f}); "
        f"paired median ratio {result['paired_ratio_median']:.2f}; "
        f"poses identical: {result['poses_identical']}\n"
        f"overlap at {share} thread(s) per stage: t_seg {s_seg:.1f} ms, t_opt {s_opt:.1f} ms; sequential "
        f"{share_fps:.2f} fps, pipelined {pipe_fps:.2f} fps: speedup {overlap_speedup:.2f} of bound "
        f"{overlap_bound:.2f} ({overlap_speedup / overlap_bound:.2f}); paired median ratio "
        f"{result['overlap']['paired_ratio_median']:.2f}"
    )


if __name__ == "__main__":
    main()
