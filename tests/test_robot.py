"""Tests of robotrack_data.robot: URDF loading, FK (numpy / torch / pytorch-kinematics), meshes, Med 7.

Tests that compare with the real LBR Med 7 description skip when it is absent (conftest's ``med7_dir``;
RTD_MED7_DIR points elsewhere).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from robotrack_data.errors import RobotModelError
from robotrack_data.robot import (
    LinkMesh,
    PosedMesh,
    RobotModel,
    builtin_med7,
    load_robot,
    parse_package_paths,
)

MED7_JOINTS = tuple(f"lbr_A{i}" for i in range(1, 8))
MED7_LIMITS = np.array([2.967060, 2.094395, 2.967060, 2.094395, 2.967060, 2.094395, 3.054326])


@pytest.fixture(scope="module")
def med7_urdf(med7_dir: Path) -> Path:
    """The real Med 7 URDF (``med7_dir`` from conftest skips when the description is absent)."""
    return med7_dir / "lbr_med7.urdf"


@pytest.fixture(scope="module")
def builtin() -> RobotModel:
    return builtin_med7()


@pytest.fixture(scope="module")
def real(med7_urdf: Path) -> RobotModel:
    return load_robot(med7_urdf, geometry="collision")


def _random_q(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(-MED7_LIMITS, MED7_LIMITS, size=(n, 7))


def _pk_fk(urdf_text: str, ee: str, q: np.ndarray) -> dict[str, np.ndarray]:
    """Reference FK by pytorch-kinematics in float64.

    pytorch-kinematics 0.10 parses URDF numbers into float32 tensors (``chain.to(float64)`` keeps the
    rounding, ~1e-8 m), so its three constructors are patched here to build in float64 from the start.
    """
    import functools

    import pytorch_kinematics as pk
    import pytorch_kinematics.transforms as tf
    from pytorch_kinematics import chain as pk_chain
    from pytorch_kinematics import frame as pk_frame
    from pytorch_kinematics import urdf as pk_urdf

    f64 = torch.float64

    def convert_transform(origin):  # type: ignore[no-untyped-def]
        if origin is None:
            return tf.Transform3d(dtype=f64)
        rot = tf.quaternion_from_euler(torch.tensor(origin.rpy, dtype=f64), "sxyz")
        return tf.Transform3d(rot=rot, pos=torch.tensor(origin.xyz, dtype=f64), dtype=f64)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(pk_urdf, "_convert_transform", convert_transform)
        mp.setattr(pk_frame.Joint, "__init__", functools.partialmethod(pk_frame.Joint.__init__, dtype=f64))
        mp.setattr(pk_chain.Chain, "__init__", functools.partialmethod(pk_chain.Chain.__init__, dtype=f64))
        chain = pk.build_serial_chain_from_urdf(urdf_text, ee).to(dtype=f64)
    out = chain.forward_kinematics(torch.as_tensor(q, dtype=f64), end_only=False)
    return {name: t.get_matrix().numpy() for name, t in out.items()}


# ------------------------------------------------------------------------------------------------
# Built-in model


def test_import_is_cheap() -> None:
    code = "import sys, robotrack_data.robot; print(sorted(m for m in ('torch', 'trimesh') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_builtin_structure(builtin: RobotModel) -> None:
    assert builtin.name == "lbr_med7"
    assert builtin.base_link == "lbr_link_0" and builtin.ee_link == "lbr_link_ee"
    assert builtin.joint_names == MED7_JOINTS
    np.testing.assert_allclose(builtin.joint_limits, np.stack([-MED7_LIMITS, MED7_LIMITS], 1), atol=1e-12)
    assert [m.link for m in builtin.meshes] == [f"lbr_link_{i}" for i in range(8)]
    assert 8000 <= builtin.n_faces <= 20000
    for mesh in builtin.meshes:
        assert isinstance(mesh, LinkMesh)
        assert mesh.vertices.dtype == np.float64 and mesh.vertices.shape[1] == 3
        assert mesh.faces.dtype == np.int32 and mesh.faces.shape[1] == 3
        tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
        assert tm.is_watertight and tm.volume > 0, mesh.link  # closed, outward-facing
    assert builtin_med7() is builtin  # cached
    assert load_robot("med7") is builtin
    desc = builtin.describe()
    json.dumps(desc)
    assert desc["source"] == "builtin:med7" and desc["n_faces"] == builtin.n_faces
    assert list(desc["faces_per_link"]) == [m.link for m in builtin.meshes]
    assert [j["name"] for j in desc["joints"]] == list(MED7_JOINTS)
    assert "<robot" in builtin.urdf_text and "lbr_A7" in builtin.urdf_text


def test_builtin_fk_equals_real_urdf(builtin: RobotModel, med7_urdf: Path) -> None:
    q = _random_q(50, seed=1)
    ref = _pk_fk(med7_urdf.read_text(), "lbr_link_ee", q)
    ours = builtin.fk(q)
    assert list(ours) == list(ref)
    for link in ref:
        np.testing.assert_allclose(ours[link], ref[link], atol=1e-9, rtol=0)
    for k in range(5):  # one configuration at a time
        T = builtin.fk(q[k])
        for link in ref:
            np.testing.assert_allclose(T[link], ref[link][k], atol=1e-9, rtol=0)
        np.testing.assert_allclose(builtin.T_base_ee(q[k]), ref["lbr_link_ee"][k], atol=1e-9, rtol=0)


def test_builtin_fk_equals_pk_on_generated_urdf(builtin: RobotModel) -> None:
    q = _random_q(20, seed=7)
    ref = _pk_fk(builtin.urdf_text, "lbr_link_ee", q)
    ours = builtin.fk(q)
    assert list(ours) == list(ref) == list(builtin.links)
    for link in ref:
        np.testing.assert_allclose(ours[link], ref[link], atol=1e-12, rtol=0)
    np.testing.assert_allclose(builtin.T_base_ee(np.zeros(7))[:3, 3], [0, 0, 1.266], atol=1e-15)


def test_fk_numpy_equals_torch(builtin: RobotModel) -> None:
    q = _random_q(20, seed=2)
    ref = builtin.fk(q)
    got = builtin.fk_torch(torch.as_tensor(q))
    assert list(got) == list(ref)
    for link in ref:
        assert got[link].dtype == torch.float64 and got[link].shape == (20, 4, 4)
        np.testing.assert_allclose(got[link].numpy(), ref[link], atol=1e-12, rtol=0)
    single = builtin.fk_torch(torch.as_tensor(q[0], dtype=torch.float32))
    assert single["lbr_link_ee"].dtype == torch.float32 and single["lbr_link_ee"].shape == (4, 4)
    np.testing.assert_allclose(single["lbr_link_ee"].numpy(), ref["lbr_link_ee"][0], atol=1e-5)
    batch = builtin.fk_torch(torch.zeros(2, 3, 7, dtype=torch.float64))
    assert batch["lbr_link_4"].shape == (2, 3, 4, 4)


def test_fk_torch_gradcheck(builtin: RobotModel) -> None:
    q = torch.as_tensor(_random_q(2, seed=3), dtype=torch.float64).requires_grad_(True)

    def f(x: torch.Tensor) -> torch.Tensor:
        T = builtin.fk_torch(x)
        return torch.stack([T["lbr_link_ee"], T["lbr_link_3"]], dim=0)

    assert torch.autograd.gradcheck(f, (q,), eps=1e-6, atol=1e-7)


def test_posed_mesh_face_link(builtin: RobotModel) -> None:
    q = _random_q(1, seed=4)[0]
    posed = builtin.posed_mesh(q)
    assert isinstance(posed, PosedMesh)
    assert posed.vertices.dtype == np.float64 and posed.faces.dtype == np.int32
    assert posed.face_link.dtype == np.int16 and posed.face_link.shape == (builtin.n_faces,)
    assert posed.faces.max() < len(posed.vertices)
    T = builtin.fk(q)
    for i, mesh in enumerate(builtin.meshes):
        sel = posed.faces[posed.face_link == i]
        assert len(sel) == len(mesh.faces)
        expected = mesh.vertices @ T[mesh.link][:3, :3].T + T[mesh.link][:3, 3]
        np.testing.assert_allclose(posed.vertices[sel], expected[mesh.faces], atol=1e-12)


def test_builtin_ee_and_decimation() -> None:
    short = builtin_med7(ee_link="lbr_link_4")
    assert short.joint_names == MED7_JOINTS[:4]
    assert [m.link for m in short.meshes] == [f"lbr_link_{i}" for i in range(5)]
    assert list(short.fk(np.zeros(4)))[-1] == "lbr_link_4"
    small = builtin_med7(max_faces_per_link=600)
    assert all(0 < len(m.faces) <= 600 for m in small.meshes)
    assert small.n_faces < builtin_med7().n_faces


# ------------------------------------------------------------------------------------------------
# Shape fidelity of the built-in geometry against the real meshes


def _surface_distance(a: trimesh.Trimesh, b: trimesh.Trimesh, n: int = 3000, dense: int = 150_000) -> float:
    """Mean distance of n surface samples of a to the surface of b (nearest of dense samples of b)."""
    from scipy.spatial import cKDTree

    pa, _ = trimesh.sample.sample_surface(a, n, seed=11)
    pb, _ = trimesh.sample.sample_surface(b, dense, seed=12)
    return float(cKDTree(pb).query(pa)[0].mean())


def _tm(posed: PosedMesh, mask: np.ndarray | None = None) -> trimesh.Trimesh:
    faces = posed.faces if mask is None else posed.faces[mask]
    return trimesh.Trimesh(posed.vertices, faces, process=False)


def test_builtin_shape_fidelity(builtin: RobotModel, real: RobotModel) -> None:
    assert [m.link for m in real.meshes] == [m.link for m in builtin.meshes]
    assert real.n_faces == 73020
    for k, q in enumerate(_random_q(3, seed=5)):
        pb, pr = builtin.posed_mesh(q), real.posed_mesh(q)
        d = 0.5 * (_surface_distance(_tm(pb), _tm(pr)) + _surface_distance(_tm(pr), _tm(pb)))
        assert d <= 0.010, f"configuration {k}: mean symmetric surface distance {d * 1000:.1f} mm"
    # per link, in the link frames
    for mb, mr in zip(builtin.meshes, real.meshes, strict=True):
        tb = trimesh.Trimesh(mb.vertices, mb.faces, process=False)
        tr = trimesh.Trimesh(mr.vertices, mr.faces)
        d = 0.5 * (_surface_distance(tb, tr, 2000, 60_000) + _surface_distance(tr, tb, 2000, 60_000))
        assert d <= 0.005, f"{mb.link}: mean symmetric surface distance {d * 1000:.1f} mm"
        ratio = abs(tb.volume) / abs(tr.volume)
        assert 0.75 <= ratio <= 1.25, f"{mb.link}: volume ratio {ratio:.2f}"


# ------------------------------------------------------------------------------------------------
# URDF loading


def test_load_real_urdf(real: RobotModel, med7_urdf: Path) -> None:
    assert real.joint_names == MED7_JOINTS and real.ee_link == "lbr_link_ee"
    assert real.source == str(med7_urdf) and real.geometry == "collision"
    # link meshes are in the link frames: the STLs are modelled in the zero pose, so at q = 0 the posed
    # vertices are the raw STL vertices
    posed = real.posed_mesh(np.zeros(7))
    stl = trimesh.load(med7_urdf.parent / "meshes/collision/link_3.stl")
    sel = posed.faces[posed.face_link == 3]
    np.testing.assert_allclose(np.sort(posed.vertices[np.unique(sel)], axis=0), np.sort(stl.vertices, axis=0))
    small = load_robot(med7_urdf, max_faces_per_link=500)
    assert all(0 < len(m.faces) <= 500 for m in small.meshes)


def _write_box(path: Path, extents: tuple[float, float, float] = (0.1, 0.2, 0.3)) -> trimesh.Trimesh:
    box = trimesh.creation.box(extents=extents)
    path.parent.mkdir(parents=True, exist_ok=True)
    box.export(path)
    return box


def _urdf(links: str, joints: str, name: str = "toy") -> str:
    return f'<?xml version="1.0"?>\n<robot name="{name}">\n{links}\n{joints}\n</robot>\n'


LIMIT = '<limit lower="-1" upper="1" effort="1" velocity="1"/>'


def _joint(
    name: str,
    parent: str,
    child: str,
    jtype: str = "revolute",
    xyz: str = "0 0 0.1",
    rpy: str = "0 0 0",
    axis: str = "0 0 1",
    limit: str = LIMIT,
) -> str:
    return (
        f'<joint name="{name}" type="{jtype}"><origin xyz="{xyz}" rpy="{rpy}"/>'
        f'<parent link="{parent}"/><child link="{child}"/><axis xyz="{axis}"/>{limit}</joint>'
    )


def _mesh_link(name: str, visual: str, collision: str = "", origin: str = "") -> str:
    col = f"<collision>{origin}<geometry>{collision}</geometry></collision>" if collision else ""
    return f'<link name="{name}"><visual>{origin}<geometry>{visual}</geometry></visual>{col}</link>'


def test_mesh_path_resolution(tmp_path: Path) -> None:
    box = _write_box(tmp_path / "pkgroot" / "meshes" / "box.stl")
    absolute = tmp_path / "elsewhere" / "abs box.stl"
    _write_box(absolute)
    (tmp_path / "robot").mkdir()
    _write_box(tmp_path / "robot" / "meshes" / "rel.stl")
    origin = '<origin xyz="0.1 0.2 0.3" rpy="0 0 1.5707963267948966"/>'
    links = "\n".join(
        [
            _mesh_link("base", '<mesh filename="meshes/rel.stl"/>', origin=origin),
            _mesh_link("l1", f'<mesh filename="file://{absolute.as_posix().replace(" ", "%20")}"/>'),
            _mesh_link("l2", '<mesh filename="package://my_pkg/meshes/box.stl" scale="2 2 2"/>'),
        ]
    )
    joints = _joint("j1", "base", "l1") + _joint("j2", "l1", "l2")
    urdf = tmp_path / "robot" / "toy.urdf"
    urdf.write_text(_urdf(links, joints))

    model = load_robot(urdf, package_paths={"my_pkg": tmp_path / "pkgroot"})
    assert [m.link for m in model.meshes] == ["base", "l1", "l2"]
    assert model.ee_link == "l2" and model.joint_names == ("j1", "j2")
    base, l1, l2 = model.meshes
    # origin applied: rotation by 90 deg about z maps the box's x extent onto y, then the offset
    # (STL stores float32, hence the tolerance)
    np.testing.assert_allclose(base.vertices.min(0), [0.1 - 0.1, 0.2 - 0.05, 0.3 - 0.15], atol=1e-6)
    np.testing.assert_allclose(l1.vertices.min(0), box.bounds[0], atol=1e-6)
    np.testing.assert_allclose(l2.vertices.max(0), 2 * box.bounds[1], atol=1e-6)  # scale applied

    with pytest.raises(RobotModelError, match=r"`package_paths` my_pkg=DIR") as err:
        load_robot(urdf)
    assert "l2" in str(err.value)
    with pytest.raises(RobotModelError, match="known: other"):
        load_robot(urdf, package_paths={"other": tmp_path})
    # package-relative file missing: names the file and the link
    with pytest.raises(RobotModelError, match=r"link 'l2'.*box\.stl"):
        load_robot(urdf, package_paths={"my_pkg": tmp_path / "robot"})


def test_visual_collision_and_primitives(tmp_path: Path) -> None:
    links = "\n".join(
        [
            _mesh_link("base", '<box size="0.1 0.2 0.3"/>', '<sphere radius="0.05"/>'),
            _mesh_link("l1", '<cylinder radius="0.02" length="0.2"/>', '<capsule radius="0.02" length="0.1"/>'),
            '<link name="tool"/>',
        ]
    )
    joints = _joint("j1", "base", "l1") + _joint("jt", "l1", "tool", jtype="fixed", limit="")
    urdf = tmp_path / "prims.urdf"
    urdf.write_text(_urdf(links, joints))
    vis = load_robot(urdf, geometry="visual")
    col = load_robot(urdf, geometry="collision")
    assert vis.ee_link == "tool" and vis.joint_names == ("j1",)
    assert len(vis.meshes[0].faces) == 12  # a box
    np.testing.assert_allclose(np.ptp(vis.meshes[0].vertices, axis=0), [0.1, 0.2, 0.3])
    np.testing.assert_allclose(np.linalg.norm(col.meshes[0].vertices, axis=1), 0.05)  # a sphere
    np.testing.assert_allclose(np.ptp(vis.meshes[1].vertices[:, 2]), 0.2)  # cylinder along z
    np.testing.assert_allclose(np.ptp(col.meshes[1].vertices[:, 2]), 0.14)  # capsule: length + 2 r
    assert vis.n_faces != col.n_faces

    only_visual = tmp_path / "vis_only.urdf"
    only_visual.write_text(
        _urdf(_mesh_link("base", '<box size="1 1 1"/>') + '<link name="l1"/>', _joint("j1", "base", "l1"))
    )
    with pytest.raises(RobotModelError, match="no collision geometry"):
        load_robot(only_visual, geometry="collision")


def test_decimation_of_urdf_meshes(tmp_path: Path) -> None:
    trimesh.creation.icosphere(subdivisions=4, radius=0.1).export(tmp_path / "ball.stl")  # 5120 faces
    urdf = tmp_path / "ball.urdf"
    urdf.write_text(
        _urdf(_mesh_link("base", '<mesh filename="ball.stl"/>') + '<link name="l1"/>', _joint("j1", "base", "l1"))
    )
    full = load_robot(urdf)
    small = load_robot(urdf, max_faces_per_link=300)
    assert len(full.meshes[0].faces) == 5120
    assert 0 < len(small.meshes[0].faces) <= 300
    np.testing.assert_allclose(np.linalg.norm(small.meshes[0].vertices, axis=1), 0.1, atol=0.01)


def test_generic_chain_matches_pytorch_kinematics(tmp_path: Path) -> None:
    """rpy origins, a non-unit axis, prismatic, continuous and fixed joints, and a side branch."""
    links = "".join(f'<link name="{n}"/>' for n in ("base", "a", "b", "c", "d", "tip", "side1", "side2"))
    joints = "".join(
        [
            _joint("ja", "base", "a", xyz="0.1 -0.2 0.3", rpy="0.3 -0.7 1.1", axis="1 2 3"),
            _joint("jb", "a", "b", jtype="prismatic", xyz="0 0.05 0", rpy="1.2 0.4 -0.3", axis="0 1 0"),
            _joint("jc", "b", "c", jtype="continuous", xyz="0.02 0 0.2", rpy="0 1.5707963 0", limit=""),
            _joint("jd", "c", "d", jtype="fixed", xyz="0 0 0.1", rpy="0.1 0.2 0.3", limit=""),
            _joint("jtip", "d", "tip", xyz="0.3 0 0", axis="0 -1 0"),
            _joint("js1", "base", "side1"),
            _joint("js2", "side1", "side2"),
        ]
    )
    urdf = tmp_path / "generic.urdf"
    text = _urdf(links, joints)
    urdf.write_text(text)
    with pytest.raises(RobotModelError, match="no visual geometry"):
        load_robot(urdf)
    urdf.write_text(text.replace('<link name="base"/>', _mesh_link("base", '<sphere radius="0.1"/>')))
    model = load_robot(urdf)
    assert model.ee_link == "tip"  # deepest link of the longest chain
    assert model.joint_names == ("ja", "jb", "jc", "jtip")
    np.testing.assert_allclose(model.joint_limits[2], [-np.pi, np.pi])
    q = np.random.default_rng(6).uniform(-1, 1, size=(10, 4))
    ref = _pk_fk(model.urdf_text, "tip", q)
    ours = model.fk(q)
    for link in ref:
        np.testing.assert_allclose(ours[link], ref[link], atol=1e-12, rtol=0)
    got = model.fk_torch(torch.as_tensor(q))
    for link in ref:
        np.testing.assert_allclose(got[link].numpy(), ref[link], atol=1e-12, rtol=0)
    side = load_robot(urdf, ee_link="side2")
    assert side.joint_names == ("js1", "js2")


# ------------------------------------------------------------------------------------------------
# Errors


def test_bad_inputs(builtin: RobotModel, tmp_path: Path) -> None:
    with pytest.raises(RobotModelError, match="URDF not found"):
        load_robot(tmp_path / "missing.urdf")
    with pytest.raises(RobotModelError, match="not a file"):
        load_robot(tmp_path)
    broken = tmp_path / "broken.urdf"
    broken.write_text("<robot name='x'><link name='a'>")
    with pytest.raises(RobotModelError, match="cannot parse URDF"):
        load_robot(broken)
    with pytest.raises(RobotModelError, match=r"unknown ee_link 'nope'.*lbr_link_ee"):
        builtin_med7(ee_link="nope")

    urdf = tmp_path / "toy.urdf"
    urdf.write_text(
        _urdf(
            _mesh_link("base", '<mesh filename="meshes/gone.stl"/>') + '<link name="l1"/>', _joint("j1", "base", "l1")
        )
    )
    with pytest.raises(RobotModelError, match=r"link 'base'.*mesh file not found.*gone\.stl"):
        load_robot(urdf)
    with pytest.raises(RobotModelError, match=r"unknown ee_link 'x'.*base, l1"):
        load_robot(urdf, ee_link="x")
    with pytest.raises(RobotModelError, match="geometry must be"):
        load_robot(urdf, geometry="both")  # type: ignore[arg-type]
    with pytest.raises(RobotModelError, match="max_faces_per_link"):
        load_robot("med7", max_faces_per_link=0)

    with pytest.raises(RobotModelError, match=r"expected 7 joint values \(lbr_A1, .*got shape \(6,\)"):
        builtin.fk(np.zeros(6))
    with pytest.raises(RobotModelError, match="finite"):
        builtin.T_base_ee([0, 0, np.nan, 0, 0, 0, 0])
    with pytest.raises(RobotModelError, match="finite"):
        builtin.posed_mesh([0, 0, 0, np.inf, 0, 0, 0])
    with pytest.raises(RobotModelError, match="one configuration"):
        builtin.posed_mesh(np.zeros((2, 7)))
    with pytest.raises(RobotModelError, match="numbers"):
        builtin.fk(["a"] * 7)
    with pytest.raises(RobotModelError, match="expected 7 joint values"):
        builtin.fk_torch(torch.zeros(8))
    with pytest.raises(RobotModelError, match="floating-point"):
        builtin.fk_torch(torch.zeros(7, dtype=torch.int64))
    with pytest.raises(RobotModelError, match="finite"):
        builtin.fk_torch(torch.full((7,), float("nan")))


def test_parse_package_paths(tmp_path: Path) -> None:
    assert parse_package_paths([f"a={tmp_path}", f" b = {tmp_path} "]) == {"a": tmp_path, "b": tmp_path}
    assert parse_package_paths([]) == {}
    for bad in ("nodir", "=x", "a=", "a/b=x"):
        with pytest.raises(RobotModelError, match="NAME=DIR"):
            parse_package_paths([bad])
    with pytest.raises(RobotModelError, match="twice"):
        parse_package_paths([f"a={tmp_path}", f"a={tmp_path}"])
    with pytest.raises(RobotModelError, match="not a directory"):
        parse_package_paths([f"a={tmp_path / 'nope'}"])


# ------------------------------------------------------------------------------------------------
# Geometry generation


def test_sdf_meshing_is_closed_and_accurate() -> None:
    from robotrack_data.robot import sdf

    r, h = 0.03, 0.1
    cyl = sdf.capped_cylinder((0, 0, 0), (0, h, 0), r)
    cone = sdf.lathe((0, 0, 0), (0, 0, 1), [(0, 0), (0, 0.05), (0.1, 0.03), (0.1, 0)])
    loft = sdf.superellipse_loft([0.0, 0.1], [0, 0], [0.04, 0.04], [0.04, 0.04], [0.04, 0.04], [2, 2])
    cases = [
        (cyl, (-r, 0, -r), (r, h, r), np.pi * r * r * h),
        (cone, (-0.05, -0.05, 0), (0.05, 0.05, 0.1), np.pi * 0.1 / 3 * (0.05**2 + 0.05 * 0.03 + 0.03**2)),
        (loft, (-0.04, -0.04, 0), (0.04, 0.04, 0.1), np.pi * 0.04**2 * 0.1),
        (sdf.subtract(cyl, sdf.half_space((0, 0, 0), (1, 0, 0))), (-r, 0, -r), (r, h, r), np.pi * r * r * h / 2),
    ]
    for solid, lo, hi, volume in cases:
        v, f = sdf.mesh_sdf(solid, lo, hi, pitch=0.002, max_faces=10**9)
        mesh = trimesh.Trimesh(v, f, process=False)
        assert mesh.is_watertight and abs(mesh.volume / volume - 1) < 0.01
        assert np.abs(solid(v)).max() < 1e-5  # vertices projected onto the surface
        v, f = sdf.mesh_sdf(solid, lo, hi, pitch=0.002, max_faces=1500)
        assert len(f) <= 1500
        assert abs(trimesh.Trimesh(v, f, process=False).volume / volume - 1) < 0.03
        assert np.abs(solid(v)).mean() < 3e-4
    with pytest.raises(ValueError, match="border"):
        sdf.mesh_sdf(cyl, (-r, 0.01, -r), (r, h, r), pitch=0.002, max_faces=1500)


def test_bad_urdf_content(tmp_path: Path) -> None:
    cases = {
        "<robot name='x'></robot>": "no <link>",
        "<model/>": "expected <robot>",
        "<robot><link name='a'/><link name='b'/></robot>": "one root link",
        "<robot><link name='a'/>" + _joint("j", "a", "zz") + "</robot>": "unknown link 'zz'",
        "<robot><link name='a'/><link name='b'/>" + _joint("j", "a", "b", limit="") + "</robot>": "needs a <limit",
        "<robot><link name='a'/><link name='b'/>" + _joint("j", "a", "b", xyz="0 0") + "</robot>": "3 finite numbers",
        "<robot><link name='a'/><link name='b'/>"
        + _joint("j", "a", "b", jtype="floating", limit="")
        + "</robot>": "type 'floating'",
        "<robot>" + _mesh_link("a", '<box size="1 -1 1"/>') + "</robot>": "box size must be > 0",
    }
    for k, (text, message) in enumerate(cases.items()):
        path = tmp_path / f"bad{k}.urdf"
        path.write_text(text)
        with pytest.raises(RobotModelError, match=message) as err:
            load_robot(path, ee_link="b" if "name='b'" in text else None)
        assert str(path) in str(err.value) or "floating" in message
