"""Calibrate–move–calibrate motion for synthetic sequences.

A sequence holds still (``static_start``), moves through a slow, a fast and a slow segment, and holds
still again (``static_end``), like the paper's recordings at 10 Hz. What moves is the robot base
on the floor (``kind="robot"``: x, y and yaw of ``T_world_base``), the camera on its tripod
(``kind="camera"``: eye and look-at target of ``T_world_cam``) or both. Each segment follows a
minimum-jerk profile between waypoints, so velocity is zero at the segment ends and peaks mid-way, at
1.875 times the segment's mean.

How far and how fast is a :class:`MotionProfile` (``rtd synth --motion default|fast``, :data:`MOTION_PRESETS`):
the default moves 3–8 cm (slow) and 15–30 cm (fast, a quarter of the moving frames) with the base turning
by up to 4° / 12°; ``fast`` sizes its fast segment (12 % of the moving frames, at most 1 s) by its peaks, 0.7 m/s
and 70°/s at 10 Hz (base yaw for the robot, a pan of the camera about its vertical axis for the camera), what
a cart pushed briskly or a hand-held camera does. :meth:`MotionPlan.peaks` measures the peaks a plan realises
(``synth.json`` "motion_peaks"); a profile's peaks are met exactly (the displacement is sized for the sampled
min-jerk profile, the pan turns in angle, with the target following the eye, so that the camera's translation
does not turn its view too).

World frame: z up, floor at z = 0. Camera frames are OpenCV optical frames.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np

from robotrack_data.errors import SynthError

MotionKind = Literal["robot", "camera", "both"]
PHASES = ("static_start", "slow", "fast", "static_end")


@dataclass(frozen=True)
class MotionProfile:
    """Displacements of the moving segments (see the module docstring).

    ``*_translation_m``: the range of a segment's translation (base in the floor plane, or camera eye);
    ``*_rotation_deg``: the largest base yaw of a segment (drawn in ±that); ``fast_fraction``: the fast
    segment's share of the moving frames. ``peak_speed_mps`` / ``peak_rate_dps``, when set, size the fast
    segment instead: its translation and its rotation (base yaw, camera pan) reach these peaks (the
    direction and sign drawn at random), and it lasts at most ``peak_max_s`` seconds (its displacement
    grows with its duration: without the cap a long sequence would carry the robot out of view).
    """

    slow_translation_m: tuple[float, float] = (0.03, 0.08)
    fast_translation_m: tuple[float, float] = (0.15, 0.30)
    slow_rotation_deg: float = 4.0
    fast_rotation_deg: float = 12.0
    fast_fraction: float = 0.25
    peak_speed_mps: float | None = None
    peak_rate_dps: float | None = None
    peak_max_s: float = 1.0

    def __post_init__(self) -> None:
        if not 0.0 < self.fast_fraction < 1.0:
            raise SynthError(f"`fast_fraction` must be in (0, 1), got {self.fast_fraction}", param="fast_fraction")
        for name in ("peak_speed_mps", "peak_rate_dps"):
            value = getattr(self, name)
            if value is not None and not 0.0 <= value <= 10.0 * (1 if name == "peak_speed_mps" else 36):
                raise SynthError(f"`{name}` out of range: {value}", param=name)
        if not self.peak_max_s > 0.0:
            raise SynthError(f"`peak_max_s` must be positive, got {self.peak_max_s}", param="peak_max_s")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


MOTION_PRESETS: dict[str, MotionProfile] = {
    "default": MotionProfile(),
    "fast": MotionProfile(fast_fraction=0.12, peak_speed_mps=0.7, peak_rate_dps=70.0),
}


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

    def peaks(self, fps: float) -> dict[str, float]:
        """The largest frame-to-frame motion, as speeds at ``fps``: base speed (m/s) and yaw rate (°/s), camera
        speed (m/s) and the rate at which its viewing direction turns (°/s)."""
        base = np.diff(self.base_params, axis=0)
        eye = np.diff(self.eye, axis=0)
        view = self.target - self.eye
        view /= np.linalg.norm(view, axis=1, keepdims=True)
        turn = np.degrees(np.arccos(np.clip(np.sum(view[1:] * view[:-1], axis=1), -1.0, 1.0)))
        peak = lambda x: float(np.max(x)) * fps if len(x) else 0.0  # noqa: E731
        return {
            "base_speed_mps": peak(np.linalg.norm(base[:, :2], axis=1)),
            "base_yaw_rate_dps": peak(np.degrees(np.abs(base[:, 2]))),
            "camera_speed_mps": peak(np.linalg.norm(eye, axis=1)),
            "camera_turn_rate_dps": peak(turn),
        }


def phase_lengths(n_frames: int, fast_fraction: float = 0.25, max_fast: int | None = None) -> tuple[int, int, int, int]:
    """Frames in static_start, slow, fast, static_end (the last slow segment is folded into 'slow'); the fast
    segment has ``fast_fraction`` of the moving frames, at most ``max_fast``."""
    if n_frames < 8:
        raise SynthError(f"need at least 8 frames for calibrate–move–calibrate, got {n_frames}")
    n_static = max(2, round(0.15 * n_frames))
    moving = n_frames - 2 * n_static
    n_fast = max(1, round(fast_fraction * moving))
    if max_fast is not None:
        n_fast = max(1, min(n_fast, max_fast))
    n_slow = moving - n_fast
    return n_static, n_slow, n_fast, n_static


def _segments(n_frames: int, fast_fraction: float = 0.25, max_fast: int | None = None) -> list[tuple[str, int]]:
    n_static, n_slow, n_fast, _ = phase_lengths(n_frames, fast_fraction, max_fast)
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
    profile: MotionProfile | None = None,
    fps: float = 10.0,
) -> MotionPlan:
    """Sample a calibrate–move–calibrate plan.

    Displacements per moving segment (robot base: translation in the floor plane and yaw; camera:
    eye translation with the target following at 30 %) from ``profile`` (default: slow 3–8 cm, fast
    15–30 cm, slow 3–8 cm), times ``scale``. With 10 Hz frames the default fast segment peaks at a few cm per
    frame; a profile with peaks sizes the fast segment from them and the duration its frames take at ``fps``
    (for the camera, a peak rate pans the view about the camera's vertical axis while the target follows the
    eye).
    """
    if kind not in ("robot", "camera", "both"):
        raise SynthError(f"unknown motion kind {kind!r}; use robot, camera or both")
    profile = profile or MotionProfile()
    sized = profile.peak_speed_mps is not None or profile.peak_rate_dps is not None
    segs = _segments(n_frames, profile.fast_fraction, round(profile.peak_max_s * fps) if sized else None)
    moving = [p for p, _ in segs if not p.startswith("static")]
    ranges = {"slow": profile.slow_translation_m, "fast": profile.fast_translation_m}
    yaw_deg = {"slow": profile.slow_rotation_deg, "fast": profile.fast_rotation_deg}
    # the largest frame-to-frame share of a min-jerk segment of n_fast frames (1.875 / n_fast for long ones,
    # but 1 for one frame, 0.5 for two): the displacement that makes the sampled peak what the profile asks
    n_fast = dict(segs)["fast"]
    share = float(np.max(np.diff(min_jerk(np.arange(n_fast + 1) / n_fast))))
    peak_m = None if profile.peak_speed_mps is None else profile.peak_speed_mps / fps / share
    peak_rad = None if profile.peak_rate_dps is None else np.deg2rad(profile.peak_rate_dps) / fps / share

    base_wp = [np.asarray(base_start, dtype=np.float64)]
    eye_wp = [np.asarray(eye_start, dtype=np.float64)]
    target_wp = [np.asarray(target_start, dtype=np.float64)]
    pans: dict[int, tuple[float, np.ndarray, np.ndarray]] = {}  # segment -> pan angle, view, axis
    for phase in moving:
        lo, hi = ranges[phase]
        fast = phase == "fast"
        if kind in ("robot", "both"):
            step = _random_unit2(rng) * rng.uniform(lo, hi) * scale
            dyaw = np.deg2rad(rng.uniform(-yaw_deg[phase], yaw_deg[phase])) * scale
            if fast and peak_m is not None:
                step = step / np.linalg.norm(step) * peak_m * scale
            if fast and peak_rad is not None:
                dyaw = rng.choice([-1.0, 1.0]) * peak_rad * scale
            base_wp.append(base_wp[-1] + [step[0], step[1], dyaw])
        else:
            base_wp.append(base_wp[-1].copy())
        if kind in ("camera", "both"):
            step = _random_unit2(rng) * rng.uniform(lo, hi) * scale
            dz = rng.uniform(-0.3, 0.3) * rng.uniform(lo, hi) * scale
            if fast and peak_m is not None:
                step = step / np.linalg.norm(step) * np.sqrt(max(peak_m**2 * scale**2 - dz**2, 0.0))
            delta = np.array([step[0], step[1], dz])
            eye = eye_wp[-1] + delta
            target = target_wp[-1] + 0.3 * delta
            if fast and peak_rad is not None:
                # pan: the view turns about the camera's vertical axis, by the angle (the target follows the eye
                # here, so that the translation does not turn it too); the frames are placed by _pan_targets
                view = target_wp[-1] - eye_wp[-1]
                axis = np.array([0.0, 0.0, 1.0]) - view * view[2] / (view @ view)
                axis /= np.linalg.norm(axis)
                pan = float(rng.choice([-1.0, 1.0]) * peak_rad * scale)
                pans[len(eye_wp) - 1] = (pan, view, axis)
                target = eye + _turn(view, axis, pan)
            eye_wp.append(eye)
            target_wp.append(target)
        else:
            eye_wp.append(eye_wp[-1].copy())
            target_wp.append(target_wp[-1].copy())

    phases = tuple(p for p, length in segs for _ in range(length))
    eye = _interpolate(eye_wp, segs)
    return MotionPlan(
        phase=phases,
        base_params=_interpolate(base_wp, segs),
        eye=eye,
        target=_pan_targets(_interpolate(target_wp, segs), eye, segs, pans),
        cart_height_m=cart_height_m,
    )


def _turn(view: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """``view`` turned by ``angle`` rad about the unit ``axis`` perpendicular to it."""
    return view * np.cos(angle) + np.cross(axis, view) * np.sin(angle)


def _pan_targets(
    target: np.ndarray,
    eye: np.ndarray,
    segs: list[tuple[str, int]],
    pans: dict[int, tuple[float, np.ndarray, np.ndarray]],
) -> np.ndarray:
    """The look-at points with the pans turned in angle (min-jerk) rather than along the chord between the
    waypoints (whose angular rate peaks 1 / cos(pan / 2) times higher)."""
    start, k = 0, 0
    for phase, length in segs:
        if not phase.startswith("static"):
            if k in pans:
                pan, view, axis = pans[k]
                share = min_jerk(np.arange(1, length + 1) / length)
                rows = slice(start, start + length)
                target[rows] = eye[rows] + np.array([_turn(view, axis, pan * a) for a in share])
            k += 1
        start += length
    return target
