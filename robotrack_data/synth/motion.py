"""Calibrate–move–calibrate motion for synthetic sequences.

A sequence holds still (``static_start``), moves through a slow, a fast and a slow segment, and holds
still again (``static_end``), like the paper's recordings at 10 Hz. What moves is the robot base
on the floor (``kind="robot"``: x, y and yaw of ``T_world_base``), the camera on its tripod
(``kind="camera"``: eye and look-at target of ``T_world_cam``) or both. Each segment follows a
minimum-jerk profile between waypoints, so velocity is zero at the segment ends and peaks mid-way.

World frame: z up, floor at z = 0. Camera frames are OpenCV optical frames.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from robotrack_data.errors import SynthError

MotionKind = Literal["robot", "camera", "both"]
PHASES = ("static_start", "slow", "fast", "static_end")


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
    """``T_world_cam`` (4, 4) of an optical camera at ``eye`` looking at ``target`` (world frame).

    The optical z axis points at the target, x to the right and y down in the image, with the
    image's up direction aligned with world ``up`` (default +z).
    """
    up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - np.asarray(eye, dtype=np.float64)
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    norm = np.linalg.norm(x)
    if norm < 1e-9:
        raise SynthError("look_at: viewing direction parallel to up")
    x /= norm
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def base_pose(x: float, y: float, yaw: float, height: float) -> np.ndarray:
    """``T_world_base`` of a base standing at (x, y) on a cart of ``height`` m, rotated by ``yaw`` rad."""
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = [x, y, height]
    return T


def min_jerk(tau: np.ndarray) -> np.ndarray:
    """Minimum-jerk progress s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ for τ in [0, 1]."""
    tau = np.clip(tau, 0.0, 1.0)
    return tau**3 * (10 - 15 * tau + 6 * tau**2)


@dataclass(frozen=True)
class MotionPlan:
    """Per-frame phase labels and poses; arrays have ``n_frames`` rows."""

    phase: tuple[str, ...]
    base_params: np.ndarray  # (N, 3): x, y (m), yaw (rad) of the base
    eye: np.ndarray  # (N, 3) camera centre, world frame
    target: np.ndarray  # (N, 3) look-at point, world frame
    cart_height_m: float

    @property
    def n_frames(self) -> int:
        return len(self.phase)

    def T_world_base(self, i: int) -> np.ndarray:
        x, y, yaw = self.base_params[i]
        return base_pose(x, y, yaw, self.cart_height_m)

    def T_world_cam(self, i: int) -> np.ndarray:
        return look_at(self.eye[i], self.target[i])


def phase_lengths(n_frames: int) -> tuple[int, int, int, int]:
    """Frames in static_start, slow, fast, static_end (the last slow segment is folded into 'slow')."""
    if n_frames < 8:
        raise SynthError(f"need at least 8 frames for calibrate–move–calibrate, got {n_frames}")
    n_static = max(2, round(0.15 * n_frames))
    moving = n_frames - 2 * n_static
    n_fast = max(1, round(0.25 * moving))
    n_slow = moving - n_fast
    return n_static, n_slow, n_fast, n_static


def _segments(n_frames: int) -> list[tuple[str, int]]:
    n_static, n_slow, n_fast, _ = phase_lengths(n_frames)
    slow_a = max(1, round(n_slow * 0.55))
    slow_b = n_slow - slow_a
    segs = [("static_start", n_static), ("slow", slow_a), ("fast", n_fast)]
    if slow_b:
        segs.append(("slow", slow_b))
    segs.append(("static_end", n_static))
    return segs


def _interpolate(waypoints: list[np.ndarray], segs: list[tuple[str, int]]) -> np.ndarray:
    """Per-frame parameters: static segments hold, moving ones go to the next waypoint (min-jerk)."""
    rows: list[np.ndarray] = []
    k = 0
    for phase, length in segs:
        if phase.startswith("static"):
            rows.extend([waypoints[k]] * length)
            continue
        a, b = waypoints[k], waypoints[k + 1]
        tau = np.arange(1, length + 1) / length
        rows.extend(a + (b - a) * s for s in min_jerk(tau))
        k += 1
    return np.asarray(rows)


def _random_unit2(rng: np.random.Generator) -> np.ndarray:
    a = rng.uniform(0, 2 * np.pi)
    return np.array([np.cos(a), np.sin(a)])


def plan_motion(
    n_frames: int,
    kind: MotionKind,
    rng: np.random.Generator,
    *,
    base_start: np.ndarray,
    eye_start: np.ndarray,
    target_start: np.ndarray,
    cart_height_m: float,
    scale: float = 1.0,
) -> MotionPlan:
    """Sample a calibrate–move–calibrate plan.

    Displacements per moving segment (robot base: translation in the floor plane and yaw; camera:
    eye translation with the target following at 30 %): slow 3–8 cm, fast 15–30 cm, slow 3–10 cm,
    times ``scale``. With 10 Hz frames the fast segment peaks at a few cm per frame.
    """
    if kind not in ("robot", "camera", "both"):
        raise SynthError(f"unknown motion kind {kind!r}; use robot, camera or both")
    segs = _segments(n_frames)
    moving = [p for p, _ in segs if not p.startswith("static")]
    ranges = {"slow": (0.03, 0.08), "fast": (0.15, 0.30)}
    yaw_deg = {"slow": 4.0, "fast": 12.0}

    base_wp = [np.asarray(base_start, dtype=np.float64)]
    eye_wp = [np.asarray(eye_start, dtype=np.float64)]
    target_wp = [np.asarray(target_start, dtype=np.float64)]
    for phase in moving:
        lo, hi = ranges[phase]
        if kind in ("robot", "both"):
            step = _random_unit2(rng) * rng.uniform(lo, hi) * scale
            dyaw = np.deg2rad(rng.uniform(-yaw_deg[phase], yaw_deg[phase])) * scale
            base_wp.append(base_wp[-1] + [step[0], step[1], dyaw])
        else:
            base_wp.append(base_wp[-1].copy())
        if kind in ("camera", "both"):
            step = _random_unit2(rng) * rng.uniform(lo, hi) * scale
            dz = rng.uniform(-0.3, 0.3) * rng.uniform(lo, hi) * scale
            delta = np.array([step[0], step[1], dz])
            eye_wp.append(eye_wp[-1] + delta)
            target_wp.append(target_wp[-1] + 0.3 * delta)
        else:
            eye_wp.append(eye_wp[-1].copy())
            target_wp.append(target_wp[-1].copy())

    phase = tuple(p for p, length in segs for _ in range(length))
    return MotionPlan(
        phase=phase,
        base_params=_interpolate(base_wp, segs),
        eye=_interpolate(eye_wp, segs),
        target=_interpolate(target_wp, segs),
        cart_height_m=cart_height_m,
    )
