"""Pinhole cameras and the ZED-2i-like stereo rig."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from robotrack_data.camera import CameraError, PinholeCamera, zed2i_like


def test_zed_rig_matches_ros_conventions():
    rig = zed2i_like(1920, 1080)
    assert rig.left.fx == pytest.approx(1067.0)
    assert rig.baseline_m == pytest.approx(0.12)
    P_left, P_right = rig.projection_matrices()
    assert P_left[0, 3] == 0.0
    assert P_right[0, 3] == pytest.approx(-1067.0 * 0.12), "right P carries Tx = -fx * baseline"
    # a point on the left optical axis at depth z appears fx * b / z pixels further left in the right view
    p_left = np.array([[0.0, 0.0, 2.0]])
    p_right = p_left @ rig.T_right_left[:3, :3].T + rig.T_right_left[:3, 3]
    disparity = rig.left.project(p_left)[0, 0] - rig.right.project(p_right)[0, 0]
    assert disparity == pytest.approx(1067.0 * 0.12 / 2.0)
    # the same through the projection matrix, as ROS tools compute it
    uvw = P_right @ np.array([0.0, 0.0, 2.0, 1.0])
    assert uvw[0] / uvw[2] == pytest.approx(rig.right.project(p_right)[0, 0])


def test_scaling_respects_pixel_centres():
    cam = zed2i_like(1920, 1080).left
    half = cam.scaled(960, 540)
    assert half.fx == pytest.approx(cam.fx / 2)
    # the image centre stays the image centre; a pixel edge maps to a pixel edge
    assert half.cx == pytest.approx((960 - 1) / 2)
    p = np.array([[0.3, -0.2, 1.7]])
    u_full = cam.project(p)[0]
    u_half = half.project(p)[0]
    np.testing.assert_allclose((u_full + 0.5) / 2 - 0.5, u_half)


def test_distortion_agrees_with_opencv():
    K = np.array([[800.0, 0, 320], [0, 790.0, 240], [0, 0, 1]])
    D = np.array([-0.2, 0.05, 0.001, -0.002, 0.01])
    cam = PinholeCamera(640, 480, K, D)
    rng = np.random.default_rng(1)
    p = np.column_stack([rng.uniform(-0.4, 0.4, 50), rng.uniform(-0.3, 0.3, 50), rng.uniform(1, 3, 50)])
    expected, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), K, D)
    np.testing.assert_allclose(cam.project(p), expected.reshape(-1, 2), atol=1e-9)


def test_bad_camera_is_rejected():
    with pytest.raises(CameraError, match="fx, fy > 0"):
        PinholeCamera(10, 10, np.zeros((3, 3)))
    with pytest.raises(CameraError, match="image size"):
        PinholeCamera(0, 10, np.eye(3))
