"""Benchmark ``rtd ingest``: throughput against a bare PyAV encode, and peak memory against bag length.

1. Overhead: a 1920x1080 synthetic bag is ingested (read, pair, decode, encode both views, tables); the
   same decoded frames are then encoded by a bare PyAV loop with the same encoder settings. The ratio
   ingest time / bare encode time is the overhead of everything that is not encoding (aim <= 1.25).
2. Memory: a short bag and a 4x longer one are ingested in fresh subprocesses; their peak RSS must not
   grow with the bag length (streaming, bounded buffers).

Writes JSON (default bench/results/ingest.json).

    .venv/bin/python bench/ingest.py [--frames 24] [--out bench/results/ingest.json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from fractions import Fraction
from pathlib import Path

import av
import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from robotrack_data import __version__
from robotrack_data.bags import decode_image
from robotrack_data.ingest import ingest_bag
from robotrack_data.synth import SynthConfig, synthesize
from robotrack_data.video import EncoderSettings

# VmHWM (peak RSS of this process image); ru_maxrss would carry the forking parent's peak across exec
_RSS_CHILD = """
import sys
from pathlib import Path
from robotrack_data.ingest import ingest_bag
r = ingest_bag(sys.argv[1], sys.argv[2])
hwm = next(line for line in Path("/proc/self/status").read_text().splitlines() if line.startswith("VmHWM"))
print(r.n_frames, int(hwm.split()[1]))
"""


def _frames(bag: Path) -> dict[str, list[np.ndarray]]:
    out: dict[str, list[np.ndarray]] = {"left": [], "right": []}
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        conns = [c for c in reader.connections if c.topic.endswith("image_rect_color")]
        for conn, _, raw in reader.messages(conns):
            view = "left" if "/left/" in conn.topic else "right"
            out[view].append(decode_image(reader.deserialize(raw, conn.msgtype), conn.msgtype))
    return out


def bare_encode(frames: list[np.ndarray], path: Path, fps: float, settings: EncoderSettings) -> None:
    """A plain PyAV encode loop: the floor any ingest must stand on."""
    h, w = frames[0].shape[:2]
    with av.open(str(path), "w") as container:
        stream = container.add_stream(settings.codec, rate=Fraction(fps).limit_denominator(1000))
        stream.width, stream.height, stream.pix_fmt = w, h, settings.pix_fmt
        stream.options = settings.codec_options()
        for img in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(img, format="bgr24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)


def overhead(tmp: Path, frames: int) -> dict[str, float]:
    synth = synthesize(tmp / "hd", SynthConfig(frames=frames, width=1920, height=1080, seed=0))
    t0 = time.perf_counter()
    result = ingest_bag(synth.bag_path, tmp / "hd_seq")
    t_ingest = time.perf_counter() - t0
    images = _frames(synth.bag_path)
    settings = EncoderSettings()
    t0 = time.perf_counter()
    for view in ("left", "right"):
        bare_encode(images[view], tmp / f"bare_{view}.mp4", 10.0, settings)
    t_bare = time.perf_counter() - t0
    return {
        "frames": result.n_frames,
        "resolution": "1920x1080",
        "ingest_s": round(t_ingest, 3),
        "bare_encode_s": round(t_bare, 3),
        "ingest_stereo_frames_per_s": round(result.n_frames / t_ingest, 2),
        "bare_stereo_frames_per_s": round(result.n_frames / t_bare, 2),
        "overhead_ratio": round(t_ingest / t_bare, 3),
        "preset": settings.preset,
    }


def memory(tmp: Path, frames: int) -> dict[str, object]:
    rows = {}
    for label, n in (("short", frames), ("long", 4 * frames)):
        synth = synthesize(tmp / f"mem_{label}", SynthConfig(frames=n, width=960, height=540, seed=1))
        out = subprocess.run(
            [sys.executable, "-c", _RSS_CHILD, str(synth.bag_path), str(tmp / f"mem_{label}_seq")],
            check=True,
            capture_output=True,
            text=True,
        ).stdout.split()
        bag_mb = sum(p.stat().st_size for p in synth.bag_path.rglob("*") if p.is_file()) / 1e6
        rows[label] = {"frames": int(out[0]), "bag_mb": round(bag_mb, 1), "peak_rss_mb": round(int(out[1]) / 1024, 1)}
    rows["rss_growth_ratio"] = round(rows["long"]["peak_rss_mb"] / rows["short"]["peak_rss_mb"], 3)  # type: ignore[index]
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--out", type=Path, default=Path("bench/results/ingest.json"))
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        result = {
            "benchmark": "ingest",
            "rtd_version": __version__,
            "cpu_count": os.cpu_count(),
            "overhead": overhead(Path(tmp), args.frames),
            "memory": memory(Path(tmp), args.frames),
        }
    ov, mem = result["overhead"], result["memory"]
    print(
        f"ingest {ov['ingest_stereo_frames_per_s']} stereo frames/s vs bare encode {ov['bare_stereo_frames_per_s']}"
        f" -> overhead {ov['overhead_ratio']}x"
    )
    print(
        f"peak RSS short {mem['short']['peak_rss_mb']} MB ({mem['short']['frames']} frames), "
        f"long {mem['long']['peak_rss_mb']} MB ({mem['long']['frames']} frames)"
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
