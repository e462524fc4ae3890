"""``rtd label``: rendered silhouettes as segmentation labels, gated by the pose's quality and IoU."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from scipy.spatial.transform import Rotation

from robotrack_data.cli.main import cli
from robotrack_data.robot import load_robot
from robotrack_data.score import read_track
from robotrack_data.score.poses import poses_table, write_track
from robotrack_data.sequence import Sequence
from robotrack_data.tables import read_table
from tests.test_overlay import FRAMES, TRACKER_RUN, build_report_dataset
from tracking.label import IGNORE, LabelError, label_image, occluded_ignore, write_labels


def _run(*args: str) -> str:
    res = CliRunner().invoke(cli, list(args))
    assert res.exit_code == 0, f"rtd {' '.join(args)}\n{res.output}"
    return res.output


def _fail(*args: str) -> str:
    res = CliRunner().invoke(cli, list(args))
    assert res.exit_code == 1, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), res.output
    return lines[0]


def _perturbation() -> np.ndarray:
    """2 cm along the camera's x and 2 degrees about its y axis, applied in the left camera frame."""
    D = np.eye(4)
    D[:3, :3] = Rotation.from_rotvec(np.deg2rad(2.0) * np.array([0.0, 1.0, 0.0])).as_matrix()
    D[:3, 3] = (0.02, 0.0, 0.0)
    return D


