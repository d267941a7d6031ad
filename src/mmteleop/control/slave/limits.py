"""Velocity, acceleration and position limits of the control input u (compiled).

Applied in this order to the command of either method:

1. :func:`velocity_scale`: the whole u is scaled by one factor so that no joint or base
   limit is exceeded; the direction of u, and so of the end-effector twist ``Jbar u``,
   is kept.
2. :func:`acceleration_step`: u moves from the previous command towards the new one by
   one factor chosen so that no entry changes by more than its acceleration limit times
   the period (again one factor for all, so the change keeps its direction).
3. :func:`position_guard`: the last guard, per arm joint: the rate towards a limit is at
   most the :func:`braking_speed`, from which the joint can still stop before the limit
   within its acceleration limit, and a joint outside its limits (after a disturbance)
   moves back in.

A zero twist (the operator not commanding, a master or watchdog hold) is a stop:
:func:`hold_brake`, the one hold rule, as fast as the acceleration limits allow.

Vectors are in u order ``[v, omega, qa1_dot..qa7_dot]``; ``q`` in q order.
"""

from __future__ import annotations

import numpy as np
from numba import njit

ARM0_Q, ARM0_U, N_ARM = 3, 2, 7


@njit(cache=True, error_model="numpy", inline="always")
def velocity_scale(u, vmax):  # type: ignore[no-untyped-def]
    """Scale ``u`` in place by the largest factor <= 1 with ``|u_i| <= vmax_i``; return it."""
    s = 1.0
    for i in range(u.shape[0]):
        a = abs(u[i])
        if a * s > vmax[i]:
            s = vmax[i] / a
    if s < 1.0:
        for i in range(u.shape[0]):
            u[i] *= s
    return s


@njit(cache=True, error_model="numpy", inline="always")
def acceleration_step(u, u_prev, amax, dt):  # type: ignore[no-untyped-def]
    """``u <- u_prev + s (u - u_prev)`` with the largest s <= 1 meeting ``amax * dt``."""
    s = 1.0
    for i in range(u.shape[0]):
        du = abs(u[i] - u_prev[i])
        lim = amax[i] * dt
        if du * s > lim:
            s = lim / du
    if s < 1.0:
        for i in range(u.shape[0]):
            u[i] = u_prev[i] + s * (u[i] - u_prev[i])
    return s


@njit(cache=True, error_model="numpy")
def braking_speed(d, a, dt):  # type: ignore[no-untyped-def]
    """The fastest rate [rad/s] towards a limit ``d`` rad away that can still stop.

    ``s`` with ``s^2 = 2 a (d - s dt - a dt^2)``: braking at ``a`` [rad/s^2] from ``s``
    covers ``s^2 / (2 a)``; ``s dt`` is the period being commanded, and ``a dt^2`` what
    a plant that ramps each new command in over its period (at ``a``) covers on top, in
    the period it ramps in and the one it ramps out. 0 closer than ``a dt^2``. A joint
    that moves at this speed is at most this speed, less ``a dt``, one period later: the
    bound never shrinks faster than the acceleration limit allows.
    """
    ad = a * dt
    y = 2.0 * a * (d - ad * dt)
    if y <= 0.0:
        return 0.0
    return y / (np.sqrt(ad * ad + y) + ad)  # sqrt(ad^2 + y) - ad without cancellation


@njit(cache=True, error_model="numpy", inline="always")
def position_guard(u, u_prev, q, q_lo, q_hi, vmax, amax, dt, braking):  # type: ignore[no-untyped-def]
    """Bound each arm rate by its joint limits, in place.

    With ``braking`` (acceleration limits on): towards a limit the rate is at most
    :func:`braking_speed`; beyond a limit (after a disturbance) it is the rate back, half
    the way per period, at most vmax. Where the joint has run ahead of its command, the
    acceleration limit wins: no entry changes by more than ``amax dt`` (the drives could
    not brake harder). Without: at most half the remaining distance per period.

    Returns:
        The number of entries changed.
    """
    n = 0
    for k in range(N_ARM):
        i = ARM0_U + k
        qk = q[ARM0_Q + k]
        v = vmax[i]
        du, dl = q_hi[k] - qk, qk - q_lo[k]  # [rad], > 0 inside
        hi = min(max(0.5 * du / dt, -v), v)
        lo = min(max(-0.5 * dl / dt, -v), v)
        if braking:
            if du > 0.0:
                hi = min(braking_speed(du, amax[i], dt), v)
            if dl > 0.0:
                lo = max(-braking_speed(dl, amax[i], dt), -v)
            dv = amax[i] * dt
            hi = max(hi, u_prev[i] - dv)
            lo = min(lo, u_prev[i] + dv)
        if u[i] > hi:
            u[i] = hi
            n += 1
        elif u[i] < lo:
            u[i] = lo
            n += 1
    return n


@njit(cache=True, error_model="numpy", inline="always")
def hold_brake(u_prev, amax, dt, out):  # type: ignore[no-untyped-def]
    """The hold rule: a controlled stop from ``u_prev``, then zero, into ``out`` (9,).

    Each entry moves towards zero by its acceleration limit times ``dt`` (the fastest
    stop the drives allow) and never past it, so a held robot does not coast. A joint
    that moves no faster than its :func:`braking_speed` stops before its limit.
    """
    for i in range(u_prev.shape[0]):
        v, dv = u_prev[i], amax[i] * dt
        out[i] = v - dv if v > dv else (v + dv if v < -dv else 0.0)


@njit(cache=True, error_model="numpy", inline="always")
def smooth_box(q, q_lo, q_hi, vmax, amax, epsilon, braking, dt, lo, hi):  # type: ignore[no-untyped-def]
    """Rate bounds of the smooth method's limit task (velocity dampers), into lo/hi (9,).

    Towards a limit at distance d the rate is bounded by ``vmax d / epsilon`` (it falls
    linearly to 0 at the limit, so the joint approaches it exponentially and never
    reaches it) and, with ``braking``, by :func:`braking_speed`, the bound of
    :func:`position_guard`. Beyond a limit the bound is negative (recovery, at most
    vmax). Base entries are bounded by their speed limits only.
    """
    for i in range(ARM0_U):
        lo[i] = -vmax[i]
        hi[i] = vmax[i]
    for k in range(N_ARM):
        i = ARM0_U + k
        qk = q[ARM0_Q + k]
        v = vmax[i]
        du = q_hi[k] - qk  # distance to the upper limit [rad]
        dl = qk - q_lo[k]
        h = v * du / epsilon
        if braking and du > 0.0:
            h = min(h, braking_speed(du, amax[i], dt))
        l_ = -v * dl / epsilon
        if braking and dl > 0.0:
            l_ = max(l_, -braking_speed(dl, amax[i], dt))
        # No cap at +-vmax here: speed limits are met by the uniform scaling that
        # follows, which keeps the direction; these bounds are about position only.
        hi[i] = max(h, -v)
        lo[i] = min(l_, v)
