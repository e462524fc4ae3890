"""Detected corners against hand-labelled corners (the paper checks Pupil-AprilTag on 200 labelled frames).

Labels CSV: a header row and one row per labelled corner, columns (others are ignored)::

    frame_index,view,corner,u,v
    0,left,0,1122.07,146.19

``view`` is ``left`` or ``right``; ``corner`` 0..3 in the canonical order (tag frame (-s/2,+s/2),
(+s/2,+s/2), (+s/2,-s/2), (-s/2,-s/2): top-left, top-right, bottom-right, bottom-left of the upright
printed tag); ``u, v`` in px in **OpenCV's pixel convention** (the centre of the top-left pixel is (0, 0)).
Labelling tools that put (0, 0) at the top-left *corner* of the image (many do) are off by half a pixel:
pass ``convention="corner"`` and 0.5 px is subtracted.
"""

from __future__ import annotations

import csv
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pyarrow as pa

from robotrack_data.reference.errors import RefError
from robotrack_data.tables import column_vectors

LABEL_COLUMNS = ("frame_index", "view", "corner", "u", "v")
Convention = Literal["opencv", "corner"]
_VIEWS = ("left", "right")


@dataclass(frozen=True)
class ViewLabelStats:
    """Corner errors (px, Euclidean) of the labelled corners the detector found; ``missing``: labelled
    corners in views where the detector did not find the tag."""

    count: int
    missing: int
    mean_px: float
    median_px: float
    p95_px: float
    max_px: float

    @classmethod
    def of(cls, errors: np.ndarray, missing: int) -> ViewLabelStats:
        if errors.size == 0:
            return cls(0, missing, math.nan, math.nan, math.nan, math.nan)
        return cls(
            int(errors.size),
            missing,
            float(np.mean(errors)),
            float(np.median(errors)),
            float(np.percentile(errors, 95)),
            float(np.max(errors)),
        )

    def to_dict(self) -> dict[str, Any]:
        def num(x: float) -> float | None:
            return None if math.isnan(x) else x

        return {
            "count": self.count,
            "missing": self.missing,
            "mean_px": num(self.mean_px),
            "median_px": num(self.median_px),
            "p95_px": num(self.p95_px),
            "max_px": num(self.max_px),
        }


@dataclass(frozen=True)
class LabelStats:
    """Corner errors over all labels (``all``) and per view; ``n_frames``: distinct labelled frames."""

    all: ViewLabelStats
    per_view: dict[str, ViewLabelStats]
    n_frames: int

    def to_dict(self) -> dict[str, Any]:
        return {
            "n_frames": self.n_frames,
            "all": self.all.to_dict(),
            "per_view": {v: s.to_dict() for v, s in self.per_view.items()},
        }


def read_labels(
    path: str | os.PathLike[str], *, convention: Convention = "opencv"
) -> list[tuple[int, str, int, float, float]]:
    """Parse a labels CSV into ``(frame_index, view, corner, u, v)`` tuples in OpenCV's convention."""
    if convention not in ("opencv", "corner"):
        raise RefError(f"unknown label convention {convention!r}; use 'opencv' or 'corner'")
    shift = 0.5 if convention == "corner" else 0.0
    path = Path(path)
    try:
        with path.open(newline="") as fh:
            reader = csv.DictReader(fh)
            missing = [c for c in LABEL_COLUMNS if c not in (reader.fieldnames or [])]
            if missing:
                raise RefError(f"{path}: labels CSV lacks column(s) {', '.join(missing)}")
            rows = []
            seen: set[tuple[int, str, int]] = set()
            for line, rec in enumerate(reader, start=2):
                try:
                    frame, corner = int(rec["frame_index"]), int(rec["corner"])
                    u, v = float(rec["u"]) - shift, float(rec["v"]) - shift
                except (TypeError, ValueError) as err:
                    raise RefError(f"{path}:{line}: bad number ({err})") from err
                view = (rec["view"] or "").strip().lower()
                if view not in _VIEWS:
                    raise RefError(f"{path}:{line}: view must be left or right, got {rec['view']!r}")
                if not 0 <= corner <= 3:
                    raise RefError(f"{path}:{line}: corner must be 0..3 (canonical order), got {corner}")
                if not (math.isfinite(u) and math.isfinite(v)):
                    raise RefError(f"{path}:{line}: u and v must be finite")
                key = (frame, view, corner)
                if key in seen:
                    raise RefError(f"{path}:{line}: corner {corner} of frame {frame} {view} labelled twice")
                seen.add(key)
                rows.append((frame, view, corner, u, v))
    except OSError as err:
        raise RefError(f"{path}: cannot read labels ({err})") from err
    if not rows:
        raise RefError(f"{path}: no labels")
    return rows


def _reference_table(reference: Any) -> pa.Table:
    from robotrack_data.reference.stage import ReferenceResult, read_reference

    if isinstance(reference, ReferenceResult):
        return reference.table()
    if isinstance(reference, pa.Table):
        return reference
    if isinstance(reference, str | os.PathLike):
        return read_reference(reference)
    raise RefError(f"reference must be a ReferenceResult, an Arrow table or a path, got {type(reference).__name__}")


def validate_labels(
    reference: Any, labels_csv: str | os.PathLike[str], *, convention: Convention = "opencv"
) -> LabelStats:
    """Compare the reference's detected corners with hand labels (see the module docstring for the CSV).

    ``reference``: a :class:`ReferenceResult`, a reference Arrow table or a ``reference.parquet`` path.
    Every labelled frame must be in the reference. Returns :class:`LabelStats`.
    """
    table = _reference_table(reference)
    labels = read_labels(labels_csv, convention=convention)
    index = {int(f): i for i, f in enumerate(table.column("frame_index").to_pylist())}
    corners = {v: column_vectors(table, f"tag_corners_{v}").reshape(-1, 4, 2) for v in _VIEWS}
    errors: dict[str, list[float]] = {v: [] for v in _VIEWS}
    missing = dict.fromkeys(_VIEWS, 0)
    for frame, view, corner, u, v in labels:
        row = index.get(frame)
        if row is None:
            raise RefError(f"{labels_csv}: frame {frame} is labelled but not in the reference")
        detected = corners[view][row, corner]
        if not np.all(np.isfinite(detected)):
            missing[view] += 1
            continue
        errors[view].append(float(np.hypot(detected[0] - u, detected[1] - v)))
    per_view = {v: ViewLabelStats.of(np.asarray(errors[v]), missing[v]) for v in _VIEWS}
    overall = ViewLabelStats.of(np.asarray(errors["left"] + errors["right"]), sum(missing.values()))
    return LabelStats(overall, per_view, len({f for f, *_ in labels}))
