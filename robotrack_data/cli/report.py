"""``rtd overlay`` (the tracked silhouette over the video) and ``rtd report`` (a static HTML report of scores)."""

from __future__ import annotations

from pathlib import Path

import click

from robotrack_data.cli.common import (
    progress_bar,
    reports_errors,
    robot_given,
    robot_options,
    robot_spec,
    track_robot,
    track_robot_options,
)


def _views(text: str) -> tuple[str, ...]:
    views = tuple(v.strip() for v in text.split(",") if v.strip())
    bad = [v for v in views if v not in ("left", "right")]
    if not views or bad:
        raise click.BadParameter(f"comma-separated views out of left,right; got {text!r}", param_hint="--views")
    return views


@click.command()
@click.argument("seqdir", type=click.Path(path_type=Path, file_okay=False, exists=True))
@click.option("--track", "run", required=True, help="Track name: draws SEQDIR/tracks/RUN/poses.parquet.")
@click.option(
    "--views", default="left,right", show_default=True, help="Comma-separated views to draw: left, right or both."
)
@click.option("--every", default=1, show_default=True, type=click.IntRange(min=1), help="Draw every N-th frame only.")
@click.option("--no-axes", is_flag=True, help="Do not draw the reference tag axes.")
@track_robot_options
@click.option("--force", is_flag=True, help="Replace an existing overlay of that track.")
@click.pass_context
@reports_errors
def overlay(
    ctx: click.Context,
    seqdir: Path,
    run: str,
    views: str,
    every: int,
    no_axes: bool,
    robot: str,
    urdf: str | None,
    package_paths: tuple[str, ...],
    ee_link: str | None,
    force: bool,
) -> None:
    """Draw the tracked robot silhouette outline over the video of SEQDIR, per view.

    Each frame is posed with its joint positions and the track's T_cam_base (left camera <- robot base; the
    right view through T_right_left), rendered at the image size and outlined in magenta; where
    reference.parquet has a valid tag pose, the tag axes are drawn too (x red, y green, z blue). Writes
    SEQDIR/tracks/RUN/overlay_left.mp4 and overlay_right.mp4 (H.264), contact_sheet.png (sampled frames) and
    overlay.json. The robot defaults to the one recorded in the track's meta.json (else the built-in med7);
    --robot / --urdf override it.
    """
    from robotrack_data.report import write_overlay
    from robotrack_data.sequence import Sequence

    chosen = _views(views)
    seq = Sequence.open(seqdir)
    model = track_robot(ctx, seq.path / "tracks" / run, robot, urdf, ee_link, package_paths)
    n = len(range(0, len(seq), every))
    with progress_bar(f"overlay {seq.name}/{run}", n) as progress:
        result = write_overlay(
            seq, run, model, views=chosen, every=every, axes=not no_axes, force=force, progress=progress
        )
    for view, path in result.videos.items():
        click.echo(f"wrote {path}: {len(result.frames)} frames ({view})")
    click.echo(f"wrote {result.contact_sheet}")
    click.echo(
        f"  robot {model.name} ({model.source}); tag axes on {len(result.axes_frames)} of {len(result.frames)} frames; "
        f"{result.seconds:.1f} s"
    )


@click.command()
@click.argument("dataset", type=click.Path(path_type=Path, file_okay=False, exists=True))
@click.option(
    "--tracks",
    "runs",
    required=True,
    help="Comma-separated methods RUN_A,RUN_B (scored with `rtd score`; reverse runs RUN-rev are found by name).",
)
@click.option("--out", type=click.Path(path_type=Path, file_okay=False), required=True, help="Report folder to write.")
@click.option(
    "--views", default="left,right", show_default=True, help="Overlay videos to show per run: left, right or both."
)
@click.option(
    "--no-overlay", is_flag=True, help="Do not make missing overlay videos (existing ones are still embedded)."
)
@robot_options
@click.option("--force", is_flag=True, help="Replace an existing report folder.")
@click.pass_context
@reports_errors
def report(
    ctx: click.Context,
    dataset: Path,
    runs: str,
    out: Path,
    views: str,
    no_overlay: bool,
    robot: str,
    urdf: str | None,
    package_paths: tuple[str, ...],
    force: bool,
) -> None:
    """Write a static HTML report of DATASET's scores into OUT (open OUT/index.html from disk).

    The front page has the paper-style tables of `rtd score DATASET --tracks` (static endpoint error,
    dynamic per-frame error per axis and 3D, per sequence), violin and CDF plots; a page per sequence shows
    each run's statistics (summary.json), per-axis positions against the reference, the error over time with
    the tracker's motion regimes (stable / rotation / translation) and the overlay videos. Missing overlays
    are made as `rtd overlay` would (into SEQDIR/tracks/RUN/) unless --no-overlay; a run whose overlay
    cannot be made says why on its page. Plots are PNG (matplotlib); no server or JavaScript is needed.
    """
    from robotrack_data.report import build_report
    from robotrack_data.robot import load_robot, parse_package_paths
    from robotrack_data.score.tables import REVERSE_SUFFIX, dataset_sequences

    methods = [r.strip() for r in runs.split(",") if r.strip()]
    if not methods:
        raise click.BadParameter("name at least one track", param_hint="--tracks")
    chosen = _views(views)
    model = None
    if robot_given(ctx):
        model = load_robot(robot_spec(robot, urdf), package_paths=parse_package_paths(package_paths))
    n_runs = sum(
        (d / "scores" / r / "errors.parquet").is_file()
        for d in dataset_sequences(dataset)
        for m in methods
        for r in (m, m + REVERSE_SUFFIX)
    )
    with progress_bar(f"report {dataset.resolve().name}", n_runs + 1) as progress:
        result = build_report(
            dataset, methods, out, force=force, overlays=not no_overlay, robot=model, views=chosen, progress=progress
        )
    generated = sum(e.overlay == "generated" for e in result.runs)
    click.echo(
        f"wrote {result.index}: {len(result.pages)} sequence pages, {len(result.runs)} runs "
        f"({generated} overlays made); {result.seconds:.1f} s"
    )
    for note in result.notes:
        click.echo(f"  note: {note}")
