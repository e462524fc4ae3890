"""An ``rtd calibrate`` JSON as read back: its keys typed (``schemas/sidecars/calibration.json`` describes them all).

``T_cam_base`` maps the robot base frame into the left camera's optical frame (m); ``edge_bias_px`` is the masks'
edge bias in pixels of the render resolution ``edge_bias.resolution`` (> 0: dilated masks). Read by ``rtd track
--init`` (its edge bias), ``rtd reference ee-tag`` (the frames it holds for) and, as a transform file, wherever a
``T_cam_base`` JSON is taken.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, TypedDict, cast

from robotrack_data.errors import RtdError
from robotrack_data.formats import CALIBRATION_FORMAT
from robotrack_data.sidecars import check_sidecar

__all__ = ["CalibrationFile", "EdgeBias", "is_calibration", "parse_calibration", "read_calibration"]


class EdgeBias(TypedDict, total=False):
    """The calibration's edge bias: how it was found, its value and the render size it is measured at."""

    mode: str  # auto (estimated), fixed (given) or off
    px: float | None
    resolution: list[int]  # [width, height] of the render, px
    history_px: list[float]
    converged: bool | None


class CalibrationFile(TypedDict, total=False):
    """An ``rtd calibrate`` JSON (every key optional: older files lack some)."""

    format: str  # rtd-calibration
    format_version: int
    rtd_version: str
    T_cam_base: list[list[float]]  # 4x4, left camera optical <- robot base, m
    sequence: str
    frames: list[int]  # the frames it was calibrated from
    stamps_ns: list[int]
    method: dict[str, Any]
    icp: dict[str, Any]
    timings_s: dict[str, float]
    config: dict[str, Any]
    robot: Any
    occluders: list[Any]
    stillness: dict[str, Any]
    edge_bias_px: float | None
    edge_bias: EdgeBias
    refine: dict[str, Any]
    contour: dict[str, Any]
    iou: list[dict[str, float]]  # per frame: frame_index, left, right
    iou_mean: dict[str, float]


def is_calibration(doc: Any) -> bool:
    """Whether the parsed JSON ``doc`` says it is an ``rtd calibrate`` JSON."""
    return isinstance(doc, dict) and doc.get("format") == CALIBRATION_FORMAT


def parse_calibration(doc: Any, what: str, error: type[RtdError]) -> CalibrationFile:
    """``doc`` checked as a calibration: its format version (a newer major one refused), then its schema."""
    check_sidecar(doc, "calibration", what=what, error=error)
    return cast(CalibrationFile, doc)


def read_calibration(path: str | os.PathLike[str], *, error: type[RtdError]) -> CalibrationFile | None:
    """The ``rtd calibrate`` JSON ``path``, checked (``error`` when it does not match its schema or is of a newer
    major version); None for a file that cannot be read, is not JSON or is another kind of JSON."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return parse_calibration(doc, str(path), error) if is_calibration(doc) else None
