"""Thin structures attached to the robot that a segmenter takes for robot: cables and instruments.

Real segmentation networks mark thin things that touch the robot as robot: a cable clipped along the arm, an
instrument or tool held at the flange, a drape's edge. They move with the robot, so their false positives
persist from frame to frame next to the silhouette, where a tracker's loss feels them most. ``rtd synth``
builds them as real geometry of the scene (dark tubes, visible in the images and hiding what is behind them;
the exact ``silhouettes/`` leave them out, the noisy ``masks/`` include them) when
``MaskNoise.fp_structures`` > 0: that many structures per sequence on average (the integer part always, one
more with the probability of the fraction), each drawn by :func:`attached_structures` as

* a **cable**: a tube 3–5 mm in radius from beside one link to beside a link two further along the chain,
  bulging 4–12 cm away from the arm (a quadratic curve through the joints' frames);
* an **instrument**: a straight rod 4–7 mm in radius and 10–25 cm long, from the flange's rim sideways
  (60–100° from the flange axis, so that the tag on the flange stays visible).

All geometry is in the robot base frame, for the sequence's (fixed) joints.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import cast

import numpy as np
import trimesh

from robotrack_data.robot import RobotModel


@dataclass(frozen=True)
class Structure:
    """One thin structure: its kind (``cable`` or ``instrument``), its mesh (base frame) and centre line."""

    kind: str
    vertices: np.ndarray  # (V, 3) base frame, metres
    faces: np.ndarray  # (F, 3) int64
    centre_line: np.ndarray  # (K, 3) base frame
    radius_m: float


def capsule(
    a: Sequence[float] | np.ndarray, b: Sequence[float] | np.ndarray, radius: float, sections: int = 16
) -> trimesh.Trimesh:
    """A capsule of ``radius`` from point ``a`` to point ``b`` (3,) (``sections`` segments around and along)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    length = float(np.linalg.norm(b - a))
    mesh = trimesh.creation.capsule(height=length, radius=radius, count=[sections, sections])
    z = (b - a) / length
    x = np.cross(z, [0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.cross(z, [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = (a + b) / 2
    mesh.apply_transform(T)
    return mesh


def _tube(points: np.ndarray, radius: float, sections: int = 8) -> trimesh.Trimesh:
    """A closed tube of ``radius`` along the polyline ``points`` ``(K, 3)``: one capsule per segment."""
    parts = [capsule(a, b, radius, sections) for a, b in itertools.pairwise(points) if np.linalg.norm(b - a) >= 1e-6]
    return cast(trimesh.Trimesh, trimesh.util.concatenate(parts))  # Trimesh parts concatenate to a Trimesh


def _perpendicular(axis: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A random unit vector perpendicular to ``axis``."""
    v = rng.normal(size=3)
    v -= axis * (v @ axis) / (axis @ axis)
    return v / np.linalg.norm(v)


def _cable(robot: RobotModel, fk: dict[str, np.ndarray], rng: np.random.Generator) -> Structure:
    links = [m.link for m in robot.meshes]
    i = int(rng.integers(1, max(2, len(links) - 2)))
    j = min(len(links) - 1, i + 2)
    a, b = fk[links[i]][:3, 3], fk[links[j]][:3, 3]
    axis = b - a if np.linalg.norm(b - a) > 1e-3 else np.array([0.0, 0.0, 1.0])
    side = _perpendicular(axis, rng)
    start = a + side * rng.uniform(0.06, 0.08)
    end = b + side * rng.uniform(0.06, 0.08)
    control = (start + end) / 2 + side * rng.uniform(0.04, 0.12)
    s = np.linspace(0.0, 1.0, 9)[:, None]
    line = (1 - s) ** 2 * start + 2 * s * (1 - s) * control + s**2 * end
    radius = float(rng.uniform(0.003, 0.005))
    mesh = _tube(line, radius)
    return Structure("cable", np.asarray(mesh.vertices), np.asarray(mesh.faces, dtype=np.int64), line, radius)


def _instrument(robot: RobotModel, fk: dict[str, np.ndarray], rng: np.random.Generator) -> Structure:
    T_base_ee = fk[robot.ee_link]
    z = T_base_ee[:3, 2]
    side = _perpendicular(z, rng)
    angle = np.deg2rad(rng.uniform(60.0, 100.0))
    direction = np.cos(angle) * z + np.sin(angle) * side
    start = T_base_ee[:3, 3] + side * 0.055
    line = np.stack([start, start + direction * rng.uniform(0.10, 0.25)])
    radius = float(rng.uniform(0.004, 0.007))
    mesh = _tube(line, radius, sections=10)
    return Structure("instrument", np.asarray(mesh.vertices), np.asarray(mesh.faces, dtype=np.int64), line, radius)


def structure_count(rate: float, rng: np.random.Generator) -> int:
    """How many structures a sequence gets for ``rate``: its integer part, plus one with the fraction's
    probability."""
    whole = int(np.floor(rate))
    return whole + int(rng.uniform() < rate - whole)


def attached_structures(robot: RobotModel, q: np.ndarray, rate: float, rng: np.random.Generator) -> list[Structure]:
    """The thin structures of one sequence (see the module docstring), for joints ``q``."""
    fk = robot.fk(q)
    out = []
    for _ in range(structure_count(rate, rng)):
        out.append(_cable(robot, fk, rng) if rng.uniform() < 0.6 else _instrument(robot, fk, rng))
    return out
