"""``rtd export lerobot``: a LeRobot v3.0 dataset from real synthetic sequences.

The dataset is tests/test_overlay.py's (one 8-frame 640x360 sequence with a reference, two tracker runs and the
true track ``truth``), here with its sequence twice (``seq`` and a copy ``seq_b``), so that two episodes share
each video file. Checked without LeRobot: the layout and info.json, stats against numpy, poses against
poses.parquet and reference.parquet, the video packets (bit-identical) and their LeRobot times. With the
``lerobot`` package (not in the test extra: it pins torch below rtd's; see the README), LeRobotDataset loads it.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import av
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from robotrack_data.cli.main import cli
from robotrack_data.export import _lerobot_stats as lstats
from robotrack_data.export.lerobot import export_lerobot, nominal_fps
from robotrack_data.score import read_track
from robotrack_data.sequence import Sequence
from robotrack_data.tables import column_matrices, read_table
from robotrack_data.video import VideoReader, psnr
from tests.test_overlay import TRACKER_RUN, build_report_dataset

pytestmark = pytest.mark.slow
SEQS = ("seq", "seq_b")
KEYS = {"left": "observation.images.left", "right": "observation.images.right"}


@dataclass(frozen=True)
class Exported:
    dataset: Path  # two sequences
    out: Path  # rtd export lerobot DATASET OUT --track robust-full
    per_track: Path  # --episode-per-track


@pytest.fixture(scope="session")
def exported(tmp_path_factory: pytest.TempPathFactory) -> Exported:
    base = build_report_dataset(tmp_path_factory)
    root = tmp_path_factory.mktemp("lerobot")
    dataset = root / "dataset"
    for name in SEQS:
        shutil.copytree(base.seq, dataset / "sequences" / name)
    out, per_track = root / "out", root / "per_track"
    runner = CliRunner()
    res = runner.invoke(cli, ["export", "lerobot", str(dataset), str(out), "--track", TRACKER_RUN])
    assert res.exit_code == 0, res.output
    assert "2 episodes, 16 frames at 10 fps" in res.output
    res = runner.invoke(cli, ["export", "lerobot", str(base.seq), str(per_track), "--episode-per-track"])
    assert res.exit_code == 0, res.output
    return Exported(dataset, out, per_track)


def _info(out: Path) -> dict:
    return json.loads((out / "meta" / "info.json").read_text())


def _data(out: Path) -> pd.DataFrame:
    return pq.read_table(out / "data" / "chunk-000" / "file-000.parquet").to_pandas()


def _episodes(out: Path) -> pd.DataFrame:
    return pq.read_table(out / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pandas()


def test_layout_and_info(exported):
    out = exported.out
    files = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert files == [
        "data/chunk-000/file-000.parquet",
        "meta/episodes/chunk-000/file-000.parquet",
        "meta/info.json",
        "meta/stats.json",
        "meta/tasks.parquet",
        "videos/observation.images.left/chunk-000/file-000.mp4",
        "videos/observation.images.right/chunk-000/file-000.mp4",
    ]
    info = _info(out)
    assert info["codebase_version"] == "v3.0"
    assert (info["fps"], info["total_episodes"], info["total_frames"], info["total_tasks"]) == (10, 2, 16, 2)
    assert info["splits"] == {"train": "0:2"}
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] == "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    assert (info["chunks_size"], info["data_files_size_in_mb"], info["video_files_size_in_mb"]) == (1000, 100, 200)
    seq = Sequence.open(exported.dataset / "sequences" / "seq")
    names, _ = seq.joint_positions()
    feats = info["features"]
    assert feats["observation.images.left"]["dtype"] == "video"
    assert feats["observation.images.left"]["shape"] == [360, 640, 3]
    assert feats["observation.images.left"]["info"]["video.fps"] == 10
    assert feats["observation.images.left"]["info"]["video.codec"] == "h264"
    assert feats["observation.state"] == {"dtype": "float32", "shape": [len(names)], "names": list(names)}
    assert feats["T_cam_base"]["dtype"] == "float64" and feats["T_cam_base"]["shape"] == [16]
    assert feats["T_cam_tag_valid"] == {"dtype": "bool", "shape": [1], "names": None}
    assert list(feats)[-5:] == ["timestamp", "frame_index", "episode_index", "index", "task_index"]
    rig = seq.rig()
    calib = info["stereo_calibration"]["seq_b"]
    np.testing.assert_array_equal(calib["T_right_left"], rig.T_right_left)
    np.testing.assert_array_equal(calib["left"]["K"], rig.left.K)
    assert (calib["right"]["width"], calib["right"]["height"]) == (rig.right.width, rig.right.height)
    tasks = pd.read_parquet(out / "meta" / "tasks.parquet")
    assert tasks.index.name == "task" and tasks["task_index"].tolist() == [0, 1]
    data = _data(out)
    assert list(data.columns) == [k for k, f in feats.items() if f["dtype"] != "video"]
    assert data["index"].tolist() == list(range(16))
    assert data["episode_index"].tolist() == [0] * 8 + [1] * 8
    np.testing.assert_array_equal(data["timestamp"], np.float32(np.tile(np.arange(8) / 10, 2)))
    np.testing.assert_array_equal(data["observation.stamp_ns"], np.tile(seq.stamps_ns, 2))
    eps = _episodes(out)
    assert eps["rtd/sequence"].tolist() == list(SEQS)
    assert eps["dataset_from_index"].tolist() == [0, 8] and eps["dataset_to_index"].tolist() == [8, 16]
    for key in KEYS.values():
        assert eps[f"videos/{key}/from_timestamp"].tolist() == [0.0, 0.8]
        assert eps[f"videos/{key}/to_timestamp"].tolist() == [0.8, 1.6]
        assert eps[f"videos/{key}/file_index"].tolist() == [0, 0]


def test_poses_equal_the_tables(exported):
    data = _data(exported.out)
    seq = exported.dataset / "sequences" / "seq"
    track = read_track(seq / "tracks" / TRACKER_RUN)
    reference = read_table(seq / "reference.parquet", "reference")
    rows = data[data["episode_index"] == 1]
    np.testing.assert_array_equal(np.stack(rows["T_cam_base"]), track.T_cam_base.reshape(-1, 16))
    np.testing.assert_array_equal(np.stack(rows["T_cam_tag"]), column_matrices(reference, "T_cam_tag").reshape(-1, 16))
    assert rows["T_cam_tag_valid"].tolist() == reference.column("valid").to_pylist()
    assert rows["T_cam_base_valid"].all()
    quality = track.table.column("quality").to_pylist()
    assert rows["T_cam_base_quality"].tolist() == [("converged", "lagging", "lost").index(q) for q in quality]
    _, q = Sequence.open(seq).joint_positions()
    np.testing.assert_array_equal(np.stack(rows["observation.state"]), q.astype(np.float32))


def test_video_packets_are_copied_and_timed_by_frame_index(exported):
    seq = Sequence.open(exported.dataset / "sequences" / "seq")
    for view, key in KEYS.items():
        path = exported.out / "videos" / key / "chunk-000" / "file-000.mp4"
        with av.open(str(seq.path / "video" / f"{view}.mp4")) as c:
            source = [bytes(p) for p in c.demux(c.streams.video[0]) if p.size]
        with av.open(str(path)) as c:
            stream = c.streams.video[0]
            copied = [bytes(p) for p in c.demux(stream) if p.size]
            c.seek(0)
            times = [float(f.pts * stream.time_base) for f in c.decode(stream)]
            assert int(stream.base_rate) == 10
        assert copied == source + source, "both episodes' packets, bit for bit"
        np.testing.assert_allclose(times, np.arange(16) / 10, atol=1e-9)
        with VideoReader(path) as exported_video:
            for i in (0, 5, 8 + 3):
                np.testing.assert_array_equal(exported_video.read(i), getattr(seq.frame(i % 8), view))


def test_stats_are_numpy_stats(exported):
    stats = json.loads((exported.out / "meta" / "stats.json").read_text())
    data = _data(exported.out)
    for key in ("observation.state", "T_cam_base", "T_cam_tag", "observation.stamp_ns", "timestamp", "index"):
        values = np.stack(data[key]).reshape(len(data), -1).astype(np.float64)
        np.testing.assert_allclose(stats[key]["min"], values.min(axis=0), rtol=1e-6)
        np.testing.assert_allclose(stats[key]["max"], values.max(axis=0), rtol=1e-6)
        np.testing.assert_allclose(stats[key]["mean"], values.mean(axis=0), rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(stats[key]["std"], values.std(axis=0), rtol=1e-4, atol=1e-6)
        assert stats[key]["count"] == [16]
    valid = data["T_cam_tag_valid"].to_numpy(dtype=float)
    assert stats["T_cam_tag_valid"]["mean"] == pytest.approx([valid.mean()])
    seq = Sequence.open(exported.dataset / "sequences" / "seq")
    for view, key in KEYS.items():
        rgb = np.stack([getattr(f, view)[..., ::-1] for f in seq.frames()]).astype(np.float64) / 255
        rgb = rgb[:, ::4, ::4]  # 640 px wide: LeRobot strides by int(640 / 150) = 4
        for stat, ref in (("mean", rgb.mean(axis=(0, 1, 2))), ("std", rgb.std(axis=(0, 1, 2)))):
            got = np.asarray(stats[key][stat])
            assert got.shape == (3, 1, 1)
            np.testing.assert_allclose(got.reshape(3), ref, rtol=1e-4)
        np.testing.assert_allclose(np.asarray(stats[key]["max"]).reshape(3), rgb.max(axis=(0, 1, 2)))
        assert stats[key]["count"] == [16], "8 sampled frames in each of the two episodes"
    eps = _episodes(exported.out)
    assert eps["stats/observation.state/count"].tolist()[0].tolist() == [8]


def test_stats_quantiles_and_sampling():
    rng = np.random.default_rng(0)
    values = rng.normal(size=(5000, 3))
    stats = lstats.vector_stats(values)
    # LeRobot reads quantiles off a 5000-bin histogram (tests/test_export_lerobot.py compares with its own code
    # where it is installed): near numpy's in the bulk, a few samples' spacing off in the tails
    for key, q in zip(lstats.QUANTILE_KEYS, lstats.QUANTILES, strict=True):
        tol = 0.02 if q == 0.5 else 0.1
        np.testing.assert_allclose(stats[key], np.quantile(values, q, axis=0), atol=tol)
    assert (np.diff(np.stack([stats[k] for k in lstats.QUANTILE_KEYS]), axis=0) > 0).all()
    one = lstats.vector_stats(np.array([2.5]))
    assert one["q50"].tolist() == [2.5] and one["std"].tolist() == [0.0]
    parts = [lstats.vector_stats(values[:1000]), lstats.vector_stats(values[1000:])]
    total = lstats.aggregate(parts)
    np.testing.assert_allclose(total["mean"], values.mean(axis=0))
    np.testing.assert_allclose(total["std"], values.std(axis=0))
    assert total["count"].tolist() == [5000]
    assert lstats.sample_indices(8) == list(range(8))
    assert len(lstats.sample_indices(1000)) == 177
    assert lstats.downsample_chw(np.zeros((3, 1080, 1920))).shape == (3, 90, 160)
    assert nominal_fps(np.array([0, 33_000_000, 66_700_000, 100_000_000])) == 30


def test_episode_per_track_shares_the_video(exported):
    out = exported.per_track
    eps = _episodes(out)
    assert eps["rtd/track"].tolist() == [TRACKER_RUN, TRACKER_RUN + "-rev", "truth"]
    assert eps["tasks"].map(list).tolist() == [["seq/" + r] for r in eps["rtd/track"]]
    for key in KEYS.values():
        assert eps[f"videos/{key}/from_timestamp"].tolist() == [0.0] * 3, "one copy of the frames, three episodes"
        with av.open(str(out / "videos" / key / "chunk-000" / "file-000.mp4")) as c:
            assert c.streams.video[0].frames == 8
    data = _data(out)
    truth = read_track(exported.dataset / "sequences" / "seq" / "tracks" / "truth")
    np.testing.assert_array_equal(
        np.stack(data[data["episode_index"] == 2]["T_cam_base"]), truth.T_cam_base.reshape(-1, 16)
    )
    assert (data[data["episode_index"] == 2]["T_cam_base_quality"] == -1).all(), "an import has no quality flags"


def test_refusals(exported, tmp_path):
    runner = CliRunner()
    res = runner.invoke(cli, ["export", "lerobot", str(exported.dataset), str(exported.out)])
    assert res.exit_code == 1 and "exists; pass --force" in res.output
    res = runner.invoke(cli, ["export", "lerobot", str(exported.dataset), str(tmp_path / "o"), "--track", "nope"])
    assert res.exit_code == 1 and "no track 'nope'" in res.output and not (tmp_path / "o").exists()
    (tmp_path / "empty").mkdir()
    res = runner.invoke(cli, ["export", "lerobot", str(tmp_path / "empty"), str(tmp_path / "o2")])
    assert res.exit_code == 1 and "not an rtd dataset" in res.output
    res = runner.invoke(cli, ["export", "lerobot", str(exported.dataset), str(exported.dataset / "inside")])
    assert res.exit_code == 1 and "outside the dataset" in res.output
    result = export_lerobot(exported.dataset, tmp_path / "o3", fps=20)
    assert result.fps == 20 and result.max_stamp_offset_s["seq"] == pytest.approx(0.35)


# Run by the interpreter that has lerobot: LeRobot 0.6 needs PyAV < 16 and torch < 2.12, rtd PyAV's newer API, so
# the two rarely share an environment. Writes what LeRobotDataset gives into an .npz for the test to check.
_PROBE = """
import json, sys
import numpy as np
from lerobot.datasets.compute_stats import get_feature_stats
from lerobot.datasets.lerobot_dataset import LeRobotDataset

