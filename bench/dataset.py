"""Benchmark ``robotrack_data.torch.SequenceDataset``: stereo frames/s through a DataLoader, in order and shuffled.

Content: a synthetic sequence (``rtd synth``, 960x540, seed 0, ``--frames`` frames) ingested with the default
video settings (H.264 crf 17, a keyframe every 30 frames). Each run reads one epoch of both views and the
joints through ``DataLoader(SequenceDataset(...), batch_size, collate_fn=collate)``, with 0 workers (the main
process) and 2 workers (forked), sampled in order, shuffled (seeded) and, with 2 workers, by
``SpanBatchSampler`` (each worker reads a contiguous half). The time runs from the loader's
iterator (worker start included) to the last batch. Each setting is repeated ``--repeats`` times, round-robin,
and the best and median are reported. Two baselines: ``Sequence.frames()`` (one sequential decode of both
views, the floor of in-order reading) and ``Sequence.frame(i)`` in the shuffled order (opens both videos and
seeks for every frame: what a dataset without kept readers would pay). With 0 workers the decoders' seeks per
frame are reported too.

The machine is shared (the JSON records its cores and load average): the timings are upper bounds.

    .venv/bin/python bench/dataset.py [--frames 90] [--repeats 2] [--batch-size 8] [--out bench/results/dataset.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from torch.utils.data import DataLoader

from robotrack_data import __version__
from robotrack_data.ingest import ingest_bag
from robotrack_data.sequence import Sequence
from robotrack_data.synth import SynthConfig, synthesize
from robotrack_data.torch import SequenceDataset, SpanBatchSampler, collate

WIDTH, HEIGHT = 960, 540


def _epoch(dataset: SequenceDataset, workers: int, order: str, batch_size: int) -> tuple[float, int]:
    """Seconds for one epoch and the frames it gave; ``order``: in order, shuffled, or spans
    (:class:`SpanBatchSampler`: each worker its own contiguous span)."""
    if order == "spans":
        spans = SpanBatchSampler(dataset, batch_size, workers)
        loader = DataLoader(dataset, batch_sampler=spans, num_workers=workers, collate_fn=collate)
    else:
        loader = DataLoader(
            dataset,
            batch_size=batch_size,
            shuffle=order == "shuffled",
            num_workers=workers,
            collate_fn=collate,
            generator=torch.Generator().manual_seed(0),
        )
    t0 = time.perf_counter()
    n = sum(len(batch["frame_index"]) for batch in loader)
    return time.perf_counter() - t0, n


def _timed(repeats: int, runs: dict[str, Callable[[], tuple[float, int]]]) -> dict[str, dict[str, Any]]:
    """Each run ``repeats`` times, round-robin; frames/s of the best and the median."""
    times: dict[str, list[float]] = {name: [] for name in runs}
    frames: dict[str, int] = {}
    for _ in range(repeats):
        for name, run in runs.items():
            seconds, frames[name] = run()
            times[name].append(seconds)
    return {
        name: {
            "frames": frames[name],
            "best_s": round(min(t), 3),
            "median_s": round(statistics.median(t), 3),
            "stereo_frames_per_s": round(frames[name] / min(t), 1),
            "median_stereo_frames_per_s": round(frames[name] / statistics.median(t), 1),
        }
        for name, t in times.items()
    }


def _seeks_per_frame(path: Path, shuffle: bool) -> float:
    """Decoder seeks per stereo frame (both views' decoders) of one epoch in the main process."""
    dataset = SequenceDataset(path)
    order = torch.randperm(len(dataset), generator=torch.Generator().manual_seed(0)).tolist() if shuffle else None
    for i in order or range(len(dataset)):
        dataset[i]
    seeks = dataset.decoder_seeks()
    dataset.close()
    return round(seeks / len(dataset), 3)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=90)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "dataset.json")
    args = parser.parse_args()
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        synth = synthesize(Path(tmp) / "raw", SynthConfig(frames=args.frames, width=WIDTH, height=HEIGHT, seed=0))
        assert synth.bag_path is not None
        path = Path(tmp) / "seq"
        ingest_bag(synth.bag_path, path)
        seq = Sequence.open(path)
        dataset = SequenceDataset(path)
        shuffled = torch.randperm(len(seq), generator=torch.Generator().manual_seed(0)).tolist()

        def sequential_decode() -> tuple[float, int]:
            t0 = time.perf_counter()
            n = sum(1 for _ in seq.frames())
            return time.perf_counter() - t0, n

        def frame_per_call() -> tuple[float, int]:
            t0 = time.perf_counter()
            for i in shuffled:
                seq.frame(i)
            return time.perf_counter() - t0, len(shuffled)

        runs: dict[str, Callable[[], tuple[float, int]]] = {
            "baseline Sequence.frames() in order": sequential_decode,
            "baseline Sequence.frame(i) shuffled": frame_per_call,
        }
        for workers, order in ((0, "in order"), (0, "shuffled"), (2, "in order"), (2, "spans"), (2, "shuffled")):
            name = f"DataLoader {workers} workers {order}"
            runs[name] = lambda w=workers, o=order: _epoch(dataset, w, o, args.batch_size)
        results = _timed(args.repeats, runs)
        seeks = {"in order": _seeks_per_frame(path, False), "shuffled": _seeks_per_frame(path, True)}

    out = {
        "benchmark": "dataset",
        "what": "stereo frames/s of robotrack_data.torch.SequenceDataset (both views + joints) through a DataLoader",
        "rtd_version": __version__,
        "machine": {
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "torch": torch.__version__,
            "loadavg_before": load_before,
            "loadavg_after": os.getloadavg(),
            "note": "shared machine: other jobs ran at the same time, timings are upper bounds",
        },
        "settings": {
            "resolution": [WIDTH, HEIGHT],
            "frames": args.frames,
            "gop": 30,
            "batch_size": args.batch_size,
            "repeats": args.repeats,
        },
        "runs": results,
        "decoder_seeks_per_stereo_frame_0_workers": seeks,
    }
    for name, r in results.items():
        print(f"{name:42s} {r['stereo_frames_per_s']:7.1f} stereo frames/s (median {r['median_stereo_frames_per_s']})")
    print(f"decoder seeks per stereo frame (0 workers): {seeks}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
