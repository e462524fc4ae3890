"""The synthetic robot cell: background clutter, the robot on its cart, the tag plate, an operator.

Geometry is held in four groups, each in its own frame, so that a frame's render only re-poses
vertices: ``robot`` (robot base frame: the posed robot, its cart, the tag plate at the flange),
``operator_hand`` (base frame: an arm resting on a link, it moves with the robot), ``operator_body``
(its own frame, placed in the world per frame) and ``world`` (floor, walls, clutter). Faces are
ordered robot links first, so a face index below ``n_robot_faces`` is a robot face.

Shading is flat Lambert from a key light fixed in the world plus a weak headlight; background
surfaces get a procedural texture evaluated at their world position, so it stays put when the
camera moves. The printed tag is shaded by super-sampling the plate plane analytically (4 × 4 rays a
pixel), which gives anti-aliased, sub-pixel accurate marker edges.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from robotrack_data.camera import PinholeCamera
from robotrack_data.geometry import invert
from robotrack_data.render import face_normals, rasterize
from robotrack_data.robot import RobotModel
from robotrack_data.synth.shading import TEXTURE_BLOTCH, TEXTURE_FLOOR, TEXTURE_NONE, shade_pixels
from robotrack_data.synth.structures import Structure, capsule
from robotrack_data.synth.tag import TagSpec, tag_object_points

MAT_ROBOT, MAT_PLATE, MAT_TAG, MAT_CART, MAT_OPERATOR, MAT_WORLD, MAT_FLOOR, MAT_STRUCTURE = range(8)
GROUPS = ("robot", "operator_hand", "operator_body", "world")

ROBOT_ALBEDO = np.array([0.86, 0.87, 0.88])
ROBOT_ACCENT = np.array([0.62, 0.64, 0.68])
TAG_BLACK, TAG_WHITE = 0.04, 0.92
SUPERSAMPLE = 4
_BEHIND_CAMERA = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, -100.0], [0, 0, 0, 1.0]])


@dataclass
class _Group:
    vertices: list[np.ndarray] = field(default_factory=list)
    faces: list[np.ndarray] = field(default_factory=list)
    albedo: list[np.ndarray] = field(default_factory=list)
    material: list[np.ndarray] = field(default_factory=list)
    label: list[np.ndarray] = field(default_factory=list)
    n_vertices: int = 0

    def add(
        self,
        vertices: np.ndarray,
        faces: np.ndarray,
        albedo: np.ndarray,
        material: int | np.ndarray,
        label: int | np.ndarray = -1,
    ) -> None:
        n_faces = len(faces)
        self.faces.append(np.asarray(faces, dtype=np.int64) + self.n_vertices)
        self.vertices.append(np.asarray(vertices, dtype=np.float64))
        self.albedo.append(np.broadcast_to(np.asarray(albedo, dtype=np.float32), (n_faces, 3)))
        self.material.append(np.broadcast_to(np.asarray(material, dtype=np.int8), (n_faces,)))
        self.label.append(np.broadcast_to(np.asarray(label, dtype=np.int16), (n_faces,)))
        self.n_vertices += len(vertices)

    def add_mesh(self, mesh: trimesh.Trimesh, albedo: np.ndarray, material: int) -> None:
        self.add(mesh.vertices, mesh.faces, albedo, material)


def _box(extents: tuple[float, float, float], centre: tuple[float, float, float], yaw: float = 0.0) -> trimesh.Trimesh:
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = centre
    return trimesh.creation.box(extents=extents, transform=T)


def _background(group: _Group, rng: np.random.Generator, robot_xy: np.ndarray, camera_xy: np.ndarray) -> None:
    """Floor, walls and 8–14 pieces of furniture and equipment, kept out of the camera–robot corridor."""
    floor = trimesh.Trimesh(vertices=[[-8, -8, 0], [8, -8, 0], [8, 8, 0], [-8, 8, 0]], faces=[[0, 1, 2], [0, 2, 3]])
    floor.apply_translation([robot_xy[0], robot_xy[1], 0.0])
    group.add_mesh(floor, np.array([0.55, 0.52, 0.47]) * rng.uniform(0.85, 1.1), MAT_FLOOR)
    ceiling = trimesh.Trimesh(
        vertices=np.asarray(floor.vertices) + np.array([0.0, 0.0, 3.0]), faces=[[0, 2, 1], [0, 3, 2]]
    )
    group.add_mesh(ceiling, np.array([0.85, 0.85, 0.82]), MAT_WORLD)
    half = rng.uniform(3.5, 4.5)
    for k in range(4):
        angle = k * np.pi / 2
        n = np.array([np.cos(angle), np.sin(angle)])
        centre = robot_xy + n * half
        wall = _box((0.1, 2 * half, 3.0), (centre[0], centre[1], 1.5), yaw=angle)
        group.add_mesh(wall, rng.uniform(0.55, 0.8, 3), MAT_WORLD)
    view = camera_xy - robot_xy
    view_angle = np.arctan2(view[1], view[0])
    placed = 0
    while placed < rng.integers(8, 15):
        r = rng.uniform(1.0, 3.2)
        a = rng.uniform(-np.pi, np.pi)
        if abs(np.angle(np.exp(1j * (a - view_angle)))) < np.deg2rad(55):
            continue
        xy = robot_xy + r * np.array([np.cos(a), np.sin(a)])
        albedo = rng.uniform(0.15, 0.75, 3)
        if rng.uniform() < 0.25:  # an equipment pole or stand
            pole = trimesh.creation.cylinder(radius=rng.uniform(0.03, 0.08), height=rng.uniform(1.2, 2.0))
            pole.apply_translation([xy[0], xy[1], pole.extents[2] / 2])
            group.add_mesh(pole, albedo, MAT_WORLD)
        else:
            ex = (rng.uniform(0.3, 1.2), rng.uniform(0.3, 1.2), rng.uniform(0.4, 1.9))
            group.add_mesh(_box(ex, (xy[0], xy[1], ex[2] / 2), yaw=rng.uniform(0, np.pi)), albedo, MAT_WORLD)
        placed += 1


@dataclass(frozen=True)
class ViewRender:
    """One rendered view: linear RGB (``None`` when not shaded), exact robot link labels, depth, raster face
    ids and the pixels where a thin attached structure (:mod:`robotrack_data.synth.structures`) is visible."""

    rgb: np.ndarray | None  # (H, W, 3) float32 in [0, 1]
    labels: np.ndarray  # (H, W) int16: robot link index (RobotModel.meshes), -1 elsewhere
    depth: np.ndarray  # (H, W) float32 metres (optical z), +inf where empty
    face_id: np.ndarray  # (H, W) int32
    structure: np.ndarray  # (H, W) bool


class CellScene:
    """The complete synthetic scene of one sequence (joints fixed, so the robot is posed once)."""

    def __init__(
        self,
        robot: RobotModel,
        q: np.ndarray,
        tag: TagSpec,
        T_ee_tag: np.ndarray,
        cart_height_m: float,
        rng: np.random.Generator,
        *,
        robot_xy: np.ndarray,
        camera_xy: np.ndarray,
        operator: str = "none",
        structures: tuple[Structure, ...] | list[Structure] = (),
    ) -> None:
        self.tag = tag
        self.fk = robot.fk(q)
        self.T_base_tag = robot.T_base_ee(q) @ T_ee_tag
        groups = {name: _Group() for name in GROUPS}

        posed = robot.posed_mesh(q)
        link_albedo = np.where((np.arange(len(robot.meshes)) % 2 == 0)[:, None], ROBOT_ALBEDO, ROBOT_ACCENT)
        groups["robot"].add(posed.vertices, posed.faces, link_albedo[posed.face_link], MAT_ROBOT, posed.face_link)
        self.n_robot_faces = len(posed.faces)

        pv, pf, front = tag.plate_mesh()
        pv_base = pv @ self.T_base_tag[:3, :3].T + self.T_base_tag[:3, 3]
        groups["robot"].add(pv_base, pf, np.full(3, TAG_WHITE), np.where(front, MAT_TAG, MAT_PLATE))
        for structure in structures:  # dark cables and instruments, moving with the robot
            groups["robot"].add(structure.vertices, structure.faces, np.array([0.1, 0.1, 0.11]), MAT_STRUCTURE)
        self.structures = tuple(structures)
        cart = _box((0.62, 0.62, cart_height_m - 0.02), (0.0, 0.0, -cart_height_m / 2 - 0.01))
        groups["robot"].add_mesh(cart, np.array([0.25, 0.27, 0.3]), MAT_CART)
        for wheel_x in (-0.25, 0.25):
            for wheel_y in (-0.25, 0.25):
                wheel = trimesh.creation.cylinder(radius=0.05, height=0.04)
                wheel.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
                wheel.apply_translation([wheel_x, wheel_y, -cart_height_m + 0.05])
                groups["robot"].add_mesh(wheel, np.array([0.08, 0.08, 0.08]), MAT_CART)

        self.operator = operator
        if operator != "none":
            self._operator(groups, robot, rng, camera_xy - robot_xy)
        _background(groups["world"], rng, robot_xy, camera_xy)

        self._ranges: dict[str, tuple[int, int]] = {}
        vertices: list[np.ndarray] = []
        faces: list[np.ndarray] = []
        albedo: list[np.ndarray] = []
        material: list[np.ndarray] = []
        label: list[np.ndarray] = []
        v_off = 0
        for name in GROUPS:
            g = groups[name]
            start = v_off
            if g.vertices:
                vertices.extend(g.vertices)
                faces.extend(f + v_off for f in g.faces)
                albedo.extend(g.albedo)
                material.extend(g.material)
                label.extend(g.label)
                v_off += g.n_vertices
            self._ranges[name] = (start, v_off)
        self.vertices = np.concatenate(vertices)
        self.faces = np.concatenate(faces).astype(np.int32)
        self.albedo = np.concatenate(albedo).astype(np.float32)
        self.material = np.concatenate(material).astype(np.int8)
        self.face_label = np.concatenate(label).astype(np.int16)
        self.robot_label = np.where(np.arange(len(self.faces)) < self.n_robot_faces, self.face_label, -1).astype(
            np.int16
        )
        self.face_texture = np.select(
            [self.material == MAT_FLOOR, self.material == MAT_WORLD], [TEXTURE_FLOOR, TEXTURE_BLOTCH], TEXTURE_NONE
        ).astype(np.int8)
        # the robot's scene without the operator and the world (the thin structures kept: what they hide is not
        # the operator's occlusion)
        self.robot_only_faces = np.flatnonzero(
            np.isin(self.material, (MAT_ROBOT, MAT_PLATE, MAT_TAG, MAT_CART, MAT_STRUCTURE))
        )
        self.light_world = np.array([0.35, -0.45, 1.0]) / np.linalg.norm([0.35, -0.45, 1.0])

    # -- the operator ------------------------------------------------------------------------------
    def _operator(
        self, groups: dict[str, _Group], robot: RobotModel, rng: np.random.Generator, view_xy: np.ndarray
    ) -> None:
        """An arm whose hand rests on a middle link (mild), plus a torso that crosses the view (severe)."""
        links = [m.link for m in robot.meshes]
        link = links[len(links) // 2]
        centre = self.fk[link][:3, 3]
        toward_cam = np.array([view_xy[0], view_xy[1], 0.0]) / np.linalg.norm(view_xy)
        side = np.cross([0.0, 0.0, 1.0], toward_cam) * rng.choice([-1.0, 1.0])
        hand = centre + toward_cam * 0.11
        wrist = hand + side * 0.09 - [0, 0, 0.02]
        elbow = wrist + side * 0.27 + toward_cam * 0.12 - [0, 0, 0.12]
        shoulder = elbow + side * 0.12 + toward_cam * 0.15 + [0, 0, 0.26]
        skin, sleeve = np.array([0.78, 0.58, 0.47]), np.array([0.22, 0.38, 0.58])
        hand_group = groups["operator_hand"]
        hand_group.add_mesh(
            trimesh.creation.icosphere(subdivisions=2, radius=0.045).apply_translation(hand), skin, MAT_OPERATOR
        )
        hand_group.add_mesh(capsule(wrist, elbow, 0.04), sleeve, MAT_OPERATOR)
        hand_group.add_mesh(capsule(hand, wrist, 0.032), skin, MAT_OPERATOR)
        hand_group.add_mesh(capsule(elbow, shoulder, 0.05), sleeve, MAT_OPERATOR)
        if self.operator == "severe":
            body = groups["operator_body"]
            body.add_mesh(capsule([0, 0, 0.55], [0, 0, 1.35], 0.19), sleeve * 0.9, MAT_OPERATOR)
            body.add_mesh(
                trimesh.creation.icosphere(subdivisions=2, radius=0.11).apply_translation([0, 0, 1.62]),
                skin,
                MAT_OPERATOR,
            )
            body.add_mesh(capsule([0.0, -0.1, 0.0], [0.0, -0.1, 0.55], 0.08), sleeve * 0.7, MAT_OPERATOR)
            body.add_mesh(capsule([0.0, 0.1, 0.0], [0.0, 0.1, 0.55], 0.08), sleeve * 0.7, MAT_OPERATOR)

    # -- rendering ---------------------------------------------------------------------------------
    def posed_vertices(
        self, T_cam_world: np.ndarray, T_world_base: np.ndarray, T_world_body: np.ndarray | None
    ) -> np.ndarray:
        """All scene vertices ``(V, 3)`` in the camera optical frame."""
        out = np.empty_like(self.vertices)
        T_cam_base = T_cam_world @ T_world_base
        poses = {
            "robot": T_cam_base,
            "operator_hand": T_cam_base,
            # an absent body is parked behind the camera, where the rasteriser skips it
            "operator_body": T_cam_world @ T_world_body if T_world_body is not None else _BEHIND_CAMERA,
            "world": T_cam_world,
        }
        for name, (a, b) in self._ranges.items():
            if b > a:
                T = poses[name]
                out[a:b] = self.vertices[a:b] @ T[:3, :3].T + T[:3, 3]
        return out

    def render(
        self,
        camera: PinholeCamera,
        T_world_cam: np.ndarray,
        T_world_base: np.ndarray,
        T_world_body: np.ndarray | None = None,
        *,
        shade: bool = True,
    ) -> ViewRender:
        """Render one view; ``T_world_body`` places the severe-occlusion torso (None: out of the scene).
        ``shade=False`` leaves the colour out (``rgb`` None): labels, depth and face ids only."""
        T_cam_world = invert(T_world_cam)
        verts = self.posed_vertices(T_cam_world, T_world_base, T_world_body)
        raster = rasterize(verts, self.faces, camera.K, camera.width, camera.height)
        face_id = raster.face_id
        depth = raster.depth
        visible = np.maximum(face_id, 0)
        structure = (face_id >= 0) & (self.material[visible] == MAT_STRUCTURE)
        if not shade:
            labels = np.where(face_id >= 0, self.robot_label[visible], -1).astype(np.int16)
            return ViewRender(rgb=None, labels=labels, depth=depth, face_id=face_id, structure=structure)
        rgb, labels = self._shade(camera, T_world_cam, face_id, depth, verts)
        self._print_tag(rgb, camera, T_cam_world @ T_world_base @ self.T_base_tag, face_id)
        return ViewRender(rgb=rgb, labels=labels, depth=depth, face_id=face_id, structure=structure)

    def robot_pixels_unoccluded(self, camera: PinholeCamera, T_world_cam: np.ndarray, T_world_base: np.ndarray) -> int:
        """Robot pixels in a render without the operator (to measure how much the operator hides)."""
        T_cam_world = invert(T_world_cam)
        verts = self.posed_vertices(T_cam_world, T_world_base, None)
        raster = rasterize(verts, self.faces[self.robot_only_faces], camera.K, camera.width, camera.height)
        ids = raster.face_id
        return int(np.count_nonzero((ids >= 0) & (self.robot_only_faces[np.maximum(ids, 0)] < self.n_robot_faces)))

    def _shade(
        self,
        camera: PinholeCamera,
        T_world_cam: np.ndarray,
        face_id: np.ndarray,
        depth: np.ndarray,
        verts_cam: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Flat Lambert colours with world-fixed textures, and robot link labels."""
        key = T_world_cam[:3, :3].T @ self.light_world
        n_cam = face_normals(verts_cam, self.faces)
        intensity = 0.28 + 0.62 * np.abs(n_cam @ key) + 0.18 * np.abs(n_cam[:, 2])
        face_rgb = self.albedo * intensity[:, None].astype(np.float32)
        return shade_pixels(face_id, depth, face_rgb, self.face_texture, self.robot_label, camera.K, T_world_cam)

    def _print_tag(self, rgb: np.ndarray, camera: PinholeCamera, T_cam_tag: np.ndarray, face_id: np.ndarray) -> None:
        on_tag = (face_id >= 0) & (self.material[np.maximum(face_id, 0)] == MAT_TAG)
        if not np.any(on_tag):
            return
        vs, us = np.nonzero(on_tag)
        offsets = (np.arange(SUPERSAMPLE) + 0.5) / SUPERSAMPLE - 0.5
        ox, oy = np.meshgrid(offsets, offsets)
        u = us[:, None] + ox.reshape(1, -1)
        v = vs[:, None] + oy.reshape(1, -1)
        d = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u)], axis=-1)
        origin, x_axis, y_axis, normal = T_cam_tag[:3, 3], T_cam_tag[:3, 0], T_cam_tag[:3, 1], T_cam_tag[:3, 2]
        t = (origin @ normal) / (d @ normal)
        p = d * t[..., None] - origin
        reflectance = self.tag.intensity(p @ x_axis, p @ y_axis).mean(axis=1)
        printed = TAG_BLACK + (TAG_WHITE - TAG_BLACK) * reflectance
        shade = rgb[vs, us] / TAG_WHITE
        rgb[vs, us] = np.clip(shade * printed[:, None], 0.0, 1.0)

    def tag_corners_cam(self, T_cam_base: np.ndarray) -> np.ndarray:
        """The tag's 4 corners ``(4, 3)`` in a camera frame given that camera's ``T_cam_base``."""
        T_cam_tag = T_cam_base @ self.T_base_tag
        return tag_object_points(self.tag.size_m) @ T_cam_tag[:3, :3].T + T_cam_tag[:3, 3]

    def tag_visible(
        self, camera: PinholeCamera, T_cam_base: np.ndarray, face_id: np.ndarray
    ) -> tuple[bool, np.ndarray]:
        """Corner pixels ``(4, 2)`` and whether all four are in the image, unoccluded and facing the camera."""
        corners = self.tag_corners_cam(T_cam_base)
        T_cam_tag = T_cam_base @ self.T_base_tag
        if np.any(corners[:, 2] <= 0):
            return False, np.full((4, 2), np.nan)
        uv = camera.project(corners)
        facing = float(T_cam_tag[:3, 2] @ T_cam_tag[:3, 3]) < 0
        if not facing or not np.all(camera.in_image(uv, margin=2.0)):
            return False, uv
        px = np.clip(np.rint(uv).astype(int), 0, [camera.width - 1, camera.height - 1])
        ids = face_id[px[:, 1], px[:, 0]]
        ok = np.all((ids >= 0) & (self.material[np.maximum(ids, 0)] == MAT_TAG))
        return bool(ok), uv
