"""``rtd track``: the stereo differentiable-rendering tracker over a sequence."""

from __future__ import annotations

from pathlib import Path
from typing import Any, cast

import click

from robotrack_data.cli.common import (
    chain_robot_options,
    progress_bar,
    reports_errors,
    robot_spec,
    tag_plate_occluders,
    tag_plate_options,
    topic_options,
)
from robotrack_data.cli.segment import SEGMENTER_HELP, build_segmenter, segmenter_options
from tracking.config import PAPER, TRACKER_DEFAULTS


def _iters(_ctx: click.Context, _param: click.Parameter, value: str | None) -> int | str | None:
    if value is None or value == "auto":
        return value
    try:
        n = int(value)
    except ValueError:
        n = 0
    if n < 1:
        raise click.BadParameter(f"{value!r}: give a number of iterations (>= 1) or 'auto'")
    return n


def tracker_options(f: Any) -> Any:
    """The tracker's parameters (README, "Tracking"); every default is the robust tracker's, ``--preset paper``
    the paper's."""
    d = TRACKER_DEFAULTS
    options = [
        click.option(
            "--preset",
            type=click.Choice(["robust", "paper"]),
            default="robust",
            show_default=True,
            help="robust: contour alignment, edge-bias estimate, thin false positives suppressed, fit-based "
            "regime, constant-velocity start (the defaults below); paper: 5 AdamW steps from the previous pose "
            "with the mask-based regime and nothing else. The options below override single settings.",
        ),
        click.option(
            "--iters",
            callback=_iters,
            default=None,
            help=f"AdamW steps per frame after the contour alignment, or 'auto' (until the loss stops "
            f"improving, at most --max-iters) [robust: {d.iters}, paper: {PAPER.iters}].",
        ),
        click.option(
            "--max-iters", type=click.IntRange(min=1), default=None, help=f"Cap of --iters auto [{d.max_iters}]."
        ),
        click.option(
            "--budget-ms",
            type=click.FloatRange(min=0.0, min_open=True),
            default=None,
            help="Optimisation time per frame after which its iterations stop (a real-time budget).",
        ),
        click.option(
            "--contour-iters",
            type=click.IntRange(min=0),
            default=None,
            help=f"Gauss-Newton steps of the contour alignment before the AdamW steps (0: off) [{d.contour_iters}].",
        ),
        click.option(
            "--search-px",
            type=click.IntRange(min=1),
            default=None,
            help=f"How far the contour alignment looks for the segmentation's edge (pixels) [{d.search_px}].",
        ),
        click.option(
            "--edge-bias",
            type=click.FloatRange(-3.0, 3.0),
            default=None,
            help="The segmentation's edge bias in px at the render resolution (> 0: dilated masks) to take out "
            "from the first frame (default: the --init calibration's estimate, else 0).",
        ),
        click.option(
            "--adapt-edge-bias/--no-adapt-edge-bias",
            default=None,
            help="Estimate the edge bias from the fit as the sequence goes [robust: on].",
        ),
        click.option(
            "--thin-radius",
            type=click.IntRange(min=0),
            default=None,
            help=f"Thin false positives narrower than 2r+1 px away from the render are removed (0: off) "
            f"[{d.thin_radius_px}].",
        ),
        click.option(
            "--image-shift/--no-image-shift",
            default=None,
            help="When the fit shows motion, also try the start that lays the silhouette onto the masks by their "
            "image shift (fast pans) [robust: on].",
        ),
        click.option(
            "--start-hold/--no-start-hold",
            default=None,
            help="Hold the --init pose while the masks do not show the robot moved from it (a still start: the "
            "masks' own optimum, off by their noise, does not replace the given pose) [robust: on, paper: off].",
        ),
        click.option(
            "--start-sigma-mm",
            type=click.FloatRange(min=0.0, min_open=True),
            default=None,
            help=f"How well the --init pose is known, for --start-hold: σ of the robot's centre in mm "
            f"[{1000 * (d.start_sigma_m or 0):g}].",
        ),
        click.option(
            "--start-sigma-deg",
            type=click.FloatRange(min=0.0, min_open=True),
            default=None,
            help=f"σ of the --init pose's rotation in degrees, for --start-hold [{d.start_sigma_deg:g}].",
        ),
        click.option(
            "--regime-cue",
            type=click.Choice(["fit", "masks"]),
            default=None,
            help="Judge the adaptive regime on the fit of the start pose, or on consecutive masks (the paper).",
        ),
    ]
    for option in reversed(options):
        f = option(f)
    return f


