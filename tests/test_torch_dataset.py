"""robotrack_data.torch: SequenceDataset / DatasetOfSequences in DataLoaders with workers, on real synthetic data.

Two sources: the shared report dataset (tests/test_overlay.py: 8 frames at 640x360, two tracker runs, an imported
``truth`` track, AprilTag reference, ``rtd synth``'s PNG masks) and a dataset of this file: ``synth_small``'s bag
(12 frames at 320x180) ingested twice, with a keyframe every 4 frames (random access seeks) and with the default
30, each segmented into mask videos by ``rtd segment --segmenter masks:…``.
"""

from __future__ import annotations

import gc
import pickle
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from torch.utils.data import DataLoader

from robotrack_data.cli.main import cli
from robotrack_data.errors import RtdError
from robotrack_data.ingest import IngestOptions, ingest_bag
from robotrack_data.masks import open_masks, probabilities
from robotrack_data.reference import read_reference
from robotrack_data.score import read_track
from robotrack_data.sequence import Sequence
from robotrack_data.tables import column_matrices
from robotrack_data.torch import (
    QUALITY,
    DatasetError,
    DatasetOfSequences,
    FrameIndexError,
    SequenceDataset,
    SpanBatchSampler,
    collate,
)
from robotrack_data.video import EncoderSettings
from tests.test_overlay import TRACKER_RUN, build_report_dataset

pytestmark = pytest.mark.slow
WAIT_S = 60  # a DataLoader batch not back by then fails the test (a hung worker), instead of hanging the suite


@dataclass(frozen=True)
class TorchData:
    report_seq: Path  # 8 frames 640x360: tracks robust-full(-rev), truth; reference.parquet
    report_masks: Path  # its PNG masks (raw/seq/masks/{left,right}/NNNNNN.png)
    dataset: Path  # <dataset>/sequences/{small, small_gop4}: 12 frames 320x180, masks/{left,right}.mp4 each
    expected: dict[Path, list[tuple[np.ndarray, np.ndarray]]]  # Sequence.frame(i) (left, right) of every frame


@pytest.fixture(scope="session")
def data(tmp_path_factory, synth_small) -> TorchData:
    report = build_report_dataset(tmp_path_factory)
    synth, _ = synth_small
    dataset = tmp_path_factory.mktemp("torch_data")
    runner = CliRunner()
    for name, gop in (("small", 30), ("small_gop4", 4)):
        seq = dataset / "sequences" / name
        ingest_bag(synth.bag_path, seq, IngestOptions(encoder=EncoderSettings(gop=gop)))
        res = runner.invoke(cli, ["segment", str(seq), "--segmenter", f"masks:{synth.out_dir / 'masks'}"])
        assert res.exit_code == 0, res.output
    expected = {}
    for path in (report.seq, dataset / "sequences" / "small", dataset / "sequences" / "small_gop4"):
        seq = Sequence.open(path)
        expected[path] = [(f.left, f.right) for f in (seq.frame(i) for i in range(len(seq)))]
    return TorchData(report.seq, report.raw / "masks", dataset, expected)


def _collect(_: int) -> None:
    gc.collect()


def _read_all(loader: DataLoader) -> list[dict[str, torch.Tensor]]:
    """The loader's batches split back into samples, in the order it gave them."""
    samples = []
    for batch in loader:
        n = len(batch["frame_index"])
        samples += [{key: value[j] for key, value in batch.items()} for j in range(n)]
    return samples


