"""robotrack_data.video: round trips, bit-exact lossless, frame-accurate random access, atomic writes, errors."""

from __future__ import annotations

import json
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np
import pytest

from robotrack_data.errors import RtdError
from robotrack_data.video import EncoderSettings, VideoError, VideoReader, VideoWriter, exact_fps, psnr


def rendered_frames(n: int, width: int, height: int, seed: int = 0) -> np.ndarray:
    """``(n, height, width, 3)`` uint8 BGR frames like rendered images: gradients, moving shapes, mild noise."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    base = np.stack([40 + 180 * xx / width, 50 + 150 * yy / height, 80 + 120 * (xx + yy) / (width + height)], -1)
    frames = np.empty((n, height, width, 3), np.uint8)
    for i in range(n):
        img = base.copy()
        cx = int(width * (0.2 + 0.6 * i / max(n - 1, 1)))
        cv2.circle(img, (cx, height // 2), height // 5, (60, 170, 90), -1, cv2.LINE_AA)
        x0 = width // 8 + i
        cv2.rectangle(img, (x0, height // 8), (x0 + width // 5, height // 8 + height // 4), (170, 90, 70), -1)
        img = cv2.GaussianBlur(img, (0, 0), 1.0)  # a lens: no perfectly sharp colour edges
        img += rng.normal(0.0, 1.0, img.shape).astype(np.float32)
        frames[i] = np.clip(img, 0, 255).astype(np.uint8)
    return frames


def write_video(path: Path, frames: np.ndarray, fps: float | Fraction = 10.0, settings: EncoderSettings | None = None):
    with VideoWriter(path, frames.shape[2], frames.shape[1], fps, settings) as writer:
        for i, frame in enumerate(frames):
            assert writer.write(frame) == i
    return writer.info


def decode_all(path: Path) -> list[np.ndarray]:
    with VideoReader(path) as video:
        return [frame for _, _, frame in video]


# -- round trips ----------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "settings",
    [
        EncoderSettings(),
        EncoderSettings(conversion="swscale"),
        EncoderSettings(conversion="opencv"),
        EncoderSettings(pix_fmt="yuv444p"),
    ],
    ids=["default", "swscale", "opencv", "yuv444p"],
)
def test_round_trip(tmp_path: Path, settings: EncoderSettings) -> None:
    frames = rendered_frames(20, 320, 180)
    info = write_video(tmp_path / "v.mp4", frames, settings=settings)
    assert (info.frames, info.width, info.height, info.fps) == (20, 320, 180, Fraction(10))
    assert info.bytes == (tmp_path / "v.mp4").stat().st_size > 0
    assert info.settings == settings.to_dict()
    json.dumps(info.to_dict())
    with VideoReader(tmp_path / "v.mp4") as video:
        assert (video.n_frames, len(video), video.width, video.height, video.fps) == (20, 20, 320, 180, Fraction(10))
        decoded = list(video)
    assert [i for i, _, _ in decoded] == list(range(20))
    assert [pts for _, pts, _ in decoded] == [video.pts_of(i) for i in range(20)]
    out = np.stack([f for _, _, f in decoded])
    assert out.shape == frames.shape and out.dtype == np.uint8
    assert psnr(frames, out) >= 40.0


def test_lossless_rgb_is_bit_exact_and_buffers_can_be_reused(tmp_path: Path) -> None:
    frames = rendered_frames(12, 160, 96, seed=1)
    frames[3] = np.random.default_rng(5).integers(0, 256, frames[3].shape, dtype=np.uint8)  # worst case
    settings = EncoderSettings.lossless_rgb()
    buffer = np.empty_like(frames[0])
    with VideoWriter(tmp_path / "l.mp4", 160, 96, 10, settings) as writer:
        for frame in frames:
            buffer[...] = frame  # the writer must not keep a reference to the caller's array
            writer.write(buffer)
    assert writer.info is not None and writer.info.settings["lossless"] is True
    assert writer.info.settings["options"] == {
        "preset": settings.preset,
        "qp": "0",
        "x264-params": "keyint=30:min-keyint=30:scenecut=0",
    }
    decoded = decode_all(tmp_path / "l.mp4")
    assert len(decoded) == 12
    for expected, got in zip(frames, decoded, strict=True):
        assert np.array_equal(expected, got)
    with VideoReader(tmp_path / "l.mp4") as video:
        assert np.array_equal(video.read(7), frames[7])


def test_non_contiguous_frames_are_accepted(tmp_path: Path) -> None:
    bgra = np.dstack([rendered_frames(1, 160, 96)[0], np.full((96, 160), 255, np.uint8)])
    write_video(tmp_path / "v.mp4", bgra[None, :, :, :3], settings=EncoderSettings.lossless_rgb())
    assert np.array_equal(decode_all(tmp_path / "v.mp4")[0], bgra[..., :3])


# -- random access --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def gop5_video(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[np.ndarray]]:
    """23 frames, a keyframe every 5 frames (0, 5, ..., 20), B-frames on (default preset)."""
    path = tmp_path_factory.mktemp("video") / "gop5.mp4"
    write_video(path, rendered_frames(23, 160, 96, seed=2), settings=EncoderSettings(gop=5))
    return path, decode_all(path)


def test_keyframes_every_gop(gop5_video: tuple[Path, list[np.ndarray]]) -> None:
    path, _ = gop5_video
    with av.open(str(path)) as container:
        keys = [i for i, frame in enumerate(container.decode(video=0)) if frame.key_frame]
    assert keys == [0, 5, 10, 15, 20]


def test_random_access_equals_sequential(gop5_video: tuple[Path, list[np.ndarray]]) -> None:
    path, sequential = gop5_video
    order = np.random.default_rng(0).permutation(23).tolist()
    order = [0, 22, 4, 5, 6, 9, 10, 11, 21, 20, 19, *order]  # ends and both sides of keyframes first
    with VideoReader(path) as video:
        for index in order:
            assert np.array_equal(video.read(index), sequential[index]), index
        many = video.read_many([3, 1, 3, 17])
        assert all(np.array_equal(a, sequential[i]) for i, a in zip([3, 1, 3, 17], many, strict=True))


def test_one_decoder_thread_decodes_the_same_frames(gop5_video: tuple[Path, list[np.ndarray]]) -> None:
    path, sequential = gop5_video
    with VideoReader(path, threads=1) as video:
        assert video.threads == 1
        assert all(np.array_equal(frame, sequential[i]) for i, _, frame in video)
        assert np.array_equal(video.read(7), sequential[7])
    for bad in (0, -1, 1.5, True):
        with pytest.raises(VideoError, match="decoder threads"):
            VideoReader(path, threads=bad)  # type: ignore[arg-type]


def test_forward_reads_do_not_seek(gop5_video: tuple[Path, list[np.ndarray]]) -> None:
    path, sequential = gop5_video
    with VideoReader(path) as video:
        video.read(7)
        assert video.seeks == 1
        for index in (8, 9, 9, 10, 11, 12):  # through the keyframe at 10 and on: decode forward
            assert np.array_equal(video.read(index), sequential[index])
        assert video.seeks == 1
        video.read(13)
        video.read(17)  # a keyframe (15) lies between: one seek
        assert video.seeks == 2
        video.read(3)  # backwards: one seek
        assert video.seeks == 3
        rest = list(video)  # from frame 0
        assert video.seeks == 4
        assert [i for i, _, _ in rest] == list(range(23))
        assert np.array_equal(video.read(22), sequential[22]) and video.seeks == 4  # the last frame is kept
        assert len(video.read_many(range(20, 23))) == 3 and video.seeks == 5  # one seek back, then forward


# -- timing ---------------------------------------------------------------------------------------------


def test_an_unclosed_reader_is_freed_without_the_garbage_collector(gop5_video: tuple[Path, list[np.ndarray]]) -> None:
    """No reference cycle: a reader dropped mid-decode is freed at once (a forked DataLoader worker whose
    collector finalised an inherited reader's decoder would wait for threads that did not survive the fork)."""
    import gc
    import weakref

    path, _ = gop5_video
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        reader = VideoReader(path)
        reader.read(3)
        reader.read(7)  # a seek and a forward decode: the frame generator is live
        ref = weakref.ref(reader)
        del reader
        assert ref() is None
    finally:
        if was_enabled:
            gc.enable()


@pytest.mark.parametrize(
    ("fps", "expected"),
    [(29.97, Fraction(2997, 100)), (Fraction(30000, 1001), Fraction(30000, 1001)), (10.0, Fraction(10))],
)
def test_fractional_fps_is_preserved(tmp_path: Path, fps: float | Fraction, expected: Fraction) -> None:
    info = write_video(tmp_path / "v.mp4", rendered_frames(9, 160, 96), fps=fps)
    assert info.fps == expected
    with VideoReader(tmp_path / "v.mp4") as video:
        assert video.fps == expected and video.n_frames == 9
        pts = [p for _, p, _ in video]
        assert [video.index_of(p) for p in pts] == list(range(9))
        seconds = [p * video.time_base for p in pts]
        assert seconds == [i / expected for i in range(9)]


def test_exact_fps() -> None:
    assert exact_fps(29.97) == Fraction(2997, 100)
    assert exact_fps(30000 / 1001) == Fraction(30000, 1001)
    assert exact_fps("15") == 15
    for bad in (0, -1.0, "fast", None):
        with pytest.raises(VideoError, match="fps must be"):
            exact_fps(bad)  # type: ignore[arg-type]


# -- errors and atomicity -------------------------------------------------------------------------------
def test_bad_frames_raise(tmp_path: Path) -> None:
    with VideoWriter(tmp_path / "v.mp4", 160, 96, 10) as writer:
        with pytest.raises(VideoError, match=r"\(96, 160, 3\) uint8 BGR array, got \(96, 160\) uint8"):
            writer.write(np.zeros((96, 160), np.uint8))
        with pytest.raises(VideoError, match=r"got \(96, 160, 3\) float32"):
            writer.write(np.zeros((96, 160, 3), np.float32))
        with pytest.raises(VideoError, match=r"got \(90, 160, 3\) uint8"):
            writer.write(np.zeros((90, 160, 3), np.uint8))
        with pytest.raises(VideoError, match="got list"):
            writer.write([[0]])  # type: ignore[arg-type]
        writer.write(np.zeros((96, 160, 3), np.uint8))
    with pytest.raises(VideoError, match="write\\(\\) after close\\(\\)"):
        writer.write(np.zeros((96, 160, 3), np.uint8))
    assert writer.close() is writer.info  # closing again is harmless


def test_bad_sizes_and_settings_raise(tmp_path: Path) -> None:
    with pytest.raises(VideoError, match="yuv420p needs an even width and height, got 161x96"):
        VideoWriter(tmp_path / "v.mp4", 161, 96, 10)
    with pytest.raises(VideoError, match="positive integers"):
        VideoWriter(tmp_path / "v.mp4", 0, 96, 10)
    VideoWriter(tmp_path / "odd.mp4", 161, 97, 10, EncoderSettings.lossless_rgb()).abort()  # RGB has no subsampling
    with pytest.raises(VideoError, match="lossless=True does not match"):
        EncoderSettings(lossless=True)
    with pytest.raises(VideoError, match="lossless=False does not match"):
        EncoderSettings(codec="libx264rgb", pix_fmt="bgr24", crf=None, qp=0)
    with pytest.raises(VideoError, match="unknown x264 preset 'warp'"):
        EncoderSettings(preset="warp")
    with pytest.raises(VideoError, match="exactly one of crf and qp"):
        EncoderSettings(qp=20)
    with pytest.raises(VideoError, match="cannot encode pix_fmt 'bgr24'"):
        EncoderSettings(pix_fmt="bgr24")
    with pytest.raises(VideoError, match="gop"):
        EncoderSettings(gop=0)
    with pytest.raises(VideoError, match="conversion 'opencv' only makes yuv420p"):
        EncoderSettings(pix_fmt="yuv444p", conversion="opencv")
    with pytest.raises(VideoError, match="conversion must be one of"):
        EncoderSettings(conversion="numpy")
    assert issubclass(VideoError, RtdError)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("error", [RuntimeError, KeyboardInterrupt])
def test_killed_write_leaves_no_file(tmp_path: Path, error: type[BaseException]) -> None:
    frames = rendered_frames(3, 160, 96)
    with pytest.raises(error), VideoWriter(tmp_path / "v.mp4", 160, 96, 10) as writer:
        writer.write(frames[0])
        assert [p.name.endswith(".partial") for p in tmp_path.iterdir()] == [True]
        raise error("killed")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(VideoError, match="aborted"):
        writer.close()


def test_empty_and_aborted_videos_leave_nothing(tmp_path: Path) -> None:
    with pytest.raises(VideoError, match="no frames were written"), VideoWriter(tmp_path / "v.mp4", 160, 96, 10):
        pass
    with VideoWriter(tmp_path / "v.mp4", 160, 96, 10) as writer:
        writer.write(rendered_frames(1, 160, 96)[0])
        writer.abort()
    assert writer.info is None
    assert list(tmp_path.iterdir()) == []


def test_existing_output_is_replaced_only_on_success(tmp_path: Path) -> None:
    path = tmp_path / "v.mp4"
    path.write_bytes(b"old")
    with pytest.raises(RuntimeError), VideoWriter(path, 160, 96, 10) as writer:
        writer.write(rendered_frames(1, 160, 96)[0])
        raise RuntimeError
    assert path.read_bytes() == b"old"
    write_video(path, rendered_frames(2, 160, 96))
    assert VideoReader(path).n_frames == 2


def test_reader_errors(tmp_path: Path, gop5_video: tuple[Path, list[np.ndarray]]) -> None:
    with pytest.raises(VideoError, match="does not exist"):
        VideoReader(tmp_path / "missing.mp4")
    (tmp_path / "notes.mp4").write_text("not a video\n" * 100)
    with pytest.raises(VideoError, match=r"cannot open .* as a video"):
        VideoReader(tmp_path / "notes.mp4")
    with VideoReader(gop5_video[0]) as video:
        for bad in (-1, 23, 1.5):
            with pytest.raises(VideoError, match="out of range"):
                video.read(bad)  # type: ignore[arg-type]
        with pytest.raises(VideoError, match="out of range"):
            video.read_many([0, 99])
    with pytest.raises(VideoError, match="is closed"):
        video.read(0)


def test_truncated_file_raises(tmp_path: Path, gop5_video: tuple[Path, list[np.ndarray]]) -> None:
    data = gop5_video[0].read_bytes()
    (tmp_path / "cut.mp4").write_bytes(data[: len(data) // 2])  # the index (moov) is at the end: lost
    with pytest.raises(VideoError, match="truncated"):
        VideoReader(tmp_path / "cut.mp4")
    # an index at the front (faststart) survives the cut: the missing frames are noticed from it
    with av.open(str(tmp_path / "fast.mp4"), "w", options={"movflags": "faststart"}) as container:
        stream = container.add_stream("libx264", rate=10, options={"preset": "ultrafast"})
        stream.width, stream.height, stream.pix_fmt = 160, 96, "yuv420p"
        for i, frame in enumerate(rendered_frames(10, 160, 96)):
            vframe = av.VideoFrame.from_ndarray(frame, format="bgr24")
            vframe.pts = i
            container.mux(stream.encode(vframe))
        container.mux(stream.encode(None))
    data = (tmp_path / "fast.mp4").read_bytes()
    (tmp_path / "fastcut.mp4").write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(VideoError, match="truncated"):
        VideoReader(tmp_path / "fastcut.mp4")


def test_frame_count_without_header_is_counted(tmp_path: Path) -> None:
    """A Matroska file has no frame count in its header and indexes only keyframes: packets are counted."""
    frames = rendered_frames(14, 160, 96, seed=4)
    with av.open(str(tmp_path / "v.mkv"), "w") as container:
        stream = container.add_stream("libx264rgb", rate=10, options={"qp": "0", "x264-params": "keyint=4"})
        stream.width, stream.height, stream.pix_fmt = 160, 96, "bgr24"
        for i, frame in enumerate(frames):
            vframe = av.VideoFrame.from_ndarray(frame, format="bgr24")
            vframe.pts = i
            container.mux(stream.encode(vframe))
        container.mux(stream.encode(None))
    with VideoReader(tmp_path / "v.mkv") as video:
        assert video.n_frames == 14
        for index in (13, 0, 6, 5, 7, 2):
            assert np.array_equal(video.read(index), frames[index]), index


def test_seek_that_lands_after_the_target_is_retried(gop5_video: tuple[Path, list[np.ndarray]]) -> None:
    """A demuxer whose seek lands on a later keyframe (e.g. one that seeks by decode time) is corrected."""
    path, sequential = gop5_video

    class LateSeeks:
        def __init__(self, container: av.container.InputContainer, shift: int) -> None:
            self._container, self._shift = container, shift

        def seek(self, offset: int, **kwargs: object) -> None:
            self._container.seek(offset + self._shift, **kwargs)

        def __getattr__(self, name: str) -> object:
            return getattr(self._container, name)

    with VideoReader(path) as video:
        video._container = LateSeeks(video._container, shift=video.pts_of(3))  # type: ignore[assignment]
        for index in (4, 13, 9, 0, 22):
            assert np.array_equal(video.read(index), sequential[index]), index


def test_background_writer_matches_and_propagates_errors(tmp_path):
    from robotrack_data.video import BackgroundWriter

    rng = np.random.default_rng(7)
    frames = [rng.integers(0, 255, (48, 64, 3), dtype=np.uint8) for _ in range(8)]
    with VideoWriter(tmp_path / "plain.mp4", 64, 48, 10) as plain:
        for f in frames:
            plain.write(f)
    with BackgroundWriter(VideoWriter(tmp_path / "bg.mp4", 64, 48, 10)) as bg:
        assert [bg.write(f) for f in frames] == list(range(8))
    with VideoReader(tmp_path / "plain.mp4") as a, VideoReader(tmp_path / "bg.mp4") as b:
        for (_, _, fa), (_, _, fb) in zip(a, b, strict=True):
            assert np.array_equal(fa, fb)
    bad = BackgroundWriter(VideoWriter(tmp_path / "bad.mp4", 64, 48, 10))
    bad.write(np.zeros((10, 10, 3), np.uint8))  # wrong size: fails in the worker
    with pytest.raises(VideoError):
        for _ in range(5):
            bad.write(frames[0])
        bad.close()
    bad.abort()
    assert not (tmp_path / "bad.mp4").exists()
