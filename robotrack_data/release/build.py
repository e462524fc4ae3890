"""``rtd release``: a dataset folder -> a citable, checkable release folder.

    OUT/
      sequences/<name>/           layout "archive" (the default): the sequence's tables and JSON, and
      sequences/<name>.tar.gz       its videos and plots (`tar xzf` it in sequences/ to complete the folder);
                                  layout "folders": the whole sequence folder as it is
      scores/                     the dataset tables of `rtd score DATASET --tracks ...`, when present
      provenance/rtd.lock         what `rtd run` ran to make the dataset, when present
      datapackage.json            Frictionless data package (valid to `frictionless validate`): every file with
                                  sha256 and bytes (parquet tables without bytes), table schemas
      croissant.json              Croissant 1.0: FileObjects with sha256, FileSets, a RecordSet per table
      README.md                   dataset card: YAML front matter, statistics tables
      CITATION.cff
      SHA256SUMS                  `sha256sum -c` format, every other file

Tables stay plain files in both layouts, so that Frictionless and Croissant tools read them where they lie;
the archive's members (path, bytes, sha256) are listed on its datapackage resource (``rtd:members``). The
release appears only when complete (``atomic_dir``).
"""

from __future__ import annotations

import csv
import json
import re
import shutil
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import pyarrow.parquet as pq

from robotrack_data import __version__
from robotrack_data.atomic import atomic_dir
from robotrack_data.formats import SEQUENCE_FORMAT
from robotrack_data.pipeline.hashing import sha256_file, walk_files
from robotrack_data.progress import ProgressFn
from robotrack_data.release.archive import write_archive
from robotrack_data.release.errors import ReleaseError
from robotrack_data.release.metadata import (
    FileEntry,
    ReleaseContents,
    ReleaseInfo,
    SequenceStats,
    citation_bibtex,
    citation_cff,
    croissant,
    datapackage,
    dataset_card,
    slug,
)
from robotrack_data.sequence import dataset_sequence_dirs
from robotrack_data.sidecars import check_sidecar, read_sidecar

_SEMVER = re.compile(r"^\d+\.\d+\.\d+$")
METADATA_FILES = ("datapackage.json", "croissant.json", "README.md", "CITATION.cff")
SUMS = "SHA256SUMS"
PLAIN_SUFFIXES = (".parquet", ".json", ".md", ".csv")  # beside the archive (layout "archive"); the rest goes in it


@dataclass(frozen=True)
class ReleaseResult:
    out: Path
    sequences: int
    files: int
    bytes: int


def _parquet_schema(path: Path) -> tuple[str | None, str | None, tuple[str, ...]]:
    """The rtd schema name and version a parquet file was written with, and its columns in order."""
    try:
        schema = pq.read_schema(path)
    except Exception:  # unreadable parquet: verify reports it; the release lists it without a schema
        return None, None, ()
    meta = schema.metadata or {}
    name, version = meta.get(b"rtd_schema"), meta.get(b"rtd_schema_version")
    return (name.decode() if name else None), (version.decode() if version else None), tuple(schema.names)


def parquet_schema_name(path: Path) -> str | None:
    """The rtd schema a parquet file was written with (its ``rtd_schema`` metadata), or ``None``."""
    return _parquet_schema(path)[0]


def _csv_header(path: Path) -> tuple[str, ...]:
    try:
        with open(path, newline="", encoding="utf-8") as f:
            return tuple(next(csv.reader(f), []))
    except (OSError, UnicodeDecodeError, csv.Error):
        return ()


def _entry(path: Path, release_path: str, members: tuple[FileEntry, ...] = ()) -> FileEntry:
    schema = version = None
    columns: tuple[str, ...] = ()
    if path.suffix == ".parquet":
        schema, version, columns = _parquet_schema(path)
    elif path.suffix == ".csv":
        columns = _csv_header(path)
    size, digest = path.stat().st_size, sha256_file(path)
    return FileEntry(release_path, size, digest, schema, members, columns=columns, schema_version=version)


