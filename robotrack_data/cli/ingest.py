"""``rtd ingest``: ROS 2 bags (sqlite3, MCAP; ROS 1 where rosbags reads it) -> sequence folders."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import click

from robotrack_data.cli.common import error_message, progress_bar, reports_errors, topic_options

if TYPE_CHECKING:
    from robotrack_data.ingest import IngestResult


def _print_topics(bag: Path) -> None:
    from robotrack_data.bags import BagError, discover_topics, list_topics

    topics = list_topics(bag)
    width = max((len(t.topic) for t in topics), default=5)
    click.echo(f"{bag}: {len(topics)} topics")
    for t in topics:
        click.echo(f"  {t.topic:<{width}}  {t.msgtype:<32} {t.count:8d}")
    try:
        chosen = discover_topics(topics)
    except BagError as err:
        click.echo(f"discovery: {error_message(err)}")
        return
    click.echo("discovered:")
    for key, value in chosen.to_dict().items():
        if not key.endswith("_type"):
            click.echo(f"  {key:<12} {value}")


@click.command()
@click.argument("source", type=click.Path(path_type=Path, exists=True))
@click.option(
    "--out",
    "out",
    type=click.Path(path_type=Path, file_okay=False),
    default=None,
    help="Sequence folder for one bag (default: ./sequences/<bag name>); the DATASET folder for a folder "
    "of bags (each becomes DATASET/sequences/<bag name>/).",
)
@click.option(
    "--list", "list_only", is_flag=True, help="Show the bag's topics and what discovery picks; write nothing."
)
@topic_options
@click.option("--every", default=1, show_default=True, type=int, help="Keep every N-th stereo pair.")
@click.option("--fps", default=None, type=float, help="Keep at most this many stereo pairs per second (by stamp).")
@click.option(
    "--lossless",
    is_flag=True,
    help="Bit-exact video (libx264rgb, qp 0, bgr24) instead of quasi-lossless crf 17 yuv420p.",
)
@click.option("--crf", default=None, type=int, help="x264 constant rate factor (default 17; lower is better).")
@click.option("--preset", default=None, help="x264 preset (default chosen by bench/video_presets.py).")
@click.option(
    "--keep-depth",
    is_flag=True,
    help="Also keep the bag's depth topic: per frame the depth image nearest its stamp (within "
    "--sync-tolerance) as depth/NNNNNN.png (16-bit, millimetres, 0 = invalid) and depth.parquet, so that "
    "rtd calibrate needs no bag. 16UC1 is kept exactly, 32FC1 metres to the millimetre.",
)
@click.option(
    "--recover",
    is_flag=True,
    help="Ingest what can still be read of a truncated or damaged bag: an MCAP up to its last whole record "
    "(a recorder killed before the footer), past chunks that fail their CRC or checks; a sqlite3 bag's "
    "readable rows. What was dropped is recorded in meta.json (recovery) and reported. For a recording with "
    "no metadata.yaml, give its .mcap file.",
)
@click.option("--jobs", default=1, show_default=True, type=int, help="Bags ingested in parallel (folder input).")
@click.option("--force", is_flag=True, help="Replace existing sequence folders.")
@reports_errors
def ingest(
    source: Path,
    out: Path | None,
    list_only: bool,
    left: str | None,
    right: str | None,
    camera_info_left: str | None,
    camera_info_right: str | None,
    joints: str | None,
    sync_tolerance: float,
    every: int,
    fps: float | None,
    lossless: bool,
    crf: int | None,
    preset: str | None,
    keep_depth: bool,
    recover: bool,
    jobs: int,
    force: bool,
) -> None:
    """Turn a ROS bag (or a folder of bags) into sequence folders.

    Each sequence gets video/left.mp4 and video/right.mp4 (H.264, fixed keyframe interval), frames.parquet
    (stereo pairs matched by header stamp), joints.parquet, frame_joints.parquet, calibration.parquet
    (camera_info + T_right_left), tf.parquet and meta.json (with --keep-depth also depth/ and
    depth.parquet). Images without a partner within --sync-tolerance are counted and skipped, never
    shifted. Output appears only when complete. A truncated or damaged bag is refused with one line; --recover
    ingests what is still whole and records what was dropped.
    """
    from dataclasses import replace

    from robotrack_data.bags import bag_name, find_bags, is_bag
    from robotrack_data.errors import RtdError
    from robotrack_data.ingest import IngestOptions, ingest_bag, ingest_folder
    from robotrack_data.video import EncoderSettings

    if list_only:
        _print_topics(source)
        return
    encoder = EncoderSettings.lossless_rgb() if lossless else EncoderSettings()
    if crf is not None:
        if lossless:
            raise RtdError("--crf does not apply to --lossless")
        encoder = replace(encoder, crf=crf)
    if preset is not None:
        encoder = replace(encoder, preset=preset)
    options = IngestOptions(
        left=left,
        right=right,
        camera_info_left=camera_info_left,
        camera_info_right=camera_info_right,
        joints=joints,
        sync_tolerance_ns=round(sync_tolerance * 1e6),
        every=every,
        fps=fps,
        encoder=encoder,
        keep_depth=keep_depth,
        recover=recover,
    )
    if source.is_dir() and not is_bag(source):
        if out is None:
            raise RtdError(f"{source} is a folder of bags: give the dataset folder with --out DATASET")
        bags = find_bags(source)
        if not bags:
            raise RtdError(f"{source}: no ROS bags in this folder")
        with progress_bar(f"ingest {len(bags)} bags", len(bags)) as progress:
            folder = ingest_folder(bags, out, options, jobs=jobs, force=force, progress=progress)
        for r in folder.results:
            _summary(r)
        for (bag, _), err in zip(folder.failures, folder.errors, strict=True):
            message = error_message(err)
            where = "" if message.startswith(str(bag)) else f"{bag}: "  # most messages name their bag already
            click.echo(f"error: {where}{message}", err=True)
        click.echo(f"{len(folder.results)} of {len(bags)} bags ingested into {out / 'sequences'}")
        if folder.failures:
            raise SystemExit(1)
        return
    seq_dir = out if out is not None else Path("sequences") / bag_name(source)
    with progress_bar(f"ingest {bag_name(source)}", 1) as progress:
        result = ingest_bag(source, seq_dir, options, force=force, progress=progress)
    _summary(result)


def _summary(r: IngestResult) -> None:
    rate = r.n_frames / max(r.seconds, 1e-9)
    click.echo(
        f"wrote {r.out_dir}: {r.n_frames} stereo frames over {r.duration_s:.1f} s in {r.seconds:.1f} s "
        f"({rate:.1f} frames/s)"
    )
    click.echo(
        f"  unmatched: {r.unmatched_left} left, {r.unmatched_right} right; decimated: {r.decimated}; "
        f"joint samples: {r.joint_samples}"
    )
    for w in r.warnings:
        click.secho(f"  warning: {w}", fg="yellow", err=True)
