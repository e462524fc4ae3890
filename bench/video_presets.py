"""Benchmark x264 presets for the dataset videos on rendered 1080p frames; choose the default preset.

Content: the left images of a synthetic sequence (``rtd synth``, 1920x1080, seed 0) read back from its bag
(``bgra8`` -> BGR). For each preset (crf 17, yuv420p, GOP 30) it measures encode and decode frames/s with
:class:`VideoWriter` / :class:`VideoReader`, PSNR over all frames against the source BGR and bytes per frame;
then libx264rgb qp 0 (bit-exact check); then the per-frame conversion paths (PyAV's implicit swscale
conversion, OpenCV's ``COLOR_BGR2YUV_I420``, the writer's) and the writer against a bare PyAV encode loop.

Timing: the machine is shared, so each timed run first waits (up to 15 s) until other processes use under
0.2 cores, every measurement is repeated ``--repeats`` times round-robin (each preset once per round), and
the best (least disturbed) run is reported, with the median, the cores this process and others used
during the best run (``/proc/stat``) and the load average.
Encode time runs from the first frame to the closed file (flush included); decode from open to the last
frame as BGR arrays.

Default preset rule: the smallest files among the presets that encode 1080p at >= 15 frames/s with
PSNR >= 40 dB on this machine (a dataset should be compact; 15 frames/s per view keeps a 10 Hz stereo
recording near real time). Conversion rule (``EncoderSettings.conversion``): the
faster end to end at that preset; within 5 % (the noise here), the one with the higher PSNR.

    .venv/bin/python bench/video_presets.py [--frames 24] [--repeats 3] [--out bench/results/video_presets.json]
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
from dataclasses import replace
from fractions import Fraction
from pathlib import Path
from typing import Any

import av
import cv2
import numpy as np
from av.video.reformatter import VideoReformatter
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from robotrack_data import __version__
from robotrack_data.synth import SynthConfig, Topics, synthesize
from robotrack_data.video import DEFAULT_PRESET, EncoderSettings, VideoReader, VideoWriter, mse, psnr_from_mse
from robotrack_data.video.settings import DEFAULT_CONVERSION
from robotrack_data.video.writer import CONVERSION_FLAGS

PRESETS = ("ultrafast", "superfast", "veryfast", "faster", "fast", "medium")
MIN_ENCODE_FPS = 15.0
MIN_PSNR_DB = 40.0
NOISE = 0.05  # relative speed differences below this are not trusted on a shared 2-core machine


class Timer:
    """Wall time of a block, its own CPU time, and the CPU cores other processes used meanwhile (/proc/stat)."""

    def __enter__(self) -> Timer:
        self._busy0, self._cpu0, self._t0 = _busy_seconds(), time.process_time(), time.perf_counter()
        return self

    def __exit__(self, *exc: object) -> None:
        self.wall = time.perf_counter() - self._t0
        self.cpu = time.process_time() - self._cpu0
        self.foreign_cores = max(_busy_seconds() - self._busy0 - self.cpu, 0.0) / self.wall


def _busy_seconds() -> float:
    """CPU seconds spent busy (or stolen by the hypervisor) since boot; 0 where /proc/stat is missing."""
    try:
        fields = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:9]]
    except OSError:
        return 0.0
    return (sum(fields) - fields[3] - fields[4]) / os.sysconf("SC_CLK_TCK")


def wait_for_quiet(max_wait_s: float = 15.0, threshold_cores: float = 0.2) -> float:
    """Wait until other processes use less than ``threshold_cores`` (the machine is shared); return their load."""
    deadline = time.monotonic() + max_wait_s
    while True:
        busy0 = _busy_seconds()
        time.sleep(0.5)
        foreign = (_busy_seconds() - busy0) / 0.5
        if foreign < threshold_cores or time.monotonic() > deadline:
            return foreign


def load_left_images(frames: int, workdir: Path) -> tuple[np.ndarray, float]:
    """``(N, 1080, 1920, 3)`` uint8 BGR left images of a fresh synthetic sequence, and its fps."""
    config = SynthConfig(frames=frames, width=1920, height=1080, seed=0)
    result = synthesize(workdir / "seq", config, force=True)
    typestore = get_typestore(Stores.ROS2_HUMBLE)
    images = []
    with AnyReader([result.bag_path], default_typestore=typestore) as reader:
        connections = [c for c in reader.connections if c.topic == Topics().left_image]
        for connection, _, raw in reader.messages(connections=connections):
            msg = reader.deserialize(raw, connection.msgtype)
            assert msg.encoding == "bgra8", msg.encoding
            images.append(msg.data.reshape(msg.height, msg.width, 4)[..., :3])
    return np.ascontiguousarray(np.stack(images)), config.fps


def encode(frames: np.ndarray, path: Path, fps: float, settings: EncoderSettings) -> tuple[Timer, int]:
    """Encode with VideoWriter; return (timer, bytes)."""
    wait_for_quiet()
    with Timer() as timer, VideoWriter(path, frames.shape[2], frames.shape[1], fps, settings) as writer:
        for frame in frames:
            writer.write(frame)
    assert writer.info is not None
    return timer, writer.info.bytes


def decode(path: Path, frames: np.ndarray) -> tuple[Timer, float, bool]:
    """Decode with VideoReader; return (timer, PSNR dB over all frames, bit-exact)."""
    errors = []
    wait_for_quiet()
    with Timer() as timer, VideoReader(path) as video:
        decoded = list(video)  # as a user would iterate
    assert len(decoded) == len(frames)
    for (_, _, frame), source in zip(decoded, frames, strict=True):
        errors.append(mse(source, frame))
    value = statistics.fmean(errors)
    return timer, psnr_from_mse(value), value == 0.0


def bare_pyav_encode(frames: np.ndarray, path: Path, fps: float, settings: EncoderSettings, *, cv2_i420: bool) -> None:
    """The loop a user would write with PyAV alone (same encoder options), for the overhead comparison."""
    with av.open(str(path), "w", format="mp4") as container:
        stream = container.add_stream(settings.codec, rate=Fraction(fps), options=settings.codec_options())
        stream.width, stream.height, stream.pix_fmt = frames.shape[2], frames.shape[1], settings.pix_fmt
        stream.codec_context.thread_type = settings.thread_type.upper()
        for i, frame in enumerate(frames):
            if cv2_i420:
                vframe = av.VideoFrame.from_ndarray(cv2.cvtColor(frame, cv2.COLOR_BGR2YUV_I420), format="yuv420p")
            else:
                vframe = av.VideoFrame.from_ndarray(frame, format="bgr24")  # the encoder converts it
            vframe.pts = i
            container.mux(stream.encode(vframe))
        container.mux(stream.encode(None))


def best_of(fn: Callable[[], Any], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def conversions(frames: np.ndarray, repeats: int) -> dict[str, dict[str, float]]:
    """Per-frame BGR -> yuv420p -> BGR conversion cost (ms) and the PSNR of the round trip (no codec)."""
    sample = frames[: min(len(frames), 8)]
    reformatter = VideoReformatter()

    def implicit(f: np.ndarray) -> av.VideoFrame:  # what the encoder does with a bgr24 frame
        return av.VideoFrame.from_ndarray(f, format="bgr24").reformat(format="yuv420p")

    def opencv(f: np.ndarray) -> av.VideoFrame:
        return av.VideoFrame.from_ndarray(cv2.cvtColor(f, cv2.COLOR_BGR2YUV_I420), format="yuv420p")

    def writer(f: np.ndarray) -> av.VideoFrame:
        frame = av.VideoFrame.from_numpy_buffer(f, format="bgr24")
        return reformatter.reformat(frame, format="yuv420p", interpolation=CONVERSION_FLAGS)

    decoders: dict[str, Callable[[av.VideoFrame], np.ndarray]] = {
        "pyav_to_ndarray_bgr24": lambda fr: fr.to_ndarray(format="bgr24"),
        "cv2_yuv2bgr_i420": lambda fr: cv2.cvtColor(fr.to_ndarray(), cv2.COLOR_YUV2BGR_I420),
    }
    out: dict[str, dict[str, float]] = {}
    for name, fn in {"pyav_implicit_bgr24": implicit, "cv2_bgr2yuv_i420": opencv, "video_writer": writer}.items():
        ms = best_of(lambda fn=fn: [fn(f) for f in sample], repeats) / len(sample) * 1000
        yuv = [fn(f) for f in sample]
        row = {"encode_side_ms_per_frame": round(ms, 2)}
        for dname, dfn in decoders.items():
            dms = best_of(lambda dfn=dfn, yuv=yuv: [dfn(fr) for fr in yuv], repeats) / len(sample) * 1000
            value = statistics.fmean(mse(s, dfn(fr)) for s, fr in zip(sample, yuv, strict=True))
            row[f"{dname}_ms_per_frame"] = round(dms, 2)
            row[f"psnr_db_with_{dname}"] = round(psnr_from_mse(value), 2)
        out[name] = row
    return out


def summarize(timers: list[Timer], n: int, prefix: str) -> dict[str, float]:
    """Best and median frames/s of repeated runs, with the other processes' load during the best one."""
    best = min(timers, key=lambda t: t.wall)
    return {
        f"{prefix}_fps_best": round(n / best.wall, 2),
        f"{prefix}_fps_median": round(n / statistics.median(t.wall for t in timers), 2),
        f"{prefix}_own_cores_best": round(best.cpu / best.wall, 2),
        f"{prefix}_foreign_cores_best": round(best.foreign_cores, 2),
    }


