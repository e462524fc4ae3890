"""Live tracking (``rtd track --follow``) of a real MCAP bag while its bytes are still being written."""

from __future__ import annotations

import _thread
import json
import threading
import time

import numpy as np
import pytest
from click.testing import CliRunner

from robotrack_data.bags.follow import McapFollower
from robotrack_data.bags.reader import BagError
from robotrack_data.cli.main import cli
from robotrack_data.ingest import ingest_bag
from robotrack_data.robot import load_robot
from robotrack_data.score.poses import read_track
from robotrack_data.sequence import Sequence
from robotrack_data.synth import SynthConfig, synthesize
from robotrack_data.tables import column_matrices, read_table
from tracking.live import track_live
from tracking.run import track_sequence
from tracking.segment import SegmentError, make_segmenter
from tracking.segment.precomputed import PrecomputedSegmenter
from tracking.tracker import TrackerConfig

CONFIG = TrackerConfig(iters=3)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    root = tmp_path_factory.mktemp("live")
    synthesize(root / "raw", SynthConfig(frames=10, width=320, height=180, seed=3))
    mcap = next((root / "raw" / "raw").glob("*.mcap"))
    T_true = column_matrices(read_table(root / "raw" / "truth.parquet", "truth"), "T_cam_base")
    return root, mcap.read_bytes(), T_true


def _record(data: bytes, target, *, upto: int | None = None, piece: int = 150_000, pause_s: float = 0.004):
    """A recorder: writes ``data`` (or its first ``upto`` bytes, then stops without closing) in pieces."""
    done = threading.Event()

    def run() -> None:
        with target.open("wb") as f:
            end = len(data) if upto is None else upto
            for i in range(0, end, piece):
                f.write(data[i : min(i + piece, end)])
                f.flush()
                time.sleep(pause_s)
            done.wait(5.0)  # an unfinished recording keeps its file open

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread, done


@pytest.mark.parametrize("pipeline", [True, False])
def test_live_run_on_a_growing_bag_equals_the_run_on_the_ingested_sequence(recording, tmp_path, pipeline):
    root, data, T_true = recording
    bag = tmp_path / "rec"  # the recorder creates the file after the tracker started waiting for it
    bag.mkdir()
    robot = load_robot("med7")
    thread, done = _record(data, bag / "rec.mcap")
    masks = PrecomputedSegmenter(root / "raw" / "masks")
    live = track_live(bag, masks, T_true[0], robot, CONFIG, tmp_path / "out", name="live", pipeline=pipeline)
    done.set()
    thread.join()
    assert live.n_frames == len(T_true) and live.closed and not live.interrupted and live.skipped == 0
    ingest_bag(root / "raw" / "raw", tmp_path / "seq")
    offline = track_sequence(
        Sequence.open(tmp_path / "seq"), root / "raw" / "masks", T_true[0], robot, CONFIG, name="off", pipeline=False
    )
    a, b = read_track(live.out_dir), read_track(offline.out_dir)
    np.testing.assert_array_equal(a.T_cam_base, b.T_cam_base)
    np.testing.assert_array_equal(a.table.column("stamp_ns").to_numpy(), b.table.column("stamp_ns").to_numpy())
    latency = np.asarray(a.table.column("latency_ms").to_pylist())
    assert np.all(np.isfinite(latency)) and np.all(latency > 0)
    meta = json.loads((live.out_dir / "meta.json").read_text())
    assert meta["live"]["closed_by_recorder"] and meta["live"]["latency_ms"]["max"] == pytest.approx(latency.max())
    assert meta["pipeline"]["mode"] == ("threads" if pipeline else "sequential")


def test_live_pipelined_and_sequential_runs_of_an_image_segmenter_agree(recording, tmp_path):
    _, data, T_true = recording
    target = tmp_path / "rec.mcap"
    target.write_bytes(data)
    robot = load_robot("med7")
    tracks = []
    for pipeline in (True, False):
        segmenter = make_segmenter("color")  # segments the decoded images of the bag
        result = track_live(
            target, segmenter, T_true[0], robot, CONFIG, tmp_path / "out", name=f"p{pipeline}", pipeline=pipeline
        )
        assert result.n_frames == len(T_true)
        tracks.append(read_track(result.out_dir))
    np.testing.assert_array_equal(tracks[0].T_cam_base, tracks[1].T_cam_base)
    assert np.all(np.asarray(tracks[0].table.column("segment_ms").to_pylist()) > 0)


def test_a_recording_that_stops_without_closing_keeps_what_was_tracked(recording, tmp_path):
    root, data, T_true = recording
    target = tmp_path / "cut.mcap"
    thread, done = _record(data, target, upto=int(0.6 * len(data)))
    result = track_live(
        target,
        PrecomputedSegmenter(root / "raw" / "masks"),
        T_true[0],
        load_robot("med7"),
        CONFIG,
        tmp_path / "out",
        name="cut",
        idle_timeout_s=0.5,
    )
    done.set()
    thread.join()
    assert 1 <= result.n_frames < len(T_true) and not result.closed
    meta = json.loads((result.out_dir / "meta.json").read_text())
    assert meta["live"]["ends_inside_a_record"] is True and meta["frames"] == result.n_frames


class _Slow:
    """A segmenter that takes 0.2 s a frame: the recording runs ahead of the tracker."""

    def __init__(self, inner):
        self.inner = inner

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def segment(self, frame):
        time.sleep(0.2)
        return self.inner.segment(frame)


