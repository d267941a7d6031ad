"""The predictive display's model of the slave: where the robot is now, and will be.

The master sees the robot ``T_b`` late (the backward age of its feedback) and its
commands reach the slave ``T_f`` late (the ``command_age`` the feedback reports). A
shadow of the slave runs on the master side without either delay: every ``period`` it
takes the command the master has just sent, steps :func:`~.slave._fast.slave_step` on
its own copy of the slave's state and integrates ``q += M(q) u dt`` (3.56, the base
along its mid-step heading). Its state at master time ``s`` is the robot's at ``s +
T_f``, when the command of ``s`` has arrived.

Each step first re-anchors the shadow on the newest feedback: the feedback measured the
robot at its send time ``t_fb``, when the slave was applying the command of ``t_fb -
age_fb``, so the shadow's history at that time is moved onto it (``q`` and the ee
position, the whole history and the current state alike). What the shadow did after
that time, the commands still in flight, is its prediction:

- *at arrival* (where the robot will be when the current command arrives): the
  shadow at ``s``;
- *now* (where the robot is at ``s``): the shadow at ``s - T_f``.

Cost: one slave step and one pose per ``period`` (not per master tick) plus a shift of
the history; :func:`predictor_sample` interpolates the history at any time in between
(the log's rate), so the recorded prediction has no staircase.

State (:class:`PredictorState`): ``f`` (``F_*``), ``i`` (``I_*``), the shadow's
:class:`~.slave.controller.SlaveState`, its ``q``, ``u``, and the history ring of times,
``q`` and ee positions (world) at every step; ``out`` is the last sample (``O_*``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from mmteleop.control.slave._fast import slave_step
from mmteleop.kinematics._chain import frame_pose

F_PERIOD, F_NEXT, F_FWD_AGE, N_F = range(4)
I_ON, I_HEAD, I_COUNT, N_I = range(4)
#: Layout of ``out``: predicted ee position now (3), at arrival (3), q now (10).
O_NOW, O_ARRIVAL, O_Q, N_OUT = 0, 3, 6, 16


class PredictorState(NamedTuple):
    """The predictor's arrays (module docstring)."""

    f: np.ndarray
    i: np.ndarray
    SL: tuple  # type: ignore[type-arg]  # the shadow's SlaveState
    q: np.ndarray  # (10,)
    u: np.ndarray  # (9,)
    tw: np.ndarray  # (6,) the twist applied
    ring_t: np.ndarray  # (n,) [s]
    ring_q: np.ndarray  # (n, 10)
    ring_p: np.ndarray  # (n, 3) [m], world
    out: np.ndarray  # (N_OUT,)


def new_predictor(slave_state: tuple, period: float, horizon: float) -> PredictorState:  # type: ignore[type-arg]
    """A predictor stepping every ``period`` [s] (0: off) that looks ``horizon`` [s] back.

    ``slave_state`` is the shadow's own :class:`SlaveState` (a second controller's, built
    from the slave's configuration); ``horizon`` is the longest round trip it can
    re-anchor across (older feedback meets the oldest history).
    """
    n = int(math.ceil(horizon / period)) + 2 if period > 0 else 1
    f, i = np.zeros(N_F), np.zeros(N_I, dtype=np.int64)
    f[F_PERIOD], f[F_NEXT] = period, -math.inf
    i[I_ON] = period > 0
    return PredictorState(f, i, slave_state, np.zeros(10), np.zeros(9), np.zeros(6), np.zeros(n),
                          np.zeros((n, 10)), np.zeros((n, 3)), np.full(N_OUT, np.nan))  # fmt: skip


