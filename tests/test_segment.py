"""Segmentation back ends on a small synthetic sequence, and ``rtd segment``'s lossless mask videos."""

from __future__ import annotations

import hashlib
import json

import cv2
import numpy as np
import pytest
import torch
from click.testing import CliRunner

from robotrack_data.cli.main import cli
from robotrack_data.errors import OutputExistsError
from robotrack_data.ingest import ingest_bag
from robotrack_data.masks import open_masks
from robotrack_data.sequence import Sequence
from robotrack_data.synth import SynthConfig, synthesize
from tracking.segment import SegmentError, index_frame, make_segmenter, parse_options, segment_sequence
from tracking.segment.base import AsyncSegmenter, is_asynchronous
from tracking.segment.network import NetworkSettings, postprocess, preprocess

W, H = 320, 180
#: mean IoU of the color segmenter against the exact silhouettes on this sequence (measured 0.73)
COLOR_IOU_MIN = 0.65


@pytest.fixture(scope="module")
def synth_seq(tmp_path_factory):
    """8 stereo frames at 320x180 (seed 1), synthesised and ingested: (raw folder, sequence)."""
    root = tmp_path_factory.mktemp("segment")
    raw = root / "raw"
    synthesize(raw, SynthConfig(frames=8, width=W, height=H, seed=1))
    ingest_bag(raw / "raw", root / "seq")
    return raw, Sequence.open(root / "seq")


class TinyNet(torch.nn.Module):
    """Two convolutions, deterministic weights: a stand-in for the roboreg real-time model."""

    def __init__(self, out_channels: int = 1) -> None:
        super().__init__()
        g = torch.Generator().manual_seed(0)
        self.a = torch.nn.Conv2d(3, 4, 3, padding=1)
        self.b = torch.nn.Conv2d(4, out_channels, 3, padding=1)
        with torch.no_grad():
            for p in self.parameters():
                p.copy_(torch.randn(p.shape, generator=g) * 0.5)

    def forward(self, x):
        return self.b(torch.relu(self.a(x)))


class Linear1x1(torch.nn.Module):
    """logit = w . rgb + b per pixel: its probabilities can be computed independently."""

    def __init__(self) -> None:
        super().__init__()
        self.conv = torch.nn.Conv2d(3, 1, 1)
        with torch.no_grad():
            self.conv.weight.copy_(torch.tensor([4.0, -2.0, 1.0]).view(1, 3, 1, 1))
            self.conv.bias.fill_(-1.5)

    def forward(self, x):
        return self.conv(x)


def _torchscript(module, path):
    torch.jit.script(module.eval()).save(str(path))
    return path


def _onnx(module, path, size=(H, W)):
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnx")
    torch.onnx.export(
        module.eval(), (torch.zeros(2, 3, *size),), str(path), dynamo=False, input_names=["images"], output_names=["y"]
    )
    return path


def test_specs_and_options_are_checked(tmp_path):
    with pytest.raises(SegmentError, match="unknown segmenter 'magic'; available: color, masks, onnx, torchscript"):
        make_segmenter("magic:x")
    with pytest.raises(SegmentError, match="empty segmenter spec"):
        make_segmenter("")
    with pytest.raises(SegmentError, match="torchscript needs a model file"):
        make_segmenter("torchscript")
    with pytest.raises(SegmentError, match="no such TorchScript model file"):
        make_segmenter(f"torchscript:{tmp_path / 'none.pt'}")
    with pytest.raises(SegmentError, match="color takes no argument"):
        make_segmenter("color:big")
    with pytest.raises(SegmentError, match="has no option"):
        make_segmenter("color", hue=3)
    with pytest.raises(SegmentError, match="not KEY=VALUE"):
        parse_options(["size"])
    with pytest.raises(SegmentError, match="not a folder of masks"):
        make_segmenter(f"masks:{tmp_path / 'none'}")
    model = _torchscript(TinyNet(), tmp_path / "m.pt")
    with pytest.raises(SegmentError, match="size='big' is not HxW"):
        make_segmenter(f"torchscript:{model}", size="big")
    with pytest.raises(SegmentError, match="aspect='crop'"):
        make_segmenter(f"torchscript:{model}", aspect="crop")
    with pytest.raises(SegmentError, match="fp16 and cuda_graph need device=cuda"):
        make_segmenter(f"torchscript:{model}", device="cpu", fp16="1")


