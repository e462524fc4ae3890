"""``rtd calibrate``: static camera-to-robot registration from depth and segmentation masks.

A global start (centroid alignment over a set of rotations) and Huber point-to-plane ICP on SE(3) against the
posed robot meshes, jointly over one or more joint configurations (Hydra-style), give ``T_cam_base`` from
the depth of the segmented robot; a joint pose and edge-bias Levenberg–Marquardt on the robot's contour in
both views (:mod:`tracking.calibrate.contour`) refines it against the masks, optionally after stereo
differentiable rendering (:mod:`tracking.calibrate.refine`). The frames are first checked to show a still
camera and robot base (:mod:`tracking.calibrate.stillness`).
"""

from tracking.calibrate.contour import ContourOptions, ContourResult, contour_refine, parse_edge_bias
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
    Refinement,
    calibrate_sequence,
    calibration_document,
    refine_static,
    resolve_frames,
    write_calibration,
)
from tracking.calibrate.stillness import (
    ImageMotion,
    MaskMotion,
    Stillness,
    StillOptions,
    check_stillness,
    image_motion,
    mask_motion,
)

__all__ = [
    "CalibrationConfig",
    "CalibrationError",
    "CalibrationResult",
    "ContourOptions",
    "ContourResult",
    "DepthTerm",
    "GlobalOptions",
    "GlobalResult",
    "IcpOptions",
    "IcpResult",
    "ImageMotion",
    "MaskMotion",
    "ModelSurface",
    "Observation",
    "RefineFrame",
    "RefineOptions",
    "RefineResult",
    "Refinement",
    "StillOptions",
    "Stillness",
    "backproject",
    "calibrate_sequence",
    "calibration_document",
    "candidate_rotations",
    "check_stillness",
    "contour_refine",
    "decode_depth",
    "global_start",
    "icp",
    "image_motion",
    "inlier_matches",
    "mask_motion",
    "parse_edge_bias",
    "read_depth_frames",
    "refine",
    "refine_static",
    "resolve_frames",
    "robot_pixels",
    "sample_surface",
    "stereo_depth",
    "write_calibration",
]
