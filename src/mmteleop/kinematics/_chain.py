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
def _dh_row(qv, jt, a, alpha, d, theta):  # type: ignore[no-untyped-def]
    """The top three rows of A_r of (B.1), row by row (12 floats).

    ``a``, ``alpha``, ``d``, ``theta`` are row r's parameters, ``jt`` its joint type and
    ``qv`` its joint variable (unused for a fixed row): floats, not the chain's arrays,
    so a loop over the rows hands the compiled code no array to reference-count.
    """
    th = theta
    dd = d
    if jt == PRISMATIC:
        dd += qv
    elif jt == REVOLUTE:
        th += qv
    ct = np.cos(th)
    st = np.sin(th)
    ca = np.cos(alpha)
    sa = np.sin(alpha)
    return (ct, -st * ca, st * sa, a * ct,
            st, ct * ca, -ct * sa, a * st,
            0.0, sa, ca, dd)  # fmt: skip


@njit(cache=True, error_model="numpy", inline="always")
def _times_dh_row(T, A):  # type: ignore[no-untyped-def]
    """The top three rows of ``T @ A``, as 12 floats row by row (the bottom: ``0 0 0 1``).

    ``T`` is the top three rows of a pose and ``A`` a :func:`_dh_row`, both as 12 floats.

    Floats in, floats out: the running product lives in registers, with no array for
    the compiled code to reference-count at each row. Written out: a BLAS call costs
    more than the 36 products.
    """
    a00, a01, a02, a03, a10, a11, a12, a13, a20, a21, a22, a23 = A
    t00, t01, t02, t03, t10, t11, t12, t13, t20, t21, t22, t23 = T
    return (t00 * a00 + t01 * a10 + t02 * a20, t00 * a01 + t01 * a11 + t02 * a21,
            t00 * a02 + t01 * a12 + t02 * a22, (t00 * a03 + t01 * a13 + t02 * a23) + t03,
            t10 * a00 + t11 * a10 + t12 * a20, t10 * a01 + t11 * a11 + t12 * a21,
            t10 * a02 + t11 * a12 + t12 * a22, (t10 * a03 + t11 * a13 + t12 * a23) + t13,
            t20 * a00 + t21 * a10 + t22 * a20, t20 * a01 + t21 * a11 + t22 * a21,
            t20 * a02 + t21 * a12 + t22 * a22, (t20 * a03 + t21 * a13 + t22 * a23) + t23)  # fmt: skip


#: :func:`_times_dh_row`'s identity.
_EYE12 = (1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0)


@njit(cache=True, error_model="numpy", inline="always")
def _pose_into(T, out):  # type: ignore[no-untyped-def]
    """The 12 floats of :func:`_times_dh_row` into the pose ``out`` (4, 4)."""
    for k in range(12):
        out[k // 4, k % 4] = T[k]
    out[3, 0] = 0.0
    out[3, 1] = 0.0
    out[3, 2] = 0.0
    out[3, 3] = 1.0


@njit(cache=True, fastmath=False, error_model="numpy")
def chain_frames(q, a, alpha, d, theta, jtype, qidx):  # type: ignore[no-untyped-def]
    """World poses of every DH frame, (3.5) with (B.1). Returns (R, 4, 4)."""
    R = a.shape[0]
    out = np.empty((R, 4, 4))
    T = _EYE12  # the running product T = A_0 ... A_r
    for r in range(R):
        jt = jtype[r]
        qv = q[qidx[r]] if jt != FIXED else 0.0
        T = _times_dh_row(T, _dh_row(qv, jt, a[r], alpha[r], d[r], theta[r]))
        _pose_into(T, out[r])
    return out


@njit(cache=True, error_model="numpy")
def frame_pose(q, a, alpha, d, theta, jtype, qidx, row, R_pe, rotate):  # type: ignore[no-untyped-def]
    """World pose (4, 4) of DH frame ``row``, turned by ``R_pe`` if ``rotate`` (a new array).

    The one forward kinematics of a named frame (``MobileManipulator.fk``, the loop's
    feedback and log): the chain of :func:`chain_frames`, then the fixed rotation of the
    shared ``"ee"`` frame (robot.toml ``[ee]``), which keeps the parent's origin.
    """
    # the running product of chain_frames up to ``row`` only, with the same operations
    # (so the same bits), without the (R, 4, 4) frames
    T12 = _EYE12
    for r in range(row + 1):
        jt = jtype[r]
        qv = q[qidx[r]] if jt != FIXED else 0.0
        T12 = _times_dh_row(T12, _dh_row(qv, jt, a[r], alpha[r], d[r], theta[r]))
    T = np.empty((4, 4))
    _pose_into(T12, T)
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