@pytest.mark.parametrize("shuffle", [False, True], ids=["in-order", "shuffled"])
def test_two_workers_read_every_frame_equal_to_the_sequence(data, shuffle):
    seq = Sequence.open(data.report_seq)
    ds = SequenceDataset(data.report_seq, masks=data.report_masks, track="truth", reference=True)
    ds[5]  # readers open in the parent: forked workers must open their own
    generator = torch.Generator().manual_seed(4)
    loader = DataLoader(
        ds, batch_size=3, shuffle=shuffle, num_workers=2, collate_fn=collate, generator=generator, timeout=WAIT_S
    )
    samples = _read_all(loader)
    order = [int(s["frame_index"]) for s in samples]
    assert sorted(order) == list(range(len(seq))), "every frame exactly once"
    assert (order == list(range(len(seq)))) != shuffle, "in order, or shuffled"

    _, q = seq.joint_positions()
    truth = read_track(data.report_seq / "tracks" / "truth")
    reference = read_reference(data.report_seq / "reference.parquet")
    T_cam_tag = column_matrices(reference, "T_cam_tag")
    valid = np.asarray(reference.column("valid").to_pylist())
    assert valid.any()
    for s in samples:
        i = int(s["frame_index"])
        left, right = data.expected[data.report_seq][i]
        assert s["left"].dtype == torch.uint8 and s["left"].shape == (3, 360, 640)
        assert np.array_equal(s["left"].permute(1, 2, 0).numpy(), left), f"left view of frame {i}"
        assert np.array_equal(s["right"].permute(1, 2, 0).numpy(), right), f"right view of frame {i}"
        assert int(s["stamp_ns"]) == seq.stamps_ns[i]
        assert s["joints"].dtype == torch.float64 and np.array_equal(s["joints"].numpy(), q[i])
        assert bool(s["T_cam_base_valid"]) and np.array_equal(s["T_cam_base"].numpy(), truth.T_cam_base[i])
        assert int(s["T_cam_base_quality"]) == -1, "an import has no quality flag"
        assert bool(s["T_cam_tag_valid"]) == valid[i]
        if valid[i]:
            assert np.array_equal(s["T_cam_tag"].numpy(), T_cam_tag[i])
        else:
            assert torch.isnan(s["T_cam_tag"]).all()
        for view in ("left", "right"):
            stored = open_masks(data.report_masks).load(view, i)
            want = probabilities(stored, (640, 360)).astype(np.float32)
            assert np.array_equal(s[f"mask_{view}"].numpy(), want[None]), f"{view} mask of frame {i}"


def test_a_track_gives_its_quality_flags(data):
    ds = SequenceDataset(data.report_seq, views=(), joints=False, track=TRACKER_RUN)
    flags = read_track(data.report_seq / "tracks" / TRACKER_RUN).table.column("quality").to_pylist()
    assert [QUALITY[int(ds[i]["T_cam_base_quality"])] for i in range(len(ds))] == flags
    assert set(ds[0]) == {"frame_index", "stamp_ns", "T_cam_base", "T_cam_base_valid", "T_cam_base_quality"}


@pytest.mark.parametrize("shuffle", [False, True], ids=["in-order", "shuffled"])
def test_mask_videos_and_seeks_across_keyframes(data, shuffle):
    """A keyframe every 4 frames: shuffled reads seek, in-order reads decode forward (one seek a view)."""
    path = data.dataset / "sequences" / "small_gop4"
    masks = open_masks(path / "masks")
    ds = SequenceDataset(path, masks=True, channels="rgb")
    order = torch.randperm(len(ds), generator=torch.Generator().manual_seed(1)).tolist() if shuffle else range(12)
    for i in order:
        s = ds[i]
        left, right = data.expected[path][i]
        assert np.array_equal(s["left"].numpy(), left[:, :, ::-1].transpose(2, 0, 1)), "RGB of the same pixels"
        assert np.array_equal(s["right"].numpy(), right[:, :, ::-1].transpose(2, 0, 1))
        for view in ("left", "right"):
            assert np.array_equal(s[f"mask_{view}"][0].numpy(), masks.read(view, i).astype(np.float32))
    if shuffle:
        assert ds.decoder_seeks() > 2
    else:
        assert ds.decoder_seeks() == 2, "frames read in order: one seek per view, at the start"
    ds.close()
    assert not ds.is_open and ds.decoder_seeks() == 0


