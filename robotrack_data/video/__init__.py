"""H.264 videos of the dataset: encoder settings, a streaming atomic writer, a frame-accurate reader.

Frames are ``(H, W, 3)`` uint8 BGR arrays everywhere (OpenCV's order); frame ``i`` has pts ``i`` in the time
base ``1 / fps``. See :mod:`robotrack_data.video.settings` for the default encoder settings and why.
"""

from robotrack_data.video.background import BackgroundWriter
from robotrack_data.video.errors import VideoError
from robotrack_data.video.quality import mse, psnr, psnr_from_mse
from robotrack_data.video.reader import VideoReader
from robotrack_data.video.settings import DEFAULT_PRESET, PRESETS, EncoderSettings
from robotrack_data.video.writer import VideoInfo, VideoWriter, exact_fps

__all__ = [
    "DEFAULT_PRESET",
    "PRESETS",
    "BackgroundWriter",
    "EncoderSettings",
    "VideoError",
    "VideoInfo",
    "VideoReader",
    "VideoWriter",
    "exact_fps",
    "mse",
    "psnr",
    "psnr_from_mse",
]
