"""Differentiable torch twin of :mod:`robotrack_data.geometry.se3` (same names, same semantics).

Conventions (identical to the numpy module)
-------------------------------------------
* ``T_a_b`` is a 4x4 homogeneous matrix mapping points in frame b into frame a
  (``p_a = T_a_b @ p_b``, column vectors); ``compose(T_a_b, T_b_c) = T_a_c``.
* Camera frames are OpenCV optical frames (x right, y down, z forward).
* Quaternions are ``(x, y, z, w)`` (ROS / scipy order), unit norm, returned with ``w >= 0``.
* 6D rotations are the first two COLUMNS of R, ``r6 = [R[:, 0], R[:, 1]]``, mapped back by
  Gram-Schmidt.
* se(3) twists are ``xi = (v, w)`` (translation first, rotation second), shape ``(..., 6)``.
* Units: metres and radians; only :func:`rotation_angle_deg` returns degrees.

All functions take tensors with leading batch dimensions ``...`` (broadcast with torch rules),
keep the input dtype and device, and are differentiable. :func:`axis_angle_to_matrix`,
:func:`rot6d_to_matrix`, :func:`se3_exp` (and the log maps) have finite gradients at exactly zero
rotation: below ``SERIES_ANGLE_RAD`` (0.5 rad) the angle coefficients switch, with ``torch.where``
and safe denominators, to Taylor polynomials, which also keeps float32 gradients accurate where
the closed forms cancel (the 6D map has no angle; it clamps its normalisations). Non-tensor
inputs are converted with :func:`torch.as_tensor`; integer tensors become the default float dtype.

Differences from the numpy module: degenerate inputs (zero quaternion, zero or parallel 6D
columns) are clamped instead of raising, so the functions can sit inside an optimisation loop
without host synchronisation; there is no ``Transform`` class.
"""

from __future__ import annotations

from typing import Any, cast

import torch

from robotrack_data.geometry import _series
from robotrack_data.geometry.se3 import DEFAULT_ATOL, TransformError

Tensor = torch.Tensor

# Squared norms below this are clamped when normalising (quaternions, 6D columns).
_CLAMP_SQ = 1e-24


# --------------------------------------------------------------------------------------------
# input helpers


def _fmt_tail(tail: tuple[int, ...]) -> str:
    return "(..., " + ", ".join(str(d) for d in tail) + ")"


def _as_tensor(x: Any, name: str, tail: tuple[int, ...]) -> Tensor:
    """``x`` as a floating tensor whose trailing dimensions are ``tail``; raise otherwise."""
    if isinstance(x, torch.Tensor):
        t = x
    else:
        try:
            t = torch.as_tensor(x)
        except (TypeError, ValueError, RuntimeError) as exc:
            raise TransformError(
                f"{name} must be a numeric tensor of shape {_fmt_tail(tail)}, got {type(x).__name__}"
            ) from exc
    if not t.is_floating_point():
        t = t.to(torch.get_default_dtype())
    if t.ndim < len(tail) or tuple(t.shape[t.ndim - len(tail) :]) != tail:
        raise TransformError(f"{name} must have shape {_fmt_tail(tail)}, got shape {tuple(t.shape)}")
    return t


def _eye3(like: Tensor) -> Tensor:
    return torch.eye(3, dtype=like.dtype, device=like.device)


def _matvec(M: Tensor, v: Tensor) -> Tensor:
    """``M @ v`` for ``M`` (..., n, n) and ``v`` (..., n) -> (..., n)."""
    return (M @ v[..., None])[..., 0]


def _safe_norm(v: Tensor) -> Tensor:
    """``|v|`` over the last axis with gradient 0 (not NaN) at ``v = 0``; shape (...)."""
    sq = torch.sum(v * v, dim=-1)
    nonzero = sq > 0
    root = torch.sqrt(torch.where(nonzero, sq, torch.ones_like(sq)))
    return torch.where(nonzero, root, torch.zeros_like(sq))


def _normalize(v: Tensor) -> Tensor:
    """``v / |v|`` over the last axis, with ``|v|^2`` clamped away from zero."""
    return v / torch.sqrt(torch.clamp(torch.sum(v * v, dim=-1, keepdim=True), min=_CLAMP_SQ))