def test_workers_forked_after_the_parent_decoded_mask_videos(data):
    """The parent's PyAV pixel-format converter (used for the RGB mask videos) and decoders have threads a fork
    does not copy: forked workers must not wait on them, neither on those the parent holds open nor on its garbage
    (an unclosed reader, collected in the worker)."""
    path = data.dataset / "sequences" / "small_gop4"
    ds = SequenceDataset(path, views=("left",), masks=True)
    ds[7]
    open_masks(path / "masks").load("right", 5)  # left unclosed: garbage (a reference cycle) at the fork
    loader = DataLoader(
        ds, batch_size=4, num_workers=2, multiprocessing_context="fork", timeout=WAIT_S, worker_init_fn=_collect
    )
    samples = _read_all(loader)
    assert [int(s["frame_index"]) for s in samples] == list(range(12))
    masks = open_masks(path / "masks")
    for i, s in enumerate(samples):
        assert np.array_equal(s["left"].permute(1, 2, 0).numpy(), data.expected[path][i][0])
        assert np.array_equal(s["mask_left"][0].numpy(), masks.read("left", i).astype(np.float32))


def test_pickling_before_and_after_reading(data):
    ds = SequenceDataset(data.report_seq, track="truth", calibration=True)
    before = pickle.loads(pickle.dumps(ds))
    first = ds[2]
    assert ds.is_open
    after = pickle.loads(pickle.dumps(ds))
    assert not after.is_open, "open readers are never pickled"
    for copy in (before, after):
        again = copy[2]
        assert again.keys() == first.keys()
        assert all(torch.equal(again[k], first[k]) for k in first)
    rig = Sequence.open(data.report_seq).rig()
    assert np.array_equal(first["K_left"].numpy(), rig.left.K)
    assert np.array_equal(first["T_right_left"].numpy(), rig.T_right_left)
    assert torch.equal(ds.calibration["D_right"], first["D_right"])


def test_spawned_workers_get_the_dataset_pickled(data):
    ds = SequenceDataset(data.report_seq, views=("right",), joints=False)
    ds[0]
    loader = DataLoader(ds, batch_size=4, num_workers=2, multiprocessing_context="spawn", timeout=WAIT_S)
    samples = _read_all(loader)
    assert [int(s["frame_index"]) for s in samples] == list(range(8))
    for s in samples:
        assert np.array_equal(
            s["right"].permute(1, 2, 0).numpy(), data.expected[data.report_seq][int(s["frame_index"])][1]
        )
        assert "left" not in s


def test_dataset_of_sequences_maps_indices_and_reads_every_frame(data):
    ds = DatasetOfSequences(data.dataset, masks="{sequence}/masks", max_open=1)
    assert ds.names == ("small", "small_gop4") and len(ds) == 24
    assert ds.locate(0) == (0, 0) and ds.locate(13) == (1, 1) and ds.locate(-1) == (1, 11)
    assert ds.index("small_gop4", 1) == 13 and ds.index(0, -1) == 11
    loader = DataLoader(ds, batch_size=5, shuffle=True, num_workers=2, collate_fn=collate, timeout=WAIT_S)
    samples = _read_all(loader)
    seen = sorted((int(s["sequence"]), int(s["frame_index"])) for s in samples)
    assert seen == [ds.locate(i) for i in range(len(ds))]
    for s in samples:
        path = ds.sequences[int(s["sequence"])].sequence.path
        assert np.array_equal(s["left"].permute(1, 2, 0).numpy(), data.expected[path][int(s["frame_index"])][0])
    ds[0], ds[20]
    assert [d.is_open for d in ds.sequences] == [False, True], "max_open=1 closes the least recently read"


def test_span_batches_give_each_worker_its_own_contiguous_frames(data):
    ds = SequenceDataset(data.dataset / "sequences" / "small_gop4", views=("left",))
    sampler = SpanBatchSampler(ds, batch_size=4, workers=2)
    assert list(sampler) == [[0, 1, 2, 3], [6, 7, 8, 9], [4, 5], [10, 11]] and len(sampler) == 4
    loader = DataLoader(ds, batch_sampler=sampler, num_workers=2, collate_fn=collate, timeout=WAIT_S)
    batches = [batch["frame_index"].tolist() for batch in loader]
    assert batches == list(sampler), "batches come in the sampler's order"
    assert [list(b) for b in SpanBatchSampler(5, 8, 3)] == [[0], [1, 2], [3, 4]]
    with pytest.raises(DatasetError, match="workers must be an int >= 1"):
        SpanBatchSampler(ds, 4, 0)


