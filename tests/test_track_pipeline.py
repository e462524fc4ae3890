"""Tracking with inline segmenters: pipelined and sequential runs give the same poses, timings are recorded."""

from __future__ import annotations

import json
import threading

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
from click.testing import CliRunner

from robotrack_data.cli.main import cli
from robotrack_data.ingest import ingest_bag
from robotrack_data.robot import load_robot
from robotrack_data.score.poses import read_track
from robotrack_data.sequence import Sequence
from robotrack_data.synth import SynthConfig, synthesize
from robotrack_data.tables import column_matrices, read_table
from tracking.pipeline import run_pipeline
from tracking.run import track_sequence
from tracking.segment import SegmentError, make_segmenter, segment_sequence, sequence_frames
from tracking.tracker import TrackerConfig

W, H = 320, 180
CONFIG = TrackerConfig(iters=2)


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    """8 stereo frames at 320x180, ingested; the robot model; the true start pose."""
    root = tmp_path_factory.mktemp("pipeline")
    raw = root / "raw"
    synthesize(raw, SynthConfig(frames=8, width=W, height=H, seed=1))
    ingest_bag(raw / "raw", root / "seq")
    T = column_matrices(read_table(raw / "truth.parquet", "truth"), "T_cam_base")
    return raw, Sequence.open(root / "seq"), load_robot("med7"), T


class SmallNet(torch.nn.Module):
    def __init__(self) -> None:
        super().__init__()
        torch.manual_seed(0)
        self.a = torch.nn.Conv2d(3, 4, 3, padding=1)
        self.b = torch.nn.Conv2d(4, 1, 3, padding=1)

    def forward(self, x):
        return self.b(torch.relu(self.a(x)))


def _track(case, source, name, **kw):
    _, seq, robot, T = case
    start = T[-1] if kw.get("reverse") else T[0]
    result = track_sequence(seq, source, start, robot, CONFIG, name=name, force=True, **kw)
    return result, read_track(result.out_dir)


