"""``rtd ingest`` on real bags: synthetic recordings (both storage plugins) and hand-made broken ones."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from rosbags.highlevel import AnyReader

from robotrack_data.bags import BagError, decode_image
from robotrack_data.cli.main import cli
from robotrack_data.errors import OutputExistsError
from robotrack_data.ingest import IngestOptions, ingest_bag, ingest_folder
from robotrack_data.sequence import Sequence, SequenceError
from robotrack_data.synth import SynthConfig, synthesize
from robotrack_data.tables import column_matrices, read_table
from robotrack_data.video import EncoderSettings
from tests import bagfactory
from tests.bagfactory import TS, write_bag


def _bag_images(bag: Path, topic: str) -> list[np.ndarray]:
    with AnyReader([bag], default_typestore=TS) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        return [decode_image(reader.deserialize(raw, c.msgtype), c.msgtype) for c, _, raw in reader.messages(conns)]


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else 10 * np.log10(255.0**2 / mse)


@pytest.fixture(scope="module", params=["mcap", "sqlite3"])
def synth_seq(request, tmp_path_factory):
    root = tmp_path_factory.mktemp(f"ingest_{request.param}")
    config = SynthConfig(frames=10, width=480, height=270, seed=4, storage=request.param)
    synth = synthesize(root / "raw", config)
    result = ingest_bag(synth.bag_path, root / "seq")
    return synth, result


def test_ingest_synthetic_bag(synth_seq):
    synth, result = synth_seq
    assert result.n_frames == 10 and result.unmatched_left == result.unmatched_right == 0
    seq = Sequence.open(result.out_dir)
    truth = read_table(synth.truth_path, "truth")
    np.testing.assert_array_equal(seq.stamps_ns, truth.column("stamp_ns").to_numpy())
    frames = read_table(result.out_dir / "frames.parquet", "frames")
    assert frames.column("pts_left").to_pylist() == list(range(10))
    assert set(frames.column("sync_error_ns").to_pylist()) == {0}

    rig = seq.rig()
    np.testing.assert_allclose(rig.T_right_left[:3, 3], [-0.12, 0, 0], atol=1e-9)
    calib = read_table(result.out_dir / "calibration.parquet", "calibration")
    assert calib.column("T_source").to_pylist() == ["identity", "tf_static"]
    assert not result.warnings, "tf_static and the projection matrices agree for synthetic bags"
    meta = json.loads((result.out_dir / "meta.json").read_text())
    np.testing.assert_allclose(meta["calibration"]["T_right_left_projection"], rig.T_right_left, atol=1e-9)
    assert meta["video"]["encoder"]["crf"] == 17 and meta["source"]["fingerprint"].startswith("sha256")
    assert meta["source"]["message_counts"]["/lbr/joint_states"] == 100

    names, q = seq.joint_positions()
    synth_meta = json.loads((synth.out_dir / "synth.json").read_text())
    assert names == tuple(synth_meta["joint_names"])
    np.testing.assert_allclose(q, np.tile(synth_meta["joint_positions_rad"], (10, 1)), atol=1e-12)
    fj = read_table(result.out_dir / "frame_joints.parquet", "frame_joints")
    assert max(fj.column("gap_before_ns").to_pylist()) < 10_000_000
    joints = read_table(result.out_dir / "joints.parquet", "joints")
    assert joints.num_rows == 100
    tf = read_table(result.out_dir / "tf.parquet", "tf")
    assert tf.column("static").to_pylist() == [True]
    np.testing.assert_allclose(column_matrices(tf, "T_parent_child")[0][:3, 3], [0.12, 0, 0], atol=1e-12)


def test_decoded_frames_match_the_source(synth_seq):
    synth, result = synth_seq
    seq = Sequence.open(result.out_dir)
    left = _bag_images(synth.bag_path, "/zed/zed_node/left/image_rect_color")
    right = _bag_images(synth.bag_path, "/zed/zed_node/right/image_rect_color")
    decoded = list(seq.frames())
    assert len(decoded) == len(left) == 10
    for frame, lsrc, rsrc in zip(decoded, left, right, strict=True):
        assert _psnr(frame.left, lsrc) >= 40.0
        assert _psnr(frame.right, rsrc) >= 40.0
    for i in (7, 0, 9, 3, 4):
        assert np.array_equal(seq.frame(i).left, decoded[i].left), "random access equals sequential decoding"
        assert np.array_equal(seq.frame(i).right, decoded[i].right)
    assert seq.check().ok


def test_lossless_is_bit_exact(tmp_path):
    bag = write_bag(tmp_path / "bag", frames=5)
    result = ingest_bag(bag, tmp_path / "seq", IngestOptions(encoder=EncoderSettings.lossless_rgb()))
    seq = Sequence.open(result.out_dir)
    sources = _bag_images(bag, bagfactory.LEFT)
    for frame, src in zip(seq.frames(), sources, strict=True):
        assert np.array_equal(frame.left, src)
    meta = json.loads((result.out_dir / "meta.json").read_text())
    assert meta["video"]["encoder"]["codec"] == "libx264rgb"


def test_folder_ingest_in_parallel(tmp_path):
    bags = tmp_path / "bags"
    bags.mkdir()
    for name in ("a", "b", "c"):
        write_bag(bags / name, frames=4)
    (bags / "notes.txt").write_text("not a bag")
    from robotrack_data.bags import find_bags

    found = find_bags(bags)
    assert [b.name for b in found] == ["a", "b", "c"]
    folder = ingest_folder(found, tmp_path / "dataset", jobs=2)
    assert not folder.failures
    assert sorted(p.name for p in (tmp_path / "dataset" / "sequences").iterdir()) == ["a", "b", "c"]
    assert all(r.n_frames == 4 for r in folder.results)


def test_decimation(tmp_path):
    bag = write_bag(tmp_path / "bag", frames=10)
    assert ingest_bag(bag, tmp_path / "every", IngestOptions(every=3)).n_frames == 4
    assert ingest_bag(bag, tmp_path / "fps", IngestOptions(fps=5.0)).n_frames == 5


def test_unmatched_frames_are_counted_not_shifted(tmp_path):
    bag = write_bag(tmp_path / "bag", frames=8, right_offset_ns=lambda i: 20_000_000 if i in (2, 5) else 1_000_000)
    result = ingest_bag(bag, tmp_path / "seq")
    assert result.n_frames == 6
    assert result.unmatched_left == 2 and result.unmatched_right == 2
    frames = read_table(result.out_dir / "frames.parquet", "frames")
    assert set(frames.column("sync_error_ns").to_pylist()) == {1_000_000}
    assert any("no partner" in w for w in result.warnings)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"left": False, "right": False}, "no camera image topics"),
        ({"right": False}, "only one camera"),
        ({"right_size": (32, 48)}, "resolutions differ|differ in size"),
        ({"infos": False}, "no camera_info"),
        ({"joint_names": lambda k: ["j1", "j2"] if k < 7 else ["j1", "jX"]}, "joint names changed"),
        ({"joint_value": lambda k: np.array([np.nan if k == 4 else 0.0, 1.0])}, "non-finite joint position"),
    ],
)
def test_bad_bags_give_clear_errors(tmp_path, kwargs, message):
    bag = write_bag(tmp_path / "bag", **kwargs)
    with pytest.raises(BagError, match=message):
        ingest_bag(bag, tmp_path / "seq")
    assert not (tmp_path / "seq").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["bag"], "nothing half-written is left"


def test_not_a_bag_and_corrupt_bags(tmp_path):
    text = tmp_path / "file.txt"
    text.write_text("hello")
    with pytest.raises(BagError, match="not a ROS bag"):
        ingest_bag(text, tmp_path / "seq")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(BagError, match="not a ROS bag"):
        ingest_bag(empty, tmp_path / "seq")
    bag = write_bag(tmp_path / "bag")
    mcap = next(bag.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    with pytest.raises(BagError, match="cannot read bag"):
        ingest_bag(bag, tmp_path / "seq")
    assert not (tmp_path / "seq").exists()


def test_existing_output_and_killed_run(tmp_path, monkeypatch):
    bag = write_bag(tmp_path / "bag", frames=6)
    ingest_bag(bag, tmp_path / "seq")
    with pytest.raises(OutputExistsError):
        ingest_bag(bag, tmp_path / "seq")
    from robotrack_data.video import VideoWriter

    original = VideoWriter.write
    calls = {"n": 0}

    def dying_write(self, frame):
        calls["n"] += 1
        if calls["n"] > 5:
            raise KeyboardInterrupt
        return original(self, frame)

    monkeypatch.setattr(VideoWriter, "write", dying_write)
    with pytest.raises(KeyboardInterrupt):
        ingest_bag(bag, tmp_path / "killed")
    assert not (tmp_path / "killed").exists()
    with pytest.raises(KeyboardInterrupt):
        ingest_bag(bag, tmp_path / "seq", force=True)
    assert Sequence.open(tmp_path / "seq").check().ok, "a killed --force run keeps the old sequence"
    monkeypatch.setattr(VideoWriter, "write", original)
    assert ingest_bag(bag, tmp_path / "killed").n_frames == 6, "the next run starts clean"
    leftovers = [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]
    assert leftovers == []


def test_cli_list_and_ingest(tmp_path):
    bag = write_bag(tmp_path / "bag", frames=4)
    runner = CliRunner()
    res = runner.invoke(cli, ["ingest", "--list", str(bag)])
    assert res.exit_code == 0, res.output
    assert bagfactory.LEFT in res.output and "discovered" in res.output
    res = runner.invoke(cli, ["ingest", str(bag), "--out", str(tmp_path / "seq")])
    assert res.exit_code == 0, res.output
    assert "4 stereo frames" in res.output
    res = runner.invoke(cli, ["ingest", str(bag), "--out", str(tmp_path / "seq")])
    assert res.exit_code == 1 and res.output.strip().splitlines()[-1].startswith("error:")
    res = runner.invoke(cli, ["ingest", str(tmp_path), "--out", str(tmp_path / "ds")])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "ds" / "sequences" / "bag" / "meta.json").is_file()
    res = runner.invoke(cli, ["ingest", str(bag), "--left", "/nope", "--out", str(tmp_path / "x")])
    assert res.exit_code == 1 and "/nope" in res.output


def test_ros1_bag(tmp_path):
    bag = bagfactory.write_ros1_bag(tmp_path / "old.bag", frames=4)
    result = ingest_bag(bag, tmp_path / "seq")
    assert result.n_frames == 4
    rig = Sequence.open(result.out_dir).rig()
    np.testing.assert_allclose(rig.T_right_left[:3, 3], [-0.1, 0, 0])
    assert any("no joint-state topic" in w for w in result.warnings)


@pytest.mark.parametrize("every", [1, 2])
def test_keep_depth_stores_each_frames_depth_to_the_millimetre(synth_small, tmp_path, every):
    from tracking.calibrate import read_depth_frames

    synth, _ = synth_small
    res = ingest_bag(synth.bag_path, tmp_path / "seq", IngestOptions(keep_depth=True, every=every))
    seq = Sequence.open(tmp_path / "seq")
    assert seq.has_depth and not res.warnings
    table = seq.depth_table
    assert table.column("frame_index").to_pylist() == list(range(len(seq)))
    assert seq.meta["depth"]["frames"] == len(seq) and seq.meta["depth"]["messages"] == 12
    assert np.all(np.abs(table.column("offset_ns").to_numpy()) <= IngestOptions().sync_tolerance_ns)
    files = sorted(p.name for p in (seq.path / "depth").iterdir())
    assert files == [f"{i:06d}.png" for i in range(len(seq))], "one PNG per frame, nothing else left"
    from_bag = read_depth_frames(synth.bag_path, seq.meta["topics"]["depth"], seq.stamps_ns)
    for i in (0, len(seq) - 1):
        kept, exact = seq.depth(i), from_bag[int(seq.stamps_ns[i])]
        np.testing.assert_array_equal(np.isnan(kept), np.isnan(exact))
        assert np.nanmax(np.abs(kept - exact)) <= 0.0005 + 1e-9  # 32FC1 metres rounded to the millimetre


def test_depth_is_not_kept_unless_asked_and_needs_a_depth_topic(synth_small, synth_seq, tmp_path):
    synth, _ = synth_small
    ingest_bag(synth.bag_path, tmp_path / "plain")
    seq = Sequence.open(tmp_path / "plain")
    assert not seq.has_depth and not (seq.path / "depth").exists() and seq.meta["depth"] is None
    with pytest.raises(SequenceError, match="keep-depth"):
        seq.depth(0)
    no_depth_bag = synth_seq[0].bag_path  # synthesised without depth
    with pytest.raises(BagError, match="no depth topic"):
        ingest_bag(no_depth_bag, tmp_path / "none", IngestOptions(keep_depth=True))
    assert not (tmp_path / "none").exists()


def test_cli_keep_depth(synth_small, tmp_path):
    synth, _ = synth_small
    res = CliRunner().invoke(cli, ["ingest", str(synth.bag_path), "--out", str(tmp_path / "seq"), "--keep-depth"])
    assert res.exit_code == 0, res.output
    assert Sequence.open(tmp_path / "seq").depth_table.num_rows == 12