def _default_atol(dtype: torch.dtype) -> float:
    if dtype == torch.float64:
        return DEFAULT_ATOL
    if dtype == torch.float32:
        return 1e-5
    return 1e-2


# --------------------------------------------------------------------------------------------
# homogeneous matrices


def make_T(R: Tensor, t: Tensor) -> Tensor:
    """Homogeneous ``T_a_b`` (..., 4, 4) from ``R_a_b`` (..., 3, 3) and translation (..., 3)."""
    R = _as_tensor(R, "R", (3, 3))
    t = _as_tensor(t, "t", (3,))
    dtype = torch.promote_types(R.dtype, t.dtype)
    batch = torch.broadcast_shapes(R.shape[:-2], t.shape[:-1])  # type: ignore[no-untyped-call]  # torch leaves it unannotated
    R = R.to(dtype).expand(*batch, 3, 3)
    t = t.to(dtype).expand(*batch, 3)
    top = torch.cat([R, t[..., None]], dim=-1)
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=dtype, device=R.device).expand(*batch, 1, 4)
    return torch.cat([top, bottom], dim=-2)


def compose(*Ts: Tensor) -> Tensor:
    """Chain transforms left to right: ``compose(T_a_b, T_b_c, ...) = T_a_b @ T_b_c @ ...``."""
    if not Ts:
        raise TransformError("compose() needs at least one transform")
    mats = [_as_tensor(T, f"Ts[{i}]", (4, 4)) for i, T in enumerate(Ts)]
    out = mats[0]
    for M in mats[1:]:
        out = out @ M
    return out


def invert(T: Tensor) -> Tensor:
    """Closed-form inverse ``T_b_a`` of a rigid ``T_a_b`` (..., 4, 4): ``R^T``, ``-R^T t``."""
    T = _as_tensor(T, "T", (4, 4))
    R_inv = T[..., :3, :3].transpose(-1, -2)
    return make_T(R_inv, -_matvec(R_inv, T[..., :3, 3]))


def transform_points(T: Tensor, p: Tensor) -> Tensor:
    """Map points ``p_b`` (..., N, 3) into frame a with ``T_a_b`` (..., 4, 4) -> (..., N, 3)."""
    T = _as_tensor(T, "T", (4, 4))
    p = _as_tensor(p, "p", (3,))
    if p.ndim < 2:
        raise TransformError(f"p must have shape (..., N, 3), got shape {tuple(p.shape)}")
    return p @ T[..., :3, :3].transpose(-1, -2) + T[..., None, :3, 3]


def translation_distance(T_a: Tensor, T_b: Tensor) -> Tensor:
    """Distance (m) between the translations of ``T_a`` and ``T_b`` (..., 4, 4) -> (...)."""
    T_a = _as_tensor(T_a, "T_a", (4, 4))
    T_b = _as_tensor(T_b, "T_b", (4, 4))
    return _safe_norm(T_a[..., :3, 3] - T_b[..., :3, 3])


# --------------------------------------------------------------------------------------------
# so(3) helpers


def hat(w: Tensor) -> Tensor:
    """Skew-symmetric matrix (..., 3, 3) of ``w`` (..., 3), so that ``hat(w) @ v = w x v``."""
    w = _as_tensor(w, "w", (3,))
    x, y, z = w.unbind(-1)
    zero = torch.zeros_like(x)
    rows = [torch.stack(r, dim=-1) for r in ((zero, -z, y), (z, zero, -x), (-y, x, zero))]
    return torch.stack(rows, dim=-2)


def vee(W: Tensor) -> Tensor:
    """Inverse of :func:`hat`: ``(W[2,1], W[0,2], W[1,0])`` (..., 3, 3) -> (..., 3)."""
    W = _as_tensor(W, "W", (3, 3))
    return torch.stack([W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]], dim=-1)


def is_rotation(R: Tensor, atol: float | None = None) -> Tensor:
    """Bool tensor (...): ``R`` (..., 3, 3) finite, ``|R^T R - I| <= atol`` and det > 0.

    ``atol`` defaults to 1e-6 for float64, 1e-5 for float32 and 1e-2 for half types.
    """
    R = _as_tensor(R, "R", (3, 3)).detach()
    atol = _default_atol(R.dtype) if atol is None else atol
    finite = torch.isfinite(R).all(dim=-1).all(dim=-1)
    R_clean = torch.where(finite[..., None, None], R, _eye3(R))
    err = (R_clean.transpose(-1, -2) @ R_clean - _eye3(R)).abs().amax(dim=(-1, -2))
    det = torch.linalg.det(R_clean.to(torch.promote_types(R.dtype, torch.float32)))
    return cast(Tensor, finite & (err <= atol) & (det > 0))