def test_bad_model_files_give_clear_errors(tmp_path):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a model at all")
    with pytest.raises(SegmentError, match="not a loadable TorchScript model"):
        make_segmenter(f"torchscript:{junk}")
    wrong = _torchscript(TinyNet(out_channels=3), tmp_path / "three.pt")
    with pytest.raises(SegmentError, match=r"returned shape \(2, 3, 576, 960\); expected \(2, 1, h, w\)"):
        make_segmenter(f"torchscript:{wrong}")
    pytest.importorskip("onnxruntime")
    bad_onnx = tmp_path / "junk.onnx"
    bad_onnx.write_bytes(b"\x08\x01garbage")
    with pytest.raises(SegmentError, match="not a loadable ONNX model"):
        make_segmenter(f"onnx:{bad_onnx}")


def test_color_segmenter_matches_the_synthetic_silhouettes(synth_seq):
    raw, seq = synth_seq
    seg = make_segmenter("color")
    assert seg.output_size((W, H)) == (W, H) and seg.needs_images
    ious = []
    for frame in seq.frames():
        for view, prob in zip(("left", "right"), seg.segment(frame), strict=True):
            assert prob.shape == (H, W) and prob.dtype == np.uint8 and set(np.unique(prob)) <= {0, 255}
            sil = cv2.imread(str(raw / "silhouettes" / view / f"{frame.frame_index:06d}.png"), cv2.IMREAD_UNCHANGED)
            robot, truth = prob > 127, sil > 0
            ious.append(np.count_nonzero(robot & truth) / np.count_nonzero(robot | truth))
    assert np.mean(ious) >= COLOR_IOU_MIN, f"IoU per view: {np.round(ious, 3)}"
    assert min(ious) > 0.4


def test_async_segmenter_protocol(tmp_path):
    """TorchScript segmenters can submit a frame and return (AsyncSegmenter), asynchronously only on CUDA; the
    colour baseline cannot; the tracking pipeline overlaps segmentation only where is_asynchronous says so."""
    ts = make_segmenter(f"torchscript:{_torchscript(Linear1x1(), tmp_path / 'lin.pt')}", size=f"{H}x{W}", device="cpu")
    color = make_segmenter("color")
    assert isinstance(ts, AsyncSegmenter) and not is_asynchronous(ts)
    assert not isinstance(color, AsyncSegmenter) and not is_asynchronous(color)
    ts.asynchronous = True  # as on CUDA
    assert is_asynchronous(ts)


def test_network_pre_and_post_processing_are_exact(synth_seq, tmp_path):
    """A 1x1 'network' at the image size: probabilities must equal sigmoid(w . rgb / 255 + b) per pixel."""
    _, seq = synth_seq
    frame = seq.frame(2)
    model = _torchscript(Linear1x1(), tmp_path / "lin.pt")
    seg = make_segmenter(f"torchscript:{model}", size=f"{H}x{W}")
    assert seg.output_size((W, H)) == (W, H) and not seg.asynchronous
    left, right = seg.segment(frame)
    for img, got in ((frame.left, left), (frame.right, right)):
        rgb = img[:, :, ::-1].astype(np.float64) / 255.0
        expected = 1 / (1 + np.exp(-(rgb @ np.array([4.0, -2.0, 1.0]) - 1.5)))
        assert np.abs(got.astype(int) - np.rint(expected * 255)).max() <= 1
    snapped = make_segmenter(f"torchscript:{model}", size=f"{H}x{W}", snap="0.5").segment(frame)[0]
    assert np.all(snapped[left >= 128] == 255) and np.array_equal(snapped[left < 127], left[left < 127])
    # default size 576x960: the output is the image size (never enlarged); a 1080p image gives 960x540
    default = make_segmenter(f"torchscript:{model}")
    assert default.output_size((W, H)) == (W, H) and default.output_size((1920, 1080)) == (960, 540)
    assert default.segment(frame)[0].shape == (H, W)
    # letterbox: a 16:9 image in a square input, the padding cropped away again
    pad = NetworkSettings(height=256, width=256, aspect="pad")
    batch = preprocess(frame, pad)
    assert batch.shape == (2, 3, 256, 256) and np.all(batch[:, :, 144:, :] == 0) and batch[:, :, :144].max() > 0
    out = postprocess(np.zeros((2, 1, 256, 256), np.float32), pad, (W, H), "t")
    assert out[0].shape == (144, 256) and np.all(out[0] == 128), "the fitted size, the padding cropped"
    imagenet = preprocess(frame, NetworkSettings(height=H, width=W, normalise="imagenet"))
    assert abs(float(imagenet.mean())) < 2.5 and imagenet.min() < 0


