"""The fused, compiled control step: geometry, base rule, method, limits.

One call per period does everything of :meth:`SlaveController.step` after the input
checks: one SVD with the base fixed (it serves P_a, its gradient and the pseudoinverse),
two with the base moving. No I/O, no clock.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from mmteleop._unowned import stack_array
from mmteleop.control.slave import _diag as D
from mmteleop.control.slave import config as C
from mmteleop.control.slave._geometry import (
    ARM0,
    N_ARM,
    ee_jacobian,
    jbar_of,
    pa_and_gradient,
    sv_gradient,
)
from mmteleop.control.slave._linalg import svd_from
from mmteleop.control.slave.base_rule import next_base_moving
from mmteleop.control.slave.limits import acceleration_step, hold_brake, position_guard, velocity_scale
from mmteleop.control.slave.smooth import rule_measure, smooth_solve
from mmteleop.control.slave.thesis import thesis_solve

METHOD_SMOOTH, METHOD_THESIS = 0, 1
#: Warm-start slots of the step's SVDs: the arm Jacobian, the moving base's Jbar, and
#: one per saturation round of the smooth method (N_ARM + 1).
N_WARM = 2 + N_ARM + 1
assert N_ARM == 7 and ARM0 == 3  # the literal sizes of control_step's and smooth_solve's work arrays


@njit(cache=True, error_model="numpy", inline="always")
def control_step(  # type: ignore[no-untyped-def]
    q, tw, dt, u_prev, moving, method, p, dh, jtype, qidx, target, q_lo, q_hi, vmax, amax, u,
    active, diag, W,
):  # fmt: skip
    """One period: fills ``u`` (9,), ``active`` (7,), ``diag``; returns (moving, P_a).

    ``tw`` is the twist in the end-effector frame; (4.5) rotates it to the world frame.
    ``W`` (N_WARM, 6, 6): each SVD's ``U`` of the last period, its start in this one
    (:func:`~mmteleop.kinematics._svd.svd_from`; slot 0 the arm Jacobian, the others
    the smooth method's).
    """
    n = 9  # (the work arrays are of literal sizes: 10 joints, 9 entries of u, 7 arm joints)
    J = stack_array((6, 10), np.float64)
    R = stack_array((3, 3), np.float64)
    ee_jacobian(q, dh, jtype, qidx, target, J, R, stack_array(3, np.float64))
    Ja = stack_array((6, 7), np.float64)
    for r in range(6):
        for k in range(N_ARM):
            Ja[r, k] = J[r, ARM0 + k]
    Ua, sa, Vta = svd_from(Ja, W[0])
    W[0, :, :] = Ua
    colq_arm = stack_array(7, np.int64)
    for k in range(N_ARM):
        colq_arm[k] = ARM0 + k
    ds = sv_gradient(J, Ua, sa, Vta, colq_arm)
    pa, gPa = pa_and_gradient(q, sa, ds)
    diag[:] = 0.0
    diag[D.D_P] = pa
    diag[D.D_VSCALE] = 1.0
    diag[D.D_ASCALE] = 1.0
    xi = stack_array(6, np.float64)
    zero_twist = True
    for r in range(6):
        if tw[r] != 0.0:
            zero_twist = False
    for h in range(2):  # (4.5): xi* = blkdiag(R, R) xi_e*
        for r in range(3):
            acc = 0.0
            for c in range(3):
                acc += R[r, c] * tw[3 * h + c]
            xi[3 * h + r] = acc
    p_rule = pa
    if method == METHOD_SMOOTH:
        # judge P_a where braking would leave it, less for a joint near its limit
        p_rule = rule_measure(pa, gPa, q, u_prev, q_lo, q_hi, amax, p)
    diag[D.D_P_RULE] = p_rule
    if not zero_twist:
        new = next_base_moving(moving, p_rule, p[C.P_DELTA_L], p[C.P_DELTA_H])
        if new != moving:
            diag[D.D_SWITCHED] = 1.0
        moving = new
    Jf = stack_array((6, 9), np.float64)  # Jbar with the base columns: the physical twist of any u
    jbar_of(J, q[2], True, Jf)
    Jb = stack_array((6, 9), np.float64)
    Jb[:] = Jf
    if not moving:
        Jb[:, 0] = 0.0
        Jb[:, 1] = 0.0
    colq_bar = stack_array(9, np.int64)
    colq_bar[0] = -1
    colq_bar[1] = 2
    for k in range(N_ARM):
        colq_bar[2 + k] = ARM0 + k
    for k in range(N_ARM):
        active[k] = 0
    braking = p[C.P_LIMIT_ACC] > 0.0
    if zero_twist:
        # 6.3.2's "the control input is set to zero", read as a stop as fast as the
        # limits allow (docs/thesis.md): the one hold rule, from the previous command
        if braking:
            hold_brake(u_prev, amax, dt, u)
        else:
            u[:] = 0.0
        P = pa
    elif method == METHOD_THESIS:
        P = thesis_solve(q, xi, J, Jb, moving, Ua, sa, Vta, gPa, p, q_lo, q_hi, colq_bar, u, active, diag)  # noqa: E501
    else:
        P = smooth_solve(
            q, xi, J, Jb, moving, Ua, sa, Vta, gPa, p, q_lo, q_hi, vmax, amax, dt, colq_bar, u,
            active, diag, W,
        )  # fmt: skip
    diag[D.D_P] = P
    diag[D.D_VSCALE] = velocity_scale(u, vmax)
    if braking and not zero_twist:
        diag[D.D_ASCALE] = acceleration_step(u, u_prev, amax, dt)
    diag[D.D_CLAMPED] = position_guard(u, u_prev, q, q_lo, q_hi, vmax, amax, dt, braking)
    res = 0.0
    if not zero_twist:
        for r in range(6):
            acc = -xi[r]
            for i in range(n):
                acc += Jf[r, i] * u[i]
            res += acc * acc
    diag[D.D_RESIDUAL] = np.sqrt(res)
    return moving, pa
