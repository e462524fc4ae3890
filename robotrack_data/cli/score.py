"""``rtd import-poses``, ``rtd export-poses`` (tracks in foreign formats) and ``rtd score`` (tracking errors)."""

from __future__ import annotations

from pathlib import Path

import click

from robotrack_data.cli.common import reports_errors, robot_spec, tag_mount_robot_options


@click.command(name="import-poses")
@click.option(
    "--format",
    "fmt",
    type=click.Choice(["foundationpose", "tum", "roboreg"]),
    required=True,
    help="foundationpose: folder of <frame_index>.txt 4x4 T_cam_base (e.g. 000123.txt); tum: 'timestamp tx ty tz "
    "qx qy qz qw' lines (s) of T_cam_base, matched by nearest stamp; roboreg: one static 4x4 .npy/.csv T_cam_base.",
)
@click.argument("src", type=click.Path(path_type=Path, exists=True))
@click.argument("seqdir", type=click.Path(path_type=Path, file_okay=False, exists=True))
@click.option("--name", "run", required=True, help="Run name: writes SEQDIR/tracks/RUN/.")
@click.option("--reverse", is_flag=True, help="The run was made playing the sequence backwards (meta.json).")
@click.option("--invert", is_flag=True, help="roboreg: the file holds T_base_cam; invert it.")
@click.option("--tolerance-ms", default=5.0, show_default=True, help="tum: largest |stamp difference| to a frame, ms.")
@click.option("--force", is_flag=True, help="Replace an existing track of that name.")
@reports_errors
def import_poses(
    fmt: str, src: Path, seqdir: Path, run: str, reverse: bool, invert: bool, tolerance_ms: float, force: bool
) -> None:
    """Import tracker poses from SRC as the track RUN of the sequence SEQDIR (tracks/RUN/poses.parquet).

    All formats hold T_cam_base: the robot base link in the left camera optical frame (p_cam = T @ p_base).
    Every frame of the sequence needs a pose; frame_index is always the sequence's own index.
    """
    from robotrack_data.score import import_track
    from robotrack_data.sequence import Sequence

    seq = Sequence.open(seqdir)
    out = import_track(
        seq,
        fmt,
        src,
        run,
        reverse=reverse,
        invert=invert,
        tolerance_ns=round(tolerance_ms * 1e6),
        force=force,
    )
    click.echo(f"wrote {out}: {len(seq)} frames from {fmt} {src}")


@click.command(name="export-poses")
@click.argument("seqdir", type=click.Path(path_type=Path, file_okay=False, exists=True))
@click.option("--track", "run", required=True, help="Track name (SEQDIR/tracks/RUN).")
@click.option("--format", "fmt", type=click.Choice(["tum"]), default="tum", show_default=True)
@click.argument("out", type=click.Path(path_type=Path, dir_okay=False))
@click.option("--force", is_flag=True, help="Replace OUT if it exists.")
@reports_errors
def export_poses(seqdir: Path, run: str, fmt: str, out: Path, force: bool) -> None:
    """Write the track RUN of SEQDIR to OUT as a TUM trajectory of T_cam_base (for evo)."""
    from robotrack_data.score import export_track
    from robotrack_data.sequence import Sequence

    path = export_track(Sequence.open(seqdir), run, fmt, out, force=force)
    click.echo(f"wrote {path}")