def encode_paths(
    frames: np.ndarray, fps: float, preset: str, workdir: Path, repeats: int
) -> dict[str, dict[str, float]]:
    """End-to-end encode frames/s at ``preset``: bare PyAV loops against VideoWriter's conversions and threads."""
    settings = EncoderSettings(preset=preset)

    def bare(path: Path, cv2_i420: bool) -> Timer:
        wait_for_quiet()
        with Timer() as timer:
            bare_pyav_encode(frames, path, fps, settings, cv2_i420=cv2_i420)
        return timer

    variants: dict[str, Callable[[Path], Timer]] = {
        "bare_pyav_implicit_bgr24": lambda p: bare(p, False),
        "bare_pyav_cv2_i420": lambda p: bare(p, True),
        "video_writer_swscale": lambda p: encode(frames, p, fps, settings)[0],
        "video_writer_opencv": lambda p: encode(frames, p, fps, replace(settings, conversion="opencv"))[0],
        "video_writer_swscale_slice_threads": lambda p: encode(frames, p, fps, replace(settings, thread_type="slice"))[
            0
        ],
    }
    timers: dict[str, list[Timer]] = {k: [] for k in variants}
    for _ in range(repeats):
        for name, fn in variants.items():
            timers[name].append(fn(workdir / f"{name}.mp4"))
    out: dict[str, dict[str, float]] = {}
    for name, ts in timers.items():
        path = workdir / f"{name}.mp4"
        _, quality, _ = decode(path, frames)
        out[name] = {
            **summarize(ts, len(frames), "encode"),
            "psnr_db": round(quality, 2),
            "bytes_per_frame": path.stat().st_size // len(frames),
        }
        path.unlink()
    return out