@pytest.fixture(scope="module")
def labelled(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A copy of the report dataset's sequence (tracks truth, robust-full, and a perturbed truth), the synth
    output, and the exact tag plate from synth.json."""
    data = build_report_dataset(tmp_path_factory)
    root = tmp_path_factory.mktemp("label")
    seq = root / "seq"
    shutil.copytree(data.seq, seq)
    synth = json.loads((data.raw / "synth.json").read_text())
    plate = root / "ee_tag.json"
    plate.write_text(json.dumps({"T_ee_tag": synth["T_ee_tag"], "ee_link": "lbr_link_ee"}))
    truth = read_track(seq / "tracks" / "truth")
    write_track(
        seq / "tracks" / "perturbed",
        poses_table(truth.frame_index, truth.stamp_ns, _perturbation() @ truth.T_cam_base),
        {"reverse": False},
    )
    static = root / "static.json"
    static.write_text(json.dumps({"T_cam_base": truth.T_cam_base[0].tolist()}))
    return {"seq": seq, "raw": data.raw, "plate": plate, "static": static, "root": root}


def _silhouette(raw: Path, view: str, i: int) -> np.ndarray:
    return cv2.imread(str(raw / "silhouettes" / view / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED) > 0


def _label(out: Path, rel: str) -> np.ndarray:
    img = cv2.imread(str(out / rel), cv2.IMREAD_UNCHANGED)
    assert img is not None and img.dtype == np.uint8 and img.ndim == 2
    return img


def test_ignore_band_surrounds_the_boundary():
    mask = np.zeros((30, 40), bool)
    mask[10:20, 10:30] = True
    assert np.array_equal(label_image(mask), mask.astype(np.uint8))
    lab = label_image(mask, 2)
    assert set(np.unique(lab)) == {0, 1, IGNORE}
    assert (lab[10:12, 10:30] == IGNORE).all() and (lab[8:10, 10:30] == IGNORE).all(), "2 px either side"
    assert (lab[12:18, 12:28] == 1).all() and lab[7, 15] == 0 and lab[15, 15] == 1
    assert (label_image(np.zeros((5, 5), bool), 3) == 0).all()


def test_occluded_patches_are_ignored_and_thin_misses_keep_the_render():
    render = np.zeros((60, 80), bool)
    render[10:50, 10:70] = True
    masked = render.copy()
    masked[10:50, 10] = False  # the segmenter eroded one edge by a pixel
    masked[20:23, 30:33] = False  # a nick of radius ~1.5 px
    masked[25:40, 45:60] = False  # a hand in front of the robot
    masked[0:5, 0:5] = True  # a false positive outside the render
    hidden = occluded_ignore(render, masked, 3)
    assert hidden[25:40, 45:60].all(), "the patch"
    assert hidden[22:43, 42:63].sum() == hidden.sum(), "grown by 3 px, no further"
    assert hidden[23, 45] and not hidden[21, 45] and hidden[32, 42] and not hidden[32, 41]
    assert not hidden[:, 10].any() and not hidden[20:23, 30:33].any(), "thin misses keep the render's robot"
    assert not (hidden & ~render).any(), "only the render's robot pixels"
    assert not occluded_ignore(render, masked, 0).any()
    assert occluded_ignore(render, masked, 8).any() and not occluded_ignore(render, masked, 9).any(), "15 px wide"
    assert not occluded_ignore(render, render, 3).any()


@pytest.mark.slow
def test_labels_of_the_truth_track_are_synths_silhouettes(labelled):
    seq, raw, out = labelled["seq"], labelled["raw"], labelled["root"] / "truth"
    text = _run(
        "label", str(seq), "--track", "truth", "--masks", str(raw / "masks"), "--tag-plate", str(labelled["plate"]),
        "--occluded-px", "0", "--out", str(out),
    )  # fmt: skip
    assert f"{FRAMES} of {FRAMES} frames kept" in text
    table = read_table(out / "labels.parquet", "labels")
    assert table.column("kept").to_pylist() == [True] * FRAMES
    assert table.column("source").to_pylist() == ["track:truth"] * FRAMES
    assert min(table.column("iou_left").to_pylist() + table.column("iou_right").to_pylist()) > 0.85
    for view in ("left", "right"):
        videos = {str((out / p).resolve()) for p in table.column(f"image_{view}").to_pylist()}
        assert videos == {str((seq / "video" / f"{view}.mp4").resolve())}
        for i, rel in enumerate(table.column(f"label_{view}").to_pylist()):
            assert rel == f"{view}/{i:06d}.png"
            assert np.array_equal(_label(out, rel), _silhouette(raw, view, i).astype(np.uint8)), (view, i)
    meta = json.loads((out / "labels.json").read_text())
    assert meta["kept"] == FRAMES and meta["occluders"][0]["name"] == "tag_plate"
    assert len(meta["source_sha256"]) == 64

    # without masks an import has no quality flag to trust: nothing is kept
    seq_obj = Sequence.open(seq)
    result = write_labels(seq_obj, track="truth", robot=load_robot("med7"), out=labelled["root"] / "noflag")
    assert result.kept == 0 and result.dropped == {"unflagged": FRAMES}

    # existing output: refused before any work, in one line
    line = _fail("label", str(seq), "--track", "truth", "--out", str(out))
    assert "--force" in line

    # unmodelled occluders (by default with masks): the labels are the render's but for ignored robot pixels that
    # the masks call background in patches at least 3 px deep
    occ = labelled["root"] / "occluded"
    _run(
        "label", str(seq), "--track", "truth", "--masks", str(raw / "masks"), "--tag-plate", str(labelled["plate"]),
        "--out", str(occ),
    )  # fmt: skip
    assert json.loads((occ / "labels.json").read_text())["occluded_px"] == 3
    ignored = 0
    for view in ("left", "right"):
        for i in range(FRAMES):
            lab, sil = _label(occ, f"{view}/{i:06d}.png"), _silhouette(raw, view, i)
            mask = cv2.imread(str(raw / "masks" / view / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED) > 127
            assert np.array_equal(lab == IGNORE, occluded_ignore(sil, mask, 3)), (view, i)
            assert np.array_equal(lab[lab != IGNORE], sil[lab != IGNORE].astype(np.uint8))
            ignored += np.count_nonzero(lab == IGNORE)
    assert ignored > 0, "synth's masks have holes: some are 3 px deep"
    with pytest.raises(LabelError, match="masks"):
        write_labels(seq_obj, track="truth", robot=load_robot("med7"), out=occ, occluded_px=2, force=True)
    assert "--occluded-px needs --masks" in _fail("label", str(seq), "--track", "truth", "--occluded-px", "1")


@pytest.mark.slow
def test_the_gate_drops_a_perturbed_pose(labelled):
    seq, raw = labelled["seq"], labelled["raw"]
    out = labelled["root"] / "perturbed"
    text = _run(
        "label", str(seq), "--track", "perturbed", "--masks", str(raw / "masks"), "--tag-plate",
        str(labelled["plate"]), "--out", str(out),
    )  # fmt: skip
    assert f"0 of {FRAMES} frames kept" in text
    table = read_table(out / "labels.parquet", "labels")
    assert table.column("reason").to_pylist() == ["low_iou"] * FRAMES
    assert table.column("label_left").to_pylist() == [None] * FRAMES
    assert not any((out / "left").iterdir())
    # the tracker's run: its flags gate it, and every label written is a frame it called converged
    out = labelled["root"] / "tracked"
    result = write_labels(
        Sequence.open(seq), track=TRACKER_RUN, robot=load_robot("med7"), out=out, ignore_px=2, progress=None
    )
    table = read_table(out / "labels.parquet", "labels")
    kept = table.column("kept").to_pylist()
    assert [q == "converged" for q in table.column("quality").to_pylist()] == kept and result.kept == sum(kept)
    for rel in table.column("label_right").to_pylist():
        if rel is not None:
            assert set(np.unique(_label(out, rel))) <= {0, 1, IGNORE}


@pytest.mark.slow
def test_static_calibration_and_bad_input(labelled):
    seq, raw = labelled["seq"], labelled["raw"]
    out = seq / "labels" / "static"  # the default output folder
    _run(
        "label", str(seq), "--static", str(labelled["static"]), "--masks", str(raw / "masks"), "--min-iou", "0",
        "--occluded-px", "0", "--tag-plate", str(labelled["plate"]),
    )  # fmt: skip
    table = read_table(out / "labels.parquet", "labels")
    assert table.column("kept").to_pylist() == [True] * FRAMES
    assert table.column("source").to_pylist()[0] == f"static:{labelled['static']}"
    for view in ("left", "right"):
        assert np.array_equal(_label(out, f"{view}/000000.png"), _silhouette(raw, view, 0).astype(np.uint8))

    assert "no such track" in _fail("label", str(seq), "--track", "nope")
    assert "one pose source" in _fail("label", str(seq))
    bad = labelled["root"] / "bad.json"
    bad.write_text(json.dumps({"T_cam_base": [[1, 0], [0, 1]]}))
    assert "4x4" in _fail("label", str(seq), "--static", str(bad), "--out", str(labelled["root"] / "bad"))
    with pytest.raises(LabelError, match="ignore_px"):
        write_labels(Sequence.open(seq), track="truth", robot=load_robot("med7"), ignore_px=-1)


def test_distorted_cameras_are_refused_by_what_renders_into_the_images(labelled, tmp_path):
    """Labels, overlays and the MCAP overlays render pinhole images: a calibration with lens distortion is one
    line naming the camera, before anything is written."""
    import pyarrow as pa

    from robotrack_data.tables import write_table

    seq_dir = tmp_path / "distorted"
    shutil.copytree(labelled["seq"], seq_dir, ignore=shutil.ignore_patterns("labels"))  # other tests' labels
    table = read_table(seq_dir / "calibration.parquet", "calibration")
    d = [
        [0.1, -0.05, 0.0, 0.0, 0.0] if cam == "right" else list(row or [0.0] * 5)
        for cam, row in zip(table.column("camera").to_pylist(), table.column("d").to_pylist(), strict=True)
    ]
    index = table.column_names.index("d")
    table = table.set_column(index, "d", pa.array(d, type=table.schema.field("d").type))
    write_table(seq_dir / "calibration.parquet", "calibration", table)
    line = _fail("label", str(seq_dir), "--track", "truth")
    assert "the right camera has lens distortion: labels render rectified (pinhole) images only" in line
    assert not (seq_dir / "labels").exists()
    line = _fail("overlay", str(seq_dir), "--track", "truth", "--force")
    assert "the right camera has lens distortion: overlays render" in line
    line = _fail("export", "mcap", str(seq_dir), str(tmp_path / "out.mcap"), "--track", "truth")
    assert line.endswith("; pass --no-overlay") and not (tmp_path / "out.mcap").exists()
    assert len(Sequence.open(seq_dir).pinhole_cameras(("left",), doing="x")) == 1
