"""``rtd verify``: check a release folder completely and name every failure.

1. ``SHA256SUMS``: every listed file exists and has its hash; no file is unlisted.
2. ``datapackage.json``: every resource's sha256 and bytes, which each must declare (parquet tables declare no
   bytes: frictionless cannot count them; ``SHA256SUMS`` covers every byte of them); files inside archives
   after extracting them.
3. ``croissant.json``: every FileObject's sha256.
4. Every table resource is read and validated against its rtd schema (``read_table``).
5. Each archive is extracted (safely: :func:`~robotrack_data.release.archive.safe_extract`) into a temporary
   folder, one at a time; its members are checked against the ``rtd:members`` of its resource.
6. Every sequence opens, both videos decode completely and their frame counts equal ``frames.parquet``.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from robotrack_data.errors import RtdError
from robotrack_data.pipeline.hashing import sha256_file, walk_files
from robotrack_data.progress import ProgressFn
from robotrack_data.release.archive import safe_extract
from robotrack_data.release.build import SUMS
from robotrack_data.release.errors import ReleaseError
from robotrack_data.release.metadata import UNCOUNTED_SUFFIXES, suffix


@dataclass(frozen=True)
class Failure:
    path: str  # release path; "ARCHIVE:MEMBER" for a file inside an archive
    message: str

    def __str__(self) -> str:
        return f"{self.path}: {self.message}"


@dataclass
class VerifyReport:
    release: Path
    failures: list[Failure] = field(default_factory=list)
    files: int = 0
    tables: int = 0
    videos: int = 0
    sequences: int = 0

    @property
    def ok(self) -> bool:
        return not self.failures


def _read_sums(path: Path, report: VerifyReport) -> dict[str, str]:
    sums: dict[str, str] = {}
    for i, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        digest, sep, name = line.partition("  ")
        if not sep or len(digest) != 64:
            report.failures.append(Failure(SUMS, f"line {i} is not '<sha256>  <path>'"))
            continue
        sums[name.strip()] = digest
    return sums


def _check_file(path: Path, label: str, digest: str, size: int | None, report: VerifyReport) -> bool:
    if not path.is_file():
        report.failures.append(Failure(label, "missing"))
        return False
    if size is not None and path.stat().st_size != size:
        report.failures.append(Failure(label, f"{path.stat().st_size} bytes, expected {size}"))
        return False
    actual = sha256_file(path)
    if actual != digest:
        report.failures.append(Failure(label, f"sha256 mismatch (is {actual[:12]}…, expected {digest[:12]}…)"))
        return False
    return True


def verify_release(release: str | Path, *, progress: ProgressFn | None = None) -> VerifyReport:
    """Check ``release`` (see the module docstring); the report lists every failure, it raises on none."""
    release = Path(release)
    if not release.is_dir():
        raise ReleaseError(f"{release}: no such release folder")
    report = VerifyReport(release)
    sums_path = release / SUMS
    if not sums_path.is_file():
        report.failures.append(Failure(SUMS, "missing"))
        sums: dict[str, str] = {}
    else:
        sums = _read_sums(sums_path, report)
    present = {p.relative_to(release).as_posix() for p in walk_files(release)} - {SUMS}
    for name in sorted(present - set(sums)):
        report.failures.append(Failure(name, "not listed in SHA256SUMS"))
    good: set[str] = set()
    for name, digest in sorted(sums.items()):
        if _check_file(release / name, name, digest, None, report):
            good.add(name)
        report.files += 1
    try:
        package = json.loads((release / "datapackage.json").read_text())
        resources = list(package["resources"])
    except (OSError, json.JSONDecodeError, KeyError, TypeError) as err:
        report.failures.append(Failure("datapackage.json", f"unreadable ({err})"))
        return report
    try:
        crois = json.loads((release / "croissant.json").read_text())
        for obj in crois.get("distribution", []):
            if obj.get("@type") == "cr:FileObject":
                url = obj.get("contentUrl", "")
                if url in good and sums.get(url) != obj.get("sha256"):
                    report.failures.append(Failure("croissant.json", f"sha256 of {url} differs from the file's"))
    except (OSError, json.JSONDecodeError, AttributeError) as err:
        report.failures.append(Failure("croissant.json", f"unreadable ({err})"))

    located = _check_resources(release, resources, sums, good, report)
    archives = {str(r.get("path")): r for r in resources if r.get("rtd:members")}
    names = sorted(
        {p.split("/")[1] for p in located if p.startswith("sequences/") and p.count("/") >= 2}
        | {a.removeprefix("sequences/").removesuffix(".tar.gz") for a in archives}
    )
    for i, name in enumerate(names):
        # one sequence at a time: the disk holds at most one extracted archive besides the release
        with tempfile.TemporaryDirectory(prefix="rtd-verify-") as tmp_name:
            archive = f"sequences/{name}.tar.gz"
            if archive in archives:
                folder = Path(tmp_name) / name
                if not _check_archive(release, archive, archives[archive], Path(tmp_name), report):
                    continue
                for path, where in located.items():  # the plain files beside the archive complete the folder
                    if path.startswith(f"sequences/{name}/"):
                        dest = folder / path.removeprefix(f"sequences/{name}/")
                        dest.parent.mkdir(parents=True, exist_ok=True)
                        if not dest.exists():
                            shutil.copyfile(where, dest)
                video_label = f"{archive}:{name}"
            else:
                folder, video_label = release / "sequences" / name, f"sequences/{name}"
            _check_sequence(folder, f"sequences/{name}", video_label, report)
        if progress is not None:
            progress(i + 1, len(names))
    return report


def _check_resources(
    release: Path, resources: list[dict[str, Any]], sums: dict[str, str], good: set[str], report: VerifyReport
) -> dict[str, Path]:
    """Every datapackage resource: present, its bytes and sha256 as listed; tables against their schemas."""
    from robotrack_data.tables import read_table

    located: dict[str, Path] = {}
    for res in resources:
        path = str(res.get("path", ""))
        where = release / path
        if not where.is_file():
            report.failures.append(Failure(path, "listed in datapackage.json but missing"))
            continue
        digest = str(res.get("hash", ""))
        if not digest.startswith("sha256:") or ("bytes" not in res and suffix(path) not in UNCOUNTED_SUFFIXES):
            report.failures.append(Failure(path, "datapackage.json declares no sha256 or no bytes of it"))
        elif ("bytes" in res and where.stat().st_size != res["bytes"]) or (
            path in good and sums.get(path) != digest.removeprefix("sha256:")
        ):
            report.failures.append(Failure(path, "bytes or sha256 differ from datapackage.json"))
        located[path] = where  # checked further even when damaged: every failure is named
        schema_name = res.get("rtd:schema")
        if schema_name:
            report.tables += 1
            try:
                read_table(where, schema_name)
            except RtdError as err:
                message = str(err).replace(f"{where}: ", "")
                report.failures.append(Failure(path, f"table does not match schema {schema_name}: {message}"))
    return located


def _check_archive(release: Path, archive: str, resource: dict[str, Any], target: Path, report: VerifyReport) -> bool:
    """Extract one archive safely into ``target``; check each member against ``rtd:members``."""
    try:
        extracted = safe_extract(release / archive, target)
    except ReleaseError as err:
        report.failures.append(Failure(archive, str(err).removeprefix(f"{release / archive}: ")))
        return False
    listed = {}
    for m in resource.get("rtd:members", []):
        listed[str(m.get("path"))] = m
        digest = str(m.get("hash", "")).removeprefix("sha256:")
        _check_file(target / str(m.get("path")), f"{archive}:{m.get('path')}", digest, m.get("bytes"), report)
    for name in sorted(m for m in extracted if (target / m).is_file() and m not in listed):
        report.failures.append(Failure(f"{archive}:{name}", "not listed in datapackage.json"))
    return True


def _check_sequence(folder: Path, label: str, video_label: str, report: VerifyReport) -> None:
    """Open the sequence and decode both videos completely; frame counts against frames.parquet."""
    from robotrack_data.sequence import Sequence

    report.sequences += 1
    try:
        check = Sequence.open(folder).check()
    except RtdError as err:
        message = str(err).replace(f"{folder}/", "").replace(str(folder), label)
        report.failures.append(Failure(label, f"the sequence does not open or decode: {message}"))
        return
    report.videos += len(check.decoded)
    for view, n in check.decoded.items():
        if n != check.frames_table:
            message = f"decodes to {n} frames; frames.parquet has {check.frames_table}"
            report.failures.append(Failure(f"{video_label}/video/{view}.mp4", message))