def run_label(preset: str, config: Any) -> str:
    """The default run name's stem: ``<mode>-<iters>it`` for the paper's tracker (as rtd always named it),
    ``robust`` (plus the mode and iterations where they differ from the defaults) for the robust one."""
    if preset == "paper":
        return f"{config.mode}-{config.iters}it"
    label = "robust"
    if config.mode != TRACKER_DEFAULTS.mode:
        label += f"-{config.mode}"
    if config.iters != TRACKER_DEFAULTS.iters:
        label += f"-{config.iters}it"
    return label


def tracker_config(
    preset: str,
    mode: str,
    alpha: float,
    beta: float,
    predict: str | None,
    edge_bias_from_init: float | None = None,
    **overrides: Any,
) -> Any:
    """The :class:`~tracking.config.TrackerConfig` of the CLI options (``None``: the preset's)."""
    from dataclasses import replace

    names = {
        "iters": "iters",
        "max_iters": "max_iters",
        "budget_ms": "budget_ms",
        "contour_iters": "contour_iters",
        "search_px": "search_px",
        "edge_bias": "edge_bias_px",
        "adapt_edge_bias": "adapt_edge_bias",
        "thin_radius": "thin_radius_px",
        "image_shift": "image_shift",
        "regime_cue": "regime_cue",
        "start_sigma_deg": "start_sigma_deg",
    }
    base = PAPER if preset == "paper" else TRACKER_DEFAULTS
    fields: dict[str, Any] = {"mode": mode, "alpha": alpha, "beta": beta}
    # --start-hold / --start-sigma-mm: the held start's σ of the centre (None: off)
    start_hold, sigma_mm = overrides.pop("start_hold", None), overrides.pop("start_sigma_mm", None)
    if start_hold is False:
        fields["start_sigma_m"] = None
    elif sigma_mm is not None:
        fields["start_sigma_m"] = sigma_mm / 1000.0
    elif start_hold and base.start_sigma_m is None:
        fields["start_sigma_m"] = TRACKER_DEFAULTS.start_sigma_m
    if predict is not None:
        fields["predict"] = predict
    if overrides.get("edge_bias") is None and edge_bias_from_init is not None:
        overrides["edge_bias"] = edge_bias_from_init
    fields.update({names[k]: v for k, v in overrides.items() if v is not None})
    return replace(base, **fields)  # a bad value: TrackConfigError, naming the parameter (shown as its flag)


