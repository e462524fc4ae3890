"""``rtd run`` (bring a dataset up to date with a pipeline) and ``rtd status`` (what it would run, and why)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import click

from robotrack_data.cli.common import progress_bar, reports_errors

if TYPE_CHECKING:
    from robotrack_data.pipeline import Plan

_pipeline_arg = click.argument("pipeline", type=click.Path(path_type=Path, dir_okay=False, exists=True))
_data_opt = click.option(
    "--data",
    "data",
    type=click.Path(path_type=Path, file_okay=False),
    required=True,
    help="The dataset folder: stages write DATA/sequences/<name>/..., DATA/scores; the lock is DATA/rtd.lock.",
)
_sources_opt = click.option(
    "--sources",
    type=click.Path(path_type=Path, file_okay=False, exists=True),
    default=None,
    help="Folder with one sub-folder per sequence (overrides the pipeline's sources.dir).",
)


def _plan(pipeline: Path, data: Path, sources: Path | None) -> Plan:
    from robotrack_data.pipeline import build_plan, load_pipeline

    plan = build_plan(load_pipeline(pipeline), data, sources=sources)
    for folder, why in plan.skipped_sources:
        click.secho(f"warning: source {folder} is not a sequence: {why}", fg="yellow", err=True)
    return plan


def _print_status(plan: Plan, *, force: bool, all_rows: bool) -> int:
    from robotrack_data.pipeline import plan_status

    rows = plan_status(plan, force=force)
    todo = [r for r in rows if r.state == "will run"]
    width = max((len(r.instance.id) for r in rows), default=10)
    for r in rows:
        if all_rows or r.state == "will run":
            click.echo(f"  {r.state:<10}  {r.instance.id:<{width}}  {r.reason}")
    click.echo(
        f"{plan.pipeline.name}: {len(plan.sequences)} sequences, {len(rows)} stage instances, "
        f"{len(todo)} to run, {len(rows) - len(todo)} up to date"
    )
    return len(todo)


@click.command()
@_pipeline_arg
@_data_opt
@_sources_opt
@click.option(
    "--jobs",
    type=click.IntRange(min=1),
    default=None,
    help="Stage instances run at once (sequences, variants in parallel). Default: 1 locally; 64 tasks in flight "
    "with Ray, which also queues them by their resources.",
)
@click.option("--force", is_flag=True, help="Run every stage instance, up to date or not.")
@click.option("--dry-run", is_flag=True, help="Only say what would run and why; run nothing.")
@click.option(
    "--executor",
    type=click.Choice(["local", "ray"]),
    default="local",
    show_default=True,
    help="local: subprocesses on this machine; ray: Ray tasks with each stage's resources (pip install 'rtd[ray]').",
)
@click.option("--ray-address", default=None, help="Ray cluster to join (default: RAY_ADDRESS, else a local Ray).")
@click.option(
    "--export-dvc",
    is_flag=True,
    help="Write the expanded pipeline as DATA/dvc.yaml (for `dvc repro`) instead of running it.",
)
@reports_errors
def run(
    pipeline: Path,
    data: Path,
    sources: Path | None,
    jobs: int | None,
    force: bool,
    dry_run: bool,
    executor: str,
    ray_address: str | None,
    export_dvc: bool,
) -> None:
    """Bring the dataset DATA up to date with PIPELINE (a pipelines/*.yaml file).

    Every stage is expanded per sequence (the sub-folders of the sources) and per variant; an instance is
    skipped when its command, parameters, rtd's version and the sha256 of its inputs and outputs equal what
    DATA/rtd.lock recorded, so a second run with nothing changed runs nothing and a changed parameter reruns
    only what depends on it. The lock is rewritten after every stage: a run that is interrupted resumes
    with the stages left. Each stage's output goes to DATA/.rtd/logs/<stage>.log.
    """
    from robotrack_data.pipeline import StageFailedError, make_executor, run_plan
    from robotrack_data.pipeline import export_dvc as write_dvc

    plan = _plan(pipeline, data, sources)
    if export_dvc:
        out = write_dvc(plan)
        click.echo(f"wrote {out}: {len(plan.instances)} stages (run `dvc repro` in {plan.data})")
        return
    if dry_run:
        _print_status(plan, force=force, all_rows=False)
        return
    options = {"address": ray_address} if executor == "ray" else {}
    runner = make_executor(executor, jobs=jobs or (64 if executor == "ray" else 1), **options)

    def on_event(event) -> None:
        inst = event.instance
        if event.kind == "start":
            click.echo(f"  run      {inst.id}  ({event.reason})")
        elif event.kind == "ran":
            click.echo(f"  done     {inst.id}  {event.seconds:.1f} s")
        elif event.kind == "failed":
            click.secho(f"  FAILED   {inst.id}: {event.reason} (log: {event.log})", fg="red", err=True)
        elif event.kind == "blocked":
            click.secho(f"  blocked  {inst.id}: {event.reason}", fg="yellow", err=True)

    try:
        with progress_bar(f"{plan.pipeline.name}", len(plan.instances)) as progress:
            report = run_plan(plan, runner, force=force, on_event=on_event, progress=progress)
    finally:
        runner.close()
    click.echo(
        f"{plan.pipeline.name}: ran {len(report.ran)}, up to date {len(report.skipped)}, failed {len(report.failed)}, "
        f"blocked {len(report.blocked)} in {report.seconds:.1f} s (lock: {plan.data / 'rtd.lock'})"
    )
    if not report.ok:
        first = report.failed[0] if report.failed else (report.blocked[0], "blocked")
        raise StageFailedError(f"{len(report.failed)} stage instances failed; first: {first[0]}: {first[1]}")


@click.command()
@_pipeline_arg
@_data_opt
@_sources_opt
@click.option("--all", "all_rows", is_flag=True, help="List the up-to-date instances too.")
@reports_errors
def status(pipeline: Path, data: Path, sources: Path | None, all_rows: bool) -> None:
    """Say which stage instances of PIPELINE `rtd run` would run on DATA, and why (exit code 0 either way)."""
    plan = _plan(pipeline, data, sources)
    _print_status(plan, force=False, all_rows=all_rows)
