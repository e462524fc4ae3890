"""``rtd train-segmenter``: labels from the synthetic truth, the label dataset, training, resume, export, and the
trained model read back through ``--segmenter torchscript:`` / ``onnx:``."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from robotrack_data.frames import StereoFrame
from robotrack_data.robot import load_robot
from robotrack_data.sequence import Sequence
from robotrack_data.torch.errors import DatasetError
from robotrack_data.torch.labels import LabelDataset
from tests.test_label import _fail, _run
from tests.test_overlay import FRAMES, HEIGHT, WIDTH, build_report_dataset
from tracking.label import LabelError, write_labels
from tracking.segment import make_segmenter
from tracking.segment.augment import Augmentation, augment
from tracking.segment.net import RtdSegNet
from tracking.segment.network import preprocess
from tracking.segment.training import TrainConfig, TrainError, train_segmenter

# a tiny run: 96x160 inputs (multiples of 32), 64x96 crops, narrow widths
TINY = TrainConfig(input_size=(96, 160), crop=(64, 96), widths=(4, 4, 8, 8, 8), epochs=2, batch_size=4, seed=3)


@pytest.fixture(autouse=True)
def _torch_threads():
    """The tests train on one thread (`--threads 1` sets torch's process-wide count); later tests get theirs."""
    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def synth_labels(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A copy of the report dataset's sequence with labels from its synthetic truth (``rtd label --synth``)."""
    data = build_report_dataset(tmp_path_factory)
    root = tmp_path_factory.mktemp("train")
    seq = root / "seq"
    shutil.copytree(data.seq, seq, ignore=shutil.ignore_patterns("labels"))
    out = _run("label", str(seq), "--synth", str(data.raw))
    assert f"{FRAMES} of {FRAMES} frames kept" in out
    return {"seq": seq, "raw": data.raw, "labels": seq / "labels" / "synth", "root": root}


def test_synth_labels_are_the_exact_silhouettes(synth_labels):
    labels, raw = synth_labels["labels"], synth_labels["raw"]
    for v in ("left", "right"):
        for i in range(FRAMES):
            got = cv2.imread(str(labels / v / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED)
            want = cv2.imread(str(raw / "silhouettes" / v / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED) > 0
            assert np.array_equal(got, want.astype(np.uint8))
    meta = json.loads((labels / "labels.json").read_text())
    assert meta["source"] == f"synth:{raw}" and meta["kept"] == FRAMES


def test_synth_labels_refuse_another_recording(synth_labels, tmp_path):
    other = tmp_path / "raw"
    shutil.copytree(synth_labels["raw"], other, ignore=shutil.ignore_patterns("*.mcap", "*.db3"))
    import pyarrow.parquet as pq

    table = pq.read_table(other / "truth.parquet")
    pq.write_table(table.slice(0, FRAMES - 1), other / "truth.parquet")
    seq = Sequence.open(synth_labels["seq"])
    with pytest.raises(LabelError, match="not the 8 frames"):
        write_labels(seq, synth=other, robot=load_robot("med7"), out=tmp_path / "out")
    with pytest.raises(LabelError, match="not an rtd synth folder"):
        write_labels(seq, synth=tmp_path, robot=load_robot("med7"), out=tmp_path / "out")
    line = _fail("label", str(synth_labels["seq"]), "--synth", str(other), "--track", "truth")
    assert "one pose source" in line


def test_label_dataset_reads_images_and_labels(synth_labels):
    ds = LabelDataset(synth_labels["labels"], channels="rgb")
    assert len(ds) == 2 * FRAMES
    s = ds[3]
    assert s["image"].shape == (3, HEIGHT, WIDTH) and s["image"].dtype == torch.uint8
    assert s["label"].shape == (HEIGHT, WIDTH) and set(np.unique(s["label"].numpy())) <= {0, 1}
    assert int(s["view"]) == 1 and int(s["frame_index"]) == 1
    seq = Sequence.open(synth_labels["seq"])
    with seq.video("right") as video:
        bgr = video.read(1)
    assert np.array_equal(s["image"].numpy().transpose(1, 2, 0), bgr[:, :, ::-1])
    cached = LabelDataset(synth_labels["labels"], cache=True)
    assert np.array_equal(cached.sample_arrays(3)[0], bgr)
    with pytest.raises(DatasetError, match="not a labels folder"):
        LabelDataset(synth_labels["seq"])


def test_augmentation_keeps_labels_consistent():
    rng = np.random.default_rng(0)
    image = rng.integers(0, 255, (96, 160, 3), np.uint8)
    label = np.zeros((96, 160), np.uint8)
    label[20:70, 40:120] = 1
    label[20, 40:120] = 255
    for k in range(20):
        img, lab = augment(image, label, np.random.default_rng(k), (64, 96))
        assert img.shape == (64, 96, 3) and img.dtype == np.uint8 and lab.shape == (64, 96)
        assert set(np.unique(lab)) <= {0, 1, 255}
    same, lab = augment(image, label, np.random.default_rng(0), None, Augmentation.none())
    assert np.array_equal(same, image) and np.array_equal(lab, label)
    a = augment(image, label, np.random.default_rng(5), (64, 96))
    b = augment(image, label, np.random.default_rng(5), (64, 96))
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


def test_network_shapes_and_settings():
    net = RtdSegNet((4, 4, 8, 8, 8)).eval()
    with torch.no_grad():
        assert tuple(net(torch.zeros(2, 3, 96, 160)).shape) == (2, 1, 24, 40)
    with pytest.raises(TrainError, match="multiples of 32"):
        TrainConfig(input_size=(100, 160))
    with pytest.raises(TrainError, match="larger than the input"):
        TrainConfig(input_size=(96, 160), crop=(128, 96))


def test_training_learns_and_resume_is_bit_identical(synth_labels, tmp_path):
    torch.set_num_threads(1)
    labels = [synth_labels["labels"]]
    config = TrainConfig(**{**TINY.__dict__, "epochs": 3, "lr": 1e-2})
    whole = train_segmenter(labels, tmp_path / "whole", config)
    assert [h.epoch for h in whole.history] == [1, 2, 3]
    assert whole.history[-1].loss < whole.history[0].loss  # it learns
    assert whole.train_samples == 2 * 6 and whole.val_samples == 2 * 2  # the last 20 % of 8 frames: 2
    # killed after its first epoch's checkpoint, then resumed: the same weights as the run that went through
    part = tmp_path / "part"
    _train_epochs(labels, part, config, 1)
    assert torch.load(part / "last.pt", weights_only=False)["epoch"] == 1
    resumed = train_segmenter(labels, part, config, resume=True)
    assert resumed.resumed_from == 1
    done, final = (torch.load(d / "last.pt", weights_only=False) for d in (tmp_path / "whole", part))
    for k, v in done["model"].items():
        assert torch.equal(v, final["model"][k]), k
    assert [h.loss for h in resumed.history] == [h.loss for h in whole.history]
    with pytest.raises(TrainError, match="other settings"):
        train_segmenter(labels, part, TrainConfig(**{**config.__dict__, "lr": 2e-2}), resume=True)
    with pytest.raises(TrainError, match="exists"):
        train_segmenter(labels, part, config)


def _train_epochs(labels, folder: Path, config: TrainConfig, stop: int) -> None:
    """Run ``config`` but stop after ``stop`` epochs, as a killed run would (the callback raises)."""

    class StopError(Exception):
        pass

    def on_epoch(stats):
        if stats.epoch == stop:
            raise StopError

    with pytest.raises(StopError):
        train_segmenter(labels, folder, config, on_epoch=on_epoch)


def test_cli_trains_exports_and_segments_with_the_model(synth_labels, tmp_path):
    out = tmp_path / "model.pt"
    text = _run(
        "train-segmenter", str(synth_labels["seq"]), "--out", str(out), "--epochs", "1", "--batch-size", "4",
        "--input-size", "96x160", "--crop", "64x96", "--widths", "4,4,8,8,8", "--threads", "1",
    )  # fmt: skip
    assert "val IoU left" in text
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["format"] == "rtd-segmenter" and meta["input"]["size"] == [96, 160]
    assert meta["data"][0]["folder"] == str((synth_labels["seq"] / "labels" / "synth").absolute())
    assert set(meta["val_iou"]) == {"left", "right"} and meta["best_epoch"] == 1
    assert out.with_suffix(".onnx").is_file() and (tmp_path / "model.ckpt" / "last.pt").is_file()
    # the same outputs through --segmenter torchscript: (size from model.json) as from the training code
    seq = Sequence.open(synth_labels["seq"])
    with seq.video("left") as lv, seq.video("right") as rv:
        frame = StereoFrame(0, 0, lv.read(0), rv.read(0))
    seg = make_segmenter(f"torchscript:{out}")
    assert (seg.settings.height, seg.settings.width) == (96, 160)
    left, right = seg.segment(frame)
    state = torch.load(tmp_path / "model.ckpt" / "last.pt", weights_only=False)
    net = RtdSegNet((4, 4, 8, 8, 8))
    net.load_state_dict(state["best_model"])
    with torch.no_grad():
        logits = net.eval()(torch.from_numpy(preprocess(frame, seg.settings))).numpy()
    for k, got in enumerate((left, right)):
        p = cv2.resize(1 / (1 + np.exp(-logits[k, 0])), got.shape[::-1], interpolation=cv2.INTER_LINEAR)
        assert np.abs(got.astype(float) - 255 * p).max() <= 1.0
    assert seg.describe()["frozen"] is True  # CPU: frozen for inference, the same masks within one level
    unfrozen = make_segmenter(f"torchscript:{out}", freeze="0")
    assert unfrozen.describe()["frozen"] is False
    assert np.abs(unfrozen.segment(frame)[0].astype(int) - left.astype(int)).max() <= 1
    onnx_seg = make_segmenter(f"onnx:{out.with_suffix('.onnx')}")
    o_left, _ = onnx_seg.segment(frame)
    assert np.abs(o_left.astype(int) - left.astype(int)).max() <= 1
    # refusals: existing outputs, a bad --out, data without labels
    assert "exists" in _fail("train-segmenter", str(synth_labels["labels"]), "--out", str(out))
    assert "model.pt" in _fail("train-segmenter", str(synth_labels["labels"]), "--out", str(tmp_path / "m.json"))
    assert "rtd label" in _fail("train-segmenter", str(tmp_path), "--out", str(tmp_path / "x.pt"))


def test_data_arguments_expand_to_labels_folders(tmp_path):
    """DATA: a labels folder, a sequence (labels/*/ or labels/NAME/), a folder of sequences, a dataset."""
    import click

    from robotrack_data.cli.train_segmenter import _label_folders

    for seq, runs in (("a", ("synth", "ours")), ("b", ("ours",)), ("c", ())):
        for run in runs:
            (tmp_path / "data" / "sequences" / seq / "labels" / run).mkdir(parents=True)
            (tmp_path / "data" / "sequences" / seq / "labels" / run / "labels.parquet").write_bytes(b"")
        (tmp_path / "data" / "sequences" / seq).mkdir(parents=True, exist_ok=True)
    seqs = tmp_path / "data" / "sequences"
    names = lambda folders: [str(f.relative_to(seqs)) for f in folders]  # noqa: E731
    assert names(_label_folders((seqs / "a" / "labels" / "ours",), None)) == ["a/labels/ours"]
    assert names(_label_folders((seqs / "a",), None)) == ["a/labels/ours", "a/labels/synth"]
    assert names(_label_folders((seqs,), "ours")) == ["a/labels/ours", "b/labels/ours"]
    assert names(_label_folders((tmp_path / "data",), "synth")) == ["a/labels/synth"]
    both = ["a/labels/ours", "a/labels/synth", "b/labels/ours"]
    assert names(_label_folders((seqs,), "synth,ours")) == both, "several names: each sequence's, once"
    assert names(_label_folders((seqs, seqs / "a"), "o*, synth")) == both
    with pytest.raises(click.BadParameter, match="no labels"):
        _label_folders((seqs / "c",), None)