def test_torchscript_and_onnx_agree(synth_seq, tmp_path):
    _, seq = synth_seq
    frame = seq.frame(5)
    net = TinyNet()
    ts = make_segmenter(f"torchscript:{_torchscript(net, tmp_path / 'tiny.pt')}", size=f"{H}x{W}")
    ox = make_segmenter(f"onnx:{_onnx(net, tmp_path / 'tiny.onnx')}", threads="1")
    assert ox.settings.height == H and ox.settings.width == W, "a static ONNX input decides the size"
    a, b = ts.segment(frame), ox.segment(frame)
    for x, y in zip(a, b, strict=True):
        assert x.shape == (H, W) and x.dtype == np.uint8
        assert np.abs(x.astype(int) - y.astype(int)).max() <= 1
        assert 0 < x.mean() < 255 and x.std() > 1, "a real, varying output"
    assert not np.array_equal(a[0], a[1]), "left and right are segmented separately"
    info = ox.describe()
    assert (
        info["backend"] == "onnx"
        and info["model_sha256"] == hashlib.sha256((tmp_path / "tiny.onnx").read_bytes()).hexdigest()
    )
    assert ts.describe()["settings"]["height"] == H and ts.describe()["device"] == "cpu"


def test_masks_segmenter_reads_stored_probabilities(synth_seq):
    raw, _ = synth_seq
    seg = make_segmenter(f"masks:{raw / 'masks'}")
    assert not seg.needs_images and seg.output_size((1920, 1080)) == (W, H)
    left, right = seg.segment(index_frame(3))
    np.testing.assert_array_equal(left, cv2.imread(str(raw / "masks/left/000003.png"), cv2.IMREAD_GRAYSCALE))
    np.testing.assert_array_equal(right, cv2.imread(str(raw / "masks/right/000003.png"), cv2.IMREAD_GRAYSCALE))
    with pytest.raises(SegmentError, match="missing or unreadable mask"):
        seg.segment(index_frame(99))


def test_segment_writes_bit_exact_mask_videos(synth_seq, tmp_path):
    _, seq = synth_seq
    model = _torchscript(TinyNet(), tmp_path / "tiny.pt")
    seg = make_segmenter(f"torchscript:{model}", size="144x256")
    assert seg.output_size((W, H)) == (256, 144)
    out = tmp_path / "masks"
    done = []
    result = segment_sequence(seq, seg, out=out, progress=lambda k, n: done.append((k, n)))
    assert result.n_frames == len(seq) == 8 and result.size == (256, 144) and done[-1] == (8, 8)
    source = open_masks(out)
    assert source.size() == (256, 144)
    for frame in seq.frames():
        left, right = seg.segment(frame)
        np.testing.assert_array_equal(source.load("left", frame.frame_index), left)
        np.testing.assert_array_equal(source.load("right", frame.frame_index), right)
    source.close()
    meta = json.loads((out / "meta.json").read_text())
    assert meta["segmenter"]["model_sha256"] == hashlib.sha256(model.read_bytes()).hexdigest()
    assert meta["frames"] == 8 and meta["size"] == [256, 144] and meta["videos"]["left"]["settings"]["qp"] == 0
    assert meta["timings"]["segment_ms_mean"] > 0
    with pytest.raises(OutputExistsError, match="force=True"):
        segment_sequence(seq, seg, out=out)


def test_cli_segment_and_help(synth_seq, tmp_path):
    raw, seq = synth_seq
    runner = CliRunner()
    help_text = runner.invoke(cli, ["segment", "--help"]).output
    assert "RUNS CODE" in help_text and "no code" in help_text
    res = runner.invoke(cli, ["segment", str(seq.path), "--segmenter", "nope"])
    assert res.exit_code == 1 and "error: unknown segmenter 'nope'" in res.output
    res = runner.invoke(
        cli, ["segment", str(seq.path), "--segmenter", f"masks:{raw / 'masks'}", "--out", str(tmp_path / "m")]
    )
    assert res.exit_code == 0, res.output
    assert "8 stereo frames at 320x180" in res.output
    source = open_masks(tmp_path / "m")
    np.testing.assert_array_equal(
        source.load("right", 7), cv2.imread(str(raw / "masks/right/000007.png"), cv2.IMREAD_GRAYSCALE)
    )
    source.close()