def test_pipelined_and_sequential_runs_give_the_same_poses(case):
    seg = make_segmenter("color")
    res_p, p = _track(case, seg, "piped")
    res_s, s = _track(case, seg, "seq", pipeline=False)
    assert res_p.pipeline == "threads" and res_s.pipeline == "sequential"
    np.testing.assert_array_equal(p.T_cam_base, s.T_cam_base)  # bit-identical on CPU
    for track in (p, s):
        for col in ("decode_ms", "segment_ms", "ms", "latency_ms"):
            values = np.array(track.table.column(col).to_pylist(), dtype=float)
            assert np.all(values > 0), col
        lat = np.array(track.table.column("latency_ms").to_pylist())
        assert np.all(lat >= np.array(track.table.column("ms").to_pylist()))
    assert p.meta["pipeline"]["mode"] == "threads" and p.meta["segmenter"]["backend"] == "color"
    assert p.meta["pipeline"]["intra_op_threads"] == max(1, torch.get_num_threads() // 2)
    assert s.meta["pipeline"]["intra_op_threads"] == torch.get_num_threads()
    T = case[3]
    assert np.all(np.isfinite(p.T_cam_base)) and res_p.held == 0
    assert np.linalg.norm(p.T_cam_base[0, :3, 3] - T[0, :3, 3]) < 0.03, "the first frame starts near the truth"


def test_reverse_runs_decode_backwards_in_chunks(case):
    _, seq, _, _ = case
    seg = make_segmenter("color")
    backwards = list(sequence_frames(seq, seg, range(len(seq) - 1, -1, -1)))
    assert [f.frame_index for f in backwards] == list(range(7, -1, -1))
    for f in backwards[::3]:
        np.testing.assert_array_equal(f.left, seq.frame(f.frame_index).left)
    _, p = _track(case, seg, "rev-p", reverse=True)
    _, s = _track(case, seg, "rev-s", reverse=True, pipeline=False)
    np.testing.assert_array_equal(p.T_cam_base, s.T_cam_base)
    assert p.meta["reverse"] and list(p.frame_index) == list(range(8))


def test_inline_network_equals_its_written_masks(case, tmp_path):
    """`rtd track --segmenter torchscript:...` and `rtd segment` + `rtd track --masks` see the same bytes."""
    _, seq, _, _ = case
    path = tmp_path / "net.pt"
    torch.jit.script(SmallNet().eval()).save(str(path))
    seg = make_segmenter(f"torchscript:{path}", size="90x160")
    segment_sequence(seq, seg, out=tmp_path / "masks")
    _, inline = _track(case, seg, "net-inline", resolution="low")
    _, stored = _track(case, tmp_path / "masks", "net-stored", resolution="low")
    np.testing.assert_array_equal(inline.T_cam_base, stored.T_cam_base)
    assert inline.meta["render_size"] == [160, 90] and inline.meta["segmenter"]["backend"] == "torchscript"
    assert stored.meta["segmenter"]["backend"] == "masks" and stored.meta["masks"] == str(tmp_path / "masks")


class _AsyncColor:
    """The color segmenter behind the asynchronous submit/result interface of a CUDA segmenter."""

    needs_images = True
    asynchronous = True

    def __init__(self) -> None:
        self.inner = make_segmenter("color")
        self.spec = "async-color"
        self.submitted = 0

    def output_size(self, size):
        return self.inner.output_size(size)

    def segment(self, frame):
        return self.inner.segment(frame)

    def submit(self, frame):
        self.submitted += 1
        return _Pending(self, frame)

    def describe(self):
        return {"spec": self.spec, "backend": "test"}

    def close(self):
        pass


class _Pending:
    def __init__(self, owner, frame):
        self.owner, self.frame = owner, frame

    def result(self):
        return self.owner.inner.segment(self.frame)


def test_stream_ping_pong_logic_gives_the_same_poses(case):
    """The CUDA two-stream schedule, exercised on CPU through an asynchronous stand-in."""
    seg = _AsyncColor()
    res, a = _track(case, seg, "pingpong")
    _, b = _track(case, make_segmenter("color"), "plain", pipeline=False)
    assert res.pipeline == "cuda-streams" and a.meta["pipeline"]["mode"] == "cuda-streams"
    assert seg.submitted == 8
    np.testing.assert_array_equal(a.T_cam_base, b.T_cam_base)


class _Failing:
    needs_images = False
    spec = "failing"

    def __init__(self, inner):
        self.inner = inner

    def output_size(self, size):
        return self.inner.output_size(size)

    def segment(self, frame):
        if frame.frame_index == 3:
            raise SegmentError("model exploded on frame 3")
        return self.inner.segment(frame)

    def describe(self):
        return {"spec": self.spec}

    def close(self):
        pass


@pytest.mark.parametrize("pipeline", [True, False])
def test_stage_errors_surface_and_leave_nothing(case, pipeline):
    raw, seq, robot, T = case
    before = threading.active_count()
    with pytest.raises(SegmentError, match="exploded on frame 3"):
        track_sequence(
            seq, _Failing(make_segmenter(f"masks:{raw / 'masks'}")), T[0], robot, CONFIG, name="bad", pipeline=pipeline
        )
    assert threading.active_count() == before, "stage threads are joined"
    assert not (seq.path / "tracks" / "bad").exists()


@pytest.mark.parametrize("decode_thread", [True, False])
def test_pipeline_keeps_order_under_uneven_stage_times(decode_thread):
    import time

    from robotrack_data.frames import StereoFrame

    def decoded():
        for i in range(20):
            time.sleep(0.003 if i % 4 == 1 else 0.0)
            yield StereoFrame(i, i, np.zeros((1, 1, 3), np.uint8), np.zeros((1, 1, 3), np.uint8))

    seen, timings = [], []

    def segment(frame):
        time.sleep(0.004 if frame.frame_index % 3 else 0.0)
        return frame.frame_index

    def on_frame(frame, result, timing):
        seen.append(result)
        timings.append(timing)

    run_pipeline(
        decoded(), segment, lambda f, s: (f.frame_index, s), on_frame=on_frame, depth=1, decode_thread=decode_thread
    )
    assert seen == [(i, i) for i in range(20)]
    assert timings[1].decode_ms >= 2.5 and timings[2].segment_ms >= 3.5  # each stage timed on its own


@pytest.mark.parametrize("decode_thread", [True, False])
def test_decode_errors_surface_with_or_without_a_decode_thread(decode_thread):
    from robotrack_data.frames import StereoFrame

    def broken():
        yield StereoFrame(0, 0, np.zeros((1, 1, 3), np.uint8), np.zeros((1, 1, 3), np.uint8))
        raise OSError("the video ends early")

    seen = []
    before = threading.active_count()
    with pytest.raises(OSError, match="ends early"):
        run_pipeline(broken(), lambda f: 0, lambda f, s: seen.append(f.frame_index), decode_thread=decode_thread)
    assert seen == [0]
    assert threading.active_count() == before


def test_stream_schedule_launches_the_next_frame_before_optimising():
    from robotrack_data.frames import StereoFrame

    log = []
    frames = (StereoFrame(i, i, np.zeros((1, 1, 3), np.uint8), np.zeros((1, 1, 3), np.uint8)) for i in range(4))

    def submit(frame):
        log.append(("submit", frame.frame_index))
        return frame.frame_index

    def finish(pending):
        log.append(("wait", pending))
        return pending

    run_pipeline(
        frames,
        None,
        lambda f, s: log.append(("optimise", f.frame_index)),
        mode="cuda-streams",
        submit=submit,
        finish=finish,
    )  # type: ignore[arg-type]
    expected = [("submit", 0), ("wait", 0)]
    for i in range(4):
        expected += ([("submit", i + 1)] if i < 3 else []) + [("optimise", i)] + ([("wait", i + 1)] if i < 3 else [])
    assert log == expected


def test_cli_track_defaults_and_conflicts(case, tmp_path):
    raw, seq, _, T = case
    runner = CliRunner()
    init = tmp_path / "init.json"
    init.write_text(json.dumps({"T_cam_base": T[0].tolist()}))
    base = ["track", str(seq.path), "--init", str(init), "--iters", "1"]
    res = runner.invoke(cli, [*base, "--masks", str(raw / "masks"), "--segmenter", "color"])
    assert res.exit_code == 1 and "not both" in res.output
    if not (seq.path / "masks").exists():
        res = runner.invoke(cli, base)
        assert res.exit_code == 1 and "rtd segment" in res.output
    res = runner.invoke(cli, ["segment", str(seq.path), "--segmenter", "color", "--force"])
    assert res.exit_code == 0, res.output
    res = runner.invoke(cli, [*base, "--name", "default-masks", "--no-pipeline"])
    assert res.exit_code == 0, res.output
    assert "sequential" in res.output and "segment" in res.output
    meta = json.loads((seq.path / "tracks/default-masks/meta.json").read_text())
    assert meta["masks"] == str(seq.path / "masks") and meta["segmenter"]["layout"] == "video"
    assert 0 <= meta["start_held_frames"] <= meta["frames"]
    help_text = runner.invoke(cli, ["track", "--help"]).output
    assert "--no-pipeline" in help_text and "RUNS CODE" in help_text


def test_poses_files_of_schema_1_0_still_read(tmp_path):
    """Tracks written before the stage timings (schema poses 1.0.0) read back with null timings."""
    n = 3
    cols = {
        "frame_index": pa.array(np.arange(n), pa.int64()),
        "stamp_ns": pa.array(np.arange(n) * 10, pa.int64()),
        "T_cam_base": pa.FixedSizeListArray.from_arrays(pa.array(np.tile(np.eye(4).ravel(), n)), 16),
    }
    for name, typ in (("loss", pa.float64()), ("iou_left", pa.float64()), ("iou_right", pa.float64())):
        cols[name] = pa.nulls(n, typ)
    cols["regime"] = pa.nulls(n, pa.string())
    cols["lr"] = pa.nulls(n, pa.float64())
    cols["iterations"] = pa.nulls(n, pa.int64())
    cols["ms"] = pa.array([1.0, 2.0, 3.0])
    table = pa.table(cols).replace_schema_metadata({"rtd_schema": "poses", "rtd_schema_version": "1.0.0"})
    (tmp_path / "old").mkdir()
    pq.write_table(table, tmp_path / "old" / "poses.parquet")
    track = read_track(tmp_path / "old")
    assert track.table.column("ms").to_pylist() == [1.0, 2.0, 3.0]
    for name in ("decode_ms", "segment_ms", "latency_ms"):  # added in 1.1.0
        assert track.table.column(name).null_count == n