def test_collate_keeps_what_differs_in_shape_as_lists(data):
    ds = DatasetOfSequences([data.report_seq, data.dataset / "sequences" / "small"], views=("left",))
    batch = collate([ds[0], ds[len(ds) - 1]])
    assert isinstance(batch["left"], list) and [tuple(x.shape) for x in batch["left"]] == [(3, 360, 640), (3, 180, 320)]
    assert batch["joints"].shape == (2, 7) and batch["sequence"].tolist() == [0, 1]
    assert batch["frame_index"].tolist() == [0, 11]
    with pytest.raises(DatasetError, match="different keys"):
        collate([ds[0], SequenceDataset(data.report_seq, views=())[0]])


def test_the_training_loop_of_the_docstring_runs(data):
    """The module docstring's example, on the dataset of this file (one epoch)."""
    dataset = DatasetOfSequences(data.dataset, views=("left",), channels="rgb", masks="{sequence}/masks")
    loader = DataLoader(
        dataset, batch_size=8, shuffle=True, num_workers=2, collate_fn=collate, persistent_workers=True, timeout=WAIT_S
    )
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Conv2d(3, 16, 3, padding=1), torch.nn.ReLU(), torch.nn.Conv2d(16, 1, 1))
    optimiser = torch.optim.AdamW(net.parameters(), lr=1e-3)
    before = [p.detach().clone() for p in net.parameters()]
    losses = []
    for batch in loader:
        logits = net(batch["left"].float() / 255)
        loss = torch.nn.functional.binary_cross_entropy_with_logits(logits, batch["mask_left"])
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        losses.append(loss.item())
    assert len(losses) == 3 and np.isfinite(losses).all()
    assert all(not torch.equal(a, b) for a, b in zip(before, net.parameters(), strict=True))


def test_bad_input_is_one_clear_error(data, tmp_path):
    with pytest.raises(DatasetError, match=r"no track 'nope'.*it has robust-full, robust-full-rev, truth"):
        SequenceDataset(data.report_seq, track="nope")
    ds = SequenceDataset(data.report_seq, views=())
    for bad in (8, -9):
        with pytest.raises(FrameIndexError, match=r"out of range: seq has 8 frames \(0\.\.7\)") as info:
            ds[bad]
        assert isinstance(info.value, RtdError) and isinstance(info.value, IndexError)
    with pytest.raises(FrameIndexError, match="must be an integer"):
        ds[1.5]
    assert [int(s["frame_index"]) for s in ds] == list(range(8)), "plain iteration ends at the last frame"
    assert int(ds[-1]["frame_index"]) == 7
    small = data.dataset / "sequences" / "small"
    with pytest.raises(DatasetError, match=r"no reference poses \(run rtd reference first"):
        SequenceDataset(small, reference=True)
    with pytest.raises(DatasetError, match=r"masks: .*not a folder of masks"):
        SequenceDataset(small, masks=small / "no-masks")
    with pytest.raises(DatasetError, match=r"the mask videos have 12 frames, the sequence has 8"):
        SequenceDataset(data.report_seq, masks=small / "masks")
    with pytest.raises(DatasetError, match="views must be some of left, right"):
        SequenceDataset(small, views=("middle",))
    with pytest.raises(DatasetError, match="channels must be one of bgr, rgb"):
        SequenceDataset(small, channels="yuv")
    with pytest.raises(DatasetError, match=r"only \{sequence\} and \{name\}"):
        SequenceDataset(small, masks="{seq}/masks")
    with pytest.raises(DatasetError, match="no sequences under sequences/"):
        (tmp_path / "sequences").mkdir()
        DatasetOfSequences(tmp_path)
    with pytest.raises(DatasetError, match="not a dataset folder"):
        DatasetOfSequences(small)
    with pytest.raises(DatasetError, match="two sequences of one name: small"):
        DatasetOfSequences([small, small])
    with pytest.raises(FrameIndexError, match="out of range: the dataset has 24 frames"):
        DatasetOfSequences(data.dataset, views=())[24]


def test_importing_the_package_does_not_import_torch():
    code = "import sys, robotrack_data, robotrack_data.sequence; assert 'torch' not in sys.modules, 'torch imported'"
    subprocess.run([sys.executable, "-c", code], check=True)
