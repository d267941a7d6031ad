"""Velocity, acceleration and position limits of the control input u (compiled).

Applied in this order to the command of either method:

1. :func:`velocity_scale`: the whole u is scaled by one factor so that no joint or base
   limit is exceeded; the direction of u, and so of the end-effector twist ``Jbar u``,
   is kept.
2. :func:`acceleration_step`: u moves from the previous command towards the new one by
   one factor chosen so that no entry changes by more than its acceleration limit times
   the period (again one factor for all, so the change keeps its direction).
3. :func:`position_clamp`: the last guard. Each arm joint may cover at most half of its
   remaining distance to a limit in one period, and a joint outside its limits (after a
   disturbance) must move back in. This is the only per-entry operation; it acts when
   an acceleration limit and a joint limit conflict, and then the joint limit wins.

While the watchdog holds, :func:`hold_brake` replaces all three: the one hold rule.

Vectors are in u order ``[v, omega, qa1_dot..qa7_dot]``; ``q`` in q order.
"""

from __future__ import annotations

import numpy as np
from numba import njit

ARM0_Q, ARM0_U, N_ARM = 3, 2, 7


@njit(cache=True)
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


@njit(cache=True)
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


@njit(cache=True)
def position_clamp(u, q, q_lo, q_hi, vmax, dt):  # type: ignore[no-untyped-def]
    """Clamp each arm rate so the joint covers at most half its distance to a limit.

    ``hi = clip((q_hi - q) / (2 dt), -vmax, vmax)`` and likewise ``lo``: inside the limits
    ``lo < 0 < hi``; beyond the upper limit ``hi < 0``, so the joint moves back.

    Returns:
        The number of entries changed.
    """
    n = 0
    for k in range(N_ARM):
        i = ARM0_U + k
        qk = q[ARM0_Q + k]
        v = vmax[i]
        hi = min(max(0.5 * (q_hi[k] - qk) / dt, -v), v)
        lo = min(max(0.5 * (q_lo[k] - qk) / dt, -v), v)
        if u[i] > hi:
            u[i] = hi
            n += 1
        elif u[i] < lo:
            u[i] = lo
            n += 1
    return n


@njit(cache=True)
def hold_brake(u_prev, amax, dt, q, q_lo, q_hi, vmax, out):  # type: ignore[no-untyped-def]
    """The hold rule: a controlled stop from ``u_prev``, then zero, into ``out`` (9,).

    Each entry moves towards zero by at most its acceleration limit times ``dt`` (the
    fastest stop the drives allow) and never past it, so a held robot does not coast
    and does not move back out of a joint limit. Braking towards a limit is capped like
    :func:`position_clamp` (at most half the remaining distance per period, the joint
    limit wins), but never reversed.
    """
    for i in range(u_prev.shape[0]):
        v, dv = u_prev[i], amax[i] * dt
        out[i] = v - dv if v > dv else (v + dv if v < -dv else 0.0)
    for k in range(N_ARM):
        i = ARM0_U + k
        qk = q[ARM0_Q + k]
        hi = max(0.5 * (q_hi[k] - qk) / dt, 0.0)
        lo = min(0.5 * (q_lo[k] - qk) / dt, 0.0)
        out[i] = min(max(out[i], lo), hi)


@njit(cache=True)
def smooth_box(q, q_lo, q_hi, vmax, amax, epsilon, braking, lo, hi):  # type: ignore[no-untyped-def]
    """Rate bounds of the smooth method's limit task (velocity dampers), into lo/hi (9,).

    Towards a limit at distance d the rate is bounded by ``vmax d / epsilon`` (it falls
    linearly to 0 at the limit, so the joint approaches it exponentially and never
    reaches it) and, with ``braking``, by ``sqrt(2 amax d)``, the speed from which the
    joint can still stop within its acceleration limit. Beyond a limit the bound is
    negative (recovery, at most vmax). Base entries are bounded by their speed limits
    only.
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
            h = min(h, np.sqrt(2.0 * amax[i] * du))
        l_ = -v * dl / epsilon
        if braking and dl > 0.0:
            l_ = max(l_, -np.sqrt(2.0 * amax[i] * dl))
        # No cap at +-vmax here: speed limits are met by the uniform scaling that
        # follows, which keeps the direction; these bounds are about position only.
        hi[i] = max(h, -v)
        lo[i] = min(l_, v)
