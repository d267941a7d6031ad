"""Compiled helpers of the session: the end-effector pose once per tick, and a log row.

:func:`ee_pose` is :meth:`MobileManipulator.fk` for one frame (the DH chain of
:func:`mmteleop.kinematics._chain.chain_frames`, then the fixed ``R_parent_ee`` of the
shared ``"ee"`` frame), without its Python checks: the session feeds it the plant's
finite ``q``. The slave's feedback and the log use the same pose, so it is computed once.

:func:`log_row` writes one row of :data:`mmteleop.runtime.recorder.COLUMNS` in one call;
``quat_into`` is :func:`mmteleop.model.layout.quat_wxyz` (Shepperd's method, normalised).
"""

from __future__ import annotations

import math

from numba import njit

from mmteleop.kinematics._chain import chain_frames


@njit(cache=True)
def ee_pose(q, a, alpha, d, theta, jtype, qidx, row, R_pe, rotate):  # type: ignore[no-untyped-def]
    """World pose (4, 4) of DH frame ``row``, turned by ``R_pe`` if ``rotate`` (a new array)."""
    F = chain_frames(q, a, alpha, d, theta, jtype, qidx)
    T = F[row].copy()
    if rotate:
        for i in range(3):
            r0, r1, r2 = F[row, i, 0], F[row, i, 1], F[row, i, 2]
            for j in range(3):
                T[i, j] = r0 * R_pe[0, j] + r1 * R_pe[1, j] + r2 * R_pe[2, j]
    return T


# error_model="numpy": like the numpy original, a garbage rotation gives nan, not an error
@njit(cache=True, error_model="numpy")
def quat_into(m, out, o):  # type: ignore[no-untyped-def]
    """Write the unit quaternion (w, x, y, z) of the rotation ``m[:3, :3]`` to ``out[o:o+4]``."""
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x, y, z = (
            0.25 * s,
            (m[2, 1] - m[1, 2]) / s,
            (m[0, 2] - m[2, 0]) / s,
            (m[1, 0] - m[0, 1]) / s,
        )
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        w, x, y, z = (
            (m[2, 1] - m[1, 2]) / s,
            0.25 * s,
            (m[0, 1] + m[1, 0]) / s,
            (m[0, 2] + m[2, 0]) / s,
        )
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        w, x, y, z = (
            (m[0, 2] - m[2, 0]) / s,
            (m[0, 1] + m[1, 0]) / s,
            0.25 * s,
            (m[1, 2] + m[2, 1]) / s,
        )
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        w, x, y, z = (
            (m[1, 0] - m[0, 1]) / s,
            (m[0, 2] + m[2, 0]) / s,
            (m[1, 2] + m[2, 1]) / s,
            0.25 * s,
        )
    n = math.sqrt(w * w + x * x + y * y + z * z)
    out[o] = w / n
    out[o + 1] = x / n
    out[o + 2] = y / n
    out[o + 3] = z / n


# Order of the offsets array ``off`` given to log_row (column names of the recorder).
LOG_ORDER = (
    "t", "q", "u_cmd", "u_meas", "twist_master", "twist_slave", "force", "desired_change",
    "measured_change", "error", "ee_pos", "ee_quat", "pen_pos", "pen_quat", "clutch",
    "base_moving", "manipulability", "fwd_age", "bwd_age", "watchdog", "master_hold",
    "active_limits",
)  # fmt: skip


@njit(cache=True)
def _put(r, o, x, n):  # type: ignore[no-untyped-def]
    for k in range(n):
        r[o + k] = x[k]


@njit(cache=True, error_model="numpy")
def log_row(  # type: ignore[no-untyped-def]
    buf, i, off, t, q, u_cmd, u_meas, tw_slave, T_ee,
    has_master, tw_m, force, desired, measured, error, clutch, master_hold,
    has_pen, pen_p, pen_R,
    has_cmd, base_moving, manipulability, active_limits,
    fwd_age, bwd_age, watchdog,
):  # fmt: skip
    """Fill row ``i`` of the recorder's ``buf``.

    ``off[k]`` is the first index of column ``LOG_ORDER[k]``. The columns of a part that
    has not run yet keep their NaN.
    """
    r = buf[i]
    r[off[0]] = t
    _put(r, off[1], q, 10)
    _put(r, off[2], u_cmd, 9)
    _put(r, off[3], u_meas, 9)
    _put(r, off[5], tw_slave, 6)
    if has_master:
        _put(r, off[4], tw_m, 6)
        _put(r, off[6], force, 3)
        _put(r, off[7], desired, 3)
        _put(r, off[8], measured, 3)
        _put(r, off[9], error, 3)
        r[off[14]] = 1.0 if clutch else 0.0
        r[off[20]] = 1.0 if master_hold else 0.0
    if has_pen:
        _put(r, off[12], pen_p, 3)
        quat_into(pen_R, r, off[13])
    for k in range(3):
        r[off[10] + k] = T_ee[k, 3]
    quat_into(T_ee, r, off[11])
    if has_cmd:
        r[off[15]] = 1.0 if base_moving else 0.0
        r[off[16]] = manipulability
        r[off[21]] = active_limits
    r[off[17]] = fwd_age
    r[off[18]] = bwd_age
    r[off[19]] = 1.0 if watchdog else 0.0
