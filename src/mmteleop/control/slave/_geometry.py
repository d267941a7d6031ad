"""Compiled kinematics of the slave step: one pass gives J, Jbar, R and P gradients.

The public kernels of :mod:`mmteleop.kinematics._chain` allocate one 4x4 per DH row and
multiply with BLAS; at 1 kHz that overhead dominates a 6x10 problem, so this module
fuses (3.5), (3.27)/(3.28) and the singular value derivatives into allocation-light
loops. The results are checked against :class:`MobileManipulator` in the tests.

Derivatives of a geometric Jacobian column c with respect to a revolute arm joint k
(axis ``z_k``, column ``[Jv_k; z_k]``), exact, no Hessian tensor needed:

- c after k in the chain (k turns the column rigidly): ``d[Jv_c; z_c] = z_k x [Jv_c; z_c]``;
- c at or before k (only the end point moves, by ``Jv_k``): ``d[Jv_c; z_c] = [z_c x Jv_k; 0]``;
- prismatic base columns have constant world directions: derivative 0.

The base coordinates x, y, phi only move and turn every frame rigidly, so singular
values, and every measure of the thesis, do not depend on them: their gradient is 0.
"""

from __future__ import annotations

import numpy as np
from numba import njit

PRISMATIC, REVOLUTE = 1, 2
N_Q, N_U, N_ARM = 10, 9, 7
ARM0 = 3  # first arm coordinate in q
ELBOW = 6  # qa4 in q (docs/thesis.md, reading 3)


@njit(cache=True)
def ee_jacobian(q, dh, jtype, qidx, target, J, R):  # type: ignore[no-untyped-def]
    """World Jacobian (6, 10) of DH frame ``target`` into ``J``, its rotation into ``R``.

    ``dh`` rows are ``[a, alpha, d, theta]`` (standard DH, (3.4) with (B.1)).
    Returns the frame origin (3,) [m].
    """
    T = np.eye(4)
    z = np.zeros((N_Q, 3))
    o = np.zeros((N_Q, 3))
    kind = np.zeros(N_Q, dtype=np.int64)
    for r in range(target + 1):
        j = qidx[r]
        if j >= 0:
            for c in range(3):
                z[j, c] = T[c, 2]
                o[j, c] = T[c, 3]
            kind[j] = jtype[r]
        th = dh[r, 3]
        dd = dh[r, 2]
        if jtype[r] == PRISMATIC:
            dd += q[j]
        elif jtype[r] == REVOLUTE:
            th += q[j]
        ct, st = np.cos(th), np.sin(th)
        ca, sa = np.cos(dh[r, 1]), np.sin(dh[r, 1])
        a = dh[r, 0]
        # T <- T @ A_r without temporaries (A_r of (B.1))
        for i in range(3):
            t0, t1, t2, t3 = T[i, 0], T[i, 1], T[i, 2], T[i, 3]
            T[i, 0] = t0 * ct + t1 * st
            T[i, 1] = -t0 * st * ca + t1 * ct * ca + t2 * sa
            T[i, 2] = t0 * st * sa - t1 * ct * sa + t2 * ca
            T[i, 3] = t0 * a * ct + t1 * a * st + t2 * dd + t3
    p = np.empty(3)
    for c in range(3):
        p[c] = T[c, 3]
        for i in range(3):
            R[c, i] = T[c, i]
    for j in range(N_Q):
        if kind[j] == PRISMATIC:
            for c in range(3):
                J[c, j] = z[j, c]
                J[3 + c, j] = 0.0
        elif kind[j] == REVOLUTE:
            rx, ry, rz = p[0] - o[j, 0], p[1] - o[j, 1], p[2] - o[j, 2]
            J[0, j] = z[j, 1] * rz - z[j, 2] * ry
            J[1, j] = z[j, 2] * rx - z[j, 0] * rz
            J[2, j] = z[j, 0] * ry - z[j, 1] * rx
            for c in range(3):
                J[3 + c, j] = z[j, c]
        else:  # joint after the target frame
            for c in range(6):
                J[c, j] = 0.0
    return p


