"""Pseudoinverse and damped least squares from a thin SVD (appendix C.1), compiled."""

from __future__ import annotations

import numpy as np
from numba import njit

from mmteleop.kinematics._svd import svd, svd_from  # noqa: F401  (the slave's SVD, re-exported)


@njit(cache=True, error_model="numpy", inline="always")
def damping_squared(s_min, sigma0, lambda_max):  # type: ignore[no-untyped-def]
    """Nakamura's variable damping: ``lambda^2 = lambda_max^2 (1 - (s_min / sigma0)^2)``.

    0 while ``s_min >= sigma0`` (the solution is then the exact pseudoinverse one).
    """
    if sigma0 <= 0.0 or s_min >= sigma0:
        return 0.0
    r = s_min / sigma0
    return lambda_max * lambda_max * (1.0 - r * r)


@njit(cache=True, error_model="numpy", inline="always")
def solve_with_null(U, s, Vt, xi, z, lam2, rank_eps, out):  # type: ignore[no-untyped-def]
    """``out = A# xi + (I - A# A) z`` with ``A# = V diag(f) U^T``.

    ``f_i = s_i / (s_i^2 + lam2)`` for ``s_i > rank_eps * max(rows, cols) * s_1`` (the
    rank tolerance of appendix C.1), else 0. With ``lam2 = 0`` this is the Moore-Penrose
    pseudoinverse; the projector is ``I - V diag(f s) V^T``.

    Returns:
        The numerical rank.
    """
    m = s.shape[0]
    n = Vt.shape[1]
    tol = rank_eps * max(U.shape[0], n) * s[0]
    coef = np.zeros(m)
    rank = 0
    for i in range(m):
        if s[i] > tol:
            rank += 1
            f = s[i] / (s[i] * s[i] + lam2)
            ut = 0.0
            for r in range(U.shape[0]):
                ut += U[r, i] * xi[r]
            vz = 0.0
            for c in range(n):
                vz += Vt[i, c] * z[c]
            coef[i] = f * ut - f * s[i] * vz
    for c in range(n):
        acc = z[c]
        for i in range(m):
            acc += Vt[i, c] * coef[i]
        out[c] = acc
    return rank
