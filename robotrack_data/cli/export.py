"""``rtd export``: rtd data in the formats of the tools robotics people already use."""

from __future__ import annotations

from pathlib import Path

import click

from robotrack_data.cli.common import progress_bar, reports_errors, track_robot, track_robot_options


@click.group("export")
def export() -> None:
    """rtd data in other tools' formats: `rtd export lerobot` (a LeRobot v3 dataset for the Hugging Face hub and
    LeRobot's own loaders), `rtd export mcap` (a ROS 2 MCAP that Foxglove and Rerun open as is). The PyTorch
    datasets are in the library: robotrack_data.torch."""


@export.command("mcap")
@click.argument("seqdir", type=click.Path(path_type=Path, file_okay=False, exists=True))
@click.argument("out", type=click.Path(path_type=Path, dir_okay=False))
@click.option("--track", "run", required=True, help="Track name: exports SEQDIR/tracks/RUN/poses.parquet.")
@click.option("--every", default=1, show_default=True, type=click.IntRange(min=1), help="Export every N-th frame only.")
@click.option("--no-overlay", is_flag=True, help="Leave out the overlay image topics (needed for distorted cameras).")
@click.option(
    "--jpeg-quality", default=90, show_default=True, type=click.IntRange(1, 100), help="JPEG quality of the images."
)
@track_robot_options
@click.option("--force", is_flag=True, help="Replace an existing OUT.")
@click.pass_context
@reports_errors
def mcap(
    ctx: click.Context,
    seqdir: Path,
    out: Path,
    run: str,
    every: int,
    no_overlay: bool,
    jpeg_quality: int,
    robot: str,
    urdf: str | None,
    package_paths: tuple[str, ...],
    ee_link: str | None,
    force: bool,
) -> None:
    """Write sequence SEQDIR with track RUN as one ROS 2 MCAP file OUT (.mcap) for Foxglove and Rerun.

    Per frame, stamped with the frame's stamp: /tf (left optical -> robot base from the track's T_cam_base,
    each joint's parent link -> child link from forward kinematics, left optical -> tag where the reference is
    valid), /joint_states, /left and /right image/compressed (JPEG) and camera_info, /left and /right
    overlay/compressed (the tracked silhouette outlined as rtd overlay draws it) and /reference/tag_pose. Once,
    latched: /tf_static (left -> right optical, the fixed joints), /robot_description (the URDF) and
    /robot_meshes (the link meshes rtd renders, as markers: Foxglove draws the robot with no mesh files).
    The robot defaults to the one in the track's meta.json. A Foxglove layout for the file ships with rtd:
    robotrack_data/export/foxglove_layout.json (its path is printed).
    """
    from robotrack_data.export.mcap import foxglove_layout_path, write_mcap
    from robotrack_data.sequence import Sequence

    seq = Sequence.open(seqdir)
    model = track_robot(ctx, seq.path / "tracks" / run, robot, urdf, ee_link, package_paths)
    n = len(range(0, len(seq), every))
    with progress_bar(f"mcap {seq.name}/{run}", n) as progress:
        result = write_mcap(
            seq,
            run,
            model,
            out,
            every=every,
            overlay=not no_overlay,
            jpeg_quality=jpeg_quality,
            force=force,
            progress=progress,
        )
    click.echo(
        f"wrote {result.path}: {len(result.frames)} frames, {len(result.counts)} topics, "
        f"{result.size_bytes / 1e6:.1f} MB, {result.seconds:.1f} s"
    )
    click.echo(f"  Foxglove layout: {foxglove_layout_path()}")


@export.command("lerobot")
@click.argument("dataset", type=click.Path(path_type=Path, file_okay=False, exists=True))
@click.argument("out", type=click.Path(path_type=Path, file_okay=False))
@click.option(
    "--track",
    "tracks",
    multiple=True,
    help="Track run whose T_cam_base goes into each sequence's episode (every sequence must have it); with "
    "--episode-per-track, repeat it to pick runs.",
)
@click.option(
    "--episode-per-track", is_flag=True, help="One episode per sequence and track run (all runs unless --track)."
)
@click.option(
    "--fps",
    type=click.IntRange(min=1),
    default=None,
    help="The dataset's frame rate (default: the sequences' common nominal rate, 1 / median frame interval).",
)
@click.option("--robot-type", default=None, help="info.json's robot_type (e.g. kuka_lbr_med7).")
@click.option("--force", is_flag=True, help="Replace an existing OUT.")
@reports_errors
def lerobot(
    dataset: Path,
    out: Path,
    tracks: tuple[str, ...],
    episode_per_track: bool,
    fps: int | None,
    robot_type: str | None,
    force: bool,
) -> None:
    """Write the rtd DATASET (or one sequence folder) as a LeRobot v3.0 dataset folder OUT, loadable with
    LeRobotDataset(repo_id, root=OUT).

    One episode per sequence (per sequence and track run with --episode-per-track). Writes OUT/meta/info.json
    (features, fps, the stereo calibration of each sequence under "stereo_calibration"), meta/stats.json
    (computed as LeRobot does), meta/tasks.parquet, meta/episodes/…parquet, data/chunk-000/file-000.parquet
    (per frame: observation.state = joint positions, observation.stamp_ns = the real stamp, T_cam_base and
    T_cam_tag as 16 row-major float64 with _valid flags, LeRobot's timestamp = frame_index / fps) and
    videos/observation.images.{left,right}/chunk-000/file-000.mp4: the H.264 packets copied, not re-encoded.
    """
    from robotrack_data.export.lerobot import export_lerobot

    with progress_bar(f"lerobot {dataset.name}", 1) as progress:
        result = export_lerobot(
            dataset,
            out,
            tracks=tracks,
            per_track=episode_per_track,
            fps=fps,
            robot_type=robot_type,
            force=force,
            progress=progress,
        )
    worst = max(result.max_stamp_offset_s.values(), default=0.0)
    click.echo(
        f"wrote {result.path}: {len(result.episodes)} episodes, {result.total_frames} frames at {result.fps} fps, "
        f"{result.video_files} video files, {result.data_files} data files; stamps within {worst * 1e3:.1f} ms of "
        "frame_index / fps"
    )
