"""Files that hold one transform: JSON ``{"T_cam_base": [[r00, r01, r02, tx], …4 rows…], …}``.

The key names the transform (README "Conventions"); other keys (residuals, provenance) may sit beside it. A file
is validated against the schema its ``format`` names (``schemas/sidecars/calibration.json`` for an ``rtd calibrate``
JSON, ``ee_tag.json`` for an ``rtd reference ee-tag`` one), else ``transform.json`` (every ``T_a_b`` key a 4x4
matrix), on write and on read.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from robotrack_data.atomic import check_output
from robotrack_data.errors import TransformFileError
from robotrack_data.formats import CALIBRATION_FORMAT, EE_TAG_FORMAT
from robotrack_data.geometry import check_transform
from robotrack_data.sidecars import check_sidecar_version, load_json, validate_sidecar, write_sidecar

#: the sidecar schema of a transform file, by its ``format``
_KINDS = {CALIBRATION_FORMAT: "calibration", EE_TAG_FORMAT: "ee_tag"}


def transform_kind(doc: Any) -> str:
    """The sidecar kind of a transform file's document: ``calibration``, ``ee_tag`` or ``transform``."""
    fmt = doc.get("format") if isinstance(doc, dict) else None
    return _KINDS.get(fmt, "transform") if isinstance(fmt, str) else "transform"


def read_transform_json(path: str | os.PathLike[str], key: str, *, atol: float = 1e-6) -> np.ndarray:
    """The rigid ``(4, 4)`` transform stored under ``key`` in the JSON file ``path`` (its format version checked
    first, the transform itself next, then the rest of the file against its schema)."""
    return read_transform_file(path, key, atol=atol)[0]


def read_transform_file(
    path: str | os.PathLike[str], key: str, *, atol: float = 1e-6
) -> tuple[np.ndarray, dict[str, Any]]:
    """:func:`read_transform_json`'s transform and the file's whole document (for the keys beside it)."""
    path = Path(path)
    doc = load_json(path, error=TransformFileError)
    kind = transform_kind(doc)
    check_sidecar_version(doc, kind, what=str(path), error=TransformFileError)
    if key not in doc:
        raise TransformFileError(f"{path}: expected JSON with a {key!r} 4x4 matrix")
    try:
        T = np.asarray(doc[key], dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise TransformFileError(f"{path}: {key} is not a numeric matrix ({err})") from err
    if T.shape != (4, 4):
        raise TransformFileError(f"{path}: {key} must be 4x4, got shape {T.shape}")
    T = check_transform(T, f"{path}: {key}", atol=atol, error=TransformFileError)
    validate_sidecar(doc, kind, what=str(path), error=TransformFileError, extra_keys=True)  # the rest of the file
    return T, doc


def write_transform_json(
    path: str | os.PathLike[str], key: str, T: np.ndarray, *, extra: dict[str, Any] | None = None, force: bool = False
) -> Path:
    """Write ``{key: T, **extra}`` atomically (refused if ``path`` exists, unless ``force``), validated against the
    schema ``extra``'s ``format`` names (:func:`transform_kind`)."""
    path = check_output(path, force=force)
    doc = {key: np.asarray(T, dtype=np.float64).tolist(), **(extra or {})}
    return write_sidecar(path, doc, transform_kind(doc), replace=force)
