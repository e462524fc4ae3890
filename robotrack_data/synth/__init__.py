"""Synthetic ROS 2 recordings with exact ground truth (``rtd synth``)."""

from robotrack_data.synth.bag import Topics
from robotrack_data.synth.config import SynthConfig
from robotrack_data.synth.generate import SynthResult, T_ee_tag_for, synthesize
from robotrack_data.synth.noise import MaskNoise, SensorNoise
from robotrack_data.synth.tag import TagSpec, tag_object_points

__all__ = [
    "MaskNoise",
    "SensorNoise",
    "SynthConfig",
    "SynthResult",
    "T_ee_tag_for",
    "TagSpec",
    "Topics",
    "synthesize",
    "tag_object_points",
]
