"""H.264 encoder settings of the dataset videos (every value is recorded in meta.json via ``to_dict``).

Default preset ``veryfast``, chosen by ``bench/video_presets.py`` (results in
``bench/results/video_presets.json``) with the rule "the smallest files among the presets that encode 1080p
at >= 15 frames/s with PSNR >= 40 dB on the project's 2 CPU cores". On 24 rendered 1080p frames at 10 fps,
crf 17, yuv420p, best of 3 on a shared machine: ultrafast 88 frames/s, 44.3 dB, 291 kB/frame; superfast 28,
44.7 dB, 368 kB/frame; veryfast 19, 43.5 dB, 143 kB/frame; faster 13, 43.5 dB, 135 kB/frame; fast 10; medium
7. At crf 17 x264's presets switch rate-control features (mb-tree, adaptive quantisation), so the same crf
buys a different rate with each preset: veryfast's files are 2.6x smaller than superfast's for 1.2 dB.

Default conversion ``swscale`` (area chroma filter, accurate rounding): end to end at the default preset it
encoded at least as fast as OpenCV's ``COLOR_BGR2YUV_I420`` (26.6 vs 24.8 frames/s; within 5 % in the earlier
run) and faster than a bare PyAV loop that hands ``bgr24`` frames to the encoder (20.7), with 0.8 dB and
1.9 dB higher PSNR respectively at about the same size.

Keyframes come every ``gop`` frames exactly (``keyint = min-keyint = gop``, ``scenecut = 0``, closed GOPs),
so that random access never decodes more than ``gop`` frames after a seek. (x264 clamps min-keyint to
``gop // 2 + 1``; without scene cuts that bound is never used. x264 threads: 0 = 1.5 x cores.)

Colour: ``yuv420p`` videos are converted from BGR with the BT.601 matrix in limited ("tv") range and tagged
so (``colormatrix=smpte170m``, ``range=tv``); :class:`~robotrack_data.video.VideoReader` converts back with
the same matrix. ``yuv420p`` is never lossless (chroma is subsampled 2x2); for bit-exact frames use
:meth:`EncoderSettings.lossless_rgb` (``libx264rgb``, ``qp 0``, ``bgr24``: no colour conversion at all).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from robotrack_data.video.errors import VideoError

DEFAULT_PRESET = "veryfast"
PRESETS = ("ultrafast", "superfast", "veryfast", "faster", "fast", "medium", "slow", "slower", "veryslow")
PIX_FMTS = {"libx264": ("yuv420p", "yuv444p"), "libx264rgb": ("bgr24",)}
THREAD_TYPES = ("frame", "slice")
CONTAINER = "mp4"
COLOR_MATRIX = "smpte170m"  # BT.601, the matrix of swscale's and OpenCV's default BGR <-> YUV conversion
COLOR_RANGE = "tv"  # limited range: Y in [16, 235]
#: How the writer turns BGR frames into YUV (both BT.601 tv range), recorded in ``to_dict``.
CONVERSIONS = {
    "swscale": "swscale bgr24->{pix_fmt}, area|accurate_rnd, bt601 tv range",
    "opencv": "cv2.cvtColor COLOR_BGR2YUV_I420 (bt601 tv range)",
}
DEFAULT_CONVERSION = "swscale"


@dataclass(frozen=True)
class EncoderSettings:
    """How frames are encoded.

    Attributes:
        codec: ``"libx264"`` (YUV) or ``"libx264rgb"`` (RGB planes, for lossless).
        crf: constant rate factor (0–51, lower is better); exclusive with ``qp``.
        qp: constant quantiser (0–51, 0 is lossless); exclusive with ``crf``.
        preset: x264 speed/compression preset.
        pix_fmt: encoded pixel format: ``yuv420p``/``yuv444p`` for libx264, ``bgr24`` for libx264rgb.
        gop: keyframe interval in frames (fixed; no scene-cut keyframes).
        threads: encoder threads, 0 = x264's automatic choice (1.5 x cores).
        thread_type: ``"frame"`` (x264's default frame threads) or ``"slice"`` (sliced threads).
        conversion: BGR -> YUV conversion: ``"swscale"`` (area chroma filter, accurate rounding) or
            ``"opencv"`` (``cv2.cvtColor``, yuv420p only); unused for RGB codecs.
        lossless: the decoded frames are bit-exact; must agree with the other fields
            (only ``lossless_rgb()``-style settings are lossless).
    """

    codec: str = "libx264"
    crf: int | None = 17
    qp: int | None = None
    preset: str = DEFAULT_PRESET
    pix_fmt: str = "yuv420p"
    gop: int = 30
    threads: int = 0
    thread_type: str = "frame"
    conversion: str = DEFAULT_CONVERSION
    lossless: bool = False

    def __post_init__(self) -> None:
        if self.codec not in PIX_FMTS:
            raise VideoError(f"unknown codec {self.codec!r}; use one of {sorted(PIX_FMTS)}")
        if self.pix_fmt not in PIX_FMTS[self.codec]:
            raise VideoError(f"{self.codec} cannot encode pix_fmt {self.pix_fmt!r}; use one of {PIX_FMTS[self.codec]}")
        if (self.crf is None) == (self.qp is None):
            raise VideoError(f"set exactly one of crf and qp, got crf={self.crf} qp={self.qp}")
        for name in ("crf", "qp"):
            value = getattr(self, name)
            if value is not None and not (isinstance(value, int) and 0 <= value <= 51):
                raise VideoError(f"{name} must be an integer in [0, 51], got {value!r}")
        if self.preset not in PRESETS:
            raise VideoError(f"unknown x264 preset {self.preset!r}; use one of {', '.join(PRESETS)}")
        if not (isinstance(self.gop, int) and self.gop >= 1):
            raise VideoError(f"gop (keyframe interval) must be a positive number of frames, got {self.gop!r}")
        if not (isinstance(self.threads, int) and self.threads >= 0):
            raise VideoError(f"threads must be 0 (automatic) or positive, got {self.threads!r}")
        if self.thread_type not in THREAD_TYPES:
            raise VideoError(f"thread_type must be one of {THREAD_TYPES}, got {self.thread_type!r}")
        if self.conversion not in CONVERSIONS:
            raise VideoError(f"conversion must be one of {sorted(CONVERSIONS)}, got {self.conversion!r}")
        if self.conversion == "opencv" and self.pix_fmt != "yuv420p":
            raise VideoError(f"conversion 'opencv' only makes yuv420p, not {self.pix_fmt}; use 'swscale'")
        exact = self.codec == "libx264rgb" and self.pix_fmt == "bgr24" and self.qp == 0
        if self.lossless != exact:
            raise VideoError(
                f"lossless={self.lossless} does not match the settings: bit-exact video needs codec libx264rgb, "
                "pix_fmt bgr24 and qp 0 (use EncoderSettings.lossless_rgb())"
            )

    @classmethod
    def lossless_rgb(cls, *, preset: str = DEFAULT_PRESET, gop: int = 30, threads: int = 0) -> EncoderSettings:
        """Bit-exact settings: ``libx264rgb``, ``qp 0``, ``bgr24`` (decoded frames equal the written ones)."""
        return cls(
            codec="libx264rgb", crf=None, qp=0, preset=preset, pix_fmt="bgr24", gop=gop, threads=threads, lossless=True
        )

    @property
    def is_yuv(self) -> bool:
        """Whether frames are converted from BGR to YUV before encoding."""
        return self.pix_fmt.startswith("yuv")

    def codec_options(self) -> dict[str, str]:
        """The private options passed to the encoder (FFmpeg's libx264 wrapper), exactly."""
        options = {"preset": self.preset}
        if self.crf is not None:
            options["crf"] = str(self.crf)
        else:
            options["qp"] = str(self.qp)
        params = f"keyint={self.gop}:min-keyint={self.gop}:scenecut=0"
        if self.is_yuv:
            params += f":colormatrix={COLOR_MATRIX}:range={COLOR_RANGE}"
        options["x264-params"] = params
        return options

    def to_dict(self) -> dict[str, Any]:
        """Every setting that reaches the encoder, for meta.json (JSON-serialisable)."""
        return {
            "container": CONTAINER,
            "codec": self.codec,
            "preset": self.preset,
            "crf": self.crf,
            "qp": self.qp,
            "pix_fmt": self.pix_fmt,
            "gop": self.gop,
            "scenecut": False,
            "threads": self.threads,
            "thread_type": self.thread_type,
            "lossless": self.lossless,
            "options": self.codec_options(),
            "color_matrix": COLOR_MATRIX if self.is_yuv else "rgb",
            "color_range": COLOR_RANGE if self.is_yuv else "pc",
            "conversion": CONVERSIONS[self.conversion].format(pix_fmt=self.pix_fmt) if self.is_yuv else "none (bgr24)",
        }