def _first_index(bad: Tensor) -> str:
    if bad.ndim == 0:
        return ""
    return f" at index {tuple(int(i) for i in torch.nonzero(bad)[0].tolist())}"


def check_transform(T: Tensor, name: str = "T", atol: float | None = None) -> Tensor:
    """Validate a rigid transform ``T`` (..., 4, 4) and return it (tensors unchanged: dtype, device, graph).

    Raises :class:`TransformError`, naming ``name`` and the shape, when ``T`` is not (..., 4, 4), has
    non-finite entries, a bottom row other than ``[0, 0, 0, 1]`` or a rotation block that is not
    orthonormal with det +1 (within ``atol``, default as in :func:`is_rotation`). Synchronises
    with the device; do not call it inside a hot loop.
    """
    T = _as_tensor(T, name, (4, 4))
    atol = _default_atol(T.dtype) if atol is None else atol
    where = f"{name} (shape {tuple(T.shape)})"
    M = T.detach()
    bad = ~torch.isfinite(M).all(dim=-1).all(dim=-1)
    if bool(bad.any()):
        raise TransformError(f"{where} has non-finite entries{_first_index(bad)}")
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=M.dtype, device=M.device)
    row_err = (M[..., 3, :] - bottom).abs().amax(dim=-1)
    bad = row_err > atol
    if bool(bad.any()):
        raise TransformError(
            f"{where} has a bottom row != [0, 0, 0, 1] (max deviation {float(row_err.max()):.3g}){_first_index(bad)}"
        )
    bad = ~is_rotation(M[..., :3, :3], atol=atol)
    if bool(bad.any()):
        raise TransformError(
            f"{where} has a rotation block that is not orthonormal with det +1 (atol {atol:g}){_first_index(bad)}"
        )
    return T


# --------------------------------------------------------------------------------------------
# rotation parameterisations


def quat_to_matrix(q: Tensor) -> Tensor:
    """Rotation matrix (..., 3, 3) from quaternion ``(x, y, z, w)`` (..., 4); ``q`` is normalised."""
    q = _normalize(_as_tensor(q, "q", (4,)))
    x, y, z, w = q.unbind(-1)
    rows = [
        (1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)),
        (2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)),
        (2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)),
    ]
    return torch.stack([torch.stack(r, dim=-1) for r in rows], dim=-2)


def _quat_candidates(R: Tensor, s: Tensor) -> Tensor:
    """The four Shepperd solutions (..., 4 cases, 4 = xyzw) given ``s = 2 |q_k|`` (``s >= 1``)."""
    r = [[R[..., i, j] for j in range(3)] for i in range(3)]
    h = 0.5 * s
    k = 0.5 / s
    wx, wy, wz = (r[2][1] - r[1][2]) * k, (r[0][2] - r[2][0]) * k, (r[1][0] - r[0][1]) * k
    xy, xz, yz = (r[0][1] + r[1][0]) * k, (r[0][2] + r[2][0]) * k, (r[1][2] + r[2][1]) * k
    cases = [(wx, wy, wz, h), (h, xy, xz, wx), (xy, h, yz, wy), (xz, yz, h, wz)]
    return torch.stack([torch.stack(c, dim=-1) for c in cases], dim=-2)


def matrix_to_quat(R: Tensor) -> Tensor:
    """Unit quaternion ``(x, y, z, w)`` (..., 4), ``w >= 0``, from ``R`` (..., 3, 3) (Shepperd).

    Every candidate is computed with the chosen ``s >= 1`` as denominator, so discarded branches
    stay finite and gradients are NaN-free.
    """
    R = _as_tensor(R, "R", (3, 3))
    tr = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    d = torch.stack([1 + tr] + [1 + 2 * R[..., i, i] - tr for i in range(3)], dim=-1)
    d_max, case = torch.max(d, dim=-1)
    cands = _quat_candidates(R, torch.sqrt(d_max))
    index = case[..., None, None].expand(*case.shape, 1, 4)
    q = _normalize(torch.gather(cands, -2, index)[..., 0, :])
    return cast(Tensor, torch.where(q[..., 3:] < 0, -q, q))


