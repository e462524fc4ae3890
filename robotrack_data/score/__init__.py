"""``rtd score``: tracks (poses tables, imports, exports), per-frame errors and the paper's statistics.

* :mod:`~robotrack_data.score.poses` — ``tracks/<run>/poses.parquet`` (``schemas/poses.json``) + ``meta.json``;
  FoundationPose / TUM / roboreg imports, TUM export;
* :mod:`~robotrack_data.score.errors` — per-frame tracker-implied tag positions against the reference;
* :mod:`~robotrack_data.score.summary` — dynamic (Table 2) and static endpoint (Table 1) statistics;
* :mod:`~robotrack_data.score.stage` — import / export / score a sequence's track into ``scores/<run>/``.
"""

from robotrack_data.score.errors import FrameErrors, batched_T_base_ee, frame_errors, pose_errors, tag_positions
from robotrack_data.score.exceptions import ScoreError
from robotrack_data.score.poses import (
    FORMATS,
    Track,
    import_poses,
    poses_table,
    read_track,
    tum_text,
    write_track,
)
from robotrack_data.score.stage import ScoreResult, export_track, import_track, score_track, write_score
from robotrack_data.score.summary import (
    direction_stats,
    endpoint_error,
    pooled_stats,
    position_stats,
    recall_curve,
    static_stats,
    summary_markdown,
)

__all__ = [
    "FORMATS",
    "FrameErrors",
    "ScoreError",
    "ScoreResult",
    "Track",
    "batched_T_base_ee",
    "direction_stats",
    "endpoint_error",
    "export_track",
    "frame_errors",
    "import_poses",
    "import_track",
    "pooled_stats",
    "pose_errors",
    "poses_table",
    "position_stats",
    "read_track",
    "recall_curve",
    "score_track",
    "static_stats",
    "summary_markdown",
    "tag_positions",
    "tum_text",
    "write_score",
    "write_track",
]