@click.command()
@click.argument("seqdir", type=click.Path(path_type=Path, file_okay=False, exists=True), required=False)
@click.option(
    "--follow",
    "follow",
    type=click.Path(path_type=Path),
    default=None,
    metavar="BAG",
    help="Track a recording in progress instead of SEQDIR: an MCAP bag (a rosbag2 folder or a .mcap file, "
    "waited for if not there yet), read as the recorder writes it, frames tracked as they come; ends when "
    "the recorder closes the bag or it stops growing for --idle-timeout. Needs --out and --masks or "
    "--segmenter; reports each frame's latency.",
)
@click.option(
    "--out",
    "out_dir",
    type=click.Path(path_type=Path, file_okay=False),
    default=None,
    help="With --follow: the folder that gets tracks/<name>/.",
)
@click.option(
    "--idle-timeout",
    type=click.FloatRange(min=0.0, min_open=True),
    default=10.0,
    show_default=True,
    help="With --follow: seconds without growth after which the recording counts as ended.",
)
@click.option(
    "--max-lag",
    type=click.IntRange(min=0),
    default=None,
    help="With --follow: skip to the newest stereo pair when more than this many wait (default: track every "
    "pair, however late).",
)
@topic_options
@click.option(
    "--masks",
    type=click.Path(path_type=Path, file_okay=False, exists=True),
    default=None,
    help="Precomputed segmentation probabilities (8-bit, by frame_index): DIR/left/NNNNNN.png and "
    "DIR/right/NNNNNN.png, or DIR/left.mp4 and DIR/right.mp4 as `rtd segment` writes them. "
    "Default: SEQDIR/masks when it exists and no --segmenter is given.",
)
@click.option(
    "--segmenter",
    "spec",
    default=None,
    metavar="SPEC",
    help="Segment inline instead of reading --masks. " + SEGMENTER_HELP,
)
@segmenter_options
@click.option(
    "--init",
    "init",
    type=click.Path(path_type=Path, dir_okay=False, exists=True),
    required=True,
    help='Initial pose: JSON {"T_cam_base": 4x4} (an rtd calibrate JSON also gives its edge_bias_px), a '
    "roboreg-style 4x4 .npy/.csv (T_cam_base), or a synthetic truth.parquet (its first frame; the last with "
    "--reverse).",
)
@chain_robot_options
@tracker_options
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
    help="Render at the image resolution, or at the masks' (the segmenter's output) resolution.",
)
@click.option("--reverse", is_flag=True, help="Play the sequence backwards (from the last frame).")
@click.option(
    "--alpha",
    type=click.FloatRange(0.0, 1.0),
    default=TRACKER_DEFAULTS.alpha,
    show_default=True,
    help="Tversky weight of false positives (rendered robot where the segmentation says background).",
)
@click.option(
    "--beta",
    type=click.FloatRange(0.0, 1.0),
    default=TRACKER_DEFAULTS.beta,
    show_default=True,
    help="Tversky weight of false negatives (segmented robot that the render misses).",
)
@click.option(
    "--predict",
    type=click.Choice(["none", "constant-velocity"]),
    default=None,
    help="Start each frame from the previous pose (the paper), or also try the constant-velocity "
    "prediction from the last two poses and keep the start with the lower loss [robust: constant-velocity].",
)
@tag_plate_options
@click.option(
    "--pipeline/--no-pipeline",
    default=True,
    show_default=True,
    help="Overlap decoding, segmentation and optimisation of consecutive frames (CPU threads with bounded "
    "queues; two CUDA streams for a TorchScript segmenter on CUDA), or run them one after the other. "
    "The poses are the same either way (bit-identical on CPU). With --follow: segment the next stereo "
    "pair while this one is optimised.",
)
@click.option(
    "--threads",
    type=click.IntRange(min=1),
    default=None,
    help="CPU thread budget (default: torch's, i.e. the cores). A pipelined run gives torch and OpenCV half "
    "of it each for segmenting and optimising (all of it when the masks are precomputed).",
)
@click.option(
    "--queue-depth",
    default=None,
    type=click.IntRange(min=1),
    help="Frames buffered between stages (default 2; with --follow 1, to keep the latency down).",
)
@click.option("--name", default=None, help="Run name (default: <mode>-<iters>it-<resolution>[-rev]).")
@click.option("--force", is_flag=True, help="Replace an existing run of that name.")
@reports_errors
def track(
    seqdir: Path | None,
    follow: Path | None,
    out_dir: Path | None,
    idle_timeout: float,
    max_lag: int | None,
    left: str | None,
    right: str | None,
    camera_info_left: str | None,
    camera_info_right: str | None,
    joints: str | None,
    sync_tolerance: float,
    masks: Path | None,
    spec: str | None,
    seg_options: tuple[str, ...],
    init: Path,
    robot: str,
    urdf: str | None,
    package_paths: tuple[str, ...],
    ee_link: str | None,
    preset: str,
    iters: int | str | None,
    max_iters: int | None,
    budget_ms: float | None,
    contour_iters: int | None,
    search_px: int | None,
    edge_bias: float | None,
    adapt_edge_bias: bool | None,
    thin_radius: int | None,
    image_shift: bool | None,
    start_hold: bool | None,
    start_sigma_mm: float | None,
    start_sigma_deg: float | None,
    regime_cue: str | None,
    mode: str,
    resolution: str,
    reverse: bool,
    alpha: float,
    beta: float,
    predict: str | None,
    tag_plate: Path | None,
    plate_size: float,
    plate_thickness: float,
    pipeline: bool,
    threads: int | None,
    queue_depth: int | None,
    name: str | None,
    force: bool,
) -> None:
    """Track T_cam_base (left camera <- robot base) frame by frame into SEQDIR/tracks/<name>/.

    Each frame starts from the previous frame's pose (or its constant-velocity extrapolation, whichever
    fits better), aligns the rendered robot silhouettes with the segmentation by Gauss-Newton steps on
    their contours, then takes --iters AdamW steps on the stereo Tversky loss; the best iterate is kept
    and non-finite results hold the previous pose. The segmentation's edge bias is estimated and taken
    out, thin false positives next to the robot are removed (--preset paper: none of this, 5 AdamW
    steps). Every frame gets a quality flag (converged, lagging, lost); empty segmentations and lost
    frames are warned about. The segmentation is read from --masks (default SEQDIR/masks) or computed
    inline by --segmenter, pipelined with the optimisation unless --no-pipeline. Writes poses.parquet
    (pose, loss, IoU per view, quality, regime, lr, iterations, edge bias, per-stage ms) and meta.json
    (every parameter, the quality thresholds and counts, the segmenter, the pipeline's timings).

    With --follow BAG (no SEQDIR) it tracks a recording while it is being written (each stereo pair as it
    comes, pipelined unless --no-pipeline) and writes OUT/tracks/<name>/ when the recording ends (or at
    Ctrl-C, with the frames tracked so far).
    """
    from robotrack_data.errors import RtdError
    from robotrack_data.robot import load_robot, parse_package_paths
    from robotrack_data.sequence import Sequence
    from tracking.run import init_provenance, read_edge_bias, read_init, track_sequence
    from tracking.segment.precomputed import PrecomputedSegmenter

    if masks is not None and spec is not None:
        raise RtdError("give either --masks DIR or --segmenter SPEC, not both")
    if seg_options and spec is None:
        raise RtdError("--seg-option needs --segmenter")
    if follow is not None:
        if seqdir is not None:
            raise RtdError("give SEQDIR or --follow BAG, not both")
        if out_dir is None:
            raise RtdError("--follow needs --out DIR (where tracks/<name>/ is written)")
        if reverse:
            raise RtdError("--reverse cannot follow a recording (it plays a finished sequence backwards)")
        if masks is None and spec is None:
            raise RtdError("--follow needs --segmenter SPEC (or --masks DIR of precomputed masks by frame)")
    elif seqdir is None:
        raise RtdError("give SEQDIR (a sequence folder), or --follow BAG for a recording in progress")
    elif out_dir is not None or max_lag is not None:
        raise RtdError("--out and --max-lag go with --follow")
    elif any(t is not None for t in (left, right, camera_info_left, camera_info_right, joints)):
        raise RtdError("the topic options go with --follow (a sequence's topics were chosen by rtd ingest)")
    elif masks is None and spec is None:
        if not (seqdir / "masks").is_dir():
            raise RtdError(f"no segmentation: give --masks DIR or --segmenter SPEC (or run rtd segment {seqdir} first)")
        masks = seqdir / "masks"
    model = load_robot(robot_spec(robot, urdf), ee_link=ee_link, package_paths=parse_package_paths(package_paths))
    calibrated_bias = read_edge_bias(init)
    config = tracker_config(
        preset,
        mode,
        alpha,
        beta,
        predict,
        calibrated_bias[0] if calibrated_bias and edge_bias is None else None,
        iters=iters,
        max_iters=max_iters,
        budget_ms=budget_ms,
        contour_iters=contour_iters,
        search_px=search_px,
        edge_bias=edge_bias,
        adapt_edge_bias=adapt_edge_bias,
        thin_radius=thin_radius,
        image_shift=image_shift,
        start_hold=start_hold,
        start_sigma_mm=start_sigma_mm,
        start_sigma_deg=start_sigma_deg,
        regime_cue=regime_cue,
    )
    label = run_label(preset, config)
    occluders = tag_plate_occluders(model, tag_plate, plate_size, plate_thickness)
    if follow is not None:
        assert out_dir is not None  # --follow needs --out, checked above
        run = name or f"live-{label}-{resolution}"
        # without --segmenter, --masks was given (checked above)
        segmenter = build_segmenter(spec, seg_options) if spec is not None else PrecomputedSegmenter(cast(Path, masks))
        try:
            topics = {"left": left, "right": right, "left_info": camera_info_left, "right_info": camera_info_right}
            topics["joints"] = joints
            _follow(
                follow,
                out_dir,
                segmenter,
                read_init(init),
                model,
                config,
                occluders,
                run,
                resolution,
                force,
                topics={k: v for k, v in topics.items() if v is not None},
                idle_timeout_s=idle_timeout,
                max_lag=max_lag,
                sync_tolerance_ms=sync_tolerance,
                pipeline=pipeline,
                threads=threads,
                queue_depth=queue_depth or 1,
                edge_bias_width=calibrated_bias[1] if calibrated_bias and edge_bias is None else None,
            )
        finally:
            segmenter.close()
        return
    assert seqdir is not None
    seq = Sequence.open(seqdir)
    run = name or f"{label}-{resolution}" + ("-rev" if reverse else "")
    T_init = read_init(init, reverse=reverse)
    source = build_segmenter(spec, seg_options) if spec is not None else cast(Path, masks)  # set above if not given
    try:
        with progress_bar(f"track {seq.name}", len(seq)) as progress:
            result = track_sequence(
                seq,
                source,
                T_init,
                model,
                config,
                name=run,
                reverse=reverse,
                resolution=resolution,  # type: ignore[arg-type]
                pipeline=pipeline,
                threads=threads,
                queue_depth=queue_depth or 2,
                occluders=occluders,
                force=force,
                progress=progress,
                init_source=init_provenance(init),
                edge_bias_width=calibrated_bias[1] if calibrated_bias and edge_bias is None else None,
            )
    finally:
        if spec is not None:
            source.close()  # type: ignore[union-attr]
    click.echo(
        f"wrote {result.out_dir}: {result.n_frames} frames in {result.seconds:.1f} s ({result.fps:.1f} frames/s)"
    )
    q = result.quality
    if q is not None:
        counts = ", ".join(f"{k} {v}" for k, v in q.counts.items())
        click.echo(f"  quality: {counts}; edge bias {result.edge_bias_px:+.2f} px; regimes {result.regimes}")
        for line in q.warnings():
            click.echo(f"warning: {line}", err=True)
    p = result.stages
    click.echo(
        f"  {result.pipeline}: {result.loop_fps:.1f} frames/s; per frame decode {p['decode_ms_mean']:.1f} ms, "
        f"segment {p['segment_ms_mean']:.1f} ms, optimise {p['optimise_ms_mean']:.1f} ms, "
        f"latency {p['latency_ms_mean']:.1f} ms"
    )


