"""Per-sequence archives: reproducible ``.tar.gz`` writing and extraction that never leaves its target folder.

Writing: files in sorted order, owner 0/0, mode 0644 (folders 0755), mtime 0 and a gzip header without name or
time, so the same sequence gives the same bytes (and the same sha256). Extraction refuses, before writing
anything, members with absolute paths, ``..`` components, links (symbolic or hard) that point outside the
target, and devices or FIFOs; it then extracts with tarfile's ``filter="data"`` as a second guard.
"""

from __future__ import annotations

import gzip
import os
import tarfile
import zlib
from collections.abc import Iterable
from pathlib import Path, PurePosixPath

from robotrack_data.release.errors import ReleaseError


def _info(name: str, *, directory: bool, size: int = 0) -> tarfile.TarInfo:
    info = tarfile.TarInfo(name)
    info.type = tarfile.DIRTYPE if directory else tarfile.REGTYPE
    info.mode = 0o755 if directory else 0o644
    info.size = size
    info.mtime = 0
    info.uid = info.gid = 0
    info.uname = info.gname = ""
    return info


def write_archive(out: Path, root: Path, files: Iterable[Path], arcname: str) -> None:
    """Write ``files`` (under ``root``) into the gzip'ed tar ``out`` as ``arcname/<path relative to root>``."""
    with (
        open(out, "wb") as raw,
        gzip.GzipFile(filename="", mode="wb", fileobj=raw, mtime=0, compresslevel=6) as gz,
        tarfile.open(fileobj=gz, mode="w", format=tarfile.PAX_FORMAT) as tar,
    ):
        tar.addfile(_info(arcname, directory=True))
        seen_dirs = {arcname}
        for f in sorted(files):
            rel = f.relative_to(root).as_posix()
            parts = rel.split("/")
            for i in range(1, len(parts)):
                d = "/".join([arcname, *parts[:i]])
                if d not in seen_dirs:
                    seen_dirs.add(d)
                    tar.addfile(_info(d, directory=True))
            with open(f, "rb") as src:
                tar.addfile(_info(f"{arcname}/{rel}", directory=False, size=os.fstat(src.fileno()).st_size), src)


def _inside(path: str, root: str) -> bool:
    return path == root or path.startswith(root.rstrip(os.sep) + os.sep)


def check_member(member: tarfile.TarInfo, target: Path) -> str | None:
    """Why ``member`` must not be extracted into ``target`` (``None``: it is safe)."""
    name = member.name
    pure = PurePosixPath(name)
    root = os.path.normpath(os.path.abspath(target))
    if pure.is_absolute() or name.startswith(("/", "\\")) or (len(name) > 1 and name[1] == ":"):
        return "absolute path"
    if ".." in pure.parts or ".." in name.replace("\\", "/").split("/"):
        return "'..' in the path"
    dest = os.path.normpath(os.path.join(root, name))
    if not _inside(dest, root):
        return "outside the target folder"
    if member.issym() or member.islnk():
        link = member.linkname
        if PurePosixPath(link).is_absolute() or link.startswith("/"):
            return f"link to an absolute path {link!r}"
        base = os.path.dirname(dest) if member.issym() else root
        if not _inside(os.path.normpath(os.path.join(base, link)), root):
            return f"link {link!r} points outside the target folder"
    if member.isdev() or member.isfifo():
        return "device or FIFO"
    if not (member.isfile() or member.isdir() or member.issym() or member.islnk()):
        return "unsupported member type"
    return None


def safe_extract(archive: str | os.PathLike[str], target: str | os.PathLike[str]) -> list[str]:
    """Extract ``archive`` into ``target`` after checking every member; returns the member names.

    Raises :class:`ReleaseError` naming the first unsafe member (nothing is extracted then), or when the
    archive is unreadable (corrupt or truncated).
    """
    archive, target = Path(archive), Path(target)
    try:
        with tarfile.open(archive, "r:*") as tar:
            members = tar.getmembers()
            for m in members:
                why = check_member(m, target)
                if why is not None:
                    raise ReleaseError(f"{archive}: refused member {m.name!r}: {why}")
            target.mkdir(parents=True, exist_ok=True)
            tar.extractall(target, members=members, filter="data")
    except ReleaseError:
        raise
    except tarfile.FilterError as err:
        raise ReleaseError(f"{archive}: refused by tarfile's data filter: {err}") from err
    except (tarfile.TarError, OSError, EOFError, zlib.error) as err:
        raise ReleaseError(f"{archive}: not a readable archive ({type(err).__name__}: {err})") from err
    return [m.name for m in members]
