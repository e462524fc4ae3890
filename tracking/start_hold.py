"""The start pose, held while a sequence's masks do not show the robot moved from it.

A tracker is given its first pose (``rtd calibrate``'s registration of the still start, or a known pose), and
most recordings begin with the robot and the camera still. Fitted to one frame's masks alone, that pose moves
to the masks' own optimum, which with real segmentations is not the truth: the stress suite's masks put it
0.69 cm from the tag on average even from the true pose with the true edge bias (``bench/track.py --part
floor``), mostly in depth, the direction silhouettes see least. The noise of a segmenter is the same from one
still frame to the next, so more still frames do not average it away: every frame would take the same error.

So the contour alignment (:meth:`tracking.tracker.StereoTracker._contour_align`) keeps a Gaussian prior on the
start pose while the robot has not moved from it: ``σ`` on the robot's centre (``sigma_m``, metres, in the left
camera frame) and on the rotation (``sigma_rad``), in the units of the robust contour cost (the residual
variance times the pairs' correlation, as the edge-bias prior). The twist ``δ = (v, ω)`` of the alignment,
about the robot's centre in the left camera's axes, moves the centre by ``v`` and the rotation by ``ω``, so the
prior's residual (:meth:`StartHold.residual`) has the identity as its Jacobian to first order.

When the masks do show the robot moved, the prior is dropped for the rest of the sequence: from the held
solution the alignment goes on with the masks alone to their own optimum, whose offset ``d`` from the start
pose (:meth:`StartHold.residual`), weighed by the masks' information about the pose there (the edge bias's
Schur complement) in units of their robust residual scale there, ``d² = dᵀ H d`` (:meth:`StartHold.
distance`), is a squared distance in the masks' own noise. On the stress suite a still robot's masks give
d² = 2-31 (their optimum up to 1-2 cm away in depth, which the masks hardly see); as its motion begins (the
suite's motions start smoothly) d² climbs past the default ``gate`` of 50 within 2-4 frames (38, then 58-180),
while the pose is still within millimetres of the start. Past ``gate`` the frame is aligned afresh from its
start without the prior. A start that the masks contradict (1 cm off sideways, 1° off) is dropped in the first
frame; one off along what the masks hardly see (a depth error of the given start) is kept, as the given start
is then the better estimate.

Frames: ``T_cam_base`` (4, 4) maps robot-base points into the left camera's optical frame, metres, radians.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robotrack_data.geometry import matrix_to_axis_angle

__all__ = ["StartHold"]


@dataclass(frozen=True)
class StartHold:
    """The start pose ``T_cam_base`` and the prior that holds it: ``sigma_m`` (the robot centre, m),
    ``sigma_rad`` (the rotation), ``gate`` (the masks' squared distance beyond which the robot moved)."""

    T_cam_base: np.ndarray
    sigma_m: float
    sigma_rad: float
    gate: float

    def residual(self, T_cam_base: np.ndarray, centre_base: np.ndarray) -> np.ndarray:
        """``(6,)``: the robot centre's offset from the start's (left camera frame, m) and the rotation
        ``R R_start^T`` as an axis-angle (camera axes, rad); ``centre_base`` (3,) the centre in the base frame."""
        R, R0 = T_cam_base[:3, :3], self.T_cam_base[:3, :3]
        c = R @ centre_base + T_cam_base[:3, 3]
        c0 = R0 @ centre_base + self.T_cam_base[:3, 3]
        return np.concatenate([c - c0, matrix_to_axis_angle(R @ R0.T)])

    def information(self, units: float) -> np.ndarray:
        """``(6, 6)``: the prior's information in the units of the robust contour cost (``units``: its curvature
        per 1/px² of residual)."""
        return np.diag([units / self.sigma_m**2] * 3 + [units / self.sigma_rad**2] * 3)

    def distance(self, residual: np.ndarray, H7: np.ndarray, beta_info: float, units: float) -> float:
        """The squared distance ``d²`` (see the module docstring) from the start of a pose whose prior residual
        is ``residual`` (:meth:`residual`), in the information of the masks' contour system ``H7`` (7, 7) at
        their optimum (the pose's twist and the edge bias, whose prior ``beta_info`` is counted, the bias taken
        as free: its Schur complement), in ``units`` (the cost's curvature per 1/px² of residual at that
        optimum's robust scale); the robot moved when it exceeds :attr:`gate`."""
        H_pose = H7[:6, :6] - np.outer(H7[:6, 6], H7[6, :6]) / (H7[6, 6] + beta_info)
        d2 = float(residual @ H_pose @ residual) / units
        return d2 if np.isfinite(d2) else float("inf")
