"""Choosing a plausible cell for a synthetic sequence: camera placement, joint angles, motion.

The camera stands on a tripod 1.45–1.9 m from the robot base and looks at the middle of the arm.
Joint angles are drawn (fixed for the sequence, as in the paper) until the tag at the flange faces the
camera within 30°, at 1.3–2.2 m, fully in view, with the whole robot in the image. The motion plan is
redrawn until the robot stays in view and the tag is visible again at the final static frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robotrack_data.camera import StereoRig
from robotrack_data.errors import SynthError
from robotrack_data.geometry import invert
from robotrack_data.robot import RobotModel
from robotrack_data.synth.motion import MotionKind, MotionPlan, MotionProfile, base_pose, look_at, plan_motion
from robotrack_data.synth.tag import tag_object_points

MAX_TAG_ANGLE_DEG = 30.0
TAG_RANGE_M = (1.3, 2.2)


@dataclass(frozen=True)
class CellSetup:
    """The fixed part of a sequence: cart height, joints, the start poses and the motion plan."""

    cart_height_m: float
    q: np.ndarray  # (J,) rad
    plan: MotionPlan


def _robot_points(robot: RobotModel, q: np.ndarray, n: int = 400) -> np.ndarray:
    verts = robot.posed_mesh(q).vertices
    step = max(1, len(verts) // n)
    return verts[::step]


def _view_ok(rig: StereoRig, T_cam_base: np.ndarray, points_base: np.ndarray, margin_px: float) -> bool:
    """Every sampled robot point in front of and inside both images."""
    for cam, T in ((rig.left, T_cam_base), (rig.right, rig.T_right_left @ T_cam_base)):
        p = points_base @ T[:3, :3].T + T[:3, 3]
        if np.any(p[:, 2] < 0.3) or not np.all(cam.in_image(cam.project(p), margin=margin_px)):
            return False
    return True


def _tag_ok(rig: StereoRig, T_cam_tag: np.ndarray, tag_size: float, margin_px: float) -> bool:
    origin, normal = T_cam_tag[:3, 3], T_cam_tag[:3, 2]
    dist = float(np.linalg.norm(origin))
    if not TAG_RANGE_M[0] <= dist <= TAG_RANGE_M[1]:
        return False
    if -(normal @ origin) / dist < np.cos(np.deg2rad(MAX_TAG_ANGLE_DEG)):
        return False
    corners = tag_object_points(tag_size) @ T_cam_tag[:3, :3].T + T_cam_tag[:3, 3]
    for cam, T in ((rig.left, np.eye(4)), (rig.right, rig.T_right_left)):
        c = corners @ T[:3, :3].T + T[:3, 3]
        if not np.all(cam.in_image(cam.project(c), margin=margin_px)):
            return False
    return True


def _sample_q(robot: RobotModel, rng: np.random.Generator, azimuth: float) -> np.ndarray:
    lo, hi = robot.joint_limits[:, 0], robot.joint_limits[:, 1]
    q = rng.uniform(lo * 0.9, hi * 0.9)
    if len(q) >= 7:  # a 7-DoF LBR-like arm: lean towards the camera, elbow bent
        q[0] = azimuth + rng.uniform(-0.5, 0.5)
        q[1] = rng.uniform(0.1, 0.9)
        q[2] = rng.uniform(-0.6, 0.6)
        q[3] = rng.choice([-1.0, 1.0]) * rng.uniform(0.4, 1.8)
        q[4] = rng.uniform(-1.0, 1.0)
        q[5] = rng.uniform(-1.9, 1.9)
    return np.clip(q, lo, hi)


def choose_setup(
    robot: RobotModel,
    rig: StereoRig,
    T_ee_tag: np.ndarray,
    tag_size: float,
    n_frames: int,
    kind: MotionKind,
    rng: np.random.Generator,
    *,
    motion_scale: float = 1.0,
    profile: MotionProfile | None = None,
    fps: float = 10.0,
) -> CellSetup:
    """Draw camera placement, joints and motion until the constraints in the module docstring hold."""
    margin = 0.02 * rig.left.width
    for _ in range(60):
        cart_h = rng.uniform(0.4, 0.55)
        azimuth = rng.uniform(-np.deg2rad(40), np.deg2rad(40))
        dist = rng.uniform(1.45, 1.9)
        eye = np.array([dist * np.cos(azimuth), dist * np.sin(azimuth), rng.uniform(0.95, 1.4)])
        target = np.array([0.0, 0.0, cart_h + rng.uniform(0.35, 0.6)])
        T_cam_base = invert(look_at(eye, target)) @ base_pose(0.0, 0.0, 0.0, cart_h)
        best: tuple[float, np.ndarray] | None = None
        for _ in range(300):
            q = _sample_q(robot, rng, azimuth)
            T_base_tag = robot.T_base_ee(q) @ T_ee_tag
            if T_base_tag[2, 3] < 0.3:
                continue
            T_cam_tag = T_cam_base @ T_base_tag
            if not _tag_ok(rig, T_cam_tag, tag_size, margin):
                continue
            facing = float(-(T_cam_tag[:3, 2] @ T_cam_tag[:3, 3]) / np.linalg.norm(T_cam_tag[:3, 3]))
            if (best is None or facing > best[0]) and _view_ok(rig, T_cam_base, _robot_points(robot, q), margin):
                best = (facing, q)
        if best is None:
            continue
        q = best[1]
        points = _robot_points(robot, q)
        for _ in range(40):
            plan = plan_motion(
                n_frames,
                kind,
                rng,
                base_start=np.zeros(3),
                eye_start=eye,
                target_start=target,
                cart_height_m=cart_h,
                scale=motion_scale,
                profile=profile,
                fps=fps,
            )
            ok = all(
                _view_ok(rig, invert(plan.T_world_cam(i)) @ plan.T_world_base(i), points, 0.0)
                for i in range(plan.n_frames)
            )
            end = plan.n_frames - 1
            T_cam_tag_end = invert(plan.T_world_cam(end)) @ plan.T_world_base(end) @ robot.T_base_ee(q) @ T_ee_tag
            if ok and _tag_ok(rig, T_cam_tag_end, tag_size, margin):
                return CellSetup(cart_height_m=float(cart_h), q=q, plan=plan)
    raise SynthError(
        "could not find a camera placement and joint configuration with the tag facing the camera; "
        "try another `seed` or larger images",
        param="seed",
    )
