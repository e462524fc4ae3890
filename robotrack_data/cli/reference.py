"""``rtd reference`` (AprilTag stereo-PnP reference poses) and ``rtd ee-tag`` (the tag mount)."""

from __future__ import annotations

from pathlib import Path

import click

from robotrack_data.cli.common import progress_bar, reports_errors, robot_spec, tag_mount_robot_options


@click.command()
@click.argument("seqdir", type=click.Path(path_type=Path, file_okay=False, exists=True))
@click.option("--tag-family", default="tag36h11", show_default=True, help="AprilTag family.")
@click.option("--tag-id", default=0, show_default=True, help="Id of the tag on the end effector.")
@click.option("--tag-size", default=0.06, show_default=True, help="Edge of the tag's black square, metres.")
@click.option(
    "--detector",
    type=click.Choice(["pupil", "opencv"]),
    default="opencv",
    show_default=True,
    help="opencv: OpenCV's ArUco AprilTag detector with rtd's edge refit of the corners (the default: on rtd's "
    "1080p suite more accurate than pupil and 15x faster, see the README); pupil: pupil-apriltags (reports a "
    "decision margin and corrected bits).",
)
@click.option(
    "--quad-decimate",
    default=None,
    type=float,
    help="pupil: detect quads on an image decimated by this factor (faster, less accurate; default 1).",
)
@click.option("--max-reproj", default=1.5, show_default=True, help="Outlier limit on reprojection RMS, px.")
@click.option(
    "--max-row-disparity",
    default=2.0,
    show_default=True,
    help="Outlier limit on the epipolar (rectified: row) disparity of corresponding corners, px.",
)
@click.option(
    "--loss",
    type=click.Choice(["linear", "huber", "soft_l1"]),
    default="linear",
    show_default=True,
    help="Robust loss of the stereo least-squares refinement.",
)
@click.option("--jobs", default=1, show_default=True, help="Frames detected in parallel (threads).")
@click.option(
    "--validate-labels",
    "labels",
    type=click.Path(path_type=Path, dir_okay=False, exists=True),
    default=None,
    help="CSV of hand-labelled corners (frame_index, view, corner, u, v; OpenCV pixel "
    "convention): report the corner error statistics of the detections.",
)
@click.option("--force", is_flag=True, help="Replace an existing reference.parquet.")
@reports_errors
def reference(
    seqdir: Path,
    tag_family: str,
    tag_id: int,
    tag_size: float,
    detector: str,
    quad_decimate: float | None,
    max_reproj: float,
    max_row_disparity: float,
    loss: str,
    jobs: int,
    labels: Path | None,
    force: bool,
) -> None:
    """Detect the AprilTag in both views and solve its pose by stereo PnP into SEQDIR/reference.parquet.

    Per frame: detections and corners per view (canonical order, OpenCV pixel convention), decision
    margin and hamming, T_cam_tag (left camera <- tag), reprojection RMS per view, row disparity, the pose
    method (stereo / left / right / none) and outlier flags. Both IPPE solutions of each view are candidates;
    the best over both views is refined jointly with least squares (trf) using T_right_left and distortion.
    """
    from robotrack_data.atomic import check_output
    from robotrack_data.reference import (
        TagParams,
        compute_reference,
        validate_labels,
        write_reference,
        write_reference_summary,
    )
    from robotrack_data.sequence import Sequence

    seq = Sequence.open(seqdir)
    out = check_output(seq.path / "reference.parquet", force=force)
    options = {} if quad_decimate is None else {"quad_decimate": quad_decimate}
    if options and detector != "pupil":
        raise click.UsageError("--quad-decimate applies to --detector pupil only")
    n = len(seq)
    with progress_bar(f"reference {seq.name}", n) as progress:
        result = compute_reference(
            seq.frames(),
            seq.rig(),
            TagParams(family=tag_family, tag_id=tag_id, size_m=tag_size),
            detector=detector,
            detector_options=options,
            jobs=jobs,
            max_reproj_px=max_reproj,
            max_row_disparity_px=max_row_disparity,
            loss=loss,  # type: ignore[arg-type]
            progress=lambda done, _total: progress(done, n),
        )
    write_reference(out, result, force=force)
    summary = result.summary
    write_reference_summary(seq.path / "reference_summary.json", summary)
    rate = summary.detection_rate
    click.echo(f"wrote {out}: {summary.n_frames} frames in {summary.seconds:.1f} s ({summary.frames_per_s:.1f}/s)")
    click.echo(
        f"  detected: left {100 * rate['left']:.1f} %, right {100 * rate['right']:.1f} %, "
        f"both {100 * rate['stereo']:.1f} %"
    )
    reasons = {k: v for k, v in summary.outlier_reasons.items() if v}
    click.echo(f"  poses: {summary.pose_methods}; outliers {summary.outliers} {reasons or ''}; valid {summary.valid}")
    if labels is not None:
        stats = validate_labels(result, labels)
        click.echo(f"  corner error against {labels.name}: {stats.to_dict()}")


