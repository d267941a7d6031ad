"""A thin SVD for the small Jacobians of this robot, compiled (one-sided Jacobi)."""

from __future__ import annotations

import numpy as np
from numba import njit

#: Rotations stop when every pair of rows has ``|r_p . r_q| <= JACOBI_TOL |r_p| |r_q|``.
JACOBI_TOL = 1e-15
#: Sweeps allowed before giving up on convergence (six rows converge in 5-8).
JACOBI_SWEEPS = 40
#: A row whose norm is below ``JACOBI_ZERO |A|_F`` is numerically zero: it takes part in
#: no rotation. The rows a rank-deficient matrix leaves (the slave's Jacobian with
#: columns of saturated joints zeroed) hold only rounding noise; with no such floor
#: every pair of them fails the relative test forever and the sweeps run out (40).
JACOBI_ZERO = 1e-14
#: Squared norms updated by a rotation are summed again below this fraction of before.
JACOBI_RENORM = 1e-8


@njit(cache=True, error_model="numpy")
def _nonzero_columns(A):  # type: ignore[no-untyped-def]
    """Indices of the columns of ``A`` that are not all exactly zero, and their count."""
    m, n = A.shape
    cols = np.empty(n, dtype=np.int64)
    nc = 0
    for k in range(n):
        for i in range(m):
            if A[i, k] != 0.0:
                cols[nc] = k
                nc += 1
                break
    return cols, nc


@njit(cache=True, error_model="numpy")
def _jacobi(R, V):  # type: ignore[no-untyped-def]
    """Rotate the rows of ``R`` (m, nc) until orthogonal, in place; ``V`` (m, m) follows."""
    m, nc = R.shape
    norms = np.empty(m)
    total = 0.0
    for i in range(m):
        acc = 0.0
        for k in range(nc):
            acc += R[i, k] * R[i, k]
        norms[i] = acc
        total += acc
    tiny = JACOBI_ZERO * JACOBI_ZERO * total  # rotations keep |A|_F
    for _ in range(JACOBI_SWEEPS):
        rotated = False
        for p in range(m - 1):
            for q in range(p + 1, m):
                alpha = norms[p]
                beta = norms[q]
                if alpha <= tiny or beta <= tiny:
                    continue
                gamma = 0.0
                for k in range(nc):
                    gamma += R[p, k] * R[q, k]
                if gamma == 0.0 or abs(gamma) <= JACOBI_TOL * np.sqrt(alpha * beta):
                    continue
                rotated = True
                zeta = (beta - alpha) / (2.0 * gamma)
                t = (1.0 if zeta >= 0.0 else -1.0) / (abs(zeta) + np.sqrt(1.0 + zeta * zeta))
                c = 1.0 / np.sqrt(1.0 + t * t)
                s = c * t
                for k in range(nc):
                    rp = R[p, k]
                    rq = R[q, k]
                    R[p, k] = c * rp - s * rq
                    R[q, k] = s * rp + c * rq
                for k in range(m):
                    vp = V[k, p]
                    vq = V[k, q]
                    V[k, p] = c * vp - s * vq
                    V[k, q] = s * vp + c * vq
                # exact update of the squared norms (the rotation zeroes gamma); a norm
                # that falls by 8 orders of magnitude has lost its digits to cancellation
                # and is summed again (as LAPACK's dgesvj does), else a row of rank
                # deficiency keeps a wrong norm, stops rotating and keeps what it holds
                norms[p] = alpha - t * gamma
                norms[q] = beta + t * gamma
                floor = JACOBI_RENORM * max(alpha, beta)
                for r in (p, q):
                    if norms[r] < floor:
                        acc = 0.0
                        for k in range(nc):
                            acc += R[r, k] * R[r, k]
                        norms[r] = acc
        if not rotated:
            break


@njit(cache=True, error_model="numpy")
def _sorted(R, V, cols, n):  # type: ignore[no-untyped-def]
    """``(U, s, Vt)`` of the orthogonal rows ``R`` of the columns ``cols``, by decreasing s."""
    m, nc = R.shape
    sv = np.empty(m)
    for i in range(m):
        acc = 0.0
        for k in range(nc):
            acc += R[i, k] * R[i, k]
        sv[i] = np.sqrt(acc)
    # by decreasing s: the insertion sort np.argsort(-sv) runs on so few entries (ties
    # keep their order), without its temporaries
    order = np.empty(m, dtype=np.int64)
    for i in range(m):
        order[i] = i
        j = i
        while j > 0 and sv[i] > sv[order[j - 1]]:
            order[j] = order[j - 1]
            j -= 1
        order[j] = i
    U = np.empty((m, m))
    s_out = np.empty(m)
    Vt = np.zeros((m, n))
    for j in range(m):
        i = order[j]
        s_out[j] = sv[i]
        for k in range(m):
            U[k, j] = V[k, i]
        if sv[i] > 0.0:
            inv = 1.0 / sv[i]
            for k in range(nc):
                Vt[j, cols[k]] = R[i, k] * inv
    return U, s_out, Vt


@njit(cache=True, error_model="numpy")
def svd(A):  # type: ignore[no-untyped-def]
    """Thin SVD ``A = U diag(s) Vt`` of an (m, n) matrix, m <= n (here 6 x 7 or 6 x 9).

    One-sided Jacobi (Hestenes; Demmel and Veselic 1992): plane rotations from the left
    make the rows of ``A`` mutually orthogonal, ``V^T A = R`` with orthogonal rows; then
    ``s_i = |r_i|``, ``Vt`` the rows normalised, ``U = V``; sorted by decreasing ``s``
    as LAPACK returns them. For these small matrices it is about twice as fast as
    ``np.linalg.svd`` (LAPACK ``gesdd`` and its workspace) and as accurate (the tests
    hold it to LAPACK within 1e-13 of the largest singular value). Singular vectors
    are unique up to a common sign per pair (and a rotation within repeated values),
    which nothing downstream depends on. A zero row (rank deficiency) gets a zero
    ``Vt`` row; its ``s`` is 0, so no formula here uses it.

    Columns that are exactly zero (the base columns of a fixed base, the joints the
    smooth method saturated) stay exactly zero under the rotations and add exact zeros
    to every sum, so the rotations run on the other columns only: the same numbers, for
    fewer operations.
    """
    m, n = A.shape
    cols, nc = _nonzero_columns(A)
    R = np.empty((m, nc))
    for i in range(m):
        for k in range(nc):
            R[i, k] = A[i, cols[k]]
    V = np.eye(m)
    _jacobi(R, V)
    return _sorted(R, V, cols, n)


@njit(cache=True, error_model="numpy")
def svd_from(A, W):  # type: ignore[no-untyped-def]
    """:func:`svd` of ``A`` with the rotations started from the orthogonal ``W`` (m, m).

    ``R = W^T A`` is rotated instead of ``A`` (so ``A = W R`` throughout). With ``W``
    the ``U`` of a nearby matrix (last period's, the slave's configuration having moved
    by one step) the rows start almost orthogonal and fewer sweeps remain; the result is
    the decomposition of ``A`` to the same tolerance, whatever ``W``. ``W = I`` gives
    :func:`svd` exactly.
    """
    m, n = A.shape
    cols, nc = _nonzero_columns(A)
    R = np.empty((m, nc))
    for i in range(m):
        for k in range(nc):
            acc = 0.0
            for r in range(m):
                acc += W[r, i] * A[r, cols[k]]
            R[i, k] = acc
    V = W.copy()
    _jacobi(R, V)
    return _sorted(R, V, cols, n)
