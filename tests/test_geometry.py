"""Property tests for robotrack_data.geometry (numpy) and robotrack_data.geometry.se3_torch."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import numpy as np
import pytest
import scipy.linalg
import torch
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

import robotrack_data.geometry as geo
import robotrack_data.geometry.se3_torch as tgeo
from robotrack_data.errors import RtdError
from robotrack_data.geometry import SERIES_ANGLE_RAD, Transform, TransformError, _series

FAST = settings(max_examples=60, deadline=None)
SLOW = settings(max_examples=15, deadline=None)

# --------------------------------------------------------------------------------------------
# strategies

unit = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)


@st.composite
def unit_vectors(draw: st.DrawFn, dim: int = 3) -> np.ndarray:
    v = draw(arrays(np.float64, (dim,), elements=unit))
    n = np.linalg.norm(v)
    assume(n > 0.1)
    return v / n


@st.composite
def quats(draw: st.DrawFn) -> np.ndarray:
    return draw(unit_vectors(4))


@st.composite
def rotations(draw: st.DrawFn) -> np.ndarray:
    """Rotation matrices built by scipy (independent of the code under test)."""
    return Rotation.from_quat(draw(quats())).as_matrix()


@st.composite
def transforms(draw: st.DrawFn) -> np.ndarray:
    t = draw(arrays(np.float64, (3,), elements=st.floats(-10.0, 10.0)))
    return geo.make_T(draw(rotations()), t)


# Angles that stress the special cases: tiny, generic, and within 1e-6 of pi.
angles = st.one_of(
    st.just(0.0),
    st.floats(0.0, 1e-6),
    st.floats(1e-6, 0.05),
    st.floats(0.45, 0.55),  # around the series/closed-form switch
    st.floats(0.0, math.pi),
    st.floats(math.pi - 1e-6, math.pi),
)


@st.composite
def rotvecs(draw: st.DrawFn) -> np.ndarray:
    return draw(angles) * draw(unit_vectors())


def random_batch(seed: int, shape: tuple[int, ...]) -> dict[str, np.ndarray]:
    """A batch of consistent random inputs for the numpy-vs-torch comparisons."""
    rng = np.random.default_rng(seed)
    R = Rotation.random(int(np.prod(shape)), random_state=rng).as_matrix().reshape(*shape, 3, 3)
    rotvec = rng.normal(size=(*shape, 3)) * rng.choice([1e-7, 1e-3, 1.0], size=(*shape, 1))
    return {
        "R": R,
        "R2": Rotation.random(int(np.prod(shape)), random_state=rng).as_matrix().reshape(*shape, 3, 3),
        "T": geo.make_T(R, rng.normal(size=(*shape, 3))),
        "T2": geo.make_T(geo.axis_angle_to_matrix(rotvec), rng.normal(size=(*shape, 3))),
        "q": rng.normal(size=(*shape, 4)),
        "rotvec": rotvec,
        "r6": rng.normal(size=(*shape, 6)),
        "xi": np.concatenate([rng.normal(size=(*shape, 3)), rotvec], axis=-1),
        "t": rng.normal(size=(*shape, 3)),
        "p": rng.normal(size=(*shape, 5, 3)),
    }


# --------------------------------------------------------------------------------------------
# homogeneous matrices


@FAST
@given(transforms(), transforms())
def test_invert_compose_is_identity(T_a_b: np.ndarray, T_b_c: np.ndarray) -> None:
    T_a_c = geo.compose(T_a_b, T_b_c)
    np.testing.assert_allclose(geo.compose(geo.invert(T_a_c), T_a_b, T_b_c), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(geo.compose(T_a_b, geo.invert(T_a_b)), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(geo.invert(T_a_c), np.linalg.inv(T_a_c), atol=1e-10)


@FAST
@given(transforms(), transforms(), arrays(np.float64, (7, 3), elements=st.floats(-5.0, 5.0)))
def test_compose_chains_frames(T_a_b: np.ndarray, T_b_c: np.ndarray, p_c: np.ndarray) -> None:
    p_a = geo.transform_points(geo.compose(T_a_b, T_b_c), p_c)
    np.testing.assert_allclose(p_a, geo.transform_points(T_a_b, geo.transform_points(T_b_c, p_c)), atol=1e-10)
    homogeneous = (T_a_b @ T_b_c @ np.c_[p_c, np.ones(7)].T).T[:, :3]
    np.testing.assert_allclose(p_a, homogeneous, atol=1e-10)


def test_batched_shapes_broadcast() -> None:
    b = random_batch(0, (2, 3))
    assert geo.make_T(b["R"], np.zeros(3)).shape == (2, 3, 4, 4)
    assert geo.compose(b["T"], np.eye(4), b["T2"]).shape == (2, 3, 4, 4)
    assert geo.transform_points(b["T"], b["p"]).shape == (2, 3, 5, 3)
    assert geo.transform_points(np.eye(4), b["p"]).shape == (2, 3, 5, 3)
    assert geo.rotation_angle_deg(b["R"], b["R2"]).shape == (2, 3)
    assert geo.translation_distance(b["T"], np.eye(4)).shape == (2, 3)
    assert geo.se3_log(b["T"]).shape == (2, 3, 6)
    assert geo.is_rotation(b["R"]).shape == (2, 3)
    np.testing.assert_allclose(geo.translation_distance(b["T"], b["T"]), 0.0)


def test_shape_errors_are_transform_errors() -> None:
    with pytest.raises(TransformError, match=r"R must have shape \(\.\.\., 3, 3\)"):
        geo.make_T(np.eye(4), np.zeros(3))
    with pytest.raises(TransformError, match="p must have shape"):
        geo.transform_points(np.eye(4), np.zeros(3))
    with pytest.raises(TransformError, match="at least one"):
        geo.compose()
    with pytest.raises(TransformError, match="zero-norm"):
        geo.quat_to_matrix(np.zeros(4))
    with pytest.raises(TransformError, match="degenerate"):
        geo.rot6d_to_matrix(np.array([1.0, 0, 0, 2.0, 0, 0]))
    assert issubclass(TransformError, RtdError)


@FAST
@given(unit_vectors(), unit_vectors())
def test_hat_vee(w: np.ndarray, v: np.ndarray) -> None:
    np.testing.assert_allclose(geo.hat(w) @ v, np.cross(w, v), atol=1e-15)
    np.testing.assert_array_equal(geo.vee(geo.hat(w)), w)
    np.testing.assert_array_equal(geo.hat(w), -geo.hat(w).T)


# --------------------------------------------------------------------------------------------
# quaternions and axis-angle (against scipy)


@FAST
@given(quats())
def test_quat_matrix_roundtrip_and_sign(q: np.ndarray) -> None:
    R = geo.quat_to_matrix(q)
    assert geo.is_rotation(R)
    np.testing.assert_allclose(geo.quat_to_matrix(-q), R, atol=1e-15)
    np.testing.assert_allclose(geo.quat_to_matrix(3.0 * q), R, atol=1e-14)  # normalised
    q_back = geo.matrix_to_quat(R)
    assert q_back[3] >= 0.0
    assert abs(np.linalg.norm(q_back) - 1.0) < 1e-15
    if abs(q[3]) > 1e-9:  # at w = 0 both signs are canonical
        np.testing.assert_allclose(q_back, q if q[3] >= 0 else -q, atol=1e-12)
    np.testing.assert_allclose(geo.quat_to_matrix(q_back), R, atol=1e-14)


@FAST
@given(quats())
def test_quaternions_agree_with_scipy(q: np.ndarray) -> None:
    rot = Rotation.from_quat(q)
    np.testing.assert_allclose(geo.quat_to_matrix(q), rot.as_matrix(), atol=1e-14)
    ours, ref = geo.matrix_to_quat(rot.as_matrix()), rot.as_quat(canonical=True)
    if abs(ref[3]) < 1e-9:  # w ~ 0: q and -q are both canonical up to round-off
        ref = ref * np.sign(ref @ ours)
    np.testing.assert_allclose(ours, ref, atol=1e-12)


@FAST
@given(rotvecs())
def test_axis_angle_roundtrip_and_scipy(rotvec: np.ndarray) -> None:
    R = geo.axis_angle_to_matrix(rotvec)
    assert geo.is_rotation(R, atol=1e-12)
    np.testing.assert_allclose(R, Rotation.from_rotvec(rotvec).as_matrix(), atol=1e-14)
    back = geo.matrix_to_axis_angle(R)
    np.testing.assert_allclose(geo.axis_angle_to_matrix(back), R, atol=1e-13)
    angle = np.linalg.norm(rotvec)
    if math.pi - angle < 1e-12:  # at pi, +axis and -axis are the same rotation
        back = back * np.sign(back @ rotvec)
    np.testing.assert_allclose(back, rotvec, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(back), angle, rtol=1e-9, atol=1e-15)


@FAST
@given(rotations())
def test_matrix_to_axis_angle_agrees_with_scipy(R: np.ndarray) -> None:
    ours, ref = geo.matrix_to_axis_angle(R), Rotation.from_matrix(R).as_rotvec()
    if np.linalg.norm(ref) > math.pi - 1e-9:
        ref = ref * np.sign(ref @ ours)
    np.testing.assert_allclose(ours, ref, atol=1e-10)
    assert np.linalg.norm(ours) <= math.pi + 1e-12


def test_axis_angle_tiny_is_exact() -> None:
    rotvec = np.array([1e-9, -2e-9, 3e-10])
    R = geo.axis_angle_to_matrix(rotvec)
    np.testing.assert_allclose(geo.vee(R - R.T) / 2.0, rotvec, rtol=1e-12)
    np.testing.assert_allclose(geo.matrix_to_axis_angle(R), rotvec, rtol=1e-9)
    np.testing.assert_array_equal(geo.axis_angle_to_matrix(np.zeros(3)), np.eye(3))
    np.testing.assert_array_equal(geo.matrix_to_axis_angle(np.eye(3)), np.zeros(3))


# --------------------------------------------------------------------------------------------
# 6D representation


@FAST
@given(rotations(), arrays(np.float64, (6,), elements=st.floats(-0.3, 0.3)), st.floats(0.01, 100.0))
def test_rot6d_roundtrip_and_perturbation(R: np.ndarray, noise: np.ndarray, scale: float) -> None:
    r6 = geo.matrix_to_rot6d(R)
    np.testing.assert_array_equal(r6, np.r_[R[:, 0], R[:, 1]])
    np.testing.assert_allclose(geo.rot6d_to_matrix(r6), R, atol=1e-14)
    np.testing.assert_allclose(geo.rot6d_to_matrix(scale * r6), R, atol=1e-13)
    R_noisy = geo.rot6d_to_matrix(r6 + noise)
    assert geo.is_rotation(R_noisy, atol=1e-12)
    np.testing.assert_allclose(R_noisy[:, 0], (r6[:3] + noise[:3]) / np.linalg.norm(r6[:3] + noise[:3]))


# --------------------------------------------------------------------------------------------
# angles and distances


@FAST
@given(rotations(), unit_vectors(), st.floats(0.0, 180.0))
def test_rotation_angle_of_known_rotation(R_a: np.ndarray, axis: np.ndarray, deg: float) -> None:
    R_30 = R_a @ geo.axis_angle_to_matrix(np.radians(30.0) * axis)
    np.testing.assert_allclose(geo.rotation_angle_deg(R_a, R_30), 30.0, atol=1e-9)
    R_b = geo.axis_angle_to_matrix(np.radians(deg) * axis) @ R_a
    np.testing.assert_allclose(geo.rotation_angle_deg(R_a, R_b), deg, atol=1e-9)
    np.testing.assert_allclose(geo.rotation_angle_rad(R_b, R_a), np.radians(deg), atol=1e-11)


def test_rotation_angle_tiny_is_accurate() -> None:
    """arccos((tr - 1) / 2) would return 0 (or ~1e-8) here; the atan2 form keeps full precision."""
    R = geo.axis_angle_to_matrix(np.array([0.0, 0.0, 1e-10]))
    np.testing.assert_allclose(geo.rotation_angle_rad(np.eye(3), R), 1e-10, rtol=1e-9)
    assert geo.rotation_angle_rad(np.eye(3), np.eye(3)) == 0.0


def test_translation_distance() -> None:
    T_a = geo.make_T(np.eye(3), [1.0, 2.0, 3.0])
    T_b = geo.make_T(geo.axis_angle_to_matrix([0.5, 0.0, 0.0]), [1.0, 5.0, 7.0])
    assert geo.translation_distance(T_a, T_b) == pytest.approx(5.0)


# --------------------------------------------------------------------------------------------
# se(3)


@FAST
@given(arrays(np.float64, (3,), elements=st.floats(-5.0, 5.0)), rotvecs())
def test_se3_exp_log_roundtrip(v: np.ndarray, w: np.ndarray) -> None:
    xi = np.r_[v, w]
    T = geo.se3_exp(xi)
    geo.check_transform(T, "se3_exp(xi)", atol=1e-12)
    np.testing.assert_allclose(T[:3, :3], geo.axis_angle_to_matrix(w), atol=1e-15)
    twist = np.zeros((4, 4))
    twist[:3, :3], twist[:3, 3] = geo.hat(w), v
    np.testing.assert_allclose(T, scipy.linalg.expm(twist), atol=1e-10)
    np.testing.assert_allclose(geo.se3_exp(geo.se3_log(T)), T, atol=1e-10)
    if math.pi - np.linalg.norm(w) > 1e-6:  # the log is unique below pi
        np.testing.assert_allclose(geo.se3_log(T), xi, atol=1e-8)


def test_se3_exp_pure_translation() -> None:
    np.testing.assert_array_equal(geo.se3_exp(np.r_[1.0, 2.0, 3.0, 0, 0, 0]), geo.make_T(np.eye(3), [1, 2, 3]))


def _hat_twist(xi: np.ndarray) -> np.ndarray:
    out = np.zeros((4, 4))
    out[:3, :3], out[:3, 3] = geo.hat(xi[3:]), xi[:3]
    return out


@FAST
@given(arrays(np.float64, (6,), elements=st.floats(-1.5, 1.5)), arrays(np.float64, (6,), elements=st.floats(-1, 1)))
def test_se3_adjoint_is_the_lie_bracket(a: np.ndarray, b: np.ndarray) -> None:
    A, B = _hat_twist(a), _hat_twist(b)
    np.testing.assert_allclose(_hat_twist(geo.se3_adjoint_twist(a) @ b), A @ B - B @ A, atol=1e-12)


@pytest.mark.parametrize("scale", [0.0, 1e-6, 1e-2, 0.3, 1.0, 2.5])
def test_se3_right_jacobian_is_the_derivative_of_exp(scale: float) -> None:
    rng = np.random.default_rng(int(1e3 * scale) + 1)
    xi = rng.normal(size=6) * scale
    J = geo.se3_right_jacobian(xi)
    E = geo.se3_exp(xi)
    h = 1e-6
    for i, e in enumerate(np.eye(6)):
        fd = (scipy.linalg.expm(_hat_twist(xi + h * e)) - scipy.linalg.expm(_hat_twist(xi - h * e))) / (2 * h)
        np.testing.assert_allclose(E @ _hat_twist(J[:, i]), fd, atol=1e-8)
    batch = geo.se3_right_jacobian(np.stack([xi, 2 * xi, np.zeros(6)]))
    np.testing.assert_allclose(batch[0], J, atol=1e-15)
    np.testing.assert_allclose(batch[2], np.eye(6), atol=0)


COEFF_ANGLES = [0.0, 1e-8, 1e-4, 1e-2, 0.1, SERIES_ANGLE_RAD * (1 - 1e-9), SERIES_ANGLE_RAD * (1 + 1e-9)]


@pytest.mark.parametrize("theta", [*COEFF_ANGLES, 0.7, 1.0, 2.0, 3.0, math.pi])
def test_series_coefficients_against_mpmath(theta: float) -> None:
    """Both branches of every coefficient agree with 40-digit references to ~1e-14 relative."""
    mp = pytest.importorskip("mpmath")
    mp.mp.dps = 40
    t = mp.mpf(theta)
    if theta == 0.0:
        refs = [1, mp.mpf(1) / 2, mp.mpf(1) / 6, mp.mpf(1) / 12, 2]
    else:
        refs = [
            mp.sin(t) / t,
            (1 - mp.cos(t)) / t**2,
            (t - mp.sin(t)) / t**3,
            (1 - t / 2 * mp.cot(t / 2)) / t**2,
            t / mp.sin(t / 2),
        ]
    a, b, c = _series.so3_coeffs(np.float64(theta) ** 2, np)
    d = _series.se3_log_coeff(np.float64(theta) ** 2, np)
    f = _series.quat_to_rotvec_factor(np.float64(mp.sin(t / 2)) ** 2, np.float64(mp.cos(t / 2)), np)
    for name, ours, ref in zip("ABCDf", (a, b, c, d, f), refs, strict=True):
        assert abs(ours - float(ref)) <= 2e-14 * abs(float(ref)), name


# --------------------------------------------------------------------------------------------
# validation


@FAST
@given(transforms())
def test_check_transform_accepts_rigid(T: np.ndarray) -> None:
    out = geo.check_transform(T.astype(np.float32), "T_base_cam")
    assert out.dtype == np.float64
    tgeo.check_transform(torch.from_numpy(T), "T_base_cam")


def _bad_transforms() -> list[tuple[str, np.ndarray, str]]:
    scaled = np.diag([2.0, 1.0, 1.0, 1.0])
    mirrored = np.diag([-1.0, 1.0, 1.0, 1.0])
    bottom = np.eye(4)
    bottom[3, 0] = 0.5
    nan = np.eye(4)
    nan[0, 3] = np.nan
    return [
        ("shape", np.eye(4)[:3], r"shape \(3, 4\)"),
        ("vector", np.zeros(16), r"shape \(16,\)"),
        ("nan", nan, "non-finite"),
        ("scaled", scaled, "not orthonormal"),
        ("mirrored", mirrored, "det"),
        ("bottom", bottom, "bottom row"),
    ]


@pytest.mark.parametrize(("case", "T", "pattern"), _bad_transforms(), ids=lambda x: x if isinstance(x, str) else "")
def test_check_transform_rejects(case: str, T: np.ndarray, pattern: str) -> None:
    for check in (geo.check_transform, lambda M, name: tgeo.check_transform(torch.from_numpy(M), name)):
        with pytest.raises(TransformError, match=pattern) as info:
            check(T, "T_world_robot")
        assert "T_world_robot" in str(info.value)
        assert str(T.shape) in str(info.value)
    with pytest.raises(RtdError):
        geo.check_transform(T, "T")


def test_check_transform_names_bad_batch_index() -> None:
    Ts = np.broadcast_to(np.eye(4), (2, 3, 4, 4)).copy()
    Ts[1, 2, 0, 0] = 1.5
    with pytest.raises(TransformError, match=r"T_batch \(shape \(2, 3, 4, 4\)\).*index \(1, 2\)"):
        geo.check_transform(Ts, "T_batch")
    with pytest.raises(TransformError, match=r"index \(1, 2\)"):
        tgeo.check_transform(torch.from_numpy(Ts), "T_batch")


def test_is_rotation() -> None:
    assert geo.is_rotation(np.eye(3))
    assert not geo.is_rotation(-np.eye(3))
    assert not geo.is_rotation(np.full((3, 3), np.nan))
    assert not geo.is_rotation(1.01 * np.eye(3))
    assert bool(tgeo.is_rotation(torch.eye(3)))
    assert not bool(tgeo.is_rotation(-torch.eye(3)))


# --------------------------------------------------------------------------------------------
# Transform


def test_transform_composition_checks_frames() -> None:
    T_base_cam = Transform(geo.se3_exp([0.1, 0.2, 0.3, 0.4, -0.5, 0.6]), to_frame="base", from_frame="cam")
    T_cam_tag = Transform.from_rt(
        geo.axis_angle_to_matrix([0.0, 0.3, 0.0]), [0.0, 0.0, 1.0], to_frame="cam", from_frame="tag"
    )
    T_base_tag = T_base_cam @ T_cam_tag
    assert (T_base_tag.to_frame, T_base_tag.from_frame) == ("base", "tag")
    np.testing.assert_allclose(T_base_tag.matrix, T_base_cam.matrix @ T_cam_tag.matrix)
    with pytest.raises(TransformError, match=r"T_cam_tag @ T_base_cam.*'tag' != 'base'"):
        T_cam_tag @ T_base_cam
    with pytest.raises(TransformError, match="T_base_cam @ T_base_cam"):
        T_base_cam @ T_base_cam
    identity = T_base_cam @ T_base_cam.inverse()
    assert (identity.to_frame, identity.from_frame) == ("base", "base")
    np.testing.assert_allclose(identity.matrix, np.eye(4), atol=1e-14)


def test_transform_points_rotation_translation_repr() -> None:
    T = Transform.from_rt(geo.axis_angle_to_matrix([0, 0, np.pi / 2]), [1.0, 0, 0], to_frame="world", from_frame="cam")
    np.testing.assert_allclose(T @ np.array([[1.0, 0, 0], [0, 0, 2.0]]), [[1.0, 1.0, 0], [1.0, 0, 2.0]], atol=1e-15)
    np.testing.assert_allclose(T.translation, [1.0, 0, 0])
    np.testing.assert_allclose(T.rotation, geo.axis_angle_to_matrix([0, 0, np.pi / 2]))
    assert repr(T).startswith("T_world_cam(")
    assert repr(T.inverse()).startswith("T_cam_world(")
    assert not T.matrix.flags.writeable
    with pytest.raises(dataclasses.FrozenInstanceError):
        T.to_frame = "other"  # type: ignore[misc]
    with pytest.raises(TypeError):
        T @ 3.0  # type: ignore[operator]
    with pytest.raises(TypeError):
        np.eye(4) @ T  # type: ignore[operator]


def test_transform_validates() -> None:
    with pytest.raises(TransformError, match="T_a_b"):
        Transform(np.diag([1.0, 1.0, 2.0, 1.0]), to_frame="a", from_frame="b")
    with pytest.raises(TransformError, match=r"shape \(4, 4\)"):
        Transform(np.broadcast_to(np.eye(4), (2, 4, 4)), to_frame="a", from_frame="b")
    with pytest.raises(TransformError, match="to_frame"):
        Transform(np.eye(4), to_frame="", from_frame="b")
    assert Transform.identity("a", "b").name == "T_a_b"


# --------------------------------------------------------------------------------------------
# torch twin


def _torch_cases() -> list[tuple[str, tuple[str, ...]]]:
    return [
        ("make_T", ("R", "t")),
        ("compose", ("T", "T2")),
        ("invert", ("T",)),
        ("transform_points", ("T", "p")),
        ("quat_to_matrix", ("q",)),
        ("matrix_to_quat", ("R",)),
        ("axis_angle_to_matrix", ("rotvec",)),
        ("matrix_to_axis_angle", ("R",)),
        ("rot6d_to_matrix", ("r6",)),
        ("matrix_to_rot6d", ("R",)),
        ("rotation_angle_rad", ("R", "R2")),
        ("rotation_angle_deg", ("R", "R2")),
        ("translation_distance", ("T", "T2")),
        ("se3_exp", ("xi",)),
        ("se3_log", ("T2",)),
        ("hat", ("rotvec",)),
        ("vee", ("R",)),
        ("is_rotation", ("R",)),
    ]


@SLOW
@given(st.integers(0, 2**32 - 1))
def test_numpy_and_torch_agree(seed: int) -> None:
    batch = random_batch(seed, (4,))
    for name, keys in _torch_cases():
        args = [batch[k] for k in keys]
        ours = getattr(geo, name)(*args)
        theirs = getattr(tgeo, name)(*[torch.from_numpy(a) for a in args])
        assert theirs.dtype == (torch.bool if name == "is_rotation" else torch.float64), name
        np.testing.assert_allclose(theirs.numpy(), ours, atol=1e-12, err_msg=name)


def test_torch_keeps_dtype_and_needs_no_numpy_inputs() -> None:
    x32 = torch.tensor([0.1, -0.2, 0.3, 0.0, 0.0, 0.0], dtype=torch.float32)
    assert tgeo.se3_exp(x32).dtype == torch.float32
    assert tgeo.matrix_to_quat(tgeo.axis_angle_to_matrix(x32[:3])).dtype == torch.float32
    assert tgeo.rot6d_to_matrix(x32).dtype == torch.float32
    assert tgeo.se3_log(tgeo.se3_exp(x32)).dtype == torch.float32
    assert tgeo.compose(tgeo.se3_exp(x32), tgeo.se3_exp(x32)).shape == (4, 4)
    with pytest.raises(TransformError, match="xi must have shape"):
        tgeo.se3_exp(torch.zeros(5))


def test_importing_geometry_does_not_import_torch() -> None:
    code = "import sys, robotrack_data.geometry; assert 'torch' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def _double(*values: float) -> torch.Tensor:
    return torch.tensor(values, dtype=torch.float64, requires_grad=True)


GRAD_POINTS_3 = [
    (0.0, 0.0, 0.0),
    (1e-7, -2e-7, 0.0),
    (1e-3, 0.0, 0.0),
    (0.0, 0.0, SERIES_ANGLE_RAD - 1e-4),  # both sides of the series/closed-form switch
    (0.0, SERIES_ANGLE_RAD + 1e-4, 0.0),
    (0.3, -1.2, 0.7),
    (0.0, 0.0, 3.0),
]


@pytest.mark.parametrize("w", GRAD_POINTS_3)
def test_gradcheck_axis_angle_and_exp(w: tuple[float, float, float]) -> None:
    assert torch.autograd.gradcheck(tgeo.axis_angle_to_matrix, (_double(*w),))
    assert torch.autograd.gradcheck(tgeo.se3_exp, (_double(0.4, -0.1, 2.0, *w),))


@pytest.mark.parametrize("r6", [(1.0, 0, 0, 0, 1.0, 0), (0.3, -1.2, 0.7, 2.0, 0.1, -0.4), (1e-3, 0, 0, 0, 5.0, 0)])
def test_gradcheck_rot6d(r6: tuple[float, ...]) -> None:
    assert torch.autograd.gradcheck(tgeo.rot6d_to_matrix, (_double(*r6),))


@pytest.mark.parametrize("w", [(0.0, 0.0, 0.0), (1e-6, 0.0, 0.0), (0.3, -1.2, 0.7)])
def test_gradcheck_logs(w: tuple[float, float, float]) -> None:
    T = tgeo.se3_exp(torch.tensor([0.4, -0.1, 2.0, *w], dtype=torch.float64)).requires_grad_(True)
    assert torch.autograd.gradcheck(tgeo.se3_log, (T,))
    assert torch.autograd.gradcheck(tgeo.matrix_to_axis_angle, (T[:3, :3].detach().requires_grad_(True),))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_gradients_finite_at_zero(dtype: torch.dtype) -> None:
    zero3 = torch.zeros(3, dtype=dtype, requires_grad=True)
    zero6 = torch.zeros(6, dtype=dtype, requires_grad=True)
    r6 = torch.tensor([1.0, 0, 0, 0, 1.0, 0], dtype=dtype, requires_grad=True)
    eye = torch.eye(3, dtype=dtype, requires_grad=True)
    losses = [
        tgeo.axis_angle_to_matrix(zero3).sum(),
        tgeo.se3_exp(zero6).square().sum(),
        tgeo.rot6d_to_matrix(r6).sum(),
        tgeo.matrix_to_axis_angle(eye).sum(),
        tgeo.rotation_angle_rad(eye, eye),
        tgeo.translation_distance(torch.eye(4, dtype=dtype, requires_grad=True), torch.eye(4, dtype=dtype)),
    ]
    for loss in losses:
        loss.backward()
    for leaf in (zero3, zero6, r6, eye):
        assert leaf.grad is not None
        assert torch.isfinite(leaf.grad).all()
    # d/dw of R(w) at 0 is hat(.): d(sum R)/dw = sum over hat's columns = 0; d R[2,1]/dw_x = 1.
    w = torch.zeros(3, dtype=dtype, requires_grad=True)
    tgeo.axis_angle_to_matrix(w)[2, 1].backward()
    np.testing.assert_allclose(w.grad.numpy(), [1.0, 0.0, 0.0], atol=1e-6)
