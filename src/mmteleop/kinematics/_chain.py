"""Compiled kernels of a serial DH chain: frames, geometric Jacobian, kinematic Hessian.

Pure functions on arrays, compiled by numba (``cache=True``, so the cost of compiling is
paid once per machine). The public, checked entry points live in
:mod:`mmteleop.kinematics.mobile_manipulator`; these kernels trust their inputs.

Conventions: a chain has ``R`` DH rows; ``jtype[r]`` is 0 (fixed), 1 (prismatic) or 2
(revolute); ``qidx[r]`` is the index in ``q`` of row r's joint variable (-1 if fixed).
``frames[r]`` is ``T_g^r = A_0 A_1 ... A_r`` (3.5), the world pose of DH frame r; the
axis of row r's joint is ``z`` of frame ``r - 1`` (the world z before row 0).
"""

from __future__ import annotations

import numpy as np
from numba import njit

FIXED, PRISMATIC, REVOLUTE = 0, 1, 2


@njit(cache=True, error_model="numpy", inline="always")
def _dh_row(q, a, alpha, d, theta, jtype, qidx, r):  # type: ignore[no-untyped-def]
    """The top three rows of A_r of (B.1) at ``q``, row by row (12 numbers)."""
    th = theta[r]
    dd = d[r]
    if jtype[r] == PRISMATIC:
        dd += q[qidx[r]]
    elif jtype[r] == REVOLUTE:
        th += q[qidx[r]]
    ct = np.cos(th)
    st = np.sin(th)
    ca = np.cos(alpha[r])
    sa = np.sin(alpha[r])
    return (ct, -st * ca, st * sa, a[r] * ct,
            st, ct * ca, -ct * sa, a[r] * st,
            0.0, sa, ca, dd)  # fmt: skip


@njit(cache=True, error_model="numpy", inline="always")
def _times_dh_row(T, A, out):  # type: ignore[no-untyped-def]
    """``out[:3] = (T @ A)[:3]`` for A a :func:`_dh_row`; ``out`` may be ``T``.

    Row i of the product needs row i of T only, so it can be written in place. Written
    out: a BLAS call costs more than the 36 products.
    """
    a00, a01, a02, a03, a10, a11, a12, a13, a20, a21, a22, a23 = A
    for i in range(3):
        t0, t1, t2, t3 = T[i, 0], T[i, 1], T[i, 2], T[i, 3]
        out[i, 0] = t0 * a00 + t1 * a10 + t2 * a20
        out[i, 1] = t0 * a01 + t1 * a11 + t2 * a21
        out[i, 2] = t0 * a02 + t1 * a12 + t2 * a22
        out[i, 3] = t0 * a03 + t1 * a13 + t2 * a23
        out[i, 3] += t3


@njit(cache=True, fastmath=False, error_model="numpy")
def chain_frames(q, a, alpha, d, theta, jtype, qidx):  # type: ignore[no-untyped-def]
    """World poses of every DH frame, (3.5) with (B.1). Returns (R, 4, 4)."""
    R = a.shape[0]
    out = np.empty((R, 4, 4))
    T = np.eye(4)  # the running product T = A_0 ... A_r
    for r in range(R):
        _times_dh_row(T, _dh_row(q, a, alpha, d, theta, jtype, qidx, r), out[r])
        out[r, 3, 0] = 0.0
        out[r, 3, 1] = 0.0
        out[r, 3, 2] = 0.0
        out[r, 3, 3] = 1.0
        T = out[r]
    return out


@njit(cache=True, error_model="numpy")
def frame_pose(q, a, alpha, d, theta, jtype, qidx, row, R_pe, rotate):  # type: ignore[no-untyped-def]
    """World pose (4, 4) of DH frame ``row``, turned by ``R_pe`` if ``rotate`` (a new array).

    The one forward kinematics of a named frame (``MobileManipulator.fk``, the loop's
    feedback and log): the chain of :func:`chain_frames`, then the fixed rotation of the
    shared ``"ee"`` frame (robot.toml ``[ee]``), which keeps the parent's origin.
    """
    # the running product of chain_frames up to ``row`` only, in one 4x4 and with the
    # same operations (so the same bits), without the (R, 4, 4) frames
    T = np.eye(4)
    for r in range(row + 1):
        _times_dh_row(T, _dh_row(q, a, alpha, d, theta, jtype, qidx, r), T)
    if rotate:
        for i in range(3):
            r0, r1, r2 = T[i, 0], T[i, 1], T[i, 2]
            for j in range(3):
                T[i, j] = r0 * R_pe[0, j] + r1 * R_pe[1, j] + r2 * R_pe[2, j]
    return T