def _sequence_stats(folder: Path) -> SequenceStats:
    try:
        meta = json.loads((folder / "meta.json").read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ReleaseError(f"{folder}: not an rtd sequence (meta.json: {err})") from err
    if meta.get("format") != SEQUENCE_FORMAT:
        raise ReleaseError(f"{folder}: meta.json does not describe an rtd sequence")
    check_sidecar(meta, "sequence", what=str(folder / "meta.json"), error=ReleaseError)
    frames = meta.get("frames", {})
    ref_valid = None
    ref_summary = folder / "reference_summary.json"
    if ref_summary.is_file():
        ref_valid = read_sidecar(ref_summary, "reference_summary", error=ReleaseError).get("valid")
    tracks_dir = folder / "tracks"
    tracks = tuple(sorted(p.name for p in tracks_dir.iterdir() if p.is_dir())) if tracks_dir.is_dir() else ()
    scores = {}
    if (folder / "scores").is_dir():
        for run in sorted((folder / "scores").iterdir()):
            if (run / "summary.json").is_file():
                scores[run.name] = read_sidecar(run / "summary.json", "score_summary", error=ReleaseError)
    return SequenceStats(
        name=folder.name,
        frames=int(frames.get("count", 0)),
        duration_s=float(frames.get("duration_s", 0.0)),
        width=int(frames.get("width", 0)),
        height=int(frames.get("height", 0)),
        reference_valid=ref_valid,
        tracks=tracks,
        scores=scores,
    )


def make_release(
    dataset: str | Path,
    version: str,
    out: str | Path,
    *,
    title: str | None = None,
    description: str = "",
    authors: tuple[str, ...] = (),
    license: str = "CC-BY-4.0",
    url: str | None = None,
    layout: str = "archive",
    force: bool = False,
    progress: ProgressFn | None = None,
) -> ReleaseResult:
    """Write the release of ``dataset`` as version ``version`` into ``out`` (see the module docstring)."""
    dataset, out = Path(dataset), Path(out)
    if not _SEMVER.match(version):
        raise ReleaseError(f"`version` must be MAJOR.MINOR.PATCH (e.g. 1.0.0), got {version!r}", param="version")
    if layout not in ("archive", "folders"):
        raise ReleaseError(f"unknown `layout` {layout!r} (archive or folders)", param="layout")
    seq_dirs = dataset_sequence_dirs(dataset)
    if seq_dirs is None:
        raise ReleaseError(f"{dataset}: not a dataset (no sequences/ folder)")
    if not seq_dirs:
        raise ReleaseError(f"{dataset}: no sequences to release")
    if out.resolve().is_relative_to(dataset.resolve()):
        raise ReleaseError(f"{out}: the release folder must not be inside the dataset")
    stats = [_sequence_stats(d) for d in seq_dirs]
    name = slug(dataset.resolve().name)
    now = datetime.now(UTC)
    info = ReleaseInfo(
        name=name,
        title=title or f"{dataset.resolve().name} (rtd dataset)",
        version=version,
        description=description,
        license=license,
        authors=authors or ("rtd contributors",),
        date=now.strftime("%Y-%m-%d"),
        created=now.strftime("%Y-%m-%dT%H:%M:%SZ"),
        url=url,
        rtd_version=__version__,
    )
    contents = ReleaseContents(info=info, layout=layout, sequences=stats)
    total = len(seq_dirs) + 2
    with atomic_dir(out, force=force) as tmp:
        for i, seq_dir in enumerate(seq_dirs):
            files = list(walk_files(seq_dir))
            plain = [f for f in files if layout == "folders" or f.suffix in PLAIN_SUFFIXES]
            packed = [f for f in files if f not in plain]
            if packed:
                rel = f"sequences/{seq_dir.name}.tar.gz"
                (tmp / "sequences").mkdir(exist_ok=True)
                write_archive(tmp / rel, seq_dir, packed, seq_dir.name)
                members = tuple(_entry(f, f"{seq_dir.name}/{f.relative_to(seq_dir).as_posix()}") for f in packed)
                contents.files.append(_entry(tmp / rel, rel, members))
            for f in plain:
                rel = f"sequences/{seq_dir.name}/{f.relative_to(seq_dir).as_posix()}"
                (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(f, tmp / rel)
                contents.files.append(_entry(tmp / rel, rel))
            if progress is not None:
                progress(i + 1, total)
        extras = [(f, f"scores/{f.relative_to(dataset / 'scores').as_posix()}") for f in walk_files(dataset / "scores")]
        if (dataset / "rtd.lock").is_file():
            extras.append((dataset / "rtd.lock", "provenance/rtd.lock"))
        for src, rel in extras:
            (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, tmp / rel)
            contents.files.append(_entry(tmp / rel, rel))
        if (dataset / "scores" / "tables.md").is_file():
            contents.tables_md = (dataset / "scores" / "tables.md").read_text()
        bibtex = citation_bibtex(info)
        (tmp / "datapackage.json").write_text(json.dumps(datapackage(contents), indent=2) + "\n")
        (tmp / "croissant.json").write_text(json.dumps(croissant(contents, bibtex), indent=2) + "\n")
        (tmp / "README.md").write_text(dataset_card(contents, bibtex))
        (tmp / "CITATION.cff").write_text(citation_cff(info))
        if progress is not None:
            progress(total - 1, total)
        listing = sorted(p.relative_to(tmp).as_posix() for p in walk_files(tmp))
        known = {f.path: f.sha256 for f in contents.files}  # hashed once
        sums = "".join(f"{known.get(p) or sha256_file(tmp / p)}  {p}\n" for p in listing)
        (tmp / SUMS).write_text(sums)
        if progress is not None:
            progress(total, total)
    size = sum(p.stat().st_size for p in walk_files(out))
    return ReleaseResult(out=out, sequences=len(seq_dirs), files=len(listing) + 1, bytes=size)
