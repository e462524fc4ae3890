"""``rtd synth``: write a synthetic stereo ROS 2 bag with exact ground truth."""

from __future__ import annotations

import re
from pathlib import Path

import click

from robotrack_data.cli.common import progress_bar, reports_errors, robot_options, robot_spec


def _resolution(_ctx: click.Context, _param: click.Parameter, value: str) -> tuple[int, int]:
    match = re.fullmatch(r"(\d+)[x×](\d+)", value.strip())
    if not match:
        raise click.BadParameter(f"{value!r} is not WIDTHxHEIGHT (e.g. 1920x1080)")
    return int(match[1]), int(match[2])


@click.command()
@click.argument("out", type=click.Path(path_type=Path, file_okay=False))
@click.option("--frames", default=120, show_default=True, help="Stereo frames at --fps (≥ 8).")
@click.option(
    "--resolution",
    default="1920x1080",
    show_default=True,
    callback=_resolution,
    help="Image size WIDTHxHEIGHT; intrinsics scale with the width (fx ≈ 1067 at 1920).",
)
@click.option("--fps", default=10.0, show_default=True, help="Frame rate of the recording (Hz).")
@click.option(
    "--kind",
    type=click.Choice(["robot", "camera", "both"]),
    default="robot",
    show_default=True,
    help="What moves between the static start and end: the robot base, the camera, or both.",
)
@click.option(
    "--occlusion",
    type=click.Choice(["none", "mild", "severe"]),
    default="none",
    show_default=True,
    help="Operator occluder: a hand resting on a link (mild), plus a body crossing the view (severe).",
)
@click.option("--seed", default=0, show_default=True, help="Random seed; the same seed gives the same bytes.")
@click.option(
    "--storage",
    type=click.Choice(["mcap", "sqlite3"]),
    default="mcap",
    show_default=True,
    help="rosbag2 storage plugin.",
)
@click.option(
    "--depth/--no-depth",
    default=False,
    show_default=True,
    help="Also write registered depth (32FC1, metres) on /zed/zed_node/depth/depth_registered.",
)
@robot_options
@click.option("--name", default=None, help="Bag and sequence name (default: the OUT folder's name).")
@click.option("--force", is_flag=True, help="Replace OUT if it exists.")
@reports_errors
def synth(
    out: Path,
    frames: int,
    resolution: tuple[int, int],
    fps: float,
    kind: str,
    occlusion: str,
    seed: int,
    storage: str,
    depth: bool,
    robot: str,
    urdf: str | None,
    package_paths: tuple[str, ...],
    name: str | None,
    force: bool,
) -> None:
    """Write a synthetic ZED-2i-like stereo recording of the robot into the folder OUT.

    OUT/<name>/ is a real ROS 2 bag (left/right bgra8 images and camera_info, /lbr/joint_states at
    100 Hz, /tf_static, optional depth). Beside it: truth.parquet (per-frame T_cam_base, T_cam_tag,
    tag corners, visibility), masks/{left,right}/NNNNNN.png (noisy segmentation probabilities),
    silhouettes/{left,right}/NNNNNN.png (exact link labels) and synth.json (every parameter).
    """
    from robotrack_data.robot import parse_package_paths
    from robotrack_data.synth import SynthConfig, synthesize

    width, height = resolution
    config = SynthConfig(
        frames=frames,
        width=width,
        height=height,
        fps=fps,
        kind=kind,
        occlusion=occlusion,  # type: ignore[arg-type]
        seed=seed,
        storage=storage,
        depth=depth,
        robot=robot_spec(robot, urdf),
        package_paths={k: str(v) for k, v in parse_package_paths(package_paths).items()},
        name=name,
    )
    with progress_bar(f"synth {out.name}", frames) as progress:
        result = synthesize(out, config, force=force, progress=progress)
    click.echo(f"wrote {result.out_dir} in {result.seconds:.1f} s ({result.n_frames / result.seconds:.1f} frames/s)")
    click.echo(f"  bag          {result.bag_path} ({storage}, {sum(result.message_counts.values())} messages)")
    for topic, count in sorted(result.message_counts.items()):
        click.echo(f"    {count:6d}  {topic}")
    click.echo(
        f"  truth        {result.truth_path} ({result.n_frames} frames, tag visible in both views in "
        f"{100 * result.tag_visible_fraction:.0f} %)"
    )
    click.echo(f"  masks        {result.out_dir / 'masks'}/{{left,right}}/NNNNNN.png")
    click.echo(f"  silhouettes  {result.out_dir / 'silhouettes'}/{{left,right}}/NNNNNN.png")
    click.echo(f"  parameters   {result.out_dir / 'synth.json'}")