def prediction(PR: PredictorState) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The last sample: ``(q now (10,), ee now (3,), ee at arrival (3,))``, world frame [m].

    ``None`` while the predictor is off or has not started.
    """
    out = PR.out
    if not PR.i[I_ON] or not np.isfinite(out[O_NOW]):
        return None
    return out[O_Q : O_Q + 10].copy(), out[O_NOW : O_NOW + 3].copy(), out[O_ARRIVAL : O_ARRIVAL + 3].copy()


@njit(cache=True)
def _find(PR, s):  # type: ignore[no-untyped-def]
    """``(slot a, slot b, weight of b)`` of time ``s`` in the history (clamped to its ends)."""
    n = PR.ring_t.shape[0]
    head, count = PR.i[I_HEAD], PR.i[I_COUNT]  # head: newest slot
    back = (PR.ring_t[head] - s) / PR.f[F_PERIOD]  # steps back from the newest
    if back <= 0.0:
        return head, head, 0.0
    if back >= count - 1:
        old = (head - count + 1) % n
        return old, old, 0.0
    k = int(back)
    b = (head - k) % n
    a = (b - 1) % n
    return a, b, 1.0 - (back - k)


@njit(cache=True)
def _push(PR, t, FK):  # type: ignore[no-untyped-def]
    n = PR.ring_t.shape[0]
    head = (PR.i[I_HEAD] + 1) % n if PR.i[I_COUNT] > 0 else 0
    T = frame_pose(PR.q, *FK)
    PR.ring_t[head] = t
    for j in range(10):
        PR.ring_q[head, j] = PR.q[j]
    for j in range(3):
        PR.ring_p[head, j] = T[j, 3]
    PR.i[I_HEAD] = head
    PR.i[I_COUNT] = min(PR.i[I_COUNT] + 1, n)


@njit(cache=True)
def _anchor(PR, q_fb, T_fb, t_fb, age_fb):  # type: ignore[no-untyped-def]
    """Move the shadow and its history onto the feedback (module docstring)."""
    for j in range(10):
        if not math.isfinite(q_fb[j]):
            return
    for j in (3, 7, 11):
        if not math.isfinite(T_fb[j]):
            return
    if not math.isfinite(age_fb):
        # the slave had applied no command yet (inf): the robot is where the shadow
        # started, whatever the shadow has done since, and the feedback says nothing new
        # (moving the shadow onto it would drag it back by the commands in flight). The
        # forward age for "now" keeps its last value (0 at the start: the thesis' path)
        return
    fwd = age_fb if age_fb > 0.0 else 0.0
    PR.f[F_FWD_AGE] = fwd
    a, b, w = _find(PR, t_fb - fwd)
    dq = np.empty(10)
    dp = np.empty(3)
    for j in range(10):
        dq[j] = q_fb[j] - ((1.0 - w) * PR.ring_q[a, j] + w * PR.ring_q[b, j])
    for j in range(3):
        dp[j] = T_fb[4 * j + 3] - ((1.0 - w) * PR.ring_p[a, j] + w * PR.ring_p[b, j])
    for j in range(10):
        PR.q[j] += dq[j]
    n = PR.ring_t.shape[0]
    for k in range(PR.i[I_COUNT]):
        s = (PR.i[I_HEAD] - k) % n
        for j in range(10):
            PR.ring_q[s, j] += dq[j]
        for j in range(3):
            PR.ring_p[s, j] += dp[j]


@njit(cache=True)
def predictor_anchor(t, has_fb, q_fb, T_fb, t_fb, age_fb, PR, FK):  # type: ignore[no-untyped-def]
    """At master time ``t`` [s], before the master: whether a step is due, and the re-anchoring.

    Does something once per period (the first call with feedback starts the shadow at
    it): re-anchor on the feedback (``q_fb`` (10,), ``T_fb`` its ``T_world_ee`` as 16
    row-major values, sent at ``t_fb`` [s], reporting the forward age ``age_fb`` [s]).
    Returns True when the step is due: :func:`predictor_advance` then follows with the
    command the master sends at ``t``. Before the master, so that a loop on the
    prediction (``master.loop_pose = "predicted"``) sees the newest feedback. ``FK``: the
    ee pose kernel's arguments after ``q``.
    """
    if PR.i[I_ON] == 0 or t < PR.f[F_NEXT] - 1e-9:  # (a sum of periods rounds)
        return False
    if PR.i[I_COUNT] == 0:
        if not has_fb:
            return False
        for j in range(10):
            PR.q[j] = q_fb[j]
        _push(PR, t, FK)
        PR.f[F_NEXT] = t
    if has_fb:
        _anchor(PR, q_fb, T_fb, t_fb, age_fb)
    return True


@njit(cache=True)
def predictor_advance(t, twist, clutch, PR, FK):  # type: ignore[no-untyped-def]
    """One shadow step under the command of ``t`` [s], after :func:`predictor_anchor` said so.

    ``twist`` (6,) and ``clutch`` are what the master sent at ``t``.
    """
    P = PR.f[F_PERIOD]
    for j in range(6):
        PR.tw[j] = twist[j] if clutch else 0.0
    q, u = PR.q, PR.u
    code, _, _ = slave_step(q, PR.tw, P, False, PR.SL, u)
    if code != 0:
        return
    phi_m = q[2] + 0.5 * u[1] * P
    q[0] += P * u[0] * math.cos(phi_m)
    q[1] += P * u[0] * math.sin(phi_m)
    q[2] += P * u[1]
    for j in range(7):
        q[3 + j] += P * u[2 + j]
    _push(PR, t + P, FK)
    PR.f[F_NEXT] += P


@njit(cache=True)
def predictor_pose(s, PR, FK, T_out):  # type: ignore[no-untyped-def]
    """The shadow's ee pose at master time ``s`` [s] into ``T_out`` (4, 4).

    That is the robot's pose when the command of ``s`` arrives, from the history's ``q``
    interpolated at ``s``. Returns False (``T_out`` untouched) before the shadow has started.
    """
    if PR.i[I_COUNT] == 0:
        return False
    a, b, w = _find(PR, s)
    q = np.empty(10)
    for j in range(10):
        q[j] = (1.0 - w) * PR.ring_q[a, j] + w * PR.ring_q[b, j]
    T = frame_pose(q, *FK)
    for r in range(4):
        for c in range(4):
            T_out[r, c] = T[r, c]
    return True


@njit(cache=True)
def predictor_sample(s, PR):  # type: ignore[no-untyped-def]
    """The prediction at time ``s`` [s] into ``PR.out`` (NaN before the shadow starts)."""
    if PR.i[I_COUNT] == 0:
        return
    a, b, w = _find(PR, s)
    for j in range(3):
        PR.out[O_ARRIVAL + j] = (1.0 - w) * PR.ring_p[a, j] + w * PR.ring_p[b, j]
    a, b, w = _find(PR, s - PR.f[F_FWD_AGE])
    for j in range(3):
        PR.out[O_NOW + j] = (1.0 - w) * PR.ring_p[a, j] + w * PR.ring_p[b, j]
    for j in range(10):
        PR.out[O_Q + j] = (1.0 - w) * PR.ring_q[a, j] + w * PR.ring_q[b, j]
