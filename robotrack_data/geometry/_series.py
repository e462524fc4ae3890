"""Scalar coefficient functions shared by the numpy and torch back ends.

Each function takes an array namespace ``xp`` (``numpy`` or ``torch``) and arrays of shape ``(...)``
and returns arrays of shape ``(...)``. Below :data:`SERIES_ANGLE_RAD` the closed forms (0/0 at zero,
and for ``C`` and ``D`` prone to cancellation at small angles) are replaced by Taylor polynomials
in ``theta**2``. The closed forms are evaluated on safe denominators only, so neither values nor
gradients pick up NaN or inf from the branch that ``where`` discards.

With seven terms the truncation error at the threshold is below 1e-16 relative; the closed forms
above it lose at most ~1e-14 relative (float64) to cancellation, and their float32 gradients stay
accurate because the cancelling range (``theta << 1``) is always served by the polynomials.
"""

from __future__ import annotations

from math import factorial
from typing import Any

#: Rotation angle (rad) below which Taylor series replace the closed-form SO(3)/SE(3) coefficients.
SERIES_ANGLE_RAD = 0.5

# |B_2|, |B_4|, ..., |B_14| (Bernoulli numbers), for D = sum_k |B_{2k+2}| / (2k+2)! * theta^(2k).
_BERNOULLI_ABS = (1 / 6, 1 / 30, 1 / 42, 1 / 30, 5 / 66, 691 / 2730, 7 / 6)
_N_TERMS = len(_BERNOULLI_ABS)

# Coefficients of theta^0, theta^2, theta^4, ... (Horner order is reversed at evaluation).
_A = tuple((-1) ** k / factorial(2 * k + 1) for k in range(_N_TERMS))  # sin(t)/t
_B = tuple((-1) ** k / factorial(2 * k + 2) for k in range(_N_TERMS))  # (1 - cos t)/t^2
_C = tuple((-1) ** k / factorial(2 * k + 3) for k in range(_N_TERMS))  # (t - sin t)/t^3
_D = tuple(b / factorial(2 * k + 2) for k, b in enumerate(_BERNOULLI_ABS))  # (1 - (t/2)cot(t/2))/t^2


def _even_series(theta_sq: Any, coeffs: tuple[float, ...]) -> Any:
    """``sum_k coeffs[k] * theta_sq**k`` by Horner's rule."""
    out = coeffs[-1] * theta_sq
    for c in reversed(coeffs[1:-1]):
        out = (out + c) * theta_sq
    return out + coeffs[0]


def _split(theta_sq: Any, xp: Any) -> tuple[Any, Any, Any]:
    """``(small, theta, theta_sq_safe)``: mask for the series branch and safe closed-form inputs."""
    small = theta_sq < SERIES_ANGLE_RAD**2
    safe_sq = xp.where(small, xp.ones_like(theta_sq), theta_sq)
    return small, xp.sqrt(safe_sq), safe_sq


def so3_coeffs(theta_sq: Any, xp: Any) -> tuple[Any, Any, Any]:
    """Coefficients of the SO(3)/SE(3) exponential for angle ``t = sqrt(theta_sq)``, shape ``(...)``.

    Returns ``(A, B, C)`` with ``A = sin(t)/t``, ``B = (1 - cos t)/t**2``, ``C = (t - sin t)/t**3``,
    so that ``R = I + A K + B K^2`` and ``V = I + B K + C K^2`` for ``K = hat(w)``, ``|w| = t``.
    """
    small, theta, safe_sq = _split(theta_sq, xp)
    sin_t = xp.sin(theta)
    sin_half = xp.sin(0.5 * theta)
    a = xp.where(small, _even_series(theta_sq, _A), sin_t / theta)
    # 1 - cos t = 2 sin^2(t/2): no cancellation.
    b = xp.where(small, _even_series(theta_sq, _B), 2.0 * sin_half * sin_half / safe_sq)
    c = xp.where(small, _even_series(theta_sq, _C), (theta - sin_t) / (theta * safe_sq))
    return a, b, c


def se3_log_coeff(theta_sq: Any, xp: Any) -> Any:
    """``D = (1 - (t/2) cot(t/2)) / t**2`` so that ``V^-1 = I - K/2 + D K^2``; shape ``(...)``.

    Valid for ``t`` in ``[0, pi]`` (the range the axis-angle logarithm returns).
    """
    small, theta, safe_sq = _split(theta_sq, xp)
    half = 0.5 * theta
    direct = (1.0 - half * xp.cos(half) / xp.sin(half)) / safe_sq
    return xp.where(small, _even_series(theta_sq, _D), direct)


#: ``|q_xyz| = sin(theta/2)`` below which :func:`quat_to_rotvec_factor` uses its series.
_SMALL_HALF_SIN = 5e-3


def quat_to_rotvec_factor(s_sq: Any, w: Any, xp: Any) -> Any:
    """Factor ``f`` with ``rotvec = f * q_xyz`` for a unit quaternion with ``w >= 0``; shape ``(...)``.

    ``s_sq = |q_xyz|**2 = sin^2(theta/2)``, ``w = cos(theta/2)``, ``f = 2 atan2(s, w) / s``. The
    closed form has no cancellation; only ``s -> 0`` needs ``(2/w) atan(x)/x``, ``x = s/w``,
    expanded to ``x**6``.
    """
    small = s_sq < _SMALL_HALF_SIN**2
    s = xp.sqrt(xp.where(small, xp.ones_like(s_sq), s_sq))
    w_safe = xp.where(small, w, xp.ones_like(w))
    direct = 2.0 * xp.arctan2(s, w) / s
    x_sq = s_sq / (w_safe * w_safe)
    series = (2.0 / w_safe) * (1.0 - x_sq * (1.0 / 3.0 - x_sq * (1.0 / 5.0 - x_sq / 7.0)))
    return xp.where(small, series, direct)