root, dest, indices = sys.argv[1], sys.argv[2], [int(i) for i in sys.argv[3].split(",")]
ds = LeRobotDataset("rtd/export-test", root=root, video_backend="pyav")
arrays = {}
for i in indices:
    for key, value in ds[i].items():
        if hasattr(value, "numpy"):
            arrays[f"{i}/{key}"] = value.numpy()
raw = ds.hf_dataset.with_format(None)
arrays["raw/T_cam_base"] = np.array([raw[i]["T_cam_base"] for i in indices])
first = [i for i in range(len(raw)) if raw[i]["episode_index"] == 0]
for key in ("observation.state", "T_cam_base", "T_cam_tag_valid", "timestamp"):
    values = np.array([raw[i][key] for i in first])
    for stat, value in get_feature_stats(values, axis=0, keepdims=values.ndim == 1).items():
        arrays[f"stats/{key}/{stat}"] = np.asarray(value)
arrays["meta/stats/observation.images.left/mean"] = np.asarray(ds.meta.stats["observation.images.left"]["mean"])
shapes = {k: list(v) for k, v in ds.meta.shapes.items()}
meta = {"len": len(ds), "fps": ds.fps, "episodes": ds.num_episodes, "shapes": shapes}
np.savez(dest, meta=json.dumps(meta), **arrays)
"""


def _lerobot_python() -> str | None:
    """An interpreter that imports lerobot: this one, else $RTD_LEROBOT_PYTHON."""
    import importlib.util
    import os
    import sys

    if importlib.util.find_spec("lerobot") is not None:
        return sys.executable
    return os.environ.get("RTD_LEROBOT_PYTHON") or None


def test_lerobot_loads_it(exported, tmp_path):
    import subprocess

    python = _lerobot_python()
    if python is None:
        pytest.skip(
            "lerobot is not importable (it pins torch < 2.12 and PyAV < 16); set RTD_LEROBOT_PYTHON to a "
            "Python with lerobot[dataset] to run this check (README: Use rtd data in other tools)"
        )
    indices = (8, 14)
    dest = tmp_path / "probe.npz"
    run = subprocess.run(
        [python, "-c", _PROBE, str(exported.out), str(dest), ",".join(map(str, indices))],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    got = np.load(dest)
    meta = json.loads(str(got["meta"]))
    assert (meta["len"], meta["fps"], meta["episodes"]) == (16, 10, 2)
    assert meta["shapes"]["observation.images.left"] == [360, 640, 3]
    assert meta["shapes"]["T_cam_base"] == [16] and meta["shapes"]["observation.state"] == [7]
    seq = Sequence.open(exported.dataset / "sequences" / "seq_b")
    track = read_track(seq.path / "tracks" / TRACKER_RUN)
    for index in indices:
        i = int(got[f"{index}/frame_index"])
        assert i == index - 8 and int(got[f"{index}/episode_index"]) == 1
        frame = seq.frame(i)
        for view, key in KEYS.items():
            image = got[f"{index}/{key}"]
            assert image.shape == (3, 360, 640) and image.dtype == np.float32
            decoded = np.rint(image.transpose(1, 2, 0) * 255).astype(np.uint8)[..., ::-1]
            # the same packets decoded (test above: bit-identical); only the YUV -> RGB conversion differs
            assert psnr(decoded, getattr(frame, view)) > 40.0
            assert np.abs(decoded.astype(int) - getattr(frame, view)).mean() < 2.0
        assert int(got[f"{index}/observation.stamp_ns"]) == frame.stamp_ns
        # LeRobot hands float64 columns out as float32 tensors; the parquet keeps them exact
        np.testing.assert_allclose(got[f"{index}/T_cam_base"], track.T_cam_base[i].reshape(16), rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(
        got["raw/T_cam_base"], track.T_cam_base[[index - 8 for index in indices]].reshape(-1, 16)
    )
    eps = _episodes(exported.out)
    for key in ("observation.state", "T_cam_base", "T_cam_tag_valid", "timestamp"):
        for stat in ("min", "max", "mean", "q01", "q10", "q50", "q90", "q99", "count"):
            np.testing.assert_allclose(
                np.asarray(eps[f"stats/{key}/{stat}"][0], dtype=float),
                got[f"stats/{key}/{stat}"].astype(float),
                rtol=1e-6,
                atol=1e-9,
                err_msg=f"{key} {stat}",
            )
    assert got["meta/stats/observation.images.left/mean"].shape == (3, 1, 1)