@click.command()
@click.argument("path", type=click.Path(path_type=Path, file_okay=False, exists=True))
@click.option("--track", "run", default=None, help="Score one track of the sequence PATH (PATH/tracks/RUN).")
@click.option(
    "--tracks",
    "runs",
    default=None,
    help="Dataset mode: PATH is a dataset; comma-separated methods RUN_A,RUN_B (reverse runs RUN-rev are "
    "found by name) -> paper-style tables under PATH/scores/.",
)
@click.option(
    "--ee-tag",
    type=click.Path(path_type=Path, dir_okay=False, exists=True),
    default=None,
    help="T_ee_tag JSON (from `rtd ee-tag`); required for --track. With --tracks: score the sequences' "
    "tracks that have no score yet with this mount.",
)
@click.option(
    "--truth",
    type=click.Path(path_type=Path, dir_okay=False, exists=True),
    default=None,
    help="Synthetic truth.parquet: adds per-frame T_cam_base errors and the static endpoint reference.",
)
@click.option(
    "--static-ref",
    type=click.Path(path_type=Path, dir_okay=False, exists=True),
    default=None,
    help='Static calibration JSON {"T_cam_base": 4x4} for the final frame (overrides --truth for it).',
)
@click.option(
    "--fused",
    is_flag=True,
    help="Dataset mode: also each method's fused run RUN-fused (rtd fuse), as a method of its own.",
)
@tag_mount_robot_options
@click.option("--plots", is_flag=True, help="Also write PNG plots (positions, error CDF; dataset: violin, CDF).")
@click.option(
    "--out",
    type=click.Path(path_type=Path, file_okay=False),
    default=None,
    help="Dataset mode: the tables' folder (default PATH/scores; another pipeline's tables go elsewhere).",
)
@click.option("--force", is_flag=True, help="Replace an existing PATH/scores/RUN (dataset mode: the tables' folder).")
@reports_errors
def score(
    path: Path,
    run: str | None,
    runs: str | None,
    ee_tag: Path | None,
    truth: Path | None,
    static_ref: Path | None,
    fused: bool,
    robot: str,
    urdf: str | None,
    package_paths: tuple[str, ...],
    ee_link: str | None,
    plots: bool,
    out: Path | None,
    force: bool,
) -> None:
    """Score tracks against the AprilTag reference: one sequence (--track) or a dataset (--tracks).

    Per frame, the tag position implied by the track (T_cam_base · FK(q) · T_ee_tag) minus the reference tag
    position, in the left camera frame: PATH/scores/RUN/errors.parquet, summary.json and summary.md (cm,
    degrees). Dataset mode writes PATH/scores/tables.md and static.csv, dynamic.csv, per_sequence.csv,
    tables.json: forward, reverse (RUN-rev) and combined, methods side by side.
    """
    from robotrack_data.atomic import check_output
    from robotrack_data.robot import load_robot, parse_package_paths
    from robotrack_data.score import score_track, write_score
    from robotrack_data.sequence import Sequence

    if (run is None) == (runs is None):
        raise click.UsageError("give --track RUN (a sequence) or --tracks RUN_A,RUN_B (a dataset)")
    if runs is not None:
        if truth is not None or static_ref is not None:
            raise click.UsageError("--truth and --static-ref apply to one sequence (--track)")
        methods = [r.strip() for r in runs.split(",") if r.strip()]
        if fused:
            methods += [f"{m}-fused" for m in methods]
        _score_dataset(path, methods, ee_tag, robot, urdf, package_paths, ee_link, out=out, force=force, plots=plots)
        return
    if out is not None:
        raise click.UsageError("--out goes with --tracks (a dataset); one sequence's score is PATH/scores/RUN")
    if fused:
        raise click.UsageError("--fused goes with --tracks (a dataset)")
    if ee_tag is None:
        raise click.UsageError("--track needs --ee-tag FILE")
    assert run is not None  # exactly one of --track / --tracks, checked above
    seq = Sequence.open(path)
    out = check_output(seq.path / "scores" / run, force=force)
    model = load_robot(robot_spec(robot, urdf), ee_link=ee_link, package_paths=parse_package_paths(package_paths))
    result = score_track(seq, run, ee_tag, model, truth=truth, static_ref=static_ref)
    write_score(out, result, force=force, plots=plots)
    s = result.summary
    click.echo(f"wrote {out}: {s['n_valid']} valid of {s['n_frames']} frames")
    d = s["dynamic"]["err_3d"]
    if d is not None:
        click.echo(
            f"  3D error: mean {d['mean_cm']:.2f} ± {d['std_cm']:.2f} cm, max {d['max_cm']:.2f} cm, "
            f"< 1 cm {d['pct_below_1cm']:.1f} %, > 5 cm {d['pct_above_5cm']:.1f} %"
        )
    if s["static"] is not None:
        click.echo(f"  static endpoint: {s['static']['trans_cm']:.2f} cm, {s['static']['rot_deg']:.2f} deg")


def _score_dataset(
    dataset: Path,
    methods: list[str],
    ee_tag: Path | None,
    robot: str,
    urdf: str | None,
    package_paths: tuple[str, ...],
    ee_link: str | None,
    *,
    out: Path | None,
    force: bool,
    plots: bool,
) -> None:
    from robotrack_data.atomic import check_output
    from robotrack_data.score import score_track, write_score
    from robotrack_data.score.tables import REVERSE_SUFFIX, dataset_sequences, dataset_tables, write_dataset_tables
    from robotrack_data.sequence import Sequence

    out = check_output(out or dataset / "scores", force=force)
    if ee_tag is not None:
        from robotrack_data.robot import load_robot, parse_package_paths

        model = load_robot(robot_spec(robot, urdf), ee_link=ee_link, package_paths=parse_package_paths(package_paths))
        for seq_dir in dataset_sequences(dataset):
            for run in [r for m in methods for r in (m, m + REVERSE_SUFFIX)]:
                if (seq_dir / "tracks" / run).is_dir() and not (seq_dir / "scores" / run).exists():
                    seq = Sequence.open(seq_dir)
                    write_score(seq.path / "scores" / run, score_track(seq, run, ee_tag, model))
                    click.echo(f"scored {seq_dir.name}/{run}")
    tables = dataset_tables(dataset, methods)
    write_dataset_tables(dataset, tables, out=out, force=force, plots=plots)
    click.echo(f"wrote {out}: tables.md, static.csv, dynamic.csv, per_sequence.csv, tables.json")
    for method in methods:
        d = tables.dynamic[method]["combined"]["err_3d"]
        if d is not None:
            click.echo(
                f"  {method} combined: 3D {d['mean_cm']:.2f} ± {d['std_cm']:.2f} cm over "
                f"{tables.dynamic[method]['combined']['n']} frames"
            )
    if tables.missing:
        click.echo(f"  missing forward scores: {', '.join(tables.missing)}")
