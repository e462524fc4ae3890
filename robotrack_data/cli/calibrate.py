"""``rtd calibrate``: static camera-to-robot registration (depth ICP, then a stereo refinement against the masks
that estimates their edge bias)."""

from __future__ import annotations

import contextlib
from pathlib import Path

import click

from robotrack_data.cli.common import (
    chain_robot_options,
    progress_bar,
    reports_errors,
    robot_spec,
    tag_plate_occluders,
    tag_plate_options,
)

_STEPS = {"depth": "depth", "global": "global start", "icp": "ICP", "refine": "refine (torch)", "contour": "contour"}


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
@chain_robot_options
@click.option(
    "--refine/--no-refine",
    default=True,
    show_default=True,
    help="Refine the ICP pose against the masks of both views (--no-refine: ICP only).",
)
@click.option(
    "--refiner",
    type=click.Choice(["contour", "torch", "torch+contour"]),
    default="contour",
    show_default=True,
    help="contour: joint pose + edge-bias Levenberg-Marquardt on contour distances (compiled, seconds); torch: "
    "the differentiable-rendering refinement (soft Dice + distance loss, then Tversky; minutes with large "
    "meshes, no edge-bias estimate); torch+contour: the one, then the other.",
)
@click.option(
    "--edge-bias",
    default="auto",
    show_default=True,
    help="The masks' edge bias in px at the render resolution (> 0: dilated): auto estimates it with the pose "
    "(contour refiner), off fits the masks as they are, a value takes it out of the masks. Recorded as "
    "edge_bias_px, which rtd track --init starts from.",
)
@click.option(
    "--contour-iters", default=40, show_default=True, help="Contour refinement: LM steps per solve (at most)."
)
@click.option("--iters", default=200, show_default=True, help="Torch refinement steps, wide-basin stage (at most).")
@click.option("--polish-iters", default=100, show_default=True, help="Torch refinement steps, Tversky stage (at most).")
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
    help="Refuse frames whose left image or robot masks show that the camera or the base moved between them "
    "(frames with equal joints: the robot's image shifted beyond --still-image-shift-px or scaled beyond "
    "--still-image-scale; the coherent shift of the mask outline beyond --still-mask-shift-px, or its scale "
    "change beyond --still-mask-scale); --no-still-check only reports it. A shifted background "
    "(> --still-shift-px: did the camera move?) is reported either way.",
)
@click.option(
    "--still-image-shift-px",
    type=click.FloatRange(min=0.0, min_open=True),
    default=0.25,
    show_default=True,
    help="Largest shift (px) of the robot in the left image between frames with equal joints (an affine fit of "
    "the images around the robot's masks; still frames: about 0.02 px, a 1 cm base move sideways: ~3 px).",
)
@click.option(
    "--still-image-scale",
    type=click.FloatRange(min=0.0, min_open=True),
    default=0.0015,
    show_default=True,
    help="Largest relative scale change of the robot in the left image between frames with equal joints "
    "(0.0015 = 0.15 %; still frames: about 0.01 %, a 1 cm base move towards the camera at 1.5 m: ~0.5 %).",
)
@click.option(
    "--still-mask-shift-px",
    type=click.FloatRange(min=0.0, min_open=True),
    default=1.5,
    show_default=True,
    help="Largest coherent shift (px at the image resolution, mean of the views) of the robot masks' outline "
    "between frames with equal joints, for masks with 1.5 px of frame-to-frame edge noise or more; steadier "
    "masks get a proportionally smaller one (down to a fifth).",
)
@click.option(
    "--still-mask-scale",
    type=click.FloatRange(min=0.0, min_open=True),
    default=0.012,
    show_default=True,
    help="Largest relative scale change of the robot masks' outline between frames with equal joints (0.012 = 1.2 %).",
)
@click.option(
    "--still-iou",
    type=click.FloatRange(0.0, 1.0),
    default=None,
    help="Also refuse a robot-mask IoU below this between frames with equal joints (default: reported only; "
    "noisy masks of still frames overlap by 0.83-0.95).",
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
    refiner: str,
    edge_bias: str,
    contour_iters: int,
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
    still_image_shift_px: float,
    still_image_scale: float,
    still_mask_shift_px: float,
    still_mask_scale: float,
    still_iou: float | None,
    still_shift_px: float,
    force: bool,
) -> None:
    """Register the robot to the left camera from static frames: T_cam_base (left camera <- robot base).

    No prior pose is needed. The segmented robot pixels (mask >= 0.5, eroded) are back-projected with depth
    into the left camera frame; a global start (centroid alignment over 60 rotations, a short ICP each) and
    Huber point-to-plane ICP on SE(3) against the robot meshes posed at each frame's joints (jointly over
    all frames, Hydra-style) give the pose. The contour refiner then fits the pose and the masks' edge bias
    (a segmenter's dilation or erosion) together to the robot's outline in both views of all frames
    (Levenberg-Marquardt on robust contour distances; the bias taken out of the masks and the fit redone
    until it settles); --refiner torch keeps the older differentiable-rendering refinement.

    The frames must show a still camera and robot base: among frames with equal joints neither the robot in
    the left image nor the robot masks' outline may shift or change size coherently (else the run stops,
    unless --no-still-check), and the left background must not shift.

    Writes JSON {"T_cam_base": 4x4, "edge_bias_px": …}: the ICP pose and residuals, per-view IoU with the
    bias taken out, the frames, the method, the stillness checks, every parameter and timings. Use it as
    `rtd track --init FILE` (which also starts from its edge bias) or `rtd score --static-ref FILE`.
    """
    from robotrack_data.atomic import check_output
    from robotrack_data.robot import load_robot, parse_package_paths
    from robotrack_data.sequence import Sequence
    from tracking.calibrate import (
        CalibrationConfig,
        ContourOptions,
        RefineOptions,
        StillOptions,
        calibrate_sequence,
        parse_edge_bias,
        resolve_frames,
        write_calibration,
    )

    seq = Sequence.open(seqdir)
    frames = resolve_frames(frames_spec, len(seq), static_count)
    label = frames_spec if frames_spec in ("start", "end") else "frames_" + "_".join(str(i) for i in frames[:8])
    out = check_output(out or seq.path / f"calib_{label}.json", force=force)
    model = load_robot(robot_spec(robot, urdf), ee_link=ee_link, package_paths=parse_package_paths(package_paths))
    torch_options = RefineOptions(iterations=iters, polish_iterations=polish_iters, alpha=alpha, beta=beta)
    config = CalibrationConfig(
        depth=depth,  # type: ignore[arg-type]
        depth_topic=depth_topic,
        refine=torch_options if refine and "torch" in refiner else None,
        contour=ContourOptions(iterations=contour_iters) if refine and "contour" in refiner else None,
        edge_bias=parse_edge_bias(edge_bias) if refine else "off",
        render=render,  # type: ignore[arg-type]
        depth_term=depth_term,  # type: ignore[arg-type]
        check_still=still_check,
        still=StillOptions(
            max_image_shift_px=still_image_shift_px,
            max_image_scale=still_image_scale,
            max_shift_px=still_mask_shift_px,
            max_scale=still_mask_scale,
            min_iou=still_iou,
            max_background_shift_px=still_shift_px,
        ),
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
    r = result.refinement
    if r is not None and r.iou is not None:
        iou = r.iou.mean(axis=0)
        moved = result.T_cam_base[:3, 3] - result.icp.T_cam_base[:3, 3]
        shift_cm = float((moved**2).sum() ** 0.5) * 100
        click.echo(f"  refined: IoU left {iou[0]:.3f}, right {iou[1]:.3f}; moved {shift_cm:.2f} cm from the ICP pose")
    if r is not None and r.edge_bias_px is not None:
        how = "estimated" if r.contour is not None and r.contour.edge_bias_mode == "auto" else "given"
        w, h = r.render_size
        click.echo(f"  edge bias {r.edge_bias_px:+.3f} px at {w}x{h} ({how}; > 0: the masks are dilated)")
    if result.stillness is not None:
        for line in result.stillness.errors + result.stillness.warnings:
            click.echo(f"  warning: {line}", err=True)
    click.echo(f"  {result.timings_s['total']:.1f} s")
