"""Robot models: URDF loading, forward kinematics (numpy and torch), link meshes, the built-in Med 7.

``load_robot("med7")`` gives the built-in KUKA LBR Med 7 (real kinematics, generated geometry);
``load_robot("path/to/robot.urdf", package_paths={...})`` any serial URDF robot. Importing this package
is cheap: torch and trimesh are imported only when needed.
"""

from robotrack_data.robot.loader import load_robot, parse_package_paths
from robotrack_data.robot.med7 import builtin_med7
from robotrack_data.robot.model import LinkMesh, PosedMesh, RobotModel

__all__ = [
    "LinkMesh",
    "PosedMesh",
    "RobotModel",
    "builtin_med7",
    "load_robot",
    "parse_package_paths",
]
