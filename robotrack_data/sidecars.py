"""rtd's JSON sidecars (a sequence's ``meta.json``, a calibration, a track's ``meta.json``, ``rtd.lock``, ...),
validated against their JSON Schemas (``schemas/sidecars/<kind>.json``, draft 2020-12) on write and on read.

:func:`write_sidecar` validates a document as it will lie on disk (the JSON text parsed back; a key the schema
does not know is refused) and writes it atomically; :func:`read_sidecar` parses a file, checks its format version
(a newer major version than this rtd writes is refused, a file without one predates versioning and is read:
:func:`robotrack_data.formats.check_format_version`) and validates it, letting keys it does not know through (a
newer minor version's, a user's), raising the caller's :class:`~robotrack_data.errors.RtdError` subclass with a
message that names the file and the first property that does not match. Compiled validators are cached: a read
costs a parse and one validation of a small document.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any, cast

from robotrack_data.atomic import write_bytes_atomic
from robotrack_data.errors import RtdError, SidecarError
from robotrack_data.formats import (
    CALIBRATION_FORMAT_VERSION,
    EE_TAG_FORMAT_VERSION,
    LOCK_VERSION,
    MODEL_FORMAT_VERSION,
    OVERLAY_FORMAT_VERSION,
    REFERENCE_SUMMARY_FORMAT_VERSION,
    SCORE_SUMMARY_FORMAT_VERSION,
    SEQUENCE_FORMAT_VERSION,
    TRACK_FORMAT_VERSION,
    check_format_version,
)

__all__ = [
    "SIDECARS",
    "Sidecar",
    "check_sidecar",
    "check_sidecar_version",
    "load_json",
    "read_sidecar",
    "sidecar_schema",
    "sidecar_text",
    "validate_sidecar",
    "write_sidecar",
]

#: the schemas' folder inside the ``robotrack_data.schemas`` package (``schemas/sidecars/`` of the tree)
SCHEMA_DIR = "sidecars"
#: the longest message of a failing property kept in an error (the offending value can be a whole matrix)
_MESSAGE_CHARS = 160


@dataclass(frozen=True)
class Sidecar:
    """One kind of sidecar: the format version this rtd writes (``None``: the file has none) and its key."""

    version: str | int | None = None
    version_key: str = "format_version"


#: every sidecar kind, by the name of its schema (``schemas/sidecars/<kind>.json``)
SIDECARS: dict[str, Sidecar] = {
    "sequence": Sidecar(SEQUENCE_FORMAT_VERSION),
    "synth": Sidecar(),
    "track": Sidecar(TRACK_FORMAT_VERSION),
    "masks": Sidecar(),
    "model": Sidecar(MODEL_FORMAT_VERSION),
    "labels": Sidecar(),
    "calibration": Sidecar(CALIBRATION_FORMAT_VERSION),
    "ee_tag": Sidecar(EE_TAG_FORMAT_VERSION),
    "transform": Sidecar(),
    "overlay": Sidecar(OVERLAY_FORMAT_VERSION),
    "lock": Sidecar(LOCK_VERSION, version_key="rtd_lock"),
    "reference_summary": Sidecar(REFERENCE_SUMMARY_FORMAT_VERSION),
    "score_summary": Sidecar(SCORE_SUMMARY_FORMAT_VERSION),
    "score_tables": Sidecar(),
    "report": Sidecar(),
}


def _kind(kind: str) -> Sidecar:
    try:
        return SIDECARS[kind]
    except KeyError:
        raise SidecarError(f"no sidecar schema named {kind!r}; known: {', '.join(sorted(SIDECARS))}") from None


@cache
def sidecar_schema(kind: str) -> dict[str, Any]:
    """The JSON Schema of ``kind`` (shipped with the package)."""
    _kind(kind)
    path = resources.files("robotrack_data.schemas") / SCHEMA_DIR / f"{kind}.json"
    return cast(dict[str, Any], json.loads(path.read_text()))


@cache
def _validator(kind: str) -> Any:
    from jsonschema import Draft202012Validator

    return Draft202012Validator(sidecar_schema(kind))


def _where(path: Any) -> str:
    where = ""
    for part in path:
        where += f"[{part}]" if isinstance(part, int) else (f".{part}" if where else str(part))
    return f"property {where}" if where else "the top level"


def validate_sidecar(doc: Any, kind: str, *, what: str, error: type[RtdError], extra_keys: bool = False) -> None:
    """Raise ``error`` when ``doc`` (parsed JSON) does not match the schema of ``kind``; ``what`` names the file.

    ``extra_keys``: keys the schema does not know are let through (a reader's check: a file of a newer minor
    version, or with keys a user added, is read; the writer's check, the default, refuses them)."""
    from jsonschema.exceptions import best_match

    problems = _validator(kind).iter_errors(doc)
    if extra_keys:
        problems = (p for p in problems if p.validator != "additionalProperties")
    problem = best_match(problems)
    if problem is None:
        return
    message = problem.message
    if len(message) > _MESSAGE_CHARS:
        message = message[: _MESSAGE_CHARS - 1] + "…"
    raise error(
        f"{what}: not a valid {sidecar_schema(kind).get('title', kind)} at {_where(problem.absolute_path)}: "
        f"{message} (schema schemas/{SCHEMA_DIR}/{kind}.json)"
    )


def check_sidecar_version(doc: Any, kind: str, *, what: str, error: type[RtdError]) -> None:
    """The first check of a read: ``doc`` is an object, of a format version this rtd reads (where ``kind`` has
    one; :func:`robotrack_data.formats.check_format_version`)."""
    spec = _kind(kind)
    if not isinstance(doc, dict):
        raise error(f"{what}: expected a JSON object, got {type(doc).__name__}")
    if spec.version is not None:
        check_format_version(doc, spec.version, what, error, key=spec.version_key)


def check_sidecar(doc: Any, kind: str, *, what: str, error: type[RtdError]) -> None:
    """The checks of a read: ``doc``'s format version (where ``kind`` has one), then its schema (keys it does not
    know let through: see :func:`validate_sidecar`)."""
    check_sidecar_version(doc, kind, what=what, error=error)
    validate_sidecar(doc, kind, what=what, error=error, extra_keys=True)


def load_json(path: str | os.PathLike[str], *, error: type[RtdError]) -> Any:
    """The parsed JSON of ``path``; ``error`` for a file that cannot be read or is not JSON."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise error(f"{path}: not valid JSON ({err})") from err
    except (OSError, UnicodeDecodeError) as err:
        raise error(f"{path}: cannot read it ({err})") from err


def read_sidecar(path: str | os.PathLike[str], kind: str, *, error: type[RtdError]) -> dict[str, Any]:
    """The sidecar ``path`` of ``kind``, parsed, its format version checked and validated (``error`` if not)."""
    doc = load_json(path, error=error)
    check_sidecar(doc, kind, what=str(path), error=error)
    return doc


def sidecar_text(doc: Any, *, sort_keys: bool = True, allow_nan: bool = False) -> str:
    """``doc`` as rtd writes its sidecars: indented by 2, keys sorted (unless not ``sort_keys``), a final newline."""
    return json.dumps(doc, indent=2, sort_keys=sort_keys, allow_nan=allow_nan) + "\n"


def write_sidecar(
    path: str | os.PathLike[str],
    doc: Any,
    kind: str,
    *,
    sort_keys: bool = True,
    allow_nan: bool = False,
    replace: bool = True,
) -> Path:
    """Validate ``doc`` against the schema of ``kind`` as it will lie on disk, then write it atomically
    (:func:`sidecar_text`; ``replace``: as :func:`robotrack_data.atomic.atomic_path`). A document that does not
    match is a bug of its writer: :class:`~robotrack_data.errors.SidecarError`, nothing written."""
    path = Path(path)
    text = sidecar_text(doc, sort_keys=sort_keys, allow_nan=allow_nan)
    validate_sidecar(json.loads(text), kind, what=f"{path} (as written)", error=SidecarError)
    write_bytes_atomic(path, text.encode(), replace=replace)
    return path
