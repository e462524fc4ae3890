"""``rtd synth``: write a synthetic stereo ROS 2 bag with exact ground truth."""

from __future__ import annotations

import re
from pathlib import Path
from typing import TYPE_CHECKING

import click

from robotrack_data.cli.common import options_named, progress_bar, reports_errors, robot_options, robot_spec

if TYPE_CHECKING:  # the --kind, --occlusion and --storage choices
    from robotrack_data.synth.bag import Storage
    from robotrack_data.synth.config import Occlusion
    from robotrack_data.synth.motion import MotionKind


def _resolution(_ctx: click.Context, _param: click.Parameter, value: str | None) -> tuple[int, int] | None:
    if value is None:
        return None
    match = re.fullmatch(r"(\d+)[x×](\d+)", value.strip())
    if not match:
        raise click.BadParameter(f"{value!r} is not WIDTHxHEIGHT (e.g. 1920x1080)")
    return int(match[1]), int(match[2])


def _bias_range(_ctx: click.Context, _param: click.Parameter, value: str | None) -> tuple[float, float] | None:
    if value is None:
        return None
    try:
        parts = [float(x) for x in value.split(":")]
    except ValueError:
        parts = []
    if len(parts) == 1:
        return parts[0], parts[0]
    if len(parts) == 2 and parts[0] <= parts[1]:
        return parts[0], parts[1]
    raise click.BadParameter(f"{value!r} is not a bias in px (0.5) or a range LO:HI to draw from (-1:1)")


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
@click.option(
    "--noise",
    type=click.Choice(["clean", "default", "hard"]),
    default="default",
    show_default=True,
    help="Segmentation noise preset: clean (the exact silhouettes as hard masks), default (mild, unbiased, "
    "coherent), hard (edge bias drawn in -1..1 px at half resolution, thin false positives, flicker). The "
    "options below override single knobs of it.",
)
@click.option(
    "--edge-bias",
    callback=_bias_range,
    default=None,
    help="Systematic edge bias of the masks in px at the mask resolution: > 0 dilates, < 0 erodes; LO:HI draws "
    "one per sequence (recorded in synth.json).",
)
@click.option(
    "--mask-resolution",
    callback=_resolution,
    default=None,
    help="WIDTHxHEIGHT at which a network would segment (e.g. 960x576): masks are made there and upsampled.",
)
@click.option("--fp-structures", type=float, default=None, help="Thin structures (cables, instruments) per sequence.")
@click.option(
    "--temporal-coherence",
    type=float,
    default=None,
    help="Share of the mask noise that persists while the robot's silhouette stays put (0: flicker, 1: frozen).",
)
@click.option("--edge-jitter", type=float, default=None, help="Amplitude of the edge jitter field (px).")
@click.option("--edge-softness", type=float, default=None, help="Gaussian blur of the mask edges (px).")
@click.option("--fp-blobs", type=float, default=None, help="False-positive blobs per frame (Poisson mean).")
@click.option("--holes", type=float, default=None, help="Holes per frame (Poisson mean).")
@click.option("--prob-noise", type=float, default=None, help="Probability noise where the mask is unsure.")
@click.option(
    "--motion",
    type=click.Choice(["default", "fast"]),
    default="default",
    show_default=True,
    help="Motion profile: default (fast segment 15-30 cm), fast (fast segment peaking at 0.7 m/s and 70°/s).",
)
@click.option("--peak-speed", type=float, default=None, help="Peak speed of the fast segment (m/s).")
@click.option("--peak-rate", type=float, default=None, help="Peak rotation rate of the fast segment (°/s).")
@click.option(
    "--masks-only",
    is_flag=True,
    help="Write truth.parquet, masks/ and silhouettes/ only: no bag and no camera images (tracker studies).",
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
    kind: MotionKind,
    occlusion: Occlusion,
    seed: int,
    storage: Storage,
    depth: bool,
    noise: str,
    edge_bias: tuple[float, float] | None,
    mask_resolution: tuple[int, int] | None,
    fp_structures: float | None,
    temporal_coherence: float | None,
    edge_jitter: float | None,
    edge_softness: float | None,
    fp_blobs: float | None,
    holes: float | None,
    prob_noise: float | None,
    motion: str,
    peak_speed: float | None,
    peak_rate: float | None,
    masks_only: bool,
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
    from dataclasses import replace

    from robotrack_data.robot import parse_package_paths
    from robotrack_data.synth import MOTION_PRESETS, SynthConfig, mask_preset, synthesize

    width, height = resolution
    with options_named(name="noise", resolution="mask_resolution"):  # mask_preset's names
        mask = mask_preset(
            noise,
            (width, height),
            edge_bias_px=edge_bias,
            resolution=mask_resolution,
            fp_structures=fp_structures,
            temporal_coherence=temporal_coherence,
            edge_jitter_px=edge_jitter,
            edge_softness_px=edge_softness,
            fp_blobs=fp_blobs,
            holes=holes,
            prob_noise=prob_noise,
        )
        profile = MOTION_PRESETS[motion]
        if peak_speed is not None or peak_rate is not None:
            profile = replace(
                profile,
                peak_speed_mps=peak_speed if peak_speed is not None else profile.peak_speed_mps,
                peak_rate_dps=peak_rate if peak_rate is not None else profile.peak_rate_dps,
            )
    config = SynthConfig(
        frames=frames,
        width=width,
        height=height,
        fps=fps,
        kind=kind,
        occlusion=occlusion,
        seed=seed,
        storage=storage,
        depth=depth,
        robot=robot_spec(robot, urdf),
        package_paths={k: str(v) for k, v in parse_package_paths(package_paths).items()},
        name=name,
        mask=mask,
        motion=profile,
        images=not masks_only,
    )
    with progress_bar(f"synth {out.name}", frames) as progress:
        result = synthesize(out, config, force=force, progress=progress)
    click.echo(f"wrote {result.out_dir} in {result.seconds:.1f} s ({result.n_frames / result.seconds:.1f} frames/s)")
    if result.bag_path is not None:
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
