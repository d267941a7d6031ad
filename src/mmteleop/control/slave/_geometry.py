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

from mmteleop._unowned import stack_array

PRISMATIC, REVOLUTE = 1, 2
N_Q, N_U, N_ARM = 10, 9, 7
ARM0 = 3  # first arm coordinate in q
ELBOW = 6  # qa4 in q (docs/thesis.md, reading 3)


@njit(cache=True, error_model="numpy")
def ee_jacobian(q, dh, jtype, qidx, target, J, R, p):  # type: ignore[no-untyped-def]
    """World Jacobian (6, 10) of DH frame ``target`` into ``J``, its rotation into ``R``.

    ``dh`` rows are ``[a, alpha, d, theta]`` (standard DH, (3.4) with (B.1)). The frame
    origin (3,) [m] goes into ``p`` (an output, as ``J`` and ``R``: the slave's step
    keeps all three in its stack frame).
    """
    T = stack_array((4, 4), np.float64)  # (literal sizes: N_Q = 10 joints)
    T[:] = 0.0
    for i in range(4):
        T[i, i] = 1.0
    z = stack_array((10, 3), np.float64)
    z[:] = 0.0
    o = stack_array((10, 3), np.float64)
    o[:] = 0.0
    kind = stack_array(10, np.int64)
    kind[:] = 0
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


@njit(cache=True, error_model="numpy", inline="always")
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


@njit(cache=True, error_model="numpy")
def sv_gradient(J, U, s, Vt, colq):  # type: ignore[no-untyped-def]
    """``ds[k, i] = u_i^T (dA/dqa_k) v_i`` (7, m) for the matrix A whose SVD is given.

    ``colq[c]`` is the q index of column c of A (a revolute joint), or -1 for a column
    with a constant direction (base v, or a zeroed column); it ascends (the -1 columns
    first), as the chain's order does.

    The sum over the columns is taken in closed form, with ``w_c = Vt[i, c]`` and the
    rules of the module docstring (columns after k turn with it, those at or before it
    see only the end point move)::

        ds[k, i] = u_v . (z_k x a_k) + u_w . (z_k x b_k) + u_v . (c_k x Jv_k)
        a_k = sum_{cq > k} w_c Jv_c,  b_k = sum_{cq > k} w_c z_c,  c_k = sum_{0 <= cq <= k} w_c z_c

    (``u_v``, ``u_w`` the linear and angular halves of u_i): a running sum per side
    instead of one derivative column per (joint, column) pair, a third of the
    arithmetic and no call per pair.
    """
    m = s.shape[0]
    nc = colq.shape[0]
    ds = np.empty((N_ARM, m))
    for i in range(m):
        uv0, uv1, uv2 = U[0, i], U[1, i], U[2, i]
        uw0, uw1, uw2 = U[3, i], U[4, i], U[5, i]
        # c_k: the columns at or before joint k, ascending
        c0, c1, c2 = 0.0, 0.0, 0.0
        c = 0
        for ka in range(N_ARM):
            k = ARM0 + ka
            while c < nc and colq[c] <= k:
                cq = colq[c]
                if cq >= 0:
                    w = Vt[i, c]
                    c0 += w * J[3, cq]
                    c1 += w * J[4, cq]
                    c2 += w * J[5, cq]
                c += 1
            v0, v1, v2 = J[0, k], J[1, k], J[2, k]
            ds[ka, i] = uv0 * (c1 * v2 - c2 * v1) + uv1 * (c2 * v0 - c0 * v2) + uv2 * (c0 * v1 - c1 * v0)
        # a_k, b_k: the columns after joint k, descending
        a0, a1, a2, b0, b1, b2 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        c = nc - 1
        for ka in range(N_ARM - 1, -1, -1):
            k = ARM0 + ka
            while c >= 0 and colq[c] > k:
                cq = colq[c]
                w = Vt[i, c]
                a0 += w * J[0, cq]
                a1 += w * J[1, cq]
                a2 += w * J[2, cq]
                b0 += w * J[3, cq]
                b1 += w * J[4, cq]
                b2 += w * J[5, cq]
                c -= 1
            z0, z1, z2 = J[3, k], J[4, k], J[5, k]
            ds[ka, i] += (
                uv0 * (z1 * a2 - z2 * a1) + uv1 * (z2 * a0 - z0 * a2) + uv2 * (z0 * a1 - z1 * a0)
                + uw0 * (z1 * b2 - z2 * b1) + uw1 * (z2 * b0 - z0 * b2) + uw2 * (z0 * b1 - z1 * b0)
            )  # fmt: skip
    return ds


@njit(cache=True, error_model="numpy", inline="always")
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


@njit(cache=True, error_model="numpy", inline="always")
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


@njit(cache=True, error_model="numpy")
def w5_and_gradient(s, ds):  # type: ignore[no-untyped-def]
    """P_b+a (4.7) = sqrt(1 - sigma_m^2 / sigma_1^2) (w5, 2.31) and its gradient (7,)."""
    w2, g2 = ratio_and_gradient(s, ds)
    v = 1.0 - w2 * w2
    if v <= 0.0:
        return 0.0, np.zeros(N_ARM)
    w5 = np.sqrt(v)
    return w5, -w2 * g2 / w5
