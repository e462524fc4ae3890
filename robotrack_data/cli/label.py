"""``rtd label``: segmentation labels rendered from a trusted pose (a track or a static calibration)."""

from __future__ import annotations

from pathlib import Path

import click

from robotrack_data.cli.common import (
    progress_bar,
    reports_errors,
    robot_spec,
    tag_plate_occluders,
    tag_plate_options,
    track_robot,
    track_robot_options,
)


@click.command()
@click.argument("seqdir", type=click.Path(path_type=Path, file_okay=False, exists=True))
@click.option("--track", "run", default=None, help="Pose source: the track SEQDIR/tracks/RUN/poses.parquet.")
@click.option(
    "--static",
    type=click.Path(path_type=Path, dir_okay=False, exists=True),
    default=None,
    help='Pose source: a static calibration JSON {"T_cam_base": 4x4} (as `rtd calibrate` writes it), every frame.',
)
@click.option(
    "--synth",
    type=click.Path(path_type=Path, file_okay=False, exists=True),
    default=None,
    help="Labels from the synthetic truth: the exact silhouettes of the rtd synth folder SEQDIR was ingested from "
    "(every frame kept; occluders already applied).",
)
@click.option(
    "--masks",
    type=click.Path(path_type=Path, file_okay=False, exists=True),
    default=None,
    help="The segmenter's masks (PNG folders left/, right/ or left.mp4, right.mp4) for the IoU gate.",
)
@click.option(
    "--min-iou",
    type=click.FloatRange(0.0, 1.0),
    default=0.85,
    show_default=True,
    help="With --masks: keep a frame only where the rendered silhouette's IoU with the mask (> 0.5) reaches "
    "this in both views.",
)
@click.option(
    "--ignore-px",
    type=click.IntRange(min=0),
    default=0,
    show_default=True,
    help="Mark pixels within this many pixels of the silhouette's boundary 255 (ignore); 0: no band.",
)
@click.option(
    "--occluded-px",
    type=click.IntRange(min=0),
    default=None,
    help="With --masks: where the render shows the robot and the masks do not, in a patch at least this many "
    "pixels deep (something rtd does not model may hide the robot there: a hand, an instrument), mark 255 "
    "(ignore); thinner misses along the outline keep the render's label. 0: off.  [default: 3 with --masks]",
)
@click.option(
    "--out",
    type=click.Path(path_type=Path, file_okay=False),
    default=None,
    help="Output folder (default SEQDIR/labels/RUN, SEQDIR/labels/<static file's stem> or SEQDIR/labels/synth).",
)
@tag_plate_options
@track_robot_options
@click.option("--force", is_flag=True, help="Replace an existing output folder.")
@click.pass_context
@reports_errors
def label(
    ctx: click.Context,
    seqdir: Path,
    run: str | None,
    static: Path | None,
    synth: Path | None,
    masks: Path | None,
    min_iou: float,
    ignore_px: int,
    occluded_px: int | None,
    out: Path | None,
    tag_plate: Path | None,
    plate_size: float,
    plate_thickness: float,
    robot: str,
    urdf: str | None,
    package_paths: tuple[str, ...],
    ee_link: str | None,
    force: bool,
) -> None:
    """Write segmentation labels of SEQDIR: the rendered robot silhouette of both views, where the pose is trusted.

    Each frame's robot is posed with its joints and T_cam_base (left camera <- robot base; the right view through
    T_right_left) from --track RUN or --static FILE, and rendered with the --tag-plate occluder (labelled
    background, as a segmenter sees it). A frame is kept when its pose is finite, the track's quality flag is
    converged (poses without a flag, imports and --static, need --masks), and with --masks its IoU with the
    segmenter's mask reaches --min-iou in both views. Writes OUT/left/NNNNNN.png and OUT/right/NNNNNN.png for the
    kept frames (8-bit: 0 background, 1 robot, 255 ignore), OUT/labels.parquet (every frame: kept or the reason
    for the drop, quality, IoU per view, the source video and frame index of each image -- images are not
    copied --, the label paths, the source and its sha256) and OUT/labels.json (the parameters).

    --synth RAW (a sequence ingested from an rtd synth recording RAW) takes the labels from the synthetic truth
    instead: RAW's exact silhouettes, every frame (the training data of `rtd train-segmenter` on rendered scenes).
    """
    from robotrack_data.robot import load_robot, parse_package_paths
    from robotrack_data.sequence import Sequence
    from tracking.label import write_labels

    if sum(x is not None for x in (run, static, synth)) != 1:
        raise click.UsageError("give one pose source: --track RUN, --static FILE or --synth RAW")
    if occluded_px and masks is None:
        raise click.UsageError("--occluded-px needs --masks (the masks show what hides the robot)")
    seq = Sequence.open(seqdir)
    if run is not None:
        model = track_robot(ctx, seq.path / "tracks" / run, robot, urdf, ee_link, package_paths)
    else:
        model = load_robot(robot_spec(robot, urdf), ee_link=ee_link, package_paths=parse_package_paths(package_paths))
    occluders = tag_plate_occluders(model, tag_plate, plate_size, plate_thickness)
    name = run or (static.stem if static is not None else "synth")
    with progress_bar(f"label {seq.name}/{name}", len(seq)) as progress:
        result = write_labels(
            seq,
            track=run,
            T_cam_base_static=static,
            synth=synth,
            robot=model,
            out=out,
            masks=masks,
            min_iou=min_iou,
            ignore_px=ignore_px,
            occluded_px=occluded_px,
            occluders=occluders,
            force=force,
            progress=progress,
        )
    dropped = ", ".join(f"{k} {v}" for k, v in result.dropped.items()) or "none"
    click.echo(f"wrote {result.out}: {result.kept} of {result.frames} frames kept (dropped: {dropped})")
    click.echo(f"  manifest {result.manifest}; robot {model.name}; {result.seconds:.1f} s")
