"""``rtd release`` (a dataset -> a citable release folder) and ``rtd verify`` (check one completely)."""

from __future__ import annotations

from pathlib import Path

import click

from robotrack_data.cli.common import progress_bar, reports_errors


@click.command()
@click.argument("dataset", type=click.Path(path_type=Path, file_okay=False, exists=True))
@click.option("--version", "version", required=True, help="Release version, MAJOR.MINOR.PATCH (e.g. 1.0.0).")
@click.option("--out", type=click.Path(path_type=Path, file_okay=False), required=True, help="Release folder.")
@click.option("--title", default=None, help="Dataset title (default: '<dataset folder> (rtd dataset)').")
@click.option("--description", default="", help="One paragraph for the dataset card and the metadata.")
@click.option(
    "--author",
    "authors",
    multiple=True,
    help="Author, 'Family, Given' or an organisation (repeatable; default 'rtd contributors').",
)
@click.option("--license", "license_", default="CC-BY-4.0", show_default=True, help="SPDX licence id of the data.")
@click.option("--url", default=None, help="Where the release is published (homepage / url in the metadata).")
@click.option(
    "--layout",
    type=click.Choice(["archive", "folders"]),
    default="archive",
    show_default=True,
    help="archive: sequences/<name>.tar.gz per sequence; folders: the sequence folders as they are.",
)
@click.option("--force", is_flag=True, help="Replace an existing release folder.")
@reports_errors
def release(
    dataset: Path,
    version: str,
    out: Path,
    title: str | None,
    description: str,
    authors: tuple[str, ...],
    license_: str,
    url: str | None,
    layout: str,
    force: bool,
) -> None:
    """Package DATASET (its sequences/ and scores/) as release VERSION in OUT.

    Writes per-sequence archives (or folders), datapackage.json (Frictionless: every file with bytes, sha256
    and, for tables, the table schema), croissant.json (Croissant 1.0), a dataset card README.md with
    statistics tables, CITATION.cff and SHA256SUMS. The folder appears only when complete.
    """
    from robotrack_data.release import make_release

    with progress_bar(f"release {dataset.name} {version}", 1) as progress:
        result = make_release(
            dataset,
            version,
            out,
            title=title,
            description=description,
            authors=authors,
            license=license_,
            url=url,
            layout=layout,
            force=force,
            progress=progress,
        )
    click.echo(
        f"wrote {result.out}: {result.sequences} sequences, {result.files} files, {result.bytes / 1e6:.1f} MB "
        f"(check it with `rtd verify {result.out}`)"
    )


@click.command()
@click.argument("release_dir", metavar="DIR", type=click.Path(path_type=Path, file_okay=False, exists=True))
@reports_errors
def verify(release_dir: Path) -> None:
    """Check the release DIR: every sha256 (SHA256SUMS, datapackage.json, croissant.json), every table against
    its schema, every video decoded with its frame count against frames.parquet.

    Archives are extracted into a temporary folder, refusing members that would land outside it. Each failure
    is printed with the file it concerns; the exit code is 1 when there is any.
    """
    from robotrack_data.release import verify_release

    with progress_bar(f"verify {release_dir.name}", 1) as progress:
        report = verify_release(release_dir, progress=progress)
    for failure in report.failures:
        click.echo(f"FAIL {failure}", err=True)
    summary = (
        f"{report.files} files, {report.tables} tables, {report.sequences} sequences ({report.videos} videos) checked"
    )
    if report.failures:
        click.echo(f"error: {release_dir}: {len(report.failures)} failures; {summary}", err=True)
        raise SystemExit(1)
    click.echo(f"{release_dir}: OK; {summary}")
