"""Files that hold one transform: JSON ``{"T_cam_base": [[r00, r01, r02, tx], …4 rows…], …}``.

The key names the transform (README "Conventions"); other keys (residuals, provenance) may sit beside it.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from robotrack_data.atomic import check_output, write_json_atomic
from robotrack_data.errors import TransformFileError
from robotrack_data.geometry import check_transform


def read_transform_json(path: str | os.PathLike[str], key: str, *, atol: float = 1e-6) -> np.ndarray:
    """The rigid ``(4, 4)`` transform stored under ``key`` in the JSON file ``path``."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise TransformFileError(f"{path}: cannot read JSON ({err})") from err
    if not isinstance(doc, dict) or key not in doc:
        raise TransformFileError(f"{path}: expected JSON with a {key!r} 4x4 matrix")
    try:
        T = np.asarray(doc[key], dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise TransformFileError(f"{path}: {key} is not a numeric matrix ({err})") from err
    if T.shape != (4, 4):
        raise TransformFileError(f"{path}: {key} must be 4x4, got shape {T.shape}")
    return check_transform(T, f"{path}: {key}", atol=atol, error=TransformFileError)


def write_transform_json(
    path: str | os.PathLike[str], key: str, T: np.ndarray, *, extra: dict[str, Any] | None = None, force: bool = False
) -> Path:
    """Write ``{key: T, **extra}`` atomically (refused if ``path`` exists, unless ``force``)."""
    path = check_output(path, force=force)
    write_json_atomic(path, {key: np.asarray(T, dtype=np.float64).tolist(), **(extra or {})}, replace=force)
    return path
