"""The slave's step on its state, in one compiled call: checks, rotation, control, limits.

:func:`slave_step` is what :meth:`SlaveController.step` and the slave tick of
:mod:`mmteleop.runtime.tick` call on the controller's :class:`SlaveState`. It returns a
code instead of raising, so the controller can raise its usual messages (through its
Python checks) when an input is not finite.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mmteleop._unowned import stack_array
from mmteleop.control.slave._step import control_step
from mmteleop.control.slave.limits import hold_brake

OK, BAD_Q, BAD_TWIST = 0, 1, 2


@njit(cache=True, error_model="numpy", inline="always")
def checked_step(  # type: ignore[no-untyped-def]
    q, tw_in, dt, R_pe, rotate, allow_base, u_prev, moving, method, p, dh, jtype, qidx,
    target, q_lo, q_hi, vmax, amax, u, active, diag, out, W,
):  # fmt: skip
    """Check, rotate, step, post-process. Returns ``(code, moving, P_a, active mask)``.

    ``code`` is :data:`OK`, or :data:`BAD_Q` / :data:`BAD_TWIST` for a non-finite entry
    (then nothing is computed and no state changes). On :data:`OK`, ``out`` (9,) is the
    command: ``u`` with the base entries exactly zero unless ``allow_base``.
    """
    for i in range(10):
        if not math.isfinite(q[i]):
            return BAD_Q, moving, 0.0, 0
    for i in range(6):
        if not math.isfinite(tw_in[i]):
            return BAD_TWIST, moving, 0.0, 0
    if rotate:
        # "ee" is a fixed rotation of its parent DH frame: the twist in the parent frame
        # (written out: two BLAS calls on slices cost more than the 18 products)
        tw = stack_array(6, np.float64)
        for h in range(2):
            for r in range(3):
                tw[3 * h + r] = (
                    R_pe[r, 0] * tw_in[3 * h] + R_pe[r, 1] * tw_in[3 * h + 1] + R_pe[r, 2] * tw_in[3 * h + 2]
                )
    else:
        tw = tw_in
    new_moving, pa = control_step(
        q, tw, dt, u_prev, moving, method, p, dh, jtype, qidx, target, q_lo, q_hi, vmax,
        amax, u, active, diag, W,
    )  # fmt: skip
    for i in range(9):
        out[i] = u[i]
    if not allow_base:
        out[0] = 0.0
        out[1] = 0.0
    mask = 0
    for i in range(7):
        if active[i]:
            mask |= 1 << i
    return OK, new_moving, pa, mask


@njit(cache=True, error_model="numpy", inline="always")
def slave_step(q, tw, dt, hold, SL, out):  # type: ignore[no-untyped-def]
    """One period on the state ``SL`` (a :class:`SlaveState`); returns ``(code, P_a, mask)``.

    ``hold`` (the watchdog holds): the hold rule, :func:`~.limits.hold_brake` from the
    previous command, whatever ``limit_acceleration`` says and with no joint-limit
    recovery; the step still runs (zero twist) for P_a and the base mode. ``out`` (9,) is
    the command; it becomes the previous one.
    """
    u_prev = SL.u_prev
    code, moving, pa, mask = checked_step(
        q, tw, dt, SL.R_pe, SL.rotate, SL.allow_base, u_prev, SL.flags[0] != 0, SL.method, SL.p, SL.dh,
        SL.jtype, SL.qidx, SL.target, SL.q_lo, SL.q_hi, SL.vmax, SL.amax, SL.u, SL.active, SL.diag, out,
        SL.W,
    )  # fmt: skip
    if code != OK:
        return code, pa, mask
    if hold:
        hold_brake(u_prev, SL.amax, dt, out)
    SL.flags[0] = 1 if moving else 0
    for i in range(9):
        u_prev[i] = out[i]
    return code, pa, mask
