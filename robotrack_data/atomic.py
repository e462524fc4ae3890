"""Atomic outputs: write to a temporary sibling, then rename into place.

A killed stage must never leave a half-written file that looks complete. Every writer in rtd goes
through these helpers: the temporary name (``.NAME.<pid>.<random>.partial``; a long ``NAME`` is cut and
given a hash, so that any valid name has a valid temporary) starts with ``.`` and ends with ``.partial`` so
that readers and globbing ignore it, and :func:`os.replace` makes the final rename atomic on POSIX. A run
killed hard (SIGKILL) leaves its temporary behind; the next run of the same output removes it.

Around that:

* :func:`check_output` is what a stage calls before its work: the output must not exist (unless ``force``)
  and its folder must take a file of that name, so a read-only disk or a name too long is found out before
  a frame is processed, not after;
* the commit gives the output the modes of a file the user created (``0666`` / ``0777`` less the umask:
  ``0644`` / ``0755`` by default), not the temporary's private ``0600`` / ``0700``;
* an output that did not exist when the block began is never replaced by the commit (another writer made it
  meanwhile: :class:`~robotrack_data.errors.OutputExistsError`, and that writer's output stays whole);
* an :class:`OSError` of creating, writing (a full disk) or committing the output becomes
  :class:`~robotrack_data.errors.OutputError` naming the output and the reason.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import shutil
import stat
import tempfile
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from robotrack_data.errors import OutputError, OutputExistsError

PARTIAL_SUFFIX = ".partial"
#: the longest output name kept whole in its temporary's name (bytes); longer ones are cut and hashed
_NAME_KEPT = 160
#: errors of writing that are about the output's disk, whichever file they name
_DISK_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EFBIG}
_umask_lock = threading.Lock()


def current_umask() -> int:
    """The process's umask (read from ``/proc`` where there is one: :func:`os.umask` can only be read by
    setting it, which races with other threads creating files)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    with _umask_lock:
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


def _partial_prefix(name: str) -> str:
    """``.NAME.`` for the temporaries of ``NAME`` (a name longer than :data:`_NAME_KEPT` bytes is cut and
    given 12 hex digits of its sha256, so that the temporary's name stays under the file system's limit)."""
    if len(name.encode()) > _NAME_KEPT:
        digest = hashlib.sha256(name.encode()).hexdigest()[:12]
        name = name.encode()[:_NAME_KEPT].decode(errors="ignore") + "~" + digest
    return f".{name}."


def _reason(err: OSError) -> str:
    return err.strerror or str(err)


def _output_error(final: Path, err: OSError, doing: str = "write") -> OutputError:
    return OutputError(f"cannot {doing} {final}: {_reason(err)}")


def _is_about(err: OSError, *paths: Path) -> bool:
    """Whether ``err`` is an error of the output: of its disk, or of a file under one of ``paths``."""
    if err.errno in _DISK_ERRNOS:
        return True
    roots = [os.path.abspath(p) for p in paths]
    for name in (err.filename, getattr(err, "filename2", None)):
        if name is None or isinstance(name, int):
            continue
        target = os.path.abspath(os.fsdecode(name))
        if any(target == r or target.startswith(r + os.sep) for r in roots):
            return True
    return False


def _partial_sibling(path: Path, *, directory: bool) -> Path:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        prefix = _partial_prefix(path.name) + f"{os.getpid()}."
        if directory:
            return Path(tempfile.mkdtemp(prefix=prefix, suffix=PARTIAL_SUFFIX, dir=path.parent))
        fd, name = tempfile.mkstemp(prefix=prefix, suffix=PARTIAL_SUFFIX, dir=path.parent)
        os.close(fd)
        return Path(name)
    except OSError as err:
        raise _output_error(path, err, "create") from err


def _publish_modes(tmp: Path) -> None:
    """Give ``tmp`` (a file, or a folder and everything in it) the modes of files the user creates:
    ``0666`` / ``0777`` less the umask (execute bits of files kept)."""
    mask = current_umask()

    def fix(p: Path, st: os.stat_result) -> None:
        if stat.S_ISDIR(st.st_mode):
            os.chmod(p, 0o777 & ~mask)
        elif stat.S_ISREG(st.st_mode):
            os.chmod(p, (0o666 | (st.st_mode & 0o111)) & ~mask)

    fix(tmp, tmp.lstat())
    if tmp.is_dir() and not tmp.is_symlink():
        for root, dirs, files in os.walk(tmp):
            for name in dirs + files:
                p = Path(root) / name
                fix(p, p.lstat())


