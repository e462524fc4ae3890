"""Rigid-body geometry for rtd (numpy API; the torch twin is :mod:`robotrack_data.geometry.se3_torch`).

Conventions
-----------
* ``T_a_b`` is a 4x4 homogeneous matrix mapping points in frame b into frame a:
  ``p_a = T_a_b @ p_b`` (column vectors); ``compose(T_a_b, T_b_c) = T_a_c``.
* Camera frames are OpenCV optical frames: x right, y down, z forward.
* Quaternions are ``(x, y, z, w)`` (ROS / scipy order), normalised, returned with ``w >= 0``.
* The 6D rotation representation (Zhou et al. 2019) is the first two COLUMNS of R,
  ``r6 = [R[:, 0], R[:, 1]]`` (shape ``(..., 6)``), mapped back by Gram-Schmidt.
* se(3) twists are ``xi = (v, w)``: translation part first, rotation part second (``(..., 6)``);
  ``se3_exp`` is the exact exponential (with the V matrix), ``se3_log`` its inverse.
* Units: metres and radians; only ``rotation_angle_deg`` returns degrees.
* Everything is batched over leading dimensions: ``(..., 4, 4)``, ``(..., 3, 3)``, ``(..., N, 3)``.

Importing this package does not import torch; use ``import robotrack_data.geometry.se3_torch``
for the differentiable versions (same names and semantics).
"""

from __future__ import annotations

from robotrack_data.geometry._series import SERIES_ANGLE_RAD
from robotrack_data.geometry.se3 import (
    DEFAULT_ATOL,
    Transform,
    TransformError,
    axis_angle_to_matrix,
    check_transform,
    compose,
    hat,
    invert,
    is_rotation,
    make_T,
    matrix_to_axis_angle,
    matrix_to_quat,
    matrix_to_rot6d,
    quat_to_matrix,
    rot6d_to_matrix,
    rotation_angle_deg,
    rotation_angle_rad,
    se3_adjoint_twist,
    se3_exp,
    se3_log,
    se3_right_jacobian,
    transform_points,
    translation_distance,
    vee,
)

__all__ = [
    "DEFAULT_ATOL",
    "SERIES_ANGLE_RAD",
    "Transform",
    "TransformError",
    "axis_angle_to_matrix",
    "check_transform",
    "compose",
    "hat",
    "invert",
    "is_rotation",
    "make_T",
    "matrix_to_axis_angle",
    "matrix_to_quat",
    "matrix_to_rot6d",
    "quat_to_matrix",
    "rot6d_to_matrix",
    "rotation_angle_deg",
    "rotation_angle_rad",
    "se3_adjoint_twist",
    "se3_exp",
    "se3_log",
    "se3_right_jacobian",
    "transform_points",
    "translation_distance",
    "vee",
]
