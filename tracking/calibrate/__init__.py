"""``rtd calibrate``: static camera-to-robot registration from depth and segmentation masks.

A global start (centroid alignment over a set of rotations) and Huber point-to-plane ICP on SE(3) against the
posed robot meshes, jointly over one or more joint configurations (Hydra-style), give ``T_cam_base`` from
the depth of the segmented robot; stereo differentiable rendering (wide-basin distance loss with a plateau
schedule, then Tversky polishing) refines it against the masks of both views. The frames are first checked
to show a still camera and robot base (:mod:`tracking.calibrate.stillness`).
"""

from tracking.calibrate.depth import backproject, decode_depth, read_depth_frames, robot_pixels, stereo_depth
from tracking.calibrate.errors import CalibrationError
from tracking.calibrate.global_init import GlobalOptions, GlobalResult, candidate_rotations, global_start
from tracking.calibrate.icp import (
    IcpOptions,
    IcpResult,
    ModelSurface,
    Observation,
    icp,
    inlier_matches,
    sample_surface,
)
from tracking.calibrate.refine import DepthTerm, RefineFrame, RefineOptions, RefineResult, refine
from tracking.calibrate.stage import (
    CalibrationConfig,
    CalibrationResult,
    calibrate_sequence,
    calibration_document,
    resolve_frames,
    write_calibration,
)
from tracking.calibrate.stillness import Stillness, check_stillness

__all__ = [
    "CalibrationConfig",
    "CalibrationError",
    "CalibrationResult",
    "DepthTerm",
    "GlobalOptions",
    "GlobalResult",
    "IcpOptions",
    "IcpResult",
    "ModelSurface",
    "Observation",
    "RefineFrame",
    "RefineOptions",
    "RefineResult",
    "Stillness",
    "backproject",
    "calibrate_sequence",
    "calibration_document",
    "candidate_rotations",
    "check_stillness",
    "decode_depth",
    "global_start",
    "icp",
    "inlier_matches",
    "read_depth_frames",
    "refine",
    "resolve_frames",
    "robot_pixels",
    "sample_surface",
    "stereo_depth",
    "write_calibration",
]
