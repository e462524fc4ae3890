"""Compiled se(3) pieces of the tracker's pose increment ``T = P exp(hat(xi)) S``.

The same quantities as :func:`robotrack_data.geometry.se3_exp` and
:func:`robotrack_data.geometry.se3_right_jacobian` (the tests hold them to those), for one twist at a time
without numpy's per-call overhead: the tracker evaluates them at every iteration. ``xi = (v, ω)``,
``hat(xi) = [[hat(ω), v], [0, 0]]``. Both are power series summed by Horner's rule with as many terms as
the remainder bound ``a^k / k! < 1e-17`` needs (``a`` a 1-norm of the series' matrix).
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["pose", "twist_gradient"]

_TOL = 1e-17


@numba.njit(cache=True)
def _terms(a: float, offset: int) -> int:
    """Smallest ``n`` with ``a^n / (n + offset)! < tol`` (at least 1)."""
    n = 1
    bound = a / (1.0 + offset)
    while bound > _TOL and n < 400:
        n += 1
        bound *= a / (n + offset)
    return n


@numba.njit(cache=True)
def _hat(xi: np.ndarray) -> np.ndarray:
    X = np.zeros((4, 4))
    X[0, 1], X[0, 2], X[1, 2] = -xi[5], xi[4], -xi[3]
    X[1, 0], X[2, 0], X[2, 1] = xi[5], -xi[4], xi[3]
    X[0, 3], X[1, 3], X[2, 3] = xi[0], xi[1], xi[2]
    return X


@numba.njit(cache=True)
def _exp(xi: np.ndarray) -> np.ndarray:
    """``exp(hat(xi))`` (4, 4)."""
    X = _hat(xi)
    n = _terms(np.abs(X).sum(axis=0).max(), 0)
    E = np.eye(4)
    for k in range(n, 0, -1):  # I + X (I + X/2 (... (I + X/n)))
        E = np.eye(4) + (X @ E) / k
    return E


@numba.njit(cache=True)
def pose(xi: np.ndarray, P: np.ndarray, S: np.ndarray) -> np.ndarray:
    """``P exp(hat(xi)) S`` (4, 4) for a twist ``xi`` (6,) and ``P``, ``S`` (4, 4)."""
    T: np.ndarray = P @ _exp(xi) @ S  # annotated: numpy's stubs type ndarray @ ndarray as Any
    return T


@numba.njit(cache=True)
def twist_gradient(xi: np.ndarray, P: np.ndarray, S: np.ndarray, grad_T: np.ndarray) -> np.ndarray:
    """``dL/dxi`` (6,) of ``L(T)`` with ``T = P exp(hat(xi)) S``, from ``dL/dT`` (4, 4).

    ``dT/dxi_i = P E hat(J_r(xi) e_i) S`` with ``E = exp(hat(xi))``; so with ``B = E^T P^T (dL/dT) S^T`` and
    ``b_i = <B, G_i>`` (the generators), ``dL/dxi = J_r(xi)^T b`` and
    ``J_r^T b = sum_k (-ad(xi)^T)^k b / (k + 1)!``.
    """
    E = _exp(xi)
    B = E.T @ P.T @ grad_T @ S.T
    b = np.empty(6)
    b[0], b[1], b[2] = B[0, 3], B[1, 3], B[2, 3]
    b[3], b[4], b[5] = B[2, 1] - B[1, 2], B[0, 2] - B[2, 0], B[1, 0] - B[0, 1]
    # ad(xi) = [[hat(ω), hat(v)], [0, hat(ω)]]; the series' matrix is C = -ad(xi)^T
    ad = np.zeros((6, 6))
    H = _hat(xi)
    V = _hat(np.array([0.0, 0.0, 0.0, xi[0], xi[1], xi[2]]))
    ad[:3, :3] = H[:3, :3]
    ad[3:, 3:] = H[:3, :3]
    ad[:3, 3:] = V[:3, :3]
    C = -ad.T
    n = _terms(np.abs(C).sum(axis=0).max(), 1)
    g = b.copy()
    for k in range(n, 0, -1):  # b + C/2 (b + C/3 (... (b + C/(n+1) b)))
        g = b + (C @ g) / (k + 1)
    return g
