"""``rtd calibrate``: static camera-to-robot registration (depth ICP + stereo differentiable rendering)."""

from __future__ import annotations

import contextlib
from pathlib import Path

import click

from robotrack_data.cli.common import (
    progress_bar,
    reports_errors,
    robot_options,
    robot_spec,
    tag_plate_occluders,
    tag_plate_options,
)

_STEPS = {"depth": "depth", "global": "global start", "icp": "ICP", "refine": "refine"}


@click.command()
@click.argument("seqdir", type=click.Path(path_type=Path, file_okay=False, exists=True))
@click.option(
    "--frames",
    "frames_spec",
    default="start",
    show_default=True,
    help="Frames to calibrate from: 'start' / 'end' (the first / last --static-count frames) or indices and "
    "ranges '0,1,2', '0-4,110'. Camera and robot base must not move between them; the joints may.",
)
@click.option(
    "--static-count", default=5, show_default=True, help="How many frames 'start' and 'end' take (static frames)."
)
@click.option(
    "--masks",
    type=click.Path(path_type=Path, file_okay=False, exists=True),
    required=True,
    help="Segmentation probabilities: DIR/{left,right}/NNNNNN.png or DIR/{left,right}.mp4 (by frame_index).",
)
@click.option(
    "--depth",
    type=click.Choice(["auto", "topic", "stereo"]),
    default="auto",
    show_default=True,
    help="Depth of the robot points: the bag's depth topic at the frame stamps, OpenCV SGBM on the rectified "
    "pair, or auto (the topic when the sequence's bag has one, else stereo).",
)
@click.option(
    "--bag",
    type=click.Path(path_type=Path, exists=True),
    default=None,
    help="The source bag for --depth topic (default: the path in the sequence's meta.json).",
)
@click.option("--depth-topic", default=None, help="Depth topic (default: the one ingest discovered).")
@robot_options
@click.option("--ee-link", default=None, help="End link of the kinematic chain (default: the chain's end).")
@click.option(
    "--refine/--no-refine",
    default=True,
    show_default=True,
    help="Refine the ICP pose by stereo differentiable rendering against the masks.",
)
@click.option("--iters", default=200, show_default=True, help="Refinement steps, wide-basin stage (at most).")
@click.option("--polish-iters", default=100, show_default=True, help="Refinement steps, Tversky stage (at most).")
@click.option(
    "--alpha",
    default=0.5,
    show_default=True,
    help="Tversky weight of false positives when polishing (0.5, as the tracker: unbiased on soft masks).",
)
@click.option("--beta", default=0.5, show_default=True, help="Tversky weight of false negatives when polishing.")
@click.option(
    "--depth-term",
    type=click.Choice(["auto", "on", "off"]),
    default="auto",
    show_default=True,
    help="Keep a depth data term in the refinement: auto = with topic depth (a sensor's), not with stereo "
    "depth (SGBM on the same images, biased at the robot's edges; it only initialises).",
)
@click.option(
    "--render",
    type=click.Choice(["full", "masks"]),
    default="full",
    show_default=True,
    help="Render at the image resolution, or at the masks' resolution (faster with small masks).",
)
@tag_plate_options
@click.option(
    "--out",
    type=click.Path(path_type=Path, dir_okay=False),
    default=None,
    help="Output JSON (default: SEQDIR/calib_<start|end|frames_I_J…>.json).",
)
@click.option(
    "--still-check/--no-still-check",
    default=True,
    show_default=True,
    help="Refuse frames whose robot masks show that the camera or the base moved between them (frames with "
    "equal joints must show the same silhouette: mask IoU >= --still-iou); --no-still-check only reports it. A "
    "shifted background (> --still-shift-px: did the camera move?) is reported either way.",
)
@click.option(
    "--still-iou",
    type=click.FloatRange(0.0, 1.0),
    default=0.95,
    show_default=True,
    help="Least robot-mask IoU between frames with equal joints (the masks' frame-to-frame noise sets it).",
)
@click.option(
    "--still-shift-px",
    type=click.FloatRange(min=0.0),
    default=0.25,
    show_default=True,
    help="Background shift (px, left view) beyond which a camera motion is reported.",
)
@click.option("--force", is_flag=True, help="Replace an existing output.")
@reports_errors
def calibrate(
    seqdir: Path,
    frames_spec: str,
    static_count: int,
    masks: Path,
    depth: str,
    bag: Path | None,
    depth_topic: str | None,
    robot: str,
    urdf: str | None,
    package_paths: tuple[str, ...],
    ee_link: str | None,
    refine: bool,
    iters: int,
    polish_iters: int,
    alpha: float,
    beta: float,
    depth_term: str,
    render: str,
    tag_plate: Path | None,
    plate_size: float,
    plate_thickness: float,
    out: Path | None,
    still_check: bool,
    still_iou: float,
    still_shift_px: float,
    force: bool,
) -> None:
    """Register the robot to the left camera from static frames: T_cam_base (left camera <- robot base).

    No prior pose is needed. The segmented robot pixels (mask >= 0.5, eroded) are back-projected with depth
    into the left camera frame; a global start (centroid alignment over 60 rotations, a short ICP each) and
    Huber point-to-plane ICP on SE(3) against the robot meshes posed at each frame's joints (jointly over
    all frames, Hydra-style) give the pose, which stereo differentiable rendering refines against the masks
    of both views (soft Dice + distance-transform loss with a plateau schedule, then Tversky polishing).

    The frames must show a still camera and robot base: frames with equal joints must show the same robot
    silhouette (else the run stops, unless --no-still-check), and the left background must not shift.

    Writes JSON {"T_cam_base": 4x4, …}: the ICP pose and residuals, per-view IoU, the frames, the method,
    the stillness checks, every parameter and timings. Use it as `rtd track --init FILE` or
    `rtd score --static-ref FILE`.
    """
    from robotrack_data.errors import OutputExistsError
    from robotrack_data.robot import load_robot, parse_package_paths
    from robotrack_data.sequence import Sequence
    from tracking.calibrate import (
        CalibrationConfig,
        RefineOptions,
        calibrate_sequence,
        resolve_frames,
        write_calibration,
    )

    seq = Sequence.open(seqdir)
    frames = resolve_frames(frames_spec, len(seq), static_count)
    label = frames_spec if frames_spec in ("start", "end") else "frames_" + "_".join(str(i) for i in frames[:8])
    out = out or seq.path / f"calib_{label}.json"
    if out.exists() and not force:
        raise OutputExistsError(f"{out} exists; pass --force to overwrite it")
    model = load_robot(robot_spec(robot, urdf), ee_link=ee_link, package_paths=parse_package_paths(package_paths))
    options = (
        RefineOptions(iterations=iters, polish_iterations=polish_iters, alpha=alpha, beta=beta) if refine else None
    )
    config = CalibrationConfig(
        depth=depth,  # type: ignore[arg-type]
        depth_topic=depth_topic,
        refine=options,
        render=render,  # type: ignore[arg-type]
        depth_term=depth_term,  # type: ignore[arg-type]
        check_still=still_check,
        min_mask_iou=still_iou,
        max_background_shift_px=still_shift_px,
    )
    with contextlib.ExitStack() as stack:
        bars: dict[str, object] = {}

        def progress(step: str, done: int, total: int) -> None:
            if step not in bars:
                stack.close()
                bars.clear()
                bars[step] = stack.enter_context(progress_bar(f"calibrate {seq.name}: {_STEPS[step]}", total))
            bars[step](done, total)  # type: ignore[operator]

        occluders = tag_plate_occluders(model, tag_plate, plate_size, plate_thickness)
        result = calibrate_sequence(seq, masks, model, frames, config, bag=bag, occluders=occluders, progress=progress)
    write_calibration(out, result, force=force)
    t = result.T_cam_base[:3, 3]
    click.echo(f"wrote {out}: T_cam_base from frames {list(result.frames)} ({result.depth_source} depth)")
    click.echo(f"  translation ({t[0]:+.4f}, {t[1]:+.4f}, {t[2]:+.4f}) m")
    click.echo(
        f"  ICP: rmse {result.icp.rmse_m * 1000:.2f} mm, inliers {result.icp.inlier_fraction:.0%}, "
        f"{sum(result.points_per_frame)} points"
    )
    if result.refined is not None:
        iou = result.refined.iou.mean(axis=0)
        moved = result.T_cam_base[:3, 3] - result.icp.T_cam_base[:3, 3]
        shift_cm = float((moved**2).sum() ** 0.5) * 100
        click.echo(f"  refined: IoU left {iou[0]:.3f}, right {iou[1]:.3f}; moved {shift_cm:.2f} cm from the ICP pose")
    if result.stillness is not None:
        for line in result.stillness.errors + result.stillness.warnings:
            click.echo(f"  warning: {line}", err=True)
    click.echo(f"  {result.timings_s['total']:.1f} s")
