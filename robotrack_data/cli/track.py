"""``rtd track``: the stereo differentiable-rendering tracker over a sequence."""

from __future__ import annotations

from pathlib import Path

import click

from robotrack_data.cli.common import progress_bar, reports_errors, robot_options, robot_spec


@click.command()
@click.argument("seqdir", type=click.Path(path_type=Path, file_okay=False, exists=True))
@click.option(
    "--masks",
    type=click.Path(path_type=Path, file_okay=False, exists=True),
    required=True,
    help="Segmentation probabilities: DIR/left/NNNNNN.png and DIR/right/NNNNNN.png (8-bit, by frame_index).",
)
@click.option(
    "--init",
    "init",
    type=click.Path(path_type=Path, dir_okay=False, exists=True),
    required=True,
    help='Initial pose: JSON {"T_cam_base": 4x4} or a roboreg-style 4x4 .npy/.csv (T_cam_base).',
)
@robot_options
@click.option("--ee-link", default=None, help="End link of the kinematic chain (default: the chain's end).")
@click.option("--iters", default=5, show_default=True, help="AdamW iterations per frame.")
@click.option(
    "--mode",
    type=click.Choice(["adaptive", "fixed", "fixed-aggressive"]),
    default="adaptive",
    show_default=True,
    help="Motion-adaptive hyperparameters, or fixed lr 5e-3 / 2.75e-2 (ablations).",
)
@click.option(
    "--resolution",
    type=click.Choice(["full", "low"]),
    default="full",
    show_default=True,
    help="Render at the image resolution, or at the masks' resolution.",
)
@click.option("--reverse", is_flag=True, help="Play the sequence backwards (from the last frame).")
@click.option("--name", default=None, help="Run name (default: <mode>-<iters>it-<resolution>[-rev]).")
@click.option("--force", is_flag=True, help="Replace an existing run of that name.")
@reports_errors
def track(
    seqdir: Path,
    masks: Path,
    init: Path,
    robot: str,
    urdf: str | None,
    package_paths: tuple[str, ...],
    ee_link: str | None,
    iters: int,
    mode: str,
    resolution: str,
    reverse: bool,
    name: str | None,
    force: bool,
) -> None:
    """Track T_cam_base (left camera <- robot base) frame by frame into SEQDIR/tracks/<name>/.

    Each frame starts from the previous frame's pose and takes --iters AdamW steps on a stereo Tversky
    loss between the rendered robot silhouettes and the masks; the best iterate is kept and non-finite
    results hold the previous pose. Writes poses.parquet (pose, loss, IoU per view, regime, lr,
    iterations, ms) and meta.json (every parameter).
    """
    from robotrack_data.robot import load_robot, parse_package_paths
    from robotrack_data.sequence import Sequence
    from tracking.run import read_init, track_sequence
    from tracking.tracker import TrackerConfig

    seq = Sequence.open(seqdir)
    model = load_robot(robot_spec(robot, urdf), ee_link=ee_link, package_paths=parse_package_paths(package_paths))
    config = TrackerConfig(iters=iters, mode=mode)  # type: ignore[arg-type]
    run = name or f"{mode}-{iters}it-{resolution}" + ("-rev" if reverse else "")
    with progress_bar(f"track {seq.name}", len(seq)) as progress:
        result = track_sequence(
            seq,
            masks,
            read_init(init, reverse=reverse),
            model,
            config,
            name=run,
            reverse=reverse,
            resolution=resolution,
            force=force,
            progress=progress,
        )  # type: ignore[arg-type]
    click.echo(
        f"wrote {result.out_dir}: {result.n_frames} frames in {result.seconds:.1f} s "
        f"({result.fps:.1f} frames/s, {result.fps * iters:.0f} stereo iterations/s)"
    )
    click.echo(f"  regimes {result.regimes}; held (non-finite) {result.held}")
