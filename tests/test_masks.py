"""Mask sources: PNG folders and lossless mask videos read back the same probabilities."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from robotrack_data.masks import MaskError, PngMasks, VideoMasks, open_masks
from robotrack_data.video import EncoderSettings, VideoWriter


def _probabilities(n: int, h: int = 36, w: int = 64) -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.integers(0, 256, size=(n, 2, h, w), dtype=np.uint8)


def _write_pngs(root, probs):
    for v, view in enumerate(("left", "right")):
        (root / view).mkdir(parents=True)
        for i, p in enumerate(probs[:, v]):
            cv2.imwrite(str(root / view / f"{i:06d}.png"), p)


def _write_videos(root, probs):
    root.mkdir(parents=True)
    for v, view in enumerate(("left", "right")):
        with VideoWriter(root / f"{view}.mp4", probs.shape[3], probs.shape[2], 10, EncoderSettings.lossless_rgb()) as w:
            for p in probs[:, v]:
                w.write(np.repeat(p[:, :, None], 3, axis=2))


@pytest.mark.parametrize("layout", ["png", "video"])
def test_masks_round_trip_exactly(tmp_path, layout):
    probs = _probabilities(5)
    (_write_pngs if layout == "png" else _write_videos)(tmp_path / "m", probs)
    source = open_masks(tmp_path / "m")
    assert isinstance(source, PngMasks if layout == "png" else VideoMasks)
    assert source.size() == (64, 36)
    for i in (3, 0, 4):  # random access
        for v, view in enumerate(("left", "right")):
            np.testing.assert_array_equal(source.read(view, i), probs[i, v] / 255.0)
    half = source.read("left", 2, (32, 18))
    assert half.shape == (18, 32) and half.min() >= 0.0 and half.max() <= 1.0
    with pytest.raises(MaskError, match="unknown view"):
        source.read("centre", 0)
    with pytest.raises(MaskError, match="5" if layout == "video" else "missing or unreadable"):
        source.read("left", 5)
    source.close()


def test_bad_mask_folders_are_named(tmp_path):
    with pytest.raises(MaskError, match="not a folder"):
        open_masks(tmp_path / "nope")
    (tmp_path / "m").mkdir()
    with pytest.raises(MaskError, match="expected mask folders left/"):
        open_masks(tmp_path / "m")
    probs = _probabilities(3)
    _write_videos(tmp_path / "v", probs)
    (tmp_path / "v" / "right.mp4").write_bytes(b"not a video")
    with pytest.raises(MaskError, match="cannot open mask video"):
        open_masks(tmp_path / "v")
