"""URDF parsing: links, joints, geometry elements, and mesh-path resolution.

Only what a tracker needs is read: the kinematic tree (joint origins, axes, limits) and the
``<visual>`` / ``<collision>`` geometry of each link (mesh files with scale, or box / cylinder / sphere /
capsule primitives, each with its ``<origin>``). Transforms are 4x4 float64 matrices; ``origin`` of a joint
is ``T_parent_child`` at zero joint value, ``origin`` of a geometry element is ``T_link_geometry``.

Mesh filenames may be relative to the URDF file, ``file://`` URIs (absolute or relative), absolute paths,
or ``package://NAME/...`` URIs resolved through a ``{NAME: DIR}`` mapping.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import unquote

import numpy as np

from robotrack_data.errors import RobotModelError

__all__ = [
    "Geometry",
    "Joint",
    "Link",
    "UrdfRobot",
    "chain_to",
    "default_ee_link",
    "geometry_mesh",
    "origin_matrix",
    "parse_urdf",
    "resolve_mesh_path",
]

SUPPORTED_JOINTS = ("revolute", "continuous", "prismatic", "fixed")


@dataclass(frozen=True, eq=False)
class Geometry:
    """One ``<visual>`` or ``<collision>`` element of a link.

    ``kind`` is ``mesh``, ``box``, ``cylinder``, ``sphere`` or ``capsule``. ``origin`` (4, 4) is
    ``T_link_geometry``. For meshes ``filename`` is the raw URDF string and ``scale`` (3,) the per-axis
    scale; for primitives ``size`` holds the box extents (3,) in metres, ``radius`` / ``length`` the others.
    """

    kind: str
    origin: np.ndarray
    filename: str | None = None
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    size: tuple[float, float, float] | None = None
    radius: float | None = None
    length: float | None = None


@dataclass(frozen=True, eq=False)
class Link:
    """A URDF link and its geometry elements (document order)."""

    name: str
    visuals: tuple[Geometry, ...]
    collisions: tuple[Geometry, ...]


@dataclass(frozen=True, eq=False)
class Joint:
    """A URDF joint. ``origin`` (4, 4) is ``T_parent_child`` at q = 0; ``axis`` (3,) is a unit vector in
    the child frame; ``lower`` / ``upper`` in rad (or m for prismatic joints)."""

    name: str
    type: str
    parent: str
    child: str
    origin: np.ndarray
    axis: np.ndarray
    lower: float
    upper: float


@dataclass(frozen=True, eq=False)
class UrdfRobot:
    """A parsed URDF: links by name (document order), joints keyed by their child link, the root link."""

    name: str
    links: dict[str, Link]
    joints_by_child: dict[str, Joint]
    root: str
    source: str


def _floats(text: str | None, n: int, what: str, default: tuple[float, ...] | None = None) -> tuple[float, ...]:
    if text is None:
        if default is None:
            raise RobotModelError(f"URDF: {what} is missing")
        return default
    parts = text.split()
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise RobotModelError(f"URDF: {what} must be {n} numbers, got {text!r}") from None
    if len(values) != n or not all(math.isfinite(v) for v in values):
        raise RobotModelError(f"URDF: {what} must be {n} finite numbers, got {text!r}")
    return values


def origin_matrix(xyz: tuple[float, ...], rpy: tuple[float, ...]) -> np.ndarray:
    """4x4 transform of a URDF ``<origin xyz rpy>``: R = Rz(yaw) Ry(pitch) Rx(roll), then translation."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    T = np.eye(4)
    T[:3, :3] = [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
    T[:3, 3] = xyz
    return T


def _origin(elem: ET.Element | None, what: str) -> np.ndarray:
    if elem is None:
        return np.eye(4)
    xyz = _floats(elem.get("xyz"), 3, f"{what} origin xyz", (0.0, 0.0, 0.0))
    rpy = _floats(elem.get("rpy"), 3, f"{what} origin rpy", (0.0, 0.0, 0.0))
    return origin_matrix(xyz, rpy)


def _positive(elem: ET.Element, attr: str, what: str) -> float:
    (value,) = _floats(elem.get(attr), 1, f"{what} {attr}")
    if value <= 0:
        raise RobotModelError(f"URDF: {what} {attr} must be > 0, got {value}")
    return value


def _geometry(elem: ET.Element, link: str, tag: str) -> Geometry | None:
    what = f"link {link!r} {tag}"
    origin = _origin(elem.find("origin"), what)
    geom = elem.find("geometry")
    if geom is None or len(geom) == 0:
        return None
    shape = geom[0]
    if shape.tag == "mesh":
        filename = shape.get("filename")
        if not filename:
            raise RobotModelError(f"URDF: {what} mesh has no filename")
        scale = _floats(shape.get("scale"), 3, f"{what} mesh scale", (1.0, 1.0, 1.0))
        return Geometry("mesh", origin, filename=filename, scale=scale)  # type: ignore[arg-type]
    if shape.tag == "box":
        size = _floats(shape.get("size"), 3, f"{what} box size")
        if min(size) <= 0:
            raise RobotModelError(f"URDF: {what} box size must be > 0, got {size}")
        return Geometry("box", origin, size=size)  # type: ignore[arg-type]
    if shape.tag == "sphere":
        return Geometry("sphere", origin, radius=_positive(shape, "radius", what + " sphere"))
    if shape.tag in ("cylinder", "capsule"):
        return Geometry(
            shape.tag,
            origin,
            radius=_positive(shape, "radius", f"{what} {shape.tag}"),
            length=_positive(shape, "length", f"{what} {shape.tag}"),
        )
    raise RobotModelError(f"URDF: {what} has unsupported geometry <{shape.tag}>")


def _joint(elem: ET.Element) -> Joint:
    name = elem.get("name")
    jtype = elem.get("type")
    if not name or not jtype:
        raise RobotModelError("URDF: a <joint> lacks its name or type attribute")
    parent, child = elem.find("parent"), elem.find("child")
    if parent is None or child is None or not parent.get("link") or not child.get("link"):
        raise RobotModelError(f"URDF: joint {name!r} lacks <parent link=...> or <child link=...>")
    axis_el = elem.find("axis")
    axis = np.array(_floats(None if axis_el is None else axis_el.get("xyz"), 3, f"joint {name!r} axis", (1.0, 0, 0)))
    norm = float(np.linalg.norm(axis))
    if jtype in ("revolute", "continuous", "prismatic") and norm < 1e-12:
        raise RobotModelError(f"URDF: joint {name!r} has a zero axis")
    axis = axis / norm if norm > 0 else axis
    lower, upper = -math.inf, math.inf
    if jtype == "continuous":
        lower, upper = -math.pi, math.pi
    elif jtype in ("revolute", "prismatic"):
        limit = elem.find("limit")
        if limit is None:
            raise RobotModelError(f"URDF: {jtype} joint {name!r} needs a <limit lower=... upper=...>")
        (lower,) = _floats(limit.get("lower"), 1, f"joint {name!r} limit lower", (0.0,))
        (upper,) = _floats(limit.get("upper"), 1, f"joint {name!r} limit upper", (0.0,))
        if upper < lower:
            raise RobotModelError(f"URDF: joint {name!r} has limit upper {upper} < lower {lower}")
    elif jtype == "fixed":
        lower = upper = 0.0
    return Joint(
        name=name,
        type=jtype,
        parent=parent.get("link", ""),
        child=child.get("link", ""),
        origin=_origin(elem.find("origin"), f"joint {name!r}"),
        axis=axis,
        lower=float(lower),
        upper=float(upper),
    )


def parse_urdf(text: str, *, source: str = "<string>") -> UrdfRobot:
    """Parse URDF XML text. Raises :class:`RobotModelError` for bad XML or an inconsistent tree."""
    try:
        root_el = ET.fromstring(text)
    except ET.ParseError as exc:
        raise RobotModelError(f"cannot parse URDF {source}: {exc}") from None
    if root_el.tag != "robot":
        raise RobotModelError(f"URDF {source}: the root element is <{root_el.tag}>, expected <robot>")
    links: dict[str, Link] = {}
    for el in root_el.findall("link"):
        name = el.get("name")
        if not name:
            raise RobotModelError(f"URDF {source}: a <link> has no name")
        if name in links:
            raise RobotModelError(f"URDF {source}: link {name!r} is defined twice")
        try:
            visuals = tuple(g for v in el.findall("visual") if (g := _geometry(v, name, "visual")) is not None)
            collisions = tuple(g for c in el.findall("collision") if (g := _geometry(c, name, "collision")) is not None)
        except RobotModelError as exc:
            raise RobotModelError(f"{source}: {exc}") from None
        links[name] = Link(name, visuals, collisions)
    if not links:
        raise RobotModelError(f"URDF {source}: no <link> elements")
    joints_by_child: dict[str, Joint] = {}
    for el in root_el.findall("joint"):
        try:
            joint = _joint(el)
        except RobotModelError as exc:
            raise RobotModelError(f"{source}: {exc}") from None
        for end in (joint.parent, joint.child):
            if end not in links:
                raise RobotModelError(f"URDF {source}: joint {joint.name!r} refers to unknown link {end!r}")
        if joint.child in joints_by_child:
            raise RobotModelError(f"URDF {source}: link {joint.child!r} has two parent joints")
        joints_by_child[joint.child] = joint
    roots = [name for name in links if name not in joints_by_child]
    if len(roots) != 1:
        raise RobotModelError(
            f"URDF {source}: expected one root link (a link that is no joint's child), found {roots or 'none'}"
        )
    robot = UrdfRobot(root_el.get("name", ""), links, joints_by_child, roots[0], source)
    for name in links:  # every link must reach the root (no cycles)
        _path_to_root(robot, name)
    return robot


def _path_to_root(robot: UrdfRobot, link: str) -> list[Joint]:
    joints: list[Joint] = []
    seen = {link}
    while link != robot.root:
        joint = robot.joints_by_child.get(link)
        if joint is None:
            raise RobotModelError(f"URDF {robot.source}: link {link!r} is not connected to the root")
        link = joint.parent
        if link in seen:
            raise RobotModelError(f"URDF {robot.source}: the joints form a cycle through link {link!r}")
        seen.add(link)
        joints.append(joint)
    return joints[::-1]


def chain_to(robot: UrdfRobot, ee_link: str) -> list[Joint]:
    """Joints from the root to ``ee_link`` in chain order (fixed joints included)."""
    if ee_link not in robot.links:
        raise RobotModelError(f"unknown ee_link {ee_link!r}; links in {robot.source}: {', '.join(robot.links)}")
    joints = _path_to_root(robot, ee_link)
    for joint in joints:
        if joint.type not in SUPPORTED_JOINTS:
            raise RobotModelError(
                f"joint {joint.name!r} on the chain to {ee_link!r} has type {joint.type!r}; "
                f"supported: {', '.join(SUPPORTED_JOINTS)}"
            )
    return joints


def default_ee_link(robot: UrdfRobot) -> str:
    """The deepest link (most joints from the root); the first in document order on a tie."""
    depth = {name: len(_path_to_root(robot, name)) for name in robot.links}
    best = max(depth.values())
    return next(name for name in robot.links if depth[name] == best)


def resolve_mesh_path(
    filename: str,
    base_dir: Path,
    package_paths: Mapping[str, Path] | None,
    *,
    link: str,
) -> Path:
    """Resolve a URDF mesh filename to an existing file.

    ``package://NAME/REST`` -> ``package_paths[NAME] / REST``; ``file://PATH`` and plain paths are taken as
    absolute or relative to ``base_dir`` (the URDF's folder). Raises :class:`RobotModelError` naming the
    link for unknown packages, unsupported URI schemes and missing files.
    """
    if filename.startswith("package://"):
        rest = unquote(filename[len("package://") :])
        name, _, inner = rest.partition("/")
        known = package_paths or {}
        if name not in known:
            listed = f" (known: {', '.join(sorted(known))})" if known else ""
            raise RobotModelError(
                f"link {link!r}: mesh {filename!r} refers to ROS package {name!r}, which is not known{listed}; "
                f"give `package_paths` {name}=DIR, the folder that holds that package's files",
                param="package_paths",
            )
        path = Path(known[name]) / inner
    elif filename.startswith("file://"):
        path = Path(unquote(filename[len("file://") :]))
    elif "://" in filename:
        raise RobotModelError(f"link {link!r}: mesh {filename!r} uses an unsupported URI scheme")
    else:
        path = Path(filename)
    if not path.is_absolute():
        path = base_dir / path
    if not path.is_file():
        raise RobotModelError(f"link {link!r}: mesh file not found: {path} (URDF filename {filename!r})")
    return path


def geometry_mesh(
    geom: Geometry,
    base_dir: Path,
    package_paths: Mapping[str, Path] | None,
    *,
    link: str,
) -> tuple[np.ndarray, np.ndarray]:
    """Triangle mesh of one geometry element in the LINK frame (scale and origin applied).

    Returns vertices (V, 3) float64 and faces (F, 3) int32.
    """
    import trimesh

    if geom.kind == "mesh":
        assert geom.filename is not None
        path = resolve_mesh_path(geom.filename, base_dir, package_paths, link=link)
        try:
            mesh = trimesh.load(str(path), force="mesh")
        except Exception as exc:  # trimesh raises many types for unreadable / unsupported files
            raise RobotModelError(f"link {link!r}: cannot read mesh file {path}: {exc}") from None
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise RobotModelError(f"link {link!r}: mesh file {path} holds no triangles")
        vertices = np.asarray(mesh.vertices, dtype=np.float64) * np.asarray(geom.scale)
        faces = np.asarray(mesh.faces)
        if np.prod(geom.scale) < 0:  # a mirroring scale flips the winding
            faces = faces[:, ::-1]
    else:
        if geom.kind == "box":
            prim = trimesh.creation.box(extents=geom.size)
        elif geom.kind == "sphere":
            assert geom.radius is not None  # the parser sets it for spheres
            prim = trimesh.creation.icosphere(subdivisions=2, radius=geom.radius)
        elif geom.kind == "cylinder":
            assert geom.radius is not None  # the parser sets radius and length for cylinders
            prim = trimesh.creation.cylinder(radius=geom.radius, height=geom.length, sections=32)
        else:
            assert geom.radius is not None and geom.length is not None  # the parser sets both for capsules
            prim = trimesh.creation.capsule(radius=geom.radius, height=geom.length, count=[16, 16])
        vertices = np.asarray(prim.vertices, dtype=np.float64)
        faces = np.asarray(prim.faces)
    vertices = vertices @ geom.origin[:3, :3].T + geom.origin[:3, 3]
    return vertices, faces.astype(np.int32)