@njit(cache=True)
def jbar_of(J, phi, moving, Jb):  # type: ignore[no-untyped-def]
    """``Jbar = J M`` (6, 9) of (3.57) into ``Jb``; base columns 0 when fixed (6.5)."""
    c, s = np.cos(phi), np.sin(phi)
    for r in range(6):
        if moving:
            Jb[r, 0] = J[r, 0] * c + J[r, 1] * s
            Jb[r, 1] = J[r, 2]
        else:
            Jb[r, 0] = 0.0
            Jb[r, 1] = 0.0
        for k in range(N_ARM):
            Jb[r, 2 + k] = J[r, ARM0 + k]


@njit(cache=True)
def _dcol(J, cq, k, out):  # type: ignore[no-untyped-def]
    """Return d(column cq of J)/d(q_k), (6,); cq a revolute q index, k an arm q index."""
    if cq > k:
        zk0, zk1, zk2 = J[3, k], J[4, k], J[5, k]
        for h in range(2):
            a0, a1, a2 = J[3 * h, cq], J[3 * h + 1, cq], J[3 * h + 2, cq]
            out[3 * h] = zk1 * a2 - zk2 * a1
            out[3 * h + 1] = zk2 * a0 - zk0 * a2
            out[3 * h + 2] = zk0 * a1 - zk1 * a0
    else:
        z0, z1, z2 = J[3, cq], J[4, cq], J[5, cq]
        v0, v1, v2 = J[0, k], J[1, k], J[2, k]
        out[0] = z1 * v2 - z2 * v1
        out[1] = z2 * v0 - z0 * v2
        out[2] = z0 * v1 - z1 * v0
        out[3] = 0.0
        out[4] = 0.0
        out[5] = 0.0


@njit(cache=True)
def sv_gradient(J, U, s, Vt, colq):  # type: ignore[no-untyped-def]
    """``ds[k, i] = u_i^T (dA/dqa_k) v_i`` (7, m) for the matrix A whose SVD is given.

    ``colq[c]`` is the q index of column c of A (a revolute joint), or -1 for a column
    with a constant direction (base v, or a zeroed column).
    """
    m = s.shape[0]
    nc = colq.shape[0]
    ds = np.zeros((N_ARM, m))
    dc = np.empty(6)
    for ka in range(N_ARM):
        k = ARM0 + ka
        for c in range(nc):
            cq = colq[c]
            if cq < 0:
                continue
            _dcol(J, cq, k, dc)
            for i in range(m):
                acc = 0.0
                for r in range(6):
                    acc += U[r, i] * dc[r]
                ds[ka, i] += acc * Vt[i, c]
    return ds


@njit(cache=True)
def pa_and_gradient(q, s, ds):  # type: ignore[no-untyped-def]
    """P_a (4.8) = |qa4| / (2 pi) prod(sigma_a) and its gradient (7,) in the arm joints."""
    m = s.shape[0]
    w = 1.0
    for i in range(m):
        w *= s[i]
    g = np.zeros(N_ARM)
    for i in range(m):
        others = 1.0
        for j in range(m):
            if j != i:
                others *= s[j]
        for k in range(N_ARM):
            g[k] += ds[k, i] * others
    scale = abs(q[ELBOW]) / (2.0 * np.pi)
    for k in range(N_ARM):
        g[k] *= scale
    g[ELBOW - ARM0] += np.sign(q[ELBOW]) / (2.0 * np.pi) * w
    return scale * w, g


@njit(cache=True)
def ratio_and_gradient(s, ds):  # type: ignore[no-untyped-def]
    """``w2 = sigma_m / sigma_1`` and its gradient (7,)."""
    m = s.shape[0]
    s1, sm = s[0], s[m - 1]
    g = np.zeros(N_ARM)
    if s1 <= 0.0:
        return 0.0, g
    for k in range(N_ARM):
        g[k] = (ds[k, m - 1] * s1 - sm * ds[k, 0]) / (s1 * s1)
    return sm / s1, g


@njit(cache=True)
def w5_and_gradient(s, ds):  # type: ignore[no-untyped-def]
    """P_b+a (4.7) = sqrt(1 - sigma_m^2 / sigma_1^2) (w5, 2.31) and its gradient (7,)."""
    w2, g2 = ratio_and_gradient(s, ds)
    v = 1.0 - w2 * w2
    if v <= 0.0:
        return 0.0, np.zeros(N_ARM)
    w5 = np.sqrt(v)
    return w5, -w2 * g2 / w5
