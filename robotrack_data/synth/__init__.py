"""Synthetic ROS 2 recordings with exact ground truth (``rtd synth``)."""

from robotrack_data.synth.bag import Topics
from robotrack_data.synth.config import SynthConfig
from robotrack_data.synth.generate import SynthResult, T_ee_tag_for, synthesize
from robotrack_data.synth.motion import MOTION_PRESETS, MotionProfile
from robotrack_data.synth.noise import MASK_PRESETS, MaskNoise, SensorNoise, mask_preset
from robotrack_data.synth.tag import TagSpec, tag_object_points

__all__ = [
    "MASK_PRESETS",
    "MOTION_PRESETS",
    "MaskNoise",
    "MotionProfile",
    "SensorNoise",
    "SynthConfig",
    "SynthResult",
    "T_ee_tag_for",
    "TagSpec",
    "Topics",
    "mask_preset",
    "synthesize",
    "tag_object_points",
]
