"""Atomic outputs: write to a temporary sibling, then rename into place.

A killed stage must never leave a half-written file that looks complete. Every writer in rtd goes
through these helpers: the temporary name (``.NAME.<pid>.<random>.partial``) starts with ``.`` and ends
with ``.partial`` so that readers and globbing ignore it, and :func:`os.replace` makes the final rename
atomic on POSIX. A run killed hard (SIGKILL) leaves its temporary behind; the next run of the same output
removes it.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from robotrack_data.errors import OutputExistsError

PARTIAL_SUFFIX = ".partial"


def _partial_sibling(path: Path, *, directory: bool) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    prefix = f".{path.name}.{os.getpid()}."
    if directory:
        return Path(tempfile.mkdtemp(prefix=prefix, suffix=PARTIAL_SUFFIX, dir=path.parent))
    fd, name = tempfile.mkstemp(prefix=prefix, suffix=PARTIAL_SUFFIX, dir=path.parent)
    os.close(fd)
    return Path(name)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary file path; on success it is renamed to ``path``, on error removed.

    Usage::

        with atomic_path(out / "truth.parquet") as tmp:
            pq.write_table(table, tmp)
    """
    final = Path(path)
    tmp = _partial_sibling(final, directory=False)
    try:
        yield tmp
        os.replace(tmp, final)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_partials(path: str | os.PathLike[str]) -> list[Path]:
    """Remove the temporary siblings of ``path`` left by killed runs (their process no longer exists).

    Temporaries are named ``.NAME.<pid>.<random>.partial``; those of running processes are kept.
    """
    final = Path(path)
    removed = []
    if not final.parent.is_dir():
        return removed
    for tmp in final.parent.glob(f".{final.name}.*{PARTIAL_SUFFIX}"):
        parts = tmp.name[len(final.name) + 2 :].split(".")
        if not parts or not parts[0].isdigit() or _pid_alive(int(parts[0])):
            continue
        if tmp.is_dir():
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            tmp.unlink(missing_ok=True)
        removed.append(tmp)
    return removed


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike[str], *, force: bool = False) -> Iterator[Path]:
    """Yield a temporary directory that replaces ``path`` as a whole when the block succeeds.

    Refuses an existing ``path`` unless ``force`` (then the old one is removed only after the new one
    is complete). Leftover ``.partial`` directories of killed runs are never mistaken for outputs, and
    the next run removes them (:func:`remove_stale_partials`).
    """
    final = Path(path)
    if final.exists() and not force:
        raise OutputExistsError(f"{final} exists; pass --force to overwrite it")
    remove_stale_partials(final)
    tmp = _partial_sibling(final, directory=True)
    try:
        yield tmp
        if final.exists():
            trash = _partial_sibling(final, directory=True)
            trash.rmdir()
            os.replace(final, trash)
            os.replace(tmp, final)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_json_atomic(path: str | os.PathLike[str], obj: Any) -> None:
    """Write ``obj`` as indented, key-sorted JSON (stable bytes) to ``path`` atomically."""
    text = json.dumps(obj, indent=2, sort_keys=True, allow_nan=False) + "\n"
    write_bytes_atomic(path, text.encode())
