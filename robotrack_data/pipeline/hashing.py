"""Content hashes of files and folders (sha256, streamed), with a (size, mtime_ns) cache.

A file's hash is the sha256 of its bytes. A folder's hash is the sha256 of its sorted listing, one line per file
``<relative path>\\0<file sha256>\\n`` (the temporary ``.NAME.*.partial`` siblings of atomic writes are not part
of it). A missing path hashes to ``None``. The cache maps a path to ``(size, mtime_ns, sha256)``: a file whose
size and mtime are unchanged is not read again (like DVC and make, a change that keeps both is not seen).
"""

from __future__ import annotations

import hashlib
import os
import threading
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from robotrack_data.atomic import PARTIAL_SUFFIX


def sha256_file(path: str | os.PathLike[str]) -> str:
    """The sha256 of a file's bytes, streamed (``hashlib.file_digest``: constant memory, no GIL while hashing)."""
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def _is_partial(name: str) -> bool:
    return name.startswith(".") and name.endswith(PARTIAL_SUFFIX)


def walk_files(folder: Path) -> Iterator[Path]:
    """Every file under ``folder`` (following links), sorted, without atomic-write temporaries."""
    for root, dirs, files in os.walk(folder, followlinks=True):
        dirs[:] = sorted(d for d in dirs if not _is_partial(d))
        for name in sorted(files):
            if not _is_partial(name):
                yield Path(root) / name


class HashCache:
    """Thread-safe memo of file hashes keyed by path, valid while (size, mtime_ns) are unchanged."""

    def __init__(self, entries: Mapping[str, list[Any]] | None = None) -> None:
        self._entries: dict[str, tuple[int, int, str]] = {
            k: (int(v[0]), int(v[1]), str(v[2])) for k, v in (entries or {}).items()
        }
        self._lock = threading.Lock()
        self.files_hashed = 0
        self.bytes_hashed = 0

    def file(self, path: Path, key: str) -> str:
        st = path.stat()
        with self._lock:
            hit = self._entries.get(key)
        if hit is not None and hit[0] == st.st_size and hit[1] == st.st_mtime_ns:
            return hit[2]
        digest = sha256_file(path)
        with self._lock:
            self._entries[key] = (st.st_size, st.st_mtime_ns, digest)
            self.files_hashed += 1
            self.bytes_hashed += st.st_size
        return digest

    def path(self, path: Path, key: str) -> str | None:
        """The hash of a file or folder (``None`` when missing); ``key`` is how the cache names ``path``."""
        if path.is_file():
            return self.file(path, key)
        if not path.is_dir():
            return None
        listing = hashlib.sha256()
        for f in walk_files(path):
            rel = f.relative_to(path).as_posix()
            listing.update(f"{rel}\0{self.file(f, f'{key}/{rel}')}\n".encode())
        return "dir:" + listing.hexdigest()

    def to_json(self, keep: set[str] | None = None) -> dict[str, list[Any]]:
        """The entries (only those at or under a path in ``keep``, when given) as JSON lists."""
        with self._lock:
            items = sorted(self._entries.items())

        def kept(key: str) -> bool:
            parts = key.split("/")
            return any("/".join(parts[:i]) in keep for i in range(1, len(parts) + 1))  # type: ignore[operator]

        return {k: list(v) for k, v in items if keep is None or kept(k)}