def measure_presets(frames: np.ndarray, fps: float, workdir: Path, repeats: int) -> dict[str, dict[str, Any]]:
    """Every preset (and lossless RGB) encoded and decoded ``repeats`` times, round-robin."""
    n = len(frames)
    candidates = {p: EncoderSettings(preset=p) for p in PRESETS}
    candidates["lossless_rgb"] = EncoderSettings.lossless_rgb()
    runs: dict[str, dict[str, list[Any]]] = {
        k: {"enc": [], "dec": [], "psnr": [], "bytes": [], "exact": []} for k in candidates
    }
    for _ in range(repeats):
        for name, settings in candidates.items():
            path = workdir / f"{name}.mp4"
            enc, size = encode(frames, path, fps, settings)
            dec, quality, exact = decode(path, frames)
            for key, value in zip(runs[name], (enc, dec, quality, size, exact), strict=True):
                runs[name][key].append(value)
            path.unlink()
    results: dict[str, dict[str, Any]] = {}
    for name, run in runs.items():
        settings = candidates[name]
        quality = run["psnr"][0]
        results[name] = {
            "codec": settings.codec,
            "preset": settings.preset,
            "crf": settings.crf,
            "qp": settings.qp,
            "pix_fmt": settings.pix_fmt,
            **summarize(run["enc"], n, "encode"),
            **summarize(run["dec"], n, "decode"),
            "psnr_db": round(quality, 3) if np.isfinite(quality) else "inf",
            "bit_exact": bool(all(run["exact"])),
            "bytes_per_frame": int(statistics.median(run["bytes"]) // n),
            "mbit_per_s": round(statistics.median(run["bytes"]) * 8 / (n / fps) / 1e6, 1),
        }
    return results


def choose_preset(presets: dict[str, dict[str, Any]]) -> tuple[str, str]:
    """The smallest files among presets that encode 1080p at >= MIN_ENCODE_FPS with PSNR >= MIN_PSNR_DB."""
    ok = [
        p for p in PRESETS if presets[p]["encode_fps_best"] >= MIN_ENCODE_FPS and presets[p]["psnr_db"] >= MIN_PSNR_DB
    ]
    if not ok:
        raise SystemExit(f"no preset reaches {MIN_ENCODE_FPS:g} frames/s and {MIN_PSNR_DB:g} dB")
    choice = min(ok, key=lambda p: presets[p]["bytes_per_frame"])
    r = presets[choice]
    return choice, (
        f"smallest files among presets encoding 1080p at >= {MIN_ENCODE_FPS:g} frames/s with PSNR >= "
        f"{MIN_PSNR_DB:g} dB on {os.cpu_count()} cores: {r['encode_fps_best']} frames/s, {r['psnr_db']} dB, "
        f"{r['bytes_per_frame'] / 1e3:.0f} kB/frame"
    )


def choose_conversion(paths: dict[str, dict[str, float]]) -> tuple[str, str]:
    """The faster writer conversion end to end; within 5 % (the noise here) the one with the higher PSNR."""
    sw, cv = paths["video_writer_swscale"], paths["video_writer_opencv"]
    ratio = cv["encode_fps_best"] / sw["encode_fps_best"]
    if abs(ratio - 1) <= NOISE:
        choice = "swscale" if sw["psnr_db"] >= cv["psnr_db"] else "opencv"
        why = f"encode speeds within {NOISE:.0%} (opencv/swscale = {ratio:.2f}): higher PSNR"
    else:
        choice = "opencv" if ratio > 1 else "swscale"
        why = f"faster end to end (opencv/swscale = {ratio:.2f})"
    return choice, (
        f"{why}; swscale {sw['encode_fps_best']} frames/s {sw['psnr_db']} dB, "
        f"opencv {cv['encode_fps_best']} frames/s {cv['psnr_db']} dB"
    )


def print_table(presets: dict[str, dict[str, Any]], choice: str) -> None:
    print(
        f"{'settings':14s} {'enc fps':>8s} {'(med)':>7s} {'dec fps':>8s} {'PSNR dB':>8s} {'kB/fr':>6s} {'Mbit/s':>7s}"
    )
    for name, r in presets.items():
        mark = "  <- default" if name == choice else ("  bit-exact" if r["bit_exact"] else "")
        print(
            f"{name:14s} {r['encode_fps_best']:8.1f} {r['encode_fps_median']:7.1f} {r['decode_fps_best']:8.1f} "
            f"{r['psnr_db']!s:>8s} {r['bytes_per_frame'] / 1e3:6.0f} {r['mbit_per_s']:7.1f}{mark}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=Path("bench/results/video_presets.json"))
    args = parser.parse_args()
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        frames, fps = load_left_images(args.frames, work)
        presets = measure_presets(frames, fps, work, args.repeats)
        choice, reason = choose_preset(presets)
        paths = encode_paths(frames, fps, choice, work, args.repeats)
        convert = conversions(frames, args.repeats)
    conversion, conversion_reason = choose_conversion(paths)
    results = {
        "benchmark": "video_presets",
        "rtd_version": __version__,
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "pyav": av.__version__,
        "ffmpeg": av.library_versions.get("libavcodec"),
        "load_average_before": [round(v, 2) for v in load_before],
        "load_average_after": [round(v, 2) for v in os.getloadavg()],
        "content": {
            "source": "rtd synth left images (bgra8 -> BGR)",
            "frames": len(frames),
            "width": 1920,
            "height": 1080,
            "fps": fps,
            "seed": 0,
        },
        "repeats": args.repeats,
        "rule": f"smallest bytes/frame among presets with encode >= {MIN_ENCODE_FPS:g} frames/s and PSNR >= "
        f"{MIN_PSNR_DB:g} dB",
        "presets": presets,
        "encode_paths_at_chosen_preset": paths,
        "conversions_no_codec": convert,
        "choice": {
            "preset": choice,
            "reason": reason,
            "conversion": conversion,
            "conversion_reason": conversion_reason,
            "defaults_in_settings_py": {"preset": DEFAULT_PRESET, "conversion": DEFAULT_CONVERSION},
        },
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print_table(presets, choice)
    print(f"\nencode paths at preset {choice} (frames/s best/median, PSNR dB, kB/frame):")
    for name, r in paths.items():
        print(
            f"  {name:36s} {r['encode_fps_best']:6.1f} {r['encode_fps_median']:6.1f} {r['psnr_db']:6.2f} "
            f"{r['bytes_per_frame'] / 1e3:6.0f}"
        )
    print("conversions without the codec (ms/frame; round-trip PSNR dB):")
    for name, r in convert.items():
        print(f"  {name:22s} {r}")
    print(f"\nchosen default preset: {choice} ({reason})")
    print(f"chosen conversion: {conversion} ({conversion_reason})")
    if (choice, conversion) != (DEFAULT_PRESET, DEFAULT_CONVERSION):
        print(f"NOTE: settings.py has DEFAULT_PRESET = {DEFAULT_PRESET!r}, DEFAULT_CONVERSION = {DEFAULT_CONVERSION!r}")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
