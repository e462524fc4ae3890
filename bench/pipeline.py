"""Benchmark pipelined tracking (segment frame N+1 while frame N is optimised) against sequential, on CPU threads.

Synthesises and ingests a sequence, then builds a TorchScript conv net (3 convolutions, ``--channels``) and
sizes its input (the segmenter resizes frames to it and its probabilities back) so that the segment stage
(preprocess, forward, postprocess, conversion to the tracker's float probabilities) costs what one tracker
frame (``--iters`` AdamW steps) costs, both at the per-stage thread share: the two stages are comparable, as
in the paper (33 ms segmentation vs ~20 ms optimisation there). It is sized by timing the two stages
alternately, so a change in the machine's speed moves both.

Two parts, each ``--reps`` rounds of three runs over the same frames, one after the other:

* ``sequential``: ``pipeline=False`` with the whole ``--threads`` budget for torch and the tracker (what
  ``rtd track --no-pipeline`` does);
* ``sequential-share``: ``pipeline=False`` with each stage at the per-stage share (``--threads // 2``);
* ``pipelined``: segment thread and optimiser thread, torch, OpenCV and numba at the per-stage share.

``camera`` (the paper's measure): the frames are already decoded in memory, as a camera driver or a live bag
delivers them, and go through :func:`tracking.pipeline.run_pipeline` with the segment and optimise steps of
``rtd track`` (segmenter, :func:`robotrack_data.masks.probabilities`, :meth:`StereoTracker.step`). The stages are
exactly the paper's two, so its bound ``(t_seg + t_opt) / max(t_seg, t_opt)``, from the stage times of the
``sequential-share`` run (the same resources with and without overlap), is what perfect overlap gives.

``video``: ``rtd track`` (:func:`tracking.run.track_sequence`) on the ingested sequence, which also decodes
the H.264 video; on 2 cores decoding runs in the segment thread (two compute threads for two cores). Its
bound counts decoding in the stage whose thread does it: ``(t_dec + t_seg + t_opt) / max(t_dec + t_seg,
t_opt)``; the paper's formula without ``t_dec`` is reported beside it.

Per part the JSON (``--out``, default ``bench/results/pipeline.json``) has the median stage times (``t_seg``,
``t_opt``, ``t_dec``), frame rates, the measured speedup (pipelined / sequential-share frames per second),
the bound and their ratio; per round the ratio of the pipelined run to the sequential-share run just before it
(``paired``), and their median; and the speedup over the full-budget sequential run, which says whether
pipelining pays at all on this machine: on 2 cores each stage alone already keeps both cores busy (torch's
intra-op threads, the tracker's two views), so that run is faster than ``sequential-share`` and no overlap
can reach the bound computed from it. The poses of all runs are compared (they must be identical).

    .venv/bin/python bench/pipeline.py [--resolution 640x360] [--frames 60] [--iters 5] [--reps 6]
        [--threads 2] [--part camera|video|all] [--device cpu|cuda] [--net-size HxW] [--channels 8]
        [--out bench/results/pipeline.json]

On a CUDA machine, ``--device cuda`` runs the segmenter on the GPU (fp16, a CUDA graph) and the pipelined
runs on two CUDA streams swapped each frame (``run_pipeline(mode="cuda-streams")``), while the tracker
optimises on the CPU; a conv net that small costs next to nothing there, so give it a realistic input
(``--net-size 576x960``) and width (``--channels 64``) instead of the CPU sizing.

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
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import torch  # noqa: E402

from robotrack_data.frames import StereoFrame  # noqa: E402
from robotrack_data.ingest import ingest_bag  # noqa: E402
from robotrack_data.masks import probabilities  # noqa: E402
from robotrack_data.robot import load_robot  # noqa: E402
from robotrack_data.score.poses import read_track  # noqa: E402
from robotrack_data.sequence import Sequence  # noqa: E402
from robotrack_data.synth import SynthConfig, synthesize  # noqa: E402
from robotrack_data.tables import column_matrices, read_table  # noqa: E402
from tracking.config import PAPER  # noqa: E402
from tracking.pipeline import intra_op_threads, run_pipeline  # noqa: E402
from tracking.run import track_sequence  # noqa: E402
from tracking.segment import make_segmenter  # noqa: E402
from tracking.tracker import StereoTracker, TrackerConfig  # noqa: E402

MODES = ("sequential", "sequential-share", "pipelined")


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


class CameraBench:
    """The paper's two stages on decoded frames in memory, through :func:`run_pipeline`."""

    def __init__(self, seq: Sequence, T0: np.ndarray, config: TrackerConfig, frames: list[StereoFrame]) -> None:
        self.robot = load_robot("med7")
        self.rig = seq.rig()
        self.size = (self.rig.left.width, self.rig.left.height)
        self.q = seq.joint_positions_for(self.robot.joint_names)
        self.T0, self.config, self.frames = T0, config, frames

    def convert(self, pair: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        return probabilities(pair[0], self.size), probabilities(pair[1], self.size)

    def segment_fn(self, segmenter) -> Callable[[StereoFrame], tuple[np.ndarray, np.ndarray]]:
        return lambda frame: self.convert(segmenter.segment(frame))

    def run(self, segmenter, *, pipeline: bool, threads: int) -> tuple[dict, np.ndarray]:
        """One run over the frames; pipelined on two CUDA streams for a segmenter on CUDA, else threads."""
        asynchronous = bool(getattr(segmenter, "asynchronous", False))
        tracker = StereoTracker(self.robot, self.rig, self.T0, self.config)
        poses = np.empty((len(self.frames), 4, 4))
        seg_ms, opt_ms, done = [], [], []

        def optimise(frame: StereoFrame, segs):
            return tracker.step(segs[0], segs[1], self.q[frame.frame_index])

        def on_frame(frame: StereoFrame, result, timing) -> None:
            done.append(time.perf_counter())
            poses[frame.frame_index] = result.T_cam_base
            seg_ms.append(timing.segment_ms)
            opt_ms.append(timing.optimise_ms)

        with intra_op_threads(threads):
            t0 = time.perf_counter()
            run_pipeline(
                iter(self.frames),
                self.segment_fn(segmenter),
                optimise,
                mode=("cuda-streams" if asynchronous else "threads") if pipeline else "sequential",
                decode_thread=False,
                submit=getattr(segmenter, "submit", None),
                finish=lambda pending: self.convert(pending.result()),
                on_frame=on_frame,
            )
            seconds = time.perf_counter() - t0
        stats = {
            "fps": len(self.frames) / seconds,
            # after the first frame: without the pipeline's fill (the first segmentation has nothing to overlap)
            "steady_fps": (len(done) - 1) / (done[-1] - done[0]) if len(done) > 1 else float("nan"),
            "t_seg_ms": float(np.mean(seg_ms)),
            "t_opt_ms": float(np.mean(opt_ms)),
            "intra_op_threads": threads,
        }
        return stats, poses

    def stage_ms(self, segment, threads: int, n: int = 8) -> tuple[float, float]:
        """Median ms of the segment stage and of one tracker frame, timed alternately over ``n`` frames."""
        tracker = StereoTracker(self.robot, self.rig, self.T0, self.config)
        seg_ms, opt_ms = [], []
        with intra_op_threads(threads):
            for frame in self.frames[:n]:
                t0 = time.perf_counter()
                segs = segment(frame)
                t1 = time.perf_counter()
                tracker.step(segs[0], segs[1], self.q[frame.frame_index])
                t2 = time.perf_counter()
                seg_ms.append(1000 * (t1 - t0))
                opt_ms.append(1000 * (t2 - t1))
        return float(np.median(seg_ms[1:])), float(np.median(opt_ms[1:]))


def sized_segmenter(
    bench: CameraBench, model: Path, threads: int, device: str, net_size: tuple[int, int] | None
) -> tuple[object, tuple[int, int], float, float]:
    """A TorchScript segmenter whose input size (same aspect as the images, multiples of 8) makes its stage
    cost about one tracker frame (the stage's cost grows about linearly with the input's area), or of the
    given ``net_size`` ``(w, h)``."""
    width, height = bench.size
    scale = 1.0
    size = net_size or bench.size
    segmenter = make_segmenter(f"torchscript:{model}", size=f"{size[1]}x{size[0]}", device=device)
    t_seg, t_opt = bench.stage_ms(bench.segment_fn(segmenter), threads)
    for _ in range(0 if net_size else 6):
        if abs(t_seg - t_opt) < 0.06 * t_opt:
            break
        scale = float(np.clip(scale * np.sqrt(t_opt / max(t_seg, 1e-3)), 0.1, 2.0))
        size = (max(8, round(width * scale / 8) * 8), max(8, round(height * scale / 8) * 8))
        segmenter.close()
        segmenter = make_segmenter(f"torchscript:{model}", size=f"{size[1]}x{size[0]}", device=device)
        t_seg, t_opt = bench.stage_ms(bench.segment_fn(segmenter), threads)
    return segmenter, size, t_seg, t_opt


def med(runs: list[dict], key: str) -> float:
    return float(np.median([r[key] for r in runs]))


def summary(
    runs: dict[str, list[dict]], poses: dict[str, list[np.ndarray]], *, decode: bool, on_gpu: bool = False
) -> dict:
    """Medians, speedups, bounds and per-round ratios of one part's runs. The baseline is the sequential run
    with the resources the pipelined run gives each stage: the per-stage share of the CPU threads, or, with
    the segmenter on a GPU (``on_gpu``), the GPU for it and the whole budget for the optimiser."""

    def stage(r: dict) -> float:  # what the segment thread does per frame
        return r["t_seg_ms"] + (r["t_dec_ms"] if decode else 0.0)

    def bound(t_in: float, t_opt: float) -> float:
        return (t_in + t_opt) / max(t_in, t_opt)

    baseline = "sequential" if on_gpu else "sequential-share"
    base = runs[baseline]
    t_seg, t_opt = med(base, "t_seg_ms"), med(base, "t_opt_ms")
    t_in = float(np.median([stage(r) for r in base]))
    base_fps, pipe_fps, seq_fps = (med(runs[m], "fps") for m in (baseline, "pipelined", "sequential"))
    the_bound = bound(t_in, t_opt)
    paired = []
    for a, b in zip(base, runs["pipelined"], strict=True):
        rep_bound = bound(stage(a), a["t_opt_ms"])
        paired.append({"speedup": b["fps"] / a["fps"], "bound": rep_bound, "ratio": b["fps"] / a["fps"] / rep_bound})
    reference = poses["sequential"][0]
    out = {
        "baseline": baseline,
        "t_seg_ms": t_seg,
        "t_opt_ms": t_opt,
        "sequential_fps": base_fps,
        "pipelined_fps": pipe_fps,
        "speedup": pipe_fps / base_fps,
        "bound": the_bound,
        "speedup_over_bound": pipe_fps / base_fps / the_bound,
        "paired": paired,
        "paired_ratio_median": float(np.median([r["ratio"] for r in paired])),
        "paired_ratio_min": float(np.min([r["ratio"] for r in paired])),
        "full_budget_sequential_fps": seq_fps,
        "speedup_over_full_budget_sequential": pipe_fps / seq_fps,
        "pipelined_stage_ms": {k: med(runs["pipelined"], k) for k in runs["pipelined"][0] if k.endswith("_ms")},
        "poses_identical": all(np.array_equal(reference, p) for ps in poses.values() for p in ps),
        "max_pose_difference": float(max(np.abs(reference - p).max() for ps in poses.values() for p in ps)),
        "runs": runs,
    }
    if "steady_fps" in base[0]:
        steady_base, steady_pipe = med(base, "steady_fps"), med(runs["pipelined"], "steady_fps")
        ratios = [
            b["steady_fps"] / a["steady_fps"] / bound(stage(a), a["t_opt_ms"])
            for a, b in zip(base, runs["pipelined"], strict=True)
        ]
        out["steady"] = {
            "what": "frame rates after the first frame (without the pipeline's fill)",
            "sequential_fps": steady_base,
            "pipelined_fps": steady_pipe,
            "speedup": steady_pipe / steady_base,
            "speedup_over_bound": steady_pipe / steady_base / the_bound,
            "paired_ratio_median": float(np.median(ratios)),
        }
    if decode:
        t_dec = med(base, "t_dec_ms")
        out["t_dec_ms"] = t_dec
        out["bound_without_decode"] = bound(t_seg, t_opt)
        out["speedup_over_bound_without_decode"] = out["speedup"] / out["bound_without_decode"]
    return out


def camera_part(bench: CameraBench, segmenter, args) -> dict:
    on_gpu = bool(getattr(segmenter, "asynchronous", False))
    share = args.threads if on_gpu else max(1, args.threads // 2)  # a GPU segmenter leaves the CPU to the tracker
    runs: dict[str, list[dict]] = {m: [] for m in MODES}
    poses: dict[str, list[np.ndarray]] = {m: [] for m in MODES}
    for _ in range(args.reps):
        for mode in MODES:
            stats, T = bench.run(
                segmenter,
                pipeline=mode == "pipelined",
                threads=args.threads if mode == "sequential" else share,
            )
            runs[mode].append(stats)
            poses[mode].append(T)
    return summary(runs, poses, decode=False, on_gpu=on_gpu)


def video_part(seq: Sequence, T0: np.ndarray, config: TrackerConfig, segmenter, args) -> dict:
    share = max(1, args.threads // 2)
    robot = load_robot("med7")
    runs: dict[str, list[dict]] = {m: [] for m in MODES}
    poses: dict[str, list[np.ndarray]] = {m: [] for m in MODES}
    for rep in range(args.reps):
        for mode in MODES:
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
            stages = res.stages
            runs[mode].append(
                {
                    "fps": res.loop_fps,
                    "t_dec_ms": stages["decode_ms_mean"],
                    "t_seg_ms": stages["segment_ms_mean"],
                    "t_opt_ms": stages["optimise_ms_mean"],
                    "latency_ms": stages["latency_ms_mean"],
                    "intra_op_threads": stages["intra_op_threads"],
                    "decode_thread": stages["decode_thread"],
                }
            )
            poses[mode].append(read_track(res.out_dir).T_cam_base)
    return summary(runs, poses, decode=True, on_gpu=bool(getattr(segmenter, "asynchronous", False)))


def report(name: str, part: dict) -> str:
    dec = f", t_dec {part['t_dec_ms']:.1f}" if "t_dec_ms" in part else ""
    resources = "segmenter on the GPU" if part["baseline"] == "sequential" else "each at the per-stage thread share"
    return (
        f"{name}: t_seg {part['t_seg_ms']:.1f} ms, t_opt {part['t_opt_ms']:.1f} ms{dec} ({resources}); "
        f"sequential {part['sequential_fps']:.1f} fps, pipelined {part['pipelined_fps']:.1f} fps: speedup "
        f"{part['speedup']:.2f} of bound {part['bound']:.2f} = {part['speedup_over_bound']:.2f} (paired median "
        f"{part['paired_ratio_median']:.2f}, min {part['paired_ratio_min']:.2f}); "
        f"{part['speedup_over_full_budget_sequential']:.2f}x the full-budget sequential "
        f"{part['full_budget_sequential_fps']:.1f} fps; poses identical: {part['poses_identical']}"
        + (
            f"; after the first frame: speedup {part['steady']['speedup']:.2f} = "
            f"{part['steady']['speedup_over_bound']:.2f} of the bound (paired median "
            f"{part['steady']['paired_ratio_median']:.2f})"
            if "steady" in part
            else ""
        )
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--resolution", default="640x360")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--iters", type=int, default=5)
    ap.add_argument("--reps", type=int, default=6)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--channels", type=int, default=8, help="conv net width (its input size is then sized)")
    ap.add_argument("--part", choices=("camera", "video", "all"), default="all")
    ap.add_argument(
        "--device",
        default="cpu",
        help="the segmenter's device (cuda: two CUDA streams, fp16 and a CUDA graph; the tracker stays on the CPU)",
    )
    ap.add_argument("--net-size", default=None, help="HxW network input instead of sizing it (e.g. 576x960)")
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "pipeline.json")
    args = ap.parse_args()
    width, height = (int(v) for v in args.resolution.lower().split("x"))
    load_before = os.getloadavg()
    config = replace(PAPER, iters=args.iters)
    share = max(1, args.threads // 2)
    result: dict = {}

    with tempfile.TemporaryDirectory(prefix="rtd-bench-pipeline-") as tmp:
        raw = Path(tmp) / "raw"
        synthesize(raw, SynthConfig(frames=args.frames, width=width, height=height, seed=4))
        ingest_bag(raw / "raw", Path(tmp) / "seq")
        seq = Sequence.open(Path(tmp) / "seq")
        T0 = column_matrices(read_table(raw / "truth.parquet", "truth"), "T_cam_base")[0]
        bench = CameraBench(seq, T0, config, list(seq.frames(decode_threads=args.threads)))
        model = Path(tmp) / "convnet.pt"
        torch.jit.script(ConvNet(args.channels).eval()).save(str(model))
        fixed = None
        if args.net_size:
            h, w = (int(v) for v in args.net_size.lower().split("x"))
            fixed = (w, h)
        segmenter, net_size, t_seg_sized, t_opt_sized = sized_segmenter(bench, model, share, args.device, fixed)
        described = segmenter.describe()
        try:
            if args.part in ("camera", "all"):
                result["camera"] = camera_part(bench, segmenter, args)
            if args.part in ("video", "all"):
                result["video"] = video_part(seq, T0, config, segmenter, args)
        finally:
            segmenter.close()

    out = {
        "what": "segmentation (an inline TorchScript conv net) overlapped with optimisation vs sequential, CPU threads",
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
            "stage_threads": share,
            "convnet_channels": args.channels,
            "segmenter": described,
            "net_input_size": list(net_size),
            "sized_t_seg_ms": t_seg_sized,
            "sized_t_opt_ms": t_opt_sized,
        },
        **result,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    for name, part in result.items():
        print(report(name, part))


if __name__ == "__main__":
    main()
