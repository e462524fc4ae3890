"""``rtd reference``: AprilTag stereo-PnP reference poses, the tag mount ``T_ee_tag``, hand-label checks.

* :func:`compute_reference` / :func:`write_reference` — per-frame ``T_cam_tag`` (left camera optical
  frame <- tag frame) into ``reference.parquet`` (``schemas/reference.json``);
* :func:`make_detector` and the :class:`Detector` protocol — ``"pupil"`` and ``"opencv"`` back ends, both
  reporting corners in one canonical order and OpenCV's pixel convention;
* :func:`estimate_tag_pose` — stereo PnP of one frame's corners;
* :func:`estimate_T_ee_tag` — the fixed tag mount from poses, ``T_cam_base`` and forward kinematics;
* :func:`validate_labels` — detected corners against hand-labelled corners.
"""

from robotrack_data.reference.detect import (
    Detection,
    Detector,
    OpenCVDetector,
    PupilDetector,
    available_detectors,
    make_detector,
    register_detector,
)
from robotrack_data.reference.ee_tag import (
    EeTagFit,
    estimate_T_ee_tag,
    read_T_ee_tag,
    write_T_ee_tag,
)
from robotrack_data.reference.errors import ReferenceError as ReferenceError  # a deprecated alias of RefError
from robotrack_data.reference.errors import RefError
from robotrack_data.reference.labels import LabelStats, ViewLabelStats, read_labels, validate_labels
from robotrack_data.reference.params import SUPPORTED_FAMILIES, TagParams, tag_object_points
from robotrack_data.reference.pnp import PoseEstimate, estimate_tag_pose, ippe_candidates, refine_pose
from robotrack_data.reference.quality import OutlierThresholds, epipolar_error, is_rectified, row_disparity
from robotrack_data.reference.stage import (
    FrameReference,
    ReferenceResult,
    ReferenceSummary,
    compute_reference,
    read_reference,
    write_reference,
    write_reference_summary,
)

__all__ = [
    "SUPPORTED_FAMILIES",
    "Detection",
    "Detector",
    "EeTagFit",
    "FrameReference",
    "LabelStats",
    "OpenCVDetector",
    "OutlierThresholds",
    "PoseEstimate",
    "PupilDetector",
    "RefError",
    "ReferenceResult",
    "ReferenceSummary",
    "TagParams",
    "ViewLabelStats",
    "available_detectors",
    "compute_reference",
    "epipolar_error",
    "estimate_T_ee_tag",
    "estimate_tag_pose",
    "ippe_candidates",
    "is_rectified",
    "make_detector",
    "read_T_ee_tag",
    "read_labels",
    "read_reference",
    "refine_pose",
    "register_detector",
    "row_disparity",
    "tag_object_points",
    "validate_labels",
    "write_T_ee_tag",
    "write_reference",
    "write_reference_summary",
]