def axis_angle_to_matrix(rotvec: Tensor) -> Tensor:
    """Rotation matrix (..., 3, 3) from a rotation vector (..., 3) (Rodrigues; smooth at zero)."""
    w = _as_tensor(rotvec, "rotvec", (3,))
    a, b, _ = _series.so3_coeffs(torch.sum(w * w, dim=-1), torch)
    K = hat(w)
    return cast(Tensor, _eye3(w) + a[..., None, None] * K + b[..., None, None] * (K @ K))


def matrix_to_axis_angle(R: Tensor) -> Tensor:
    """Rotation vector (..., 3), angle in ``[0, pi]``, from ``R`` (..., 3, 3), via the quaternion."""
    q = matrix_to_quat(R)
    v = q[..., :3]
    return cast(Tensor, _series.quat_to_rotvec_factor(torch.sum(v * v, dim=-1), q[..., 3], torch)[..., None] * v)


def rot6d_to_matrix(r6: Tensor) -> Tensor:
    """Rotation matrix (..., 3, 3) from ``[a1, a2]`` (..., 6) by Gram-Schmidt (columns b1, b2, b3)."""
    r6 = _as_tensor(r6, "r6", (6,))
    b1 = _normalize(r6[..., :3])
    a2 = r6[..., 3:]
    b2 = _normalize(a2 - torch.sum(b1 * a2, dim=-1, keepdim=True) * b1)
    return torch.stack([b1, b2, torch.linalg.cross(b1, b2, dim=-1)], dim=-1)


def matrix_to_rot6d(R: Tensor) -> Tensor:
    """6D representation (..., 6) = ``[R[:, 0], R[:, 1]]`` of ``R`` (..., 3, 3)."""
    R = _as_tensor(R, "R", (3, 3))
    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)


def rotation_angle_rad(R_a: Tensor, R_b: Tensor) -> Tensor:
    """Geodesic angle (rad) of ``R_a^T R_b`` (..., 3, 3) -> (...): ``atan2(|vee(R-R^T)|, tr R - 1)``.

    The gradient at exactly zero angle (a kink) is taken as 0.
    """
    R_a = _as_tensor(R_a, "R_a", (3, 3))
    R_b = _as_tensor(R_b, "R_b", (3, 3))
    R = R_a.transpose(-1, -2) @ R_b
    sin2 = _safe_norm(vee(R - R.transpose(-1, -2)))
    cos2 = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0
    return torch.atan2(sin2, cos2)


def rotation_angle_deg(R_a: Tensor, R_b: Tensor) -> Tensor:
    """:func:`rotation_angle_rad` in degrees, shape (...)."""
    return torch.rad2deg(rotation_angle_rad(R_a, R_b))


# --------------------------------------------------------------------------------------------
# se(3) exponential and logarithm


def se3_exp(xi: Tensor) -> Tensor:
    """Exact SE(3) exponential: ``xi = (v, w)`` (..., 6) -> ``T`` (..., 4, 4); smooth at ``w = 0``."""
    xi = _as_tensor(xi, "xi", (6,))
    v, w = xi[..., :3], xi[..., 3:]
    a, b, c = _series.so3_coeffs(torch.sum(w * w, dim=-1), torch)
    K = hat(w)
    K2 = K @ K
    eye = _eye3(xi)
    R = eye + a[..., None, None] * K + b[..., None, None] * K2
    V = eye + b[..., None, None] * K + c[..., None, None] * K2
    return make_T(R, _matvec(V, v))


def se3_log(T: Tensor) -> Tensor:
    """Inverse of :func:`se3_exp`: ``T`` (..., 4, 4) -> ``xi = (v, w)`` (..., 6), ``|w| <= pi``."""
    T = _as_tensor(T, "T", (4, 4))
    w = matrix_to_axis_angle(T[..., :3, :3])
    d = _series.se3_log_coeff(torch.sum(w * w, dim=-1), torch)
    K = hat(w)
    V_inv = _eye3(T) - 0.5 * K + d[..., None, None] * (K @ K)
    return torch.cat([_matvec(V_inv, T[..., :3, 3]), w], dim=-1)