@njit(cache=True, error_model="numpy")
def _axes(frames, jtype, qidx, nq):  # type: ignore[no-untyped-def]
    """Joint axes z (nq, 3), axis origins o (nq, 3), types (nq,) and rows (nq,)."""
    z = np.zeros((nq, 3))
    o = np.zeros((nq, 3))
    kind = np.zeros(nq, dtype=np.int64)
    row = np.zeros(nq, dtype=np.int64)
    for r in range(jtype.shape[0]):
        if jtype[r] == FIXED:
            continue
        j = qidx[r]
        if r == 0:
            z[j, 2] = 1.0
        else:
            z[j, 0] = frames[r - 1, 0, 2]
            z[j, 1] = frames[r - 1, 1, 2]
            z[j, 2] = frames[r - 1, 2, 2]
            o[j, 0] = frames[r - 1, 0, 3]
            o[j, 1] = frames[r - 1, 1, 3]
            o[j, 2] = frames[r - 1, 2, 3]
        kind[j] = jtype[r]
        row[j] = r
    return z, o, kind, row


@njit(cache=True, error_model="numpy")
def _cross(u, v):  # type: ignore[no-untyped-def]
    out = np.empty(3)
    out[0] = u[1] * v[2] - u[2] * v[1]
    out[1] = u[2] * v[0] - u[0] * v[2]
    out[2] = u[0] * v[1] - u[1] * v[0]
    return out


@njit(cache=True, error_model="numpy")
def chain_jacobian(frames, jtype, qidx, nq, target):  # type: ignore[no-untyped-def]
    """Geometric Jacobian (6, nq) of DH frame ``target`` in the world frame.

    Rows ``[linear; angular]``; column j is (3.27) for a prismatic joint and (3.28) for a
    revolute one; joints after ``target`` in the chain have zero columns.
    """
    z, o, kind, row = _axes(frames, jtype, qidx, nq)
    pe = frames[target, :3, 3].copy()
    J = np.zeros((6, nq))
    for j in range(nq):
        if row[j] > target:
            continue
        if kind[j] == PRISMATIC:
            J[0:3, j] = z[j]
        else:
            J[0:3, j] = _cross(z[j], pe - o[j])
            J[3:6, j] = z[j]
    return J


@njit(cache=True, error_model="numpy")
def chain_hessian(frames, jtype, qidx, nq, target):  # type: ignore[no-untyped-def]
    """Kinematic Hessian ``H[k] = dJ/dq_k`` (nq, 6, nq) of the Jacobian of ``target``.

    Exact derivative of (3.27)/(3.28): for joint k before joint j in the chain, joint k
    turns axis j (``dz_j = z_k x z_j`` if k is revolute) and moves its origin
    (``do_j`` = the linear column of k evaluated at ``o_j``); the target point moves with
    the linear column k itself.
    """
    z, o, kind, row = _axes(frames, jtype, qidx, nq)
    pe = frames[target, :3, 3].copy()
    H = np.zeros((nq, 6, nq))
    # linear velocity of the target point per joint k (column k of J_v)
    jv = np.zeros((nq, 3))
    for k in range(nq):
        if row[k] > target:
            continue
        if kind[k] == PRISMATIC:
            jv[k] = z[k]
        else:
            jv[k] = _cross(z[k], pe - o[k])
    dz = np.empty(3)
    w = np.empty(3)
    for j in range(nq):
        if row[j] > target:
            continue
        zj0, zj1, zj2 = z[j, 0], z[j, 1], z[j, 2]
        r0, r1, r2 = pe[0] - o[j, 0], pe[1] - o[j, 1], pe[2] - o[j, 2]
        for k in range(nq):
            if row[k] > target:
                continue
            # derivative of axis j (dz) and of (p_e - o_j) (w) with respect to q_k
            dz[0] = 0.0
            dz[1] = 0.0
            dz[2] = 0.0
            w[0] = jv[k, 0]
            w[1] = jv[k, 1]
            w[2] = jv[k, 2]
            if row[k] < row[j]:
                zk0, zk1, zk2 = z[k, 0], z[k, 1], z[k, 2]
                if kind[k] == REVOLUTE:
                    dz[0] = zk1 * zj2 - zk2 * zj1
                    dz[1] = zk2 * zj0 - zk0 * zj2
                    dz[2] = zk0 * zj1 - zk1 * zj0
                    e0, e1, e2 = o[j, 0] - o[k, 0], o[j, 1] - o[k, 1], o[j, 2] - o[k, 2]
                    w[0] -= zk1 * e2 - zk2 * e1
                    w[1] -= zk2 * e0 - zk0 * e2
                    w[2] -= zk0 * e1 - zk1 * e0
                else:
                    w[0] -= zk0
                    w[1] -= zk1
                    w[2] -= zk2
            if kind[j] == PRISMATIC:
                H[k, 0, j] = dz[0]
                H[k, 1, j] = dz[1]
                H[k, 2, j] = dz[2]
            else:
                H[k, 0, j] = dz[1] * r2 - dz[2] * r1 + zj1 * w[2] - zj2 * w[1]
                H[k, 1, j] = dz[2] * r0 - dz[0] * r2 + zj2 * w[0] - zj0 * w[2]
                H[k, 2, j] = dz[0] * r1 - dz[1] * r0 + zj0 * w[1] - zj1 * w[0]
                H[k, 3, j] = dz[0]
                H[k, 4, j] = dz[1]
                H[k, 5, j] = dz[2]
    return H