def check_output(path: str | os.PathLike[str], *, force: bool = False) -> Path:
    """Check, before a stage's work, that it can write its output ``path``: refuse an existing one unless
    ``force`` (:class:`OutputExistsError`), and probe that the output's folder (or, while that does not exist,
    the nearest folder above it, where it would be made) takes a file of that name (:class:`OutputError` for
    a read-only disk, no permission, a name too long). Leaves nothing behind. Returns ``path``."""
    final = Path(path)
    folder = final.absolute().parent
    while not folder.is_dir() and folder != folder.parent:
        if folder.exists():
            raise OutputError(f"cannot create {final}: {folder} is not a folder")
        folder = folder.parent
    try:
        limit = os.pathconf(folder, "PC_NAME_MAX")
    except (OSError, ValueError, AttributeError):  # not known here
        limit = 255
    for part in final.absolute().relative_to(folder).parts:
        if len(part.encode()) > limit:
            raise OutputError(
                f"cannot create {final}: the name {part[:24]}… is {len(part.encode())} bytes, over the {limit} "
                "its file system allows"
            )
    if (final.exists() or final.is_symlink()) and not force:
        raise OutputExistsError(f"{final} exists; pass `force=True` to overwrite it", param="force")
    probe = _partial_sibling(folder / final.name, directory=False)
    probe.unlink(missing_ok=True)
    return final


def _appeared(final: Path) -> OutputExistsError:
    return OutputExistsError(
        f"{final} appeared while this stage ran (another writer?); it was not replaced; pass `force=True` to "
        "overwrite it",
        param="force",
    )


def _commit_file(tmp: Path, final: Path, *, replace: bool) -> None:
    if replace:
        os.replace(tmp, final)
        return
    try:
        os.link(tmp, final)  # atomic: fails if final exists
    except FileExistsError:
        raise _appeared(final) from None
    except OSError as err:
        if err.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.EXDEV, errno.EMLINK):
            raise
        if final.exists():  # no hard links on this file system: the check and the rename are two steps
            raise _appeared(final) from None
        os.replace(tmp, final)
        return
    tmp.unlink()


@contextlib.contextmanager
def _committed(tmp: Path, final: Path, commit: Callable[[], None], discard: Callable[[], None]) -> Iterator[Path]:
    """Yield ``tmp``; when the block succeeds give it the user's modes and ``commit()`` it onto ``final``; on any
    error ``discard()`` it, an :class:`OSError` of the output becoming :class:`OutputError`."""
    try:
        yield tmp
        try:
            _publish_modes(tmp)
            commit()
        except OSError as err:
            raise _output_error(final, err, "commit") from err
    except OSError as err:
        discard()
        if _is_about(err, tmp, final):
            raise _output_error(final, err) from err
        raise
    except BaseException:
        discard()
        raise


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], *, replace: bool = True) -> Iterator[Path]:
    """Yield a temporary file path; on success it is renamed to ``path`` (with the user's modes), on error
    removed. ``replace=False``: refuse to replace a ``path`` that exists by then (:class:`OutputExistsError`:
    another writer made it while this one ran).

    Usage::

        with atomic_path(out / "truth.parquet") as tmp:
            pq.write_table(table, tmp)
    """
    final = Path(path)
    tmp = _partial_sibling(final, directory=False)
    with _committed(
        tmp, final, lambda: _commit_file(tmp, final, replace=replace), lambda: tmp.unlink(missing_ok=True)
    ) as out:
        yield out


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
    removed: list[Path] = []
    if not final.parent.is_dir():
        return removed
    prefix = _partial_prefix(final.name)
    for tmp in final.parent.iterdir():
        if not (tmp.name.startswith(prefix) and tmp.name.endswith(PARTIAL_SUFFIX)):
            continue
        parts = tmp.name[len(prefix) :].split(".")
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
    is complete); without ``force``, a ``path`` that another writer made while the block ran is not replaced
    either (:class:`OutputExistsError`, the other output left whole). Leftover ``.partial`` directories of
    killed runs are never mistaken for outputs, and the next run removes them (:func:`remove_stale_partials`).
    """
    final = check_output(path, force=force)
    remove_stale_partials(final)
    tmp = _partial_sibling(final, directory=True)
    with _committed(
        tmp, final, lambda: _commit_dir(tmp, final, force=force), lambda: shutil.rmtree(tmp, ignore_errors=True)
    ) as out:
        yield out


def _commit_dir(tmp: Path, final: Path, *, force: bool) -> None:
    if force and (final.exists() or final.is_symlink()):
        trash = _partial_sibling(final, directory=True)
        trash.rmdir()
        os.replace(final, trash)
        os.replace(tmp, final)
        shutil.rmtree(trash, ignore_errors=True)
        return
    try:
        os.rename(tmp, final)  # onto a folder with files (another writer's output) or a file: refused
    except OSError as err:
        if err.errno in (errno.EEXIST, errno.ENOTEMPTY, errno.ENOTDIR, errno.EISDIR):
            raise _appeared(final) from None
        raise


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes, *, replace: bool = True) -> None:
    """Write ``data`` to ``path`` atomically (``replace``: as :func:`atomic_path`)."""
    with atomic_path(path, replace=replace) as tmp:
        tmp.write_bytes(data)


def write_json_atomic(path: str | os.PathLike[str], obj: Any, *, replace: bool = True) -> None:
    """Write ``obj`` as indented, key-sorted JSON (stable bytes) to ``path`` atomically."""
    text = json.dumps(obj, indent=2, sort_keys=True, allow_nan=False) + "\n"
    write_bytes_atomic(path, text.encode(), replace=replace)