def _calibrated_frames(path: Path) -> str | None:
    """The frames an ``rtd calibrate`` JSON was calibrated from (its ``frames``), as ``--frames`` text."""
    from robotrack_data.calibration_file import read_calibration
    from robotrack_data.errors import TransformFileError

    calibration = read_calibration(path, error=TransformFileError)
    frames = calibration.get("frames") if calibration is not None else None
    if isinstance(frames, list) and frames and all(isinstance(i, int) and i >= 0 for i in frames):
        return ",".join(str(i) for i in frames)
    return None


@click.command(name="ee-tag")
@click.argument("seqdir", type=click.Path(path_type=Path, file_okay=False, exists=True))
@click.option(
    "--poses",
    type=click.Path(path_type=Path, dir_okay=False, exists=True),
    required=True,
    help="Known T_cam_base: a synthetic truth.parquet (per frame) or a static calibration JSON "
    '{"T_cam_base": 4x4} valid for --frames.',
)
@click.option(
    "--frames",
    "frames_text",
    default=None,
    help="Frames to use: indices and ranges (0-19,40) or 'all' (default: all for truth.parquet; the frames it "
    "was calibrated from for an rtd calibrate JSON; required with another static JSON).",
)
@tag_mount_robot_options
@click.option("--tag-size", default=0.06, show_default=True, help="Tag edge, metres (sets the corner residuals).")
@click.option("--out", type=click.Path(path_type=Path, dir_okay=False), required=True, help="T_ee_tag JSON to write.")
@click.option("--force", is_flag=True, help="Replace --out if it exists.")
@reports_errors
def ee_tag(
    seqdir: Path,
    poses: Path,
    frames_text: str | None,
    robot: str,
    urdf: str | None,
    package_paths: tuple[str, ...],
    ee_link: str | None,
    tag_size: float,
    out: Path,
    force: bool,
) -> None:
    """Estimate the fixed tag mount T_ee_tag (end-effector link <- tag) from SEQDIR/reference.parquet.

    Uses frames whose T_cam_base is known and forward kinematics of the sequence's joints, by least squares
    over the tag corners. The JSON is what `rtd score --ee-tag` reads.
    """
    from robotrack_data.atomic import check_output
    from robotrack_data.reference import write_T_ee_tag
    from robotrack_data.reference.mount import estimate_sequence_T_ee_tag, parse_frames
    from robotrack_data.robot import load_robot, parse_package_paths
    from robotrack_data.sequence import Sequence

    seq = Sequence.open(seqdir)
    check_output(out, force=force)  # before the estimate
    if frames_text is None:
        frames_text = "all" if poses.suffix == ".parquet" else _calibrated_frames(poses)
        if frames_text is None:
            raise click.UsageError("a static calibration JSON holds for some frames only: name them with --frames")
    frames = parse_frames(frames_text, len(seq))
    model = load_robot(robot_spec(robot, urdf), ee_link=ee_link, package_paths=parse_package_paths(package_paths))
    est = estimate_sequence_T_ee_tag(seq, model, poses, frames, size_m=tag_size)
    write_T_ee_tag(
        out,
        est.T_ee_tag,
        est.fit,
        extra={
            "sequence": str(seq.path),
            "poses": est.poses_source,
            "frames": list(est.frames),
            "robot": model.name,
            "ee_link": model.ee_link,
        },
        force=force,
    )
    click.echo(f"wrote {out}: T_ee_tag from {len(est.frames)} frames")
    click.echo(f"  residuals: {est.fit.to_dict()}")
