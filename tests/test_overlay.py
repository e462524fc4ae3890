"""``rtd overlay``: the tracked silhouette outline over the video, checked against synth's exact silhouettes.

The small dataset built here (:func:`report_dataset`) is shared with tests/test_report.py: one 8-frame 640x360
sequence through synth -> ingest -> reference -> ee-tag -> track (forward and reverse) -> score, plus the ground
truth imported as a track named ``truth`` (FoundationPose format), so that its outline must fall exactly on
the boundary of the synthetic silhouettes.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from robotrack_data.cli.main import cli
from robotrack_data.report import OUTLINE_BGR, draw_outline, robot_spec_from_track
from robotrack_data.score import read_track
from robotrack_data.tables import column_matrices, read_table
from robotrack_data.video import VideoReader

FRAMES = 8
WIDTH, HEIGHT = 640, 360
TRACKER_RUN = "robust-full"
# the dataset folder's name has HTML-special characters: the report must escape it (tests/test_report.py)
DATASET_NAME = "data & <i>"


@dataclass(frozen=True)
class ReportDataset:
    root: Path  # tmp folder: raw/, the dataset, ee_tag.json
    dataset: Path  # <root>/<DATASET_NAME>
    seq: Path  # <dataset>/sequences/seq
    raw: Path  # synth output of the sequence (truth.parquet, silhouettes/)


_CACHE: dict[str, ReportDataset] = {}


def _run(runner: CliRunner, *args: str) -> str:
    res = runner.invoke(cli, list(args))
    assert res.exit_code == 0, f"rtd {' '.join(args)}\n{res.output}"
    return res.output


def build_report_dataset(tmp_path_factory: pytest.TempPathFactory) -> ReportDataset:
    """The shared dataset (built once per session, whichever test file asks first)."""
    key = str(tmp_path_factory.getbasetemp())
    if key in _CACHE:
        return _CACHE[key]
    root = tmp_path_factory.mktemp("report_dataset")
    runner = CliRunner()
    raw = root / "raw" / "seq"
    _run(runner, "synth", str(raw), "--frames", str(FRAMES), "--resolution", f"{WIDTH}x{HEIGHT}", "--seed", "2")
    dataset = root / DATASET_NAME
    seq = dataset / "sequences" / "seq"
    _run(runner, "ingest", str(raw / "seq"), "--out", str(seq))
    _run(runner, "reference", str(seq), "--jobs", "1")
    ee_tag = root / "ee_tag.json"
    _run(runner, "ee-tag", str(seq), "--poses", str(raw / "truth.parquet"), "--out", str(ee_tag))
    truth = str(raw / "truth.parquet")
    _run(runner, "track", str(seq), "--masks", str(raw / "masks"), "--init", truth)
    _run(runner, "track", str(seq), "--masks", str(raw / "masks"), "--init", truth, "--reverse")
    fp = root / "truth_fp"
    fp.mkdir()
    for i, T in enumerate(column_matrices(read_table(raw / "truth.parquet", "truth"), "T_cam_base")):
        np.savetxt(fp / f"{i:06d}.txt", T, fmt="%.17g")
    _run(runner, "import-poses", "--format", "foundationpose", str(fp), str(seq), "--name", "truth")
    for run in (TRACKER_RUN, TRACKER_RUN + "-rev", "truth"):
        _run(runner, "score", str(seq), "--track", run, "--ee-tag", str(ee_tag), "--truth", truth)
    _CACHE[key] = ReportDataset(root, dataset, seq, raw)
    return _CACHE[key]


@pytest.fixture(scope="session")
def report_dataset(tmp_path_factory: pytest.TempPathFactory) -> ReportDataset:
    return build_report_dataset(tmp_path_factory)


def _magenta(img: np.ndarray) -> np.ndarray:
    """How much more magenta (min(R, B) - G) than green a BGR image is, per pixel."""
    img = img.astype(np.int32)
    return np.minimum(img[..., 0], img[..., 2]) - img[..., 1]


def _outline_pixels(overlay: np.ndarray, original: np.ndarray) -> np.ndarray:
    """Pixels the overlay painted in the outline colour (decoded H.264 of both, so compared with the original)."""
    return (_magenta(overlay) - _magenta(original)) > 60


def _boundary(mask: np.ndarray) -> np.ndarray:
    """Inner boundary of a bool mask: covered pixels with an uncovered 8-neighbour."""
    eroded = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8), borderValue=0).astype(bool)
    return mask & ~eroded


def _distance_to(pixels: np.ndarray) -> np.ndarray:
    return cv2.distanceTransform((~pixels).astype(np.uint8), cv2.DIST_L2, 5)


def test_draw_outline_follows_the_mask_boundary():
    image = np.zeros((40, 50, 3), np.uint8)
    mask = np.zeros((40, 50), bool)
    mask[10:30, 12:40] = True
    draw_outline(image, mask)
    painted = np.all(image == OUTLINE_BGR, axis=2)
    edge = _boundary(mask)
    assert painted[edge].all(), "every boundary pixel of the silhouette is outlined"
    assert _distance_to(edge)[painted].max() <= 1.5, "and nothing far from it"
    assert not painted[15:25, 17:35].any(), "the inside stays untouched"


@pytest.mark.slow
def test_robot_default_comes_from_the_track(report_dataset):
    tracked = read_track(report_dataset.seq / "tracks" / TRACKER_RUN).meta
    assert robot_spec_from_track(tracked) == ("builtin:med7", "lbr_link_ee")
    imported = read_track(report_dataset.seq / "tracks" / "truth").meta
    assert robot_spec_from_track(imported) == ("med7", None)
    assert robot_spec_from_track({"robot": {"source": "/nonexistent/robot.urdf"}}) == ("med7", None)


@pytest.mark.slow
def test_overlay_of_the_true_track_outlines_the_true_silhouettes(report_dataset):
    seq, raw = report_dataset.seq, report_dataset.raw
    runner = CliRunner()
    out = _run(runner, "overlay", str(seq), "--track", "truth")
    assert "overlay_left.mp4" in out and "overlay_right.mp4" in out
    track_dir = seq / "tracks" / "truth"
    meta = json.loads((track_dir / "overlay.json").read_text())
    assert meta["frames"] == list(range(FRAMES)) and meta["robot"]["source"] == "builtin:med7"
    valid = read_table(seq / "reference.parquet", "reference").column("valid").to_pylist()
    assert meta["axes_frames"] == [i for i, v in enumerate(valid) if v]
    sheet = cv2.imread(str(track_dir / "contact_sheet.png"))
    assert sheet is not None and sheet.shape[0] > 100 and sheet.shape[1] > 400

    for view in ("left", "right"):
        with VideoReader(track_dir / f"overlay_{view}.mp4") as ov, VideoReader(seq / "video" / f"{view}.mp4") as src:
            assert (ov.n_frames, ov.width, ov.height) == (FRAMES, WIDTH, HEIGHT)
            assert sum(1 for _ in ov) == FRAMES, "the overlay decodes with one frame per sequence frame"
            for i in range(FRAMES):
                drawn = _outline_pixels(ov.read(i), src.read(i))
                labels = cv2.imread(str(raw / "silhouettes" / view / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED)
                edge = _boundary(labels > 0)
                assert drawn.sum() > 0.5 * edge.sum()
                near_truth = _distance_to(edge)[drawn]
                # the outline is 2 px wide and H.264 smears chroma over 2x2 blocks: within 2.5 px of the boundary
                assert np.mean(near_truth <= 2.5) > 0.9, (view, i, np.percentile(near_truth, [50, 90, 99]))
                covered = _distance_to(drawn)[edge]
                assert np.mean(covered <= 2.0) > 0.9, (view, i, "the whole true boundary is outlined")
                # the check is sharp: the same outline moved by 6 px no longer matches
                shifted = np.roll(drawn, 6, axis=1)
                assert np.mean(_distance_to(edge)[shifted] <= 2.5) < 0.6

    res = runner.invoke(cli, ["overlay", str(seq), "--track", "truth"])
    assert res.exit_code == 1 and "--force" in res.output


@pytest.mark.slow
def test_overlay_every_and_views(report_dataset, tmp_path):
    seq = tmp_path / "seq"
    shutil.copytree(report_dataset.seq, seq)
    for f in (seq / "tracks" / TRACKER_RUN).glob("overlay*"):
        f.unlink()
    runner = CliRunner()
    _run(runner, "overlay", str(seq), "--track", TRACKER_RUN, "--every", "3", "--views", "left", "--no-axes")
    track_dir = seq / "tracks" / TRACKER_RUN
    assert not (track_dir / "overlay_right.mp4").exists()
    with VideoReader(track_dir / "overlay_left.mp4") as ov:
        assert ov.n_frames == 3
        fps = ov.fps
    with VideoReader(seq / "video" / "left.mp4") as src:
        assert float(fps) == pytest.approx(float(src.fps) / 3, rel=1e-3)
    meta = json.loads((track_dir / "overlay.json").read_text())
    assert meta["frames"] == [0, 3, 6] and meta["axes_frames"] == []
    res = runner.invoke(cli, ["overlay", str(seq), "--track", "nope"])
    assert res.exit_code == 1 and "no such track" in res.output
    res = runner.invoke(cli, ["overlay", str(seq), "--track", TRACKER_RUN, "--views", "top"])
    assert res.exit_code == 1 and res.output.startswith("error: ")
