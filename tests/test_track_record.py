"""tracking.record: one record and one writer of tracks/<run>/ for offline and live runs."""

from __future__ import annotations

import json
import math

import numpy as np

from robotrack_data.camera import zed2i_like
from robotrack_data.robot.med7 import builtin_med7
from robotrack_data.score.poses import read_track
from tracking.config import TrackerConfig
from tracking.record import TrackRecord, write_record
from tracking.segment.color import ColorSegmenter
from tracking.tracker import FrameResult


def _result(i: int, *, loss: float = 0.1, quality: str = "converged") -> FrameResult:
    T = np.eye(4)
    T[:3, 3] = (0.01 * i, 0.0, 1.5)
    return FrameResult(
        T_cam_base=T,
        loss=loss,
        iou_left=0.9,
        iou_right=0.91,
        regime="stable",
        lr=1e-3,
        iterations=1,
        ms=10.0 + i,
        held=False,
        quality=quality,
        edge_bias_px=0.1 * i,
    )


def test_a_reverse_run_is_written_by_frame_index_and_non_finite_losses_are_null(tmp_path):
    record = TrackRecord()
    for i in (3, 2, 1, 0):  # tracked in reverse
        record.add(
            i, 1000 * i, _result(i, loss=math.nan if i == 2 else 0.1), decode_ms=1.0, segment_ms=2.0 * i, latency_ms=5.0
        )
    table = record.table()
    assert table.column("frame_index").to_pylist() == [0, 1, 2, 3]
    assert table.column("stamp_ns").to_pylist() == [0, 1000, 2000, 3000]
    assert table.column("loss").to_pylist() == [0.1, 0.1, None, 0.1]
    assert table.column("segment_ms").to_pylist() == [0.0, 2.0, 4.0, 6.0]
    assert table.column("ms").to_pylist() == [10.0, 11.0, 12.0, 13.0]
    rig = zed2i_like(320, 180)
    meta = record.meta(
        config=TrackerConfig(),
        robot=builtin_med7(),
        rig=rig,
        segmenter=ColorSegmenter(),
        T_init=np.eye(4),
        occluders=(),
        quality=record.quality(),
        reverse=True,
        resolution="full",
        pipeline={"mode": "sequential"},
        seconds=1.0,
        extra={"sequence": "seq"},
    )
    assert meta["edge_bias_px_final"] == 0.0  # the last frame tracked (frame 0 of a reverse run)
    assert meta["render_size"] == [320, 180] and np.allclose(meta["T_right_left"], rig.T_right_left)
    assert meta["pipeline"]["optimise_ms_mean"] == 11.5 and meta["pipeline"]["mode"] == "sequential"
    assert meta["frames"] == 4 and meta["held_frames"] == 0 and meta["sequence"] == "seq"
    out = write_record(tmp_path / "tracks" / "run", record, meta)
    track = read_track(out)
    assert track.frame_index.tolist() == [0, 1, 2, 3]
    assert np.allclose(track.T_cam_base[:, 0, 3], [0.0, 0.01, 0.02, 0.03])
    assert json.loads((out / "meta.json").read_text())["quality"]["counts"]["converged"] == 4