def _follow(
    bag: Path,
    out_dir: Path,
    segmenter: Any,
    T_init: Any,
    model: Any,
    config: Any,
    occluders: Any,
    run: str,
    resolution: str,
    force: bool,
    **options: Any,
) -> None:
    """``rtd track --follow``: the live run (see :mod:`tracking.live`), with a status line."""
    from rich.console import Console

    from tracking.live import track_live

    console = Console(stderr=True)
    with console.status(f"following {bag} (Ctrl-C ends the run and keeps what was tracked)") as status:

        def progress(done: int) -> None:
            status.update(f"following {bag}: {done} frames tracked")

        result = track_live(
            bag,
            segmenter,
            T_init,
            model,
            config,
            out_dir,
            name=run,
            resolution=resolution,
            occluders=occluders,
            force=force,
            progress=progress,
            **options,
        )
    lat = result.latency_ms
    click.echo(
        f"wrote {result.out_dir}: {result.n_frames} frames live ({result.skipped} skipped to keep up); "
        f"latency mean {lat['mean']:.1f} ms, median {lat['median']:.1f}, p95 {lat['p95']:.1f}, max {lat['max']:.1f}"
    )
    ended = "closed by the recorder" if result.closed else f"no growth for {options['idle_timeout_s']:g} s (not closed)"
    if result.interrupted:
        ended = "interrupted (Ctrl-C)"
    click.echo(f"  recording {ended}; unmatched images {result.unmatched}; held (non-finite) {result.held}")
