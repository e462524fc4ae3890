"""Rigid-body geometry on numpy arrays: SE(3), SO(3), quaternions, axis-angle, 6D rotations.

Conventions
-----------
* ``T_a_b`` is a 4x4 homogeneous matrix that maps points expressed in frame b into frame a:
  ``p_a = T_a_b @ p_b`` with column vectors ``p = (x, y, z, 1)``. Frames chain left to right:
  ``T_a_c = T_a_b @ T_b_c = compose(T_a_b, T_b_c)``.
* Camera frames are OpenCV optical frames: x right, y down, z forward (along the optical axis).
* Quaternions are ordered ``(x, y, z, w)`` (ROS and scipy order), unit norm, and are returned with
  ``w >= 0``. ``q`` and ``-q`` are the same rotation.
* Rotation vectors (axis-angle) are ``angle * unit_axis``; returned angles lie in ``[0, pi]``.
* The 6D rotation representation (Zhou et al. 2019) is the first two COLUMNS of R concatenated,
  ``r6 = [R[:, 0], R[:, 1]]`` (shape ``(..., 6)``); it maps back to R by Gram-Schmidt.
* se(3) twists are ordered ``xi = (v, w)``: translation part first, rotation part second
  (shape ``(..., 6)``). :func:`se3_exp` is the exact exponential (with the V matrix), :func:`se3_log`
  its inverse.
* Units: metres and radians; only :func:`rotation_angle_deg` returns degrees.

Every function computes in float64 and is batched: leading dimensions ``...`` broadcast with numpy
rules, e.g. ``R`` of shape ``(..., 3, 3)`` and ``T`` of shape ``(..., 4, 4)``. Malformed shapes raise
:class:`TransformError`. :mod:`robotrack_data.geometry.se3_torch` mirrors this API for torch tensors.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from robotrack_data.errors import RtdError
from robotrack_data.geometry import _series

Array = NDArray[np.float64]

#: Default tolerance on ``|R^T R - I|`` and on the bottom row of a homogeneous matrix.
DEFAULT_ATOL = 1e-6

# Below this norm a quaternion or a 6D column is considered degenerate.
_DEGENERATE_NORM = 1e-12


class TransformError(RtdError):
    """A transform or rotation is malformed (shape, non-finite values, not rigid, frame mismatch)."""


# --------------------------------------------------------------------------------------------
# input helpers


def _fmt_tail(tail: tuple[int, ...]) -> str:
    return "(..., " + ", ".join(str(d) for d in tail) + ")"


def _as_f64(x: ArrayLike, name: str, tail: tuple[int, ...], error: type[RtdError] = TransformError) -> Array:
    """``x`` as a float64 array whose trailing dimensions are ``tail``; raise ``error`` otherwise."""
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise error(f"{name} must be a numeric array of shape {_fmt_tail(tail)}, got {type(x).__name__}") from exc
    if arr.ndim < len(tail) or arr.shape[arr.ndim - len(tail) :] != tail:
        raise error(f"{name} must have shape {_fmt_tail(tail)}, got shape {arr.shape}")
    return arr


def _eye3(batch: tuple[int, ...] = ()) -> Array:
    return np.broadcast_to(np.eye(3), (*batch, 3, 3))


def _matvec(M: Array, v: Array) -> Array:
    """``M @ v`` for ``M`` (..., n, n) and ``v`` (..., n) -> (..., n)."""
    return (M @ v[..., None])[..., 0]


# --------------------------------------------------------------------------------------------
# homogeneous matrices


def make_T(R: ArrayLike, t: ArrayLike) -> Array:
    """Homogeneous ``T_a_b`` (..., 4, 4) from rotation ``R_a_b`` (..., 3, 3) and translation (..., 3).

    ``t`` is the origin of frame b expressed in frame a. Batch dimensions broadcast.
    """
    R = _as_f64(R, "R", (3, 3))
    t = _as_f64(t, "t", (3,))
    batch = np.broadcast_shapes(R.shape[:-2], t.shape[:-1])
    T = np.zeros((*batch, 4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def compose(*Ts: ArrayLike) -> Array:
    """Chain transforms left to right: ``compose(T_a_b, T_b_c, ...) = T_a_b @ T_b_c @ ...``.

    Each argument has shape (..., 4, 4); batch dimensions broadcast. At least one is required.
    """
    if not Ts:
        raise TransformError("compose() needs at least one transform")
    mats = [_as_f64(T, f"Ts[{i}]", (4, 4)) for i, T in enumerate(Ts)]
    out = mats[0].copy()
    for M in mats[1:]:
        out = out @ M
    return out


def invert(T: ArrayLike) -> Array:
    """Inverse of a rigid transform, ``T_b_a`` from ``T_a_b`` (..., 4, 4), in closed form.

    Uses ``R^T`` and ``-R^T t``; the input is assumed rigid (see :func:`check_transform`).
    """
    T = _as_f64(T, "T", (4, 4))
    R_inv = np.swapaxes(T[..., :3, :3], -1, -2)
    return make_T(R_inv, -_matvec(R_inv, T[..., :3, 3]))


def transform_points(T: ArrayLike, p: ArrayLike) -> Array:
    """Map points ``p_b`` (..., N, 3) into frame a with ``T_a_b`` (..., 4, 4) -> (..., N, 3)."""
    T = _as_f64(T, "T", (4, 4))
    p = _as_f64(p, "p", (3,))
    if p.ndim < 2:
        raise TransformError(f"p must have shape (..., N, 3), got shape {p.shape}")
    R = T[..., :3, :3]
    t = T[..., None, :3, 3]
    return p @ np.swapaxes(R, -1, -2) + t


def translation_distance(T_a: ArrayLike, T_b: ArrayLike) -> Array:
    """Euclidean distance (m) between the translations of ``T_a`` and ``T_b`` (..., 4, 4) -> (...)."""
    T_a = _as_f64(T_a, "T_a", (4, 4))
    T_b = _as_f64(T_b, "T_b", (4, 4))
    return cast(Array, np.linalg.norm(T_a[..., :3, 3] - T_b[..., :3, 3], axis=-1))


# --------------------------------------------------------------------------------------------
# so(3) helpers


def hat(w: ArrayLike) -> Array:
    """Skew-symmetric matrix (..., 3, 3) of ``w`` (..., 3), so that ``hat(w) @ v = w x v``."""
    w = _as_f64(w, "w", (3,))
    x, y, z = w[..., 0], w[..., 1], w[..., 2]
    zero = np.zeros_like(x)
    rows = [np.stack(r, axis=-1) for r in ((zero, -z, y), (z, zero, -x), (-y, x, zero))]
    return np.stack(rows, axis=-2)


def vee(W: ArrayLike) -> Array:
    """Inverse of :func:`hat`: ``(W[2,1], W[0,2], W[1,0])`` of a skew matrix (..., 3, 3) -> (..., 3)."""
    W = _as_f64(W, "W", (3, 3))
    return np.stack([W[..., 2, 1], W[..., 0, 2], W[..., 1, 0]], axis=-1)


def is_rotation(R: ArrayLike, atol: float = DEFAULT_ATOL) -> NDArray[np.bool_]:
    """Whether each ``R`` (..., 3, 3) is finite, orthonormal (``|R^T R - I| <= atol``) with det > 0.

    Returns a boolean array of shape (...) (a 0-d array for a single matrix; use ``bool()``).
    """
    R = _as_f64(R, "R", (3, 3))
    finite = np.all(np.isfinite(R), axis=(-1, -2))
    R_clean = np.where(finite[..., None, None], R, np.eye(3))
    err = np.abs(np.swapaxes(R_clean, -1, -2) @ R_clean - np.eye(3)).max(axis=(-1, -2))
    return cast(NDArray[np.bool_], finite & (err <= atol) & (np.linalg.det(R_clean) > 0.0))


def _first_index(bad: NDArray[np.bool_]) -> str:
    """`` at index (i, j)`` for the first True entry of a batched mask, '' for a single item."""
    if bad.ndim == 0:
        return ""
    return f" at index {tuple(int(i) for i in np.argwhere(bad)[0])}"


def check_transform(
    T: ArrayLike, name: str = "T", atol: float = DEFAULT_ATOL, *, error: type[RtdError] = TransformError
) -> Array:
    """Validate a rigid transform ``T`` (..., 4, 4) and return it as float64.

    Raises ``error`` (:class:`TransformError`; a caller passes its own :class:`RtdError` subclass, the one
    its callers expect), naming ``name`` and the shape, when ``T`` is not (..., 4, 4), has non-finite entries,
    a bottom row other than ``[0, 0, 0, 1]`` (within ``atol``) or a rotation block that is not orthonormal with
    det +1 (within ``atol``).
    """
    arr = _as_f64(T, name, (4, 4), error)
    where = f"{name} (shape {arr.shape})"
    bad = ~np.all(np.isfinite(arr), axis=(-1, -2))
    if np.any(bad):
        raise error(f"{where} has non-finite entries{_first_index(bad)}")
    row_err = np.abs(arr[..., 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=-1)
    bad = row_err > atol
    if np.any(bad):
        raise error(f"{where} has a bottom row != [0, 0, 0, 1] (max deviation {row_err.max():.3g}){_first_index(bad)}")
    bad = ~is_rotation(arr[..., :3, :3], atol=atol)
    if np.any(bad):
        R = arr[..., :3, :3]
        orth = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max()
        det = np.linalg.det(R)
        raise error(
            f"{where} has a rotation block that is not orthonormal with det +1 "
            f"(max |R^T R - I| = {orth:.3g}, det in [{det.min():.6g}, {det.max():.6g}], atol {atol:g})"
            f"{_first_index(bad)}"
        )
    return arr


# --------------------------------------------------------------------------------------------
# rotation parameterisations


def quat_to_matrix(q: ArrayLike) -> Array:
    """Rotation matrix (..., 3, 3) from quaternion ``q = (x, y, z, w)`` (..., 4); ``q`` is normalised.

    Raises :class:`TransformError` for a (near) zero quaternion.
    """
    q = _as_f64(q, "q", (4,))
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm < _DEGENERATE_NORM):
        raise TransformError(f"q (shape {q.shape}) contains a zero-norm quaternion")
    x, y, z, w = np.moveaxis(q / norm, -1, 0)
    rows = [
        (1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)),
        (2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)),
        (2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)),
    ]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def _quat_candidates(R: Array, s: Array) -> Array:
    """The four Shepperd solutions (..., 4 cases, 4 = xyzw) given ``s = 2 |q_k|`` of the chosen case."""
    r = [[R[..., i, j] for j in range(3)] for i in range(3)]
    h = 0.5 * s
    k = 0.5 / s
    wx, wy, wz = (r[2][1] - r[1][2]) * k, (r[0][2] - r[2][0]) * k, (r[1][0] - r[0][1]) * k
    xy, xz, yz = (r[0][1] + r[1][0]) * k, (r[0][2] + r[2][0]) * k, (r[1][2] + r[2][1]) * k
    cases = [(wx, wy, wz, h), (h, xy, xz, wx), (xy, h, yz, wy), (xz, yz, h, wz)]
    return np.stack([np.stack(c, axis=-1) for c in cases], axis=-2)


def matrix_to_quat(R: ArrayLike) -> Array:
    """Unit quaternion ``(x, y, z, w)`` (..., 4) with ``w >= 0`` from a rotation matrix (..., 3, 3).

    Shepperd's method: solve for the largest of ``|w|, |x|, |y|, |z|`` first, so it is accurate
    for every angle including ``pi``.
    """
    R = _as_f64(R, "R", (3, 3))
    tr = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    diag = [R[..., i, i] for i in range(3)]
    # 4w^2, 4x^2, 4y^2, 4z^2 for a unit quaternion; they sum to 4, so the max is >= 1.
    d = np.stack([1 + tr] + [1 + 2 * di - tr for di in diag], axis=-1)
    case = np.argmax(d, axis=-1)
    s = np.sqrt(np.max(d, axis=-1))
    q = np.take_along_axis(_quat_candidates(R, s), case[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return cast(Array, np.where(q[..., 3:] < 0, -q, q))


def axis_angle_to_matrix(rotvec: ArrayLike) -> Array:
    """Rotation matrix (..., 3, 3) from a rotation vector ``angle * axis`` (..., 3) (Rodrigues).

    Uses Taylor series below ``SERIES_ANGLE_RAD`` (0.5 rad), so it is exact to round-off near zero.
    """
    w = _as_f64(rotvec, "rotvec", (3,))
    a, b, _ = _series.so3_coeffs(np.sum(w * w, axis=-1), np)
    K = hat(w)
    return cast(Array, _eye3() + a[..., None, None] * K + b[..., None, None] * (K @ K))


def matrix_to_axis_angle(R: ArrayLike) -> Array:
    """Rotation vector (..., 3), angle in ``[0, pi]``, from a rotation matrix (..., 3, 3).

    Goes through :func:`matrix_to_quat` and ``angle = 2 atan2(|q_xyz|, w)``, so it is stable near
    0 and near pi. At exactly pi, ``+pi*axis`` and ``-pi*axis`` are equally valid; either may come back.
    """
    q = matrix_to_quat(R)
    v = q[..., :3]
    return cast(Array, _series.quat_to_rotvec_factor(np.sum(v * v, axis=-1), q[..., 3], np)[..., None] * v)


def _normalize(v: Array, what: str) -> Array:
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    if np.any(norm < _DEGENERATE_NORM):
        raise TransformError(f"r6 has a degenerate {what} (zero length or parallel columns)")
    return cast(Array, v / norm)


def rot6d_to_matrix(r6: ArrayLike) -> Array:
    """Rotation matrix (..., 3, 3) from the 6D representation ``[a1, a2]`` (..., 6) by Gram-Schmidt.

    ``b1 = a1/|a1|``, ``b2 = normalize(a2 - (b1 . a2) b1)``, ``b3 = b1 x b2``; ``R = [b1 b2 b3]``
    (columns). Raises :class:`TransformError` if ``a1`` is zero or ``a2`` is parallel to it.
    """
    r6 = _as_f64(r6, "r6", (6,))
    b1 = _normalize(r6[..., :3], "first column")
    a2 = r6[..., 3:]
    b2 = _normalize(a2 - np.sum(b1 * a2, axis=-1, keepdims=True) * b1, "second column")
    return np.stack([b1, b2, np.cross(b1, b2)], axis=-1)


def matrix_to_rot6d(R: ArrayLike) -> Array:
    """6D representation (..., 6) = first two columns ``[R[:, 0], R[:, 1]]`` of ``R`` (..., 3, 3)."""
    R = _as_f64(R, "R", (3, 3))
    return np.concatenate([R[..., :, 0], R[..., :, 1]], axis=-1)


def rotation_angle_rad(R_a: ArrayLike, R_b: ArrayLike) -> Array:
    """Geodesic angle (rad, in ``[0, pi]``) of ``R_a^T R_b`` for rotations (..., 3, 3) -> (...).

    ``atan2(|vee(R - R^T)|, tr(R) - 1)`` (= ``atan2(2 sin, 2 cos)``): accurate for tiny angles,
    where ``arccos`` of the trace loses half the digits.
    """
    R_a = _as_f64(R_a, "R_a", (3, 3))
    R_b = _as_f64(R_b, "R_b", (3, 3))
    R = np.swapaxes(R_a, -1, -2) @ R_b
    sin2 = np.linalg.norm(vee(R - np.swapaxes(R, -1, -2)), axis=-1)
    cos2 = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0
    return cast(Array, np.arctan2(sin2, cos2))


def rotation_angle_deg(R_a: ArrayLike, R_b: ArrayLike) -> Array:
    """:func:`rotation_angle_rad` in degrees, shape (...)."""
    return np.degrees(rotation_angle_rad(R_a, R_b))


# --------------------------------------------------------------------------------------------
# se(3) exponential and logarithm


def se3_exp(xi: ArrayLike) -> Array:
    """Exact SE(3) exponential: twist ``xi = (v, w)`` (..., 6) -> ``T`` (..., 4, 4).

    ``R = exp(hat(w))`` (Rodrigues) and ``t = V v`` with ``V = I + B K + C K^2``, ``K = hat(w)``.
    """
    xi = _as_f64(xi, "xi", (6,))
    v, w = xi[..., :3], xi[..., 3:]
    a, b, c = _series.so3_coeffs(np.sum(w * w, axis=-1), np)
    K = hat(w)
    K2 = K @ K
    R = _eye3() + a[..., None, None] * K + b[..., None, None] * K2
    V = _eye3() + b[..., None, None] * K + c[..., None, None] * K2
    return make_T(R, _matvec(V, v))


def se3_adjoint_twist(xi: ArrayLike) -> Array:
    """``ad(xi)`` (..., 6, 6) of a twist ``xi = (v, w)``: ``[[hat(w), hat(v)], [0, hat(w)]]``, so that
    ``hat(ad(a) b) = hat(a) hat(b) - hat(b) hat(a)`` (the se(3) Lie bracket)."""
    xi = _as_f64(xi, "xi", (6,))
    out = np.zeros((*xi.shape[:-1], 6, 6))
    W = hat(xi[..., 3:])
    out[..., :3, :3] = W
    out[..., 3:, 3:] = W
    out[..., :3, 3:] = hat(xi[..., :3])
    return out


def se3_right_jacobian(xi: ArrayLike, *, tol: float = 1e-17) -> Array:
    """Right Jacobian ``J_r(xi)`` (..., 6, 6) of :func:`se3_exp`: ``exp(xi + d) = exp(xi) exp(J_r(xi) d)`` to
    first order in ``d``, so ``d exp(xi) / d xi_i = exp(xi) hat(J_r(xi) e_i)``.

    The series ``sum_k (-ad(xi))^k / (k + 1)!`` (entire: it converges for every twist), by Horner's rule with
    as many terms as the bound ``a^k / (k + 1)! < tol`` on the remainder needs (``a`` the largest 1-norm of
    ``ad(xi)`` in the batch): about 20 terms for ``|xi|`` of order 1. Cancellation costs little precision while
    ``|xi|`` stays below a few units.
    """
    A = -se3_adjoint_twist(xi)
    a = float(np.abs(A).sum(axis=-2).max()) if A.size else 0.0
    n, bound = 1, a / 2.0  # bound of term n: a^n / (n + 1)!
    while bound > tol and n < 400:
        n += 1
        bound *= a / (n + 1)
    eye = np.broadcast_to(np.eye(6), A.shape)
    total = eye.copy()
    for k in range(n, 0, -1):  # I + A/2 (I + A/3 (I + ... (I + A/(n+1))))
        total = eye + (A @ total) / (k + 1)
    return total


def se3_log(T: ArrayLike) -> Array:
    """Inverse of :func:`se3_exp`: ``T`` (..., 4, 4) -> twist ``xi = (v, w)`` (..., 6), ``|w| <= pi``."""
    T = _as_f64(T, "T", (4, 4))
    w = matrix_to_axis_angle(T[..., :3, :3])
    d = _series.se3_log_coeff(np.sum(w * w, axis=-1), np)
    K = hat(w)
    V_inv = _eye3() - 0.5 * K + d[..., None, None] * (K @ K)
    return np.concatenate([_matvec(V_inv, T[..., :3, 3]), w], axis=-1)


# --------------------------------------------------------------------------------------------
# frame-carrying pose


@dataclass(frozen=True, eq=False)
class Transform:
    """A rigid transform ``T_<to_frame>_<from_frame>`` that knows its frames.

    ``matrix`` (4, 4) float64 maps points in ``from_frame`` into ``to_frame``. It is validated with
    :func:`check_transform` and stored read-only. ``T_a_b @ T_b_c`` gives ``T_a_c`` and raises
    :class:`TransformError` when the inner frames differ; ``T_a_b @ p_b`` with points (N, 3) gives
    ``p_a`` (N, 3). Equality is identity (compare ``matrix`` with ``np.allclose`` instead).
    """

    matrix: Array
    to_frame: str
    from_frame: str

    # Make ``ndarray @ Transform`` raise TypeError instead of building an object array.
    __array_ufunc__ = None

    def __post_init__(self) -> None:
        for attr in ("to_frame", "from_frame"):
            value = getattr(self, attr)
            if not isinstance(value, str) or not value:
                raise TransformError(f"Transform.{attr} must be a non-empty string, got {value!r}")
        matrix = check_transform(self.matrix, name=self.name)
        if matrix.shape != (4, 4):
            raise TransformError(f"{self.name} must have shape (4, 4), got shape {matrix.shape}")
        matrix = matrix.copy()
        matrix.flags.writeable = False
        object.__setattr__(self, "matrix", matrix)

    @classmethod
    def from_rt(cls, R: ArrayLike, t: ArrayLike, *, to_frame: str, from_frame: str) -> Transform:
        """Build ``T_<to>_<from>`` from rotation (3, 3) and translation (3,)."""
        return cls(make_T(R, t), to_frame=to_frame, from_frame=from_frame)

    @classmethod
    def identity(cls, to_frame: str, from_frame: str) -> Transform:
        """Identity transform between two coincident frames."""
        return cls(np.eye(4), to_frame=to_frame, from_frame=from_frame)

    @property
    def name(self) -> str:
        """``"T_<to_frame>_<from_frame>"``."""
        return f"T_{self.to_frame}_{self.from_frame}"

    @property
    def rotation(self) -> Array:
        """Rotation block ``R_<to>_<from>`` (3, 3), read-only."""
        return self.matrix[:3, :3]

    @property
    def translation(self) -> Array:
        """Origin of ``from_frame`` expressed in ``to_frame`` (3,), metres, read-only."""
        return self.matrix[:3, 3]

    def inverse(self) -> Transform:
        """``T_<from>_<to>``."""
        return Transform(invert(self.matrix), to_frame=self.from_frame, from_frame=self.to_frame)

    def __matmul__(self, other: Any) -> Any:
        if isinstance(other, Transform):
            if self.from_frame != other.to_frame:
                raise TransformError(
                    f"cannot compose {self.name} @ {other.name}: {self.from_frame!r} != {other.to_frame!r}"
                )
            return Transform(self.matrix @ other.matrix, to_frame=self.to_frame, from_frame=other.from_frame)
        if isinstance(other, (np.ndarray, Sequence)) and not isinstance(other, str):
            return transform_points(self.matrix, other)
        return NotImplemented

    def __repr__(self) -> str:
        def fmt(x: Array) -> str:
            return np.array2string(x, precision=6, separator=", ", suppress_small=True)

        rotvec = matrix_to_axis_angle(self.rotation)
        return f"{self.name}(translation={fmt(self.translation)}, rotvec={fmt(rotvec)})"
