"""Building :class:`RobotModel` objects: from a URDF file, or from the built-in Med 7."""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Literal

import numpy as np

from robotrack_data.errors import RobotModelError
from robotrack_data.robot.kinematics import SerialChain
from robotrack_data.robot.meshops import decimate
from robotrack_data.robot.model import LinkMesh, RobotModel
from robotrack_data.robot.urdf import (
    UrdfRobot,
    chain_to,
    default_ee_link,
    geometry_mesh,
    parse_urdf,
)

__all__ = ["assemble_model", "load_robot", "parse_package_paths"]

BUILTIN_NAMES = ("med7", "builtin:med7")
GEOMETRIES = ("visual", "collision")


def parse_package_paths(items: Iterable[str]) -> dict[str, Path]:
    """``NAME=DIR`` strings (CLI ``--package-path``) -> ``{NAME: Path(DIR)}``.

    Raises :class:`RobotModelError` for a missing ``=``, an empty or slash-containing name, an empty
    directory, a name given twice, or a directory that does not exist.
    """
    out: dict[str, Path] = {}
    for item in items:
        name, sep, folder = str(item).partition("=")
        name, folder = name.strip(), folder.strip()
        if not sep or not name or not folder or "/" in name:
            raise RobotModelError(
                f"bad `package_paths` entry {item!r}: expected NAME=DIR, e.g. lbr_description=/opt/ws/src",
                param="package_paths",
            )
        if name in out:
            raise RobotModelError(f"`package_paths`: {name!r} is given twice", param="package_paths")
        path = Path(folder).expanduser()
        if not path.is_dir():
            raise RobotModelError(f"`package_paths` {name}={folder}: {path} is not a directory", param="package_paths")
        out[name] = path
    return out


def _check_options(geometry: str, max_faces_per_link: int | None) -> None:
    if geometry not in GEOMETRIES:
        raise RobotModelError(f"geometry must be one of {GEOMETRIES}, got {geometry!r}")
    if max_faces_per_link is not None and (
        isinstance(max_faces_per_link, bool) or not isinstance(max_faces_per_link, int) or max_faces_per_link < 4
    ):
        raise RobotModelError(f"max_faces_per_link must be an integer >= 4, got {max_faces_per_link!r}")


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.flags.writeable = False
    return a


def _limit_faces(link: str, v: np.ndarray, f: np.ndarray, max_faces: int | None) -> tuple[np.ndarray, np.ndarray]:
    if max_faces is None or len(f) <= max_faces:
        return v, f
    try:
        return decimate(v, f, max_faces)
    except ValueError as exc:
        raise RobotModelError(f"link {link!r}: cannot decimate to {max_faces} faces: {exc}") from None


def assemble_model(
    urdf_text: str,
    *,
    source: str,
    ee_link: str | None,
    geometry: str,
    base_dir: Path | None = None,
    package_paths: Mapping[str, Path] | None = None,
    zero_pose_meshes: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None,
    max_faces_per_link: int | None = None,
) -> RobotModel:
    """Build a model from URDF text.

    Link meshes come from the URDF's ``geometry`` elements (mesh paths resolved against ``base_dir`` and
    ``package_paths``), or, when ``zero_pose_meshes`` is given, from those meshes: link -> (vertices in the
    BASE frame at q = 0, faces), moved here into their link frames.
    """
    _check_options(geometry, max_faces_per_link)
    robot: UrdfRobot = parse_urdf(urdf_text, source=source)
    ee = default_ee_link(robot) if ee_link is None else ee_link
    joints = chain_to(robot, ee)
    chain = SerialChain.from_joints(robot.root, joints)
    actuated = [j for j in joints if j.type != "fixed"]
    limits = np.array([[j.lower, j.upper] for j in actuated], dtype=np.float64).reshape(-1, 2)

    meshes: list[LinkMesh] = []
    if zero_pose_meshes is not None:
        T0 = chain.fk(np.zeros(chain.n_dof))
        for i, link in enumerate(chain.links):
            if link not in zero_pose_meshes:
                continue
            v, f = zero_pose_meshes[link]
            T_link_base = np.linalg.inv(T0[i])
            v = v @ T_link_base[:3, :3].T + T_link_base[:3, 3]
            v, f = _limit_faces(link, v, f, max_faces_per_link)
            meshes.append(LinkMesh(link, _readonly(v.astype(np.float64)), _readonly(f.astype(np.int32))))
    else:
        folder = base_dir if base_dir is not None else Path.cwd()
        for link in chain.links:
            elements = robot.links[link].visuals if geometry == "visual" else robot.links[link].collisions
            if not elements:
                continue
            parts = [geometry_mesh(g, folder, package_paths, link=link) for g in elements]
            offsets = np.cumsum([0] + [len(v) for v, _ in parts])
            v = np.concatenate([v for v, _ in parts])
            f = np.concatenate([f + off for (_, f), off in zip(parts, offsets[:-1], strict=True)])
            v, f = _limit_faces(link, v, f, max_faces_per_link)
            meshes.append(LinkMesh(link, _readonly(v), _readonly(f.astype(np.int32))))
        if not meshes:
            other = "collision" if geometry == "visual" else "visual"
            raise RobotModelError(
                f"{source}: no {geometry} geometry on the chain {robot.root} -> {ee}; try geometry={other!r}"
            )
    return RobotModel(
        name=robot.name or Path(source).stem,
        base_link=robot.root,
        ee_link=ee,
        joint_names=tuple(j.name for j in actuated),
        joint_limits=_readonly(limits),
        meshes=tuple(meshes),
        urdf_text=urdf_text,
        chain=chain,
        source=source,
        geometry=geometry,
    )


def load_robot(
    spec: str | os.PathLike[str] = "med7",
    *,
    ee_link: str | None = None,
    package_paths: Mapping[str, str | os.PathLike[str]] | None = None,
    geometry: Literal["visual", "collision"] = "visual",
    max_faces_per_link: int | None = None,
) -> RobotModel:
    """Load a robot: ``"med7"`` (or ``"builtin:med7"``) gives the built-in LBR Med 7, anything else is
    a URDF path.

    ``ee_link`` defaults to the deepest link of the longest chain from the root (``lbr_link_ee`` for the
    Med 7). ``package_paths`` maps ROS package names to folders for ``package://`` mesh URIs.
    ``geometry`` picks ``<visual>`` or ``<collision>`` elements (the built-in model has one geometry for
    both). ``max_faces_per_link`` decimates (quadric) link meshes with more faces.
    """
    _check_options(geometry, max_faces_per_link)
    if isinstance(spec, str) and spec.strip().lower() in BUILTIN_NAMES:
        from robotrack_data.robot.med7 import builtin_med7

        return builtin_med7(ee_link=ee_link, max_faces_per_link=max_faces_per_link)
    path = Path(spec).expanduser()
    if not path.exists():
        raise RobotModelError(f"URDF not found: {path} (use 'med7' for the built-in KUKA LBR Med 7)")
    if not path.is_file():
        raise RobotModelError(f"URDF path is not a file: {path}")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise RobotModelError(f"cannot read URDF {path}: {exc}") from None
    packages = {str(k): Path(v).expanduser() for k, v in (package_paths or {}).items()}
    return assemble_model(
        text,
        source=str(path),
        ee_link=ee_link,
        geometry=geometry,
        base_dir=path.resolve().parent,
        package_paths=packages,
        max_faces_per_link=max_faces_per_link,
    )
