"""``rtd overlay`` and ``rtd report``: what a person looks at to judge a tracker.

* :mod:`~robotrack_data.report.overlay` — the tracked silhouette outline (and the reference tag axes) over the
  sequence video: ``tracks/<run>/overlay_{left,right}.mp4``, ``contact_sheet.png``, ``overlay.json``;
* :mod:`~robotrack_data.report.html` — a static HTML report of a dataset's scores (tables, plots, overlays).
"""

from robotrack_data.report.errors import ReportError
from robotrack_data.report.html import ReportResult, RunEntry, build_report, read_frame_errors, run_regimes
from robotrack_data.report.overlay import (
    OUTLINE_BGR,
    SHEET_FRAMES,
    OverlayResult,
    contact_sheet,
    draw_outline,
    draw_tag_axes,
    overlay_outputs,
    render_silhouette,
    robot_spec_from_track,
    write_overlay,
)

__all__ = [
    "OUTLINE_BGR",
    "SHEET_FRAMES",
    "OverlayResult",
    "ReportError",
    "ReportResult",
    "RunEntry",
    "build_report",
    "contact_sheet",
    "draw_outline",
    "draw_tag_axes",
    "overlay_outputs",
    "read_frame_errors",
    "render_silhouette",
    "robot_spec_from_track",
    "run_regimes",
    "write_overlay",
]