def test_a_live_segmenter_on_the_recorded_images_and_the_skip_policy(recording, tmp_path):
    _, data, T_true = recording
    target = tmp_path / "rec.mcap"
    target.write_bytes(data)  # a finished recording is followed to its footer at once
    segmenter = _Slow(make_segmenter("color"))  # decodes the recorded images
    result = track_live(target, segmenter, T_true[0], load_robot("med7"), CONFIG, tmp_path / "out", name="c", max_lag=0)
    assert result.closed and result.n_frames + result.skipped == len(T_true) and result.skipped > 0
    track = read_track(result.out_dir)
    assert np.isfinite(track.T_cam_base).all()
    index = track.table.column("frame_index").to_numpy()
    assert np.all(np.diff(index) >= 1) and index[-1] == len(T_true) - 1  # the pairs' own numbers; the newest last


def test_follow_refuses_sqlite3_and_missing_recordings(tmp_path):
    synthesize(tmp_path / "sq", SynthConfig(frames=8, width=160, height=90, seed=1, storage="sqlite3"))
    with pytest.raises(BagError, match="sqlite3 bag"):
        list(McapFollower(tmp_path / "sq" / "sq", idle_timeout_s=0.2).messages())
    with pytest.raises(BagError, match=r"no \.mcap file appeared"):
        list(McapFollower(tmp_path / "empty", idle_timeout_s=0.2).messages())


def test_cli_follow(recording, tmp_path):
    root, data, _ = recording
    (tmp_path / "rec").mkdir()
    (tmp_path / "rec" / "rec.mcap").write_bytes(data)
    runner = CliRunner()
    common = ["--init", str(root / "raw" / "truth.parquet"), "--masks", str(root / "raw" / "masks"), "--iters", "2"]
    res = runner.invoke(cli, ["track", "--follow", str(tmp_path / "rec"), "--out", str(tmp_path / "out"), *common])
    assert res.exit_code == 0, res.output
    assert "10 frames live" in res.output and "closed by the recorder" in res.output
    assert (tmp_path / "out" / "tracks" / "live-robust-2it-full" / "poses.parquet").is_file()
    res = runner.invoke(cli, ["track", "--follow", str(tmp_path / "rec"), *common])
    assert res.exit_code != 0 and "--follow needs --out" in res.output
    res = runner.invoke(cli, ["track", *common])
    assert res.exit_code != 0 and "give SEQDIR" in res.output
    topics = ["--left", "/zed/zed_node/right/image_rect_color", "--right", "/zed/zed_node/left/image_rect_color"]
    res = runner.invoke(
        cli, ["track", "--follow", str(tmp_path / "rec"), "--out", str(tmp_path / "swapped"), *topics, *common]
    )
    assert res.exit_code == 0, res.output  # the chosen topics are used (here: the cameras swapped)
    meta = json.loads((tmp_path / "swapped" / "tracks" / "live-robust-2it-full" / "meta.json").read_text())
    assert meta["live"]["topics"]["left"] == "/zed/zed_node/right/image_rect_color"
    res = runner.invoke(cli, ["track", str(tmp_path), "--joints", "/lbr/joint_states", *common])
    assert res.exit_code != 0 and "go with --follow" in res.output


@pytest.mark.parametrize("when", ["working", "waiting"])
def test_ctrl_c_during_a_pipelined_live_run_keeps_the_tracked_frames(recording, tmp_path, when):
    """Ctrl-C while the stages work (raised after the third frame) or while the segment thread waits for a
    recording that stays open (after 2 s): the run ends at once, not at the idle timeout, with what it has."""
    _, data, T_true = recording
    target = tmp_path / "open.mcap"
    thread, done = _record(data, target, upto=int((0.8 if when == "working" else 0.5) * len(data)))

    def progress(n: int) -> None:
        if when == "working" and n == 3:
            raise KeyboardInterrupt  # as Ctrl-C in the tracking thread

    ctrl_c = threading.Timer(2.0, _thread.interrupt_main)
    t0 = time.monotonic()
    if when == "waiting":
        ctrl_c.start()
    try:
        result = track_live(
            target,
            make_segmenter("color"),
            T_true[0],
            load_robot("med7"),
            CONFIG,
            tmp_path / "out",
            name="ctrl-c",
            idle_timeout_s=30.0,
            progress=progress,
        )
    finally:
        ctrl_c.cancel()
    assert time.monotonic() - t0 < 20.0  # did not wait for the idle timeout
    done.set()
    thread.join()
    assert result.interrupted and 1 <= result.n_frames < len(T_true)
    assert read_track(result.out_dir).T_cam_base.shape == (result.n_frames, 4, 4)
    if when == "working":
        assert result.n_frames == 3


class _Exploding(_Slow):
    """A segmenter that fails on the third pair."""

    def segment(self, frame):
        if frame.frame_index == 2:
            raise SegmentError("model exploded on frame 2")
        return self.inner.segment(frame)


@pytest.mark.parametrize("pipeline", [True, False])
def test_a_segmenter_error_in_a_live_run_surfaces_and_leaves_no_thread(recording, tmp_path, pipeline):
    _, data, T_true = recording
    target = tmp_path / "rec.mcap"
    target.write_bytes(data)
    with pytest.raises(SegmentError, match="exploded on frame 2"):
        track_live(
            target,
            _Exploding(make_segmenter("color")),
            T_true[0],
            load_robot("med7"),
            CONFIG,
            tmp_path / "out",
            name="bad",
            pipeline=pipeline,
        )
    left = [t.name for t in threading.enumerate() if t.name in ("rtd-follow", "rtd-segment", "rtd-decode")]
    assert not left, "the reader and the stage threads are joined"
    assert not (tmp_path / "out" / "tracks" / "bad").exists()
