"""Time-domain passivity layer on the delayed link (docs/delay.md has the derivation).

Ryu and Hannaford's passivity observer and controller, in the two-port form of Artigas
et al. (energy observed at both ports of the channel, each direction on its own):

- the channel carries a flow forward, the commanded ee twist ``v``, and an effort back,
  ``e = -(x - a)``: the pull of a unit virtual spring (1 N/m, 1 N m/rad) from the slave's
  ee pose ``x`` to its anchor ``a``, the pose the master asks for (sent with the command).
  Power into the channel: ``e . v`` at the slave port, ``-e . v`` at the master port, per
  channel (linear, angular);
- each side adds up the energy that entered the channel at its port (``IN``, cumulative,
  sent with every message) and the energy that left it there (``OUT``);
- each side keeps the newest ``IN`` of the other side it has received (``RECV``, the max:
  a lost, late or repeated message can only delay the credit);
- passivity controller: a tick whose outflow would take ``OUT`` above ``RECV`` gets an
  adaptive damper along the effort, ``v += sign g e`` with ``g >= 0`` just large enough
  (slave: on the twist it applies; master: on the twist it commands).

A side's state is one float array (``X_*``); :func:`master_port` and :func:`slave_port`
are the two ends, called by :mod:`mmteleop.runtime.tick`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mmteleop.control import _master_kernel as MK

#: Modes: no layer; observe the energies only; observe and dissipate (the TDPA).
OFF, OBSERVE, TDPA = 0, 1, 2
MODES = {"off": OFF, "observe": OBSERVE, "tdpa": TDPA}

# state of one side: mode, tick [s], IN (2), OUT (2), RECV (2), dissipated [J], its power [W]
X_MODE, X_DT, X_IN, X_OUT, X_RECV, X_DISS, X_PDISS, N_X = 0, 1, 2, 4, 6, 8, 9, 10
#: Drift compensation: the slave's own pull towards its anchor [1/s], and its bound
#: (linear [m/s], angular [rad/s]).
DRIFT_GAIN, DRIFT_MAX = 1.0, (0.05, 0.1)
#: Layout of the command's anchor: position (3) [m], rotation (9, row-major), world frame.
ANCHOR_WIDTH = 12


def new_state(mode: str, dt: float) -> np.ndarray:
    """One side's state for ``mode`` (a key of :data:`MODES`) ticking every ``dt`` [s]."""
    X = np.zeros(N_X)
    X[X_MODE], X[X_DT] = MODES[mode], dt
    return X


def ledger(X: np.ndarray) -> dict[str, object]:
    """One side's books (for statistics).

    Its mode, ``IN``, ``OUT``, ``RECV`` per channel (linear, angular) [J] and what its
    damper dissipated [J].
    """
    mode = next(k for k, v in MODES.items() if v == X[X_MODE])
    return {"mode": mode, "in": X[X_IN : X_IN + 2].tolist(), "out": X[X_OUT : X_OUT + 2].tolist(),
            "recv": X[X_RECV : X_RECV + 2].tolist(), "dissipated": float(X[X_DISS])}  # fmt: skip


@njit(cache=True)
def _dot3(a, i, b, j):  # type: ignore[no-untyped-def]
    return a[i] * b[j] + a[i + 1] * b[j + 1] + a[i + 2] * b[j + 2]


@njit(cache=True)
def _control(X, e, v, recv, sign):  # type: ignore[no-untyped-def]
    """Take in ``recv`` (the max); in TDPA, damp ``v`` where its outflow this tick is over budget.

    The power into the channel is ``sign e . v`` per channel; the budget of channel ``c``
    is ``RECV - OUT``; the damper is ``v / (1 + alpha)`` on the channel's three
    components, ``alpha`` just large enough. The dissipated energy and power go into ``X``.
    Then books the tick's energy; returns the part of each channel's flow it kept
    (``1 / (1 + alpha)``).
    """
    dt = X[X_DT]
    diss = 0.0
    kept = (1.0, 1.0)
    for c in range(2):
        X[X_RECV + c] = max(X[X_RECV + c], recv[c])
        need = -sign * _dot3(e, 3 * c, v, 3 * c) * dt  # outflow of this tick [J]
        keep = max(X[X_RECV + c] - X[X_OUT + c], 0.0)
        if X[X_MODE] == TDPA and need > keep:
            beta = keep / need
            for i in range(3 * c, 3 * c + 3):
                v[i] *= beta
            diss += need - keep
            kept = (beta, kept[1]) if c == 0 else (kept[0], beta)
            need = keep
        if need > 0.0:
            X[X_OUT + c] += need
        else:
            X[X_IN + c] -= need
    X[X_DISS] += diss
    X[X_PDISS] = diss / dt
    return kept


@njit(cache=True)
def _expm_into(w, out):  # type: ignore[no-untyped-def]
    """Rotation matrix of the rotation vector ``w`` (Rodrigues) into ``out`` (3, 3)."""
    th = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    a = math.sin(th) / th if th > 1e-12 else 1.0
    b = (1.0 - math.cos(th)) / (th * th) if th > 1e-12 else 0.5
    K = ((0.0, -w[2], w[1]), (w[2], 0.0, -w[0]), (-w[1], w[0], 0.0))
    for i in range(3):
        for j in range(3):
            kk = K[i][0] * K[0][j] + K[i][1] * K[1][j] + K[i][2] * K[2][j]
            out[i, j] = (1.0 if i == j else 0.0) + a * K[i][j] + b * kk


@njit(cache=True)
def master_port(X, ok, T, res, effort, recv, anchor, sent, damped):  # type: ignore[no-untyped-def]
    """The master's end after its step: the anchor, the damper on the command, ``IN``.

    Args:
        X: The master side's state.
        ok: The step commanded (its code was ``OK``; ``T`` holds the delivered pose).
        T: Delivered ``T_world_ee`` (4, 4).
        res: The master's outputs (``MK.O_*``); the twist is damped in place.
        effort: The effort (6,) of the feedback in use.
        recv: The slave's ``IN`` (2,) of the feedback in use.
        anchor: Out: the pose the master asks for (``ANCHOR_WIDTH``): the delivered pose
            less the errors of (4.13)-(4.14), ``p - R e_p`` and ``R exp(-e_theta)``.
        sent: Out: the master's ``IN`` (2,).
        damped: Out: the part of each channel's twist (2,) the damper took away.
    """
    if X[X_MODE] == OFF:
        return
    v = res[MK.O_TWIST : MK.O_TWIST + 6]
    if ok:
        R = np.empty((3, 3))
        w = np.empty(3)
        for i in range(3):
            w[i] = -res[MK.O_ROTERR + i]
        _expm_into(w, R)
        for i in range(3):
            anchor[i] = T[i, 3] - (T[i, 0] * res[MK.O_ERROR] + T[i, 1] * res[MK.O_ERROR + 1]
                                   + T[i, 2] * res[MK.O_ERROR + 2])  # fmt: skip
            for j in range(3):
                anchor[3 + 3 * i + j] = T[i, 0] * R[0, j] + T[i, 1] * R[1, j] + T[i, 2] * R[2, j]
    kept = _control(X, effort, v, recv, -1.0)
    damped[0], damped[1] = 1.0 - kept[0], 1.0 - kept[1]
    sent[0], sent[1] = X[X_IN], X[X_IN + 1]


@njit(cache=True)
def slave_port(X, active, T, anchor, recv, damped, applied, effort, sent):  # type: ignore[no-untyped-def]
    """The slave's end before its step: the effort, drift compensation, the damper, ``IN``.

    Drift compensation: of what the master's damper took away from its twist (the
    fraction ``damped``), the slave makes up with its own pull towards its anchor,
    ``DRIFT_GAIN e`` bounded by ``DRIFT_MAX``: a motion that releases the spring's
    energy into the link (``e . v > 0``), so it needs no budget and feeds the master's.

    Args:
        X: The slave side's state.
        active: The slave applies the command (watchdog ok, clutch held).
        T: The slave's own ``T_world_ee`` (4, 4) at this tick.
        anchor: The anchor (``ANCHOR_WIDTH``) of the command in use.
        recv: The master's ``IN`` (2,) of the command in use.
        damped: The master's damped fractions (2,) of the command in use.
        applied: The twist (6,) the slave applies, ee frame; changed in place.
        effort: Out: ``-(x - a)`` in the ee frame: ``-R^T (p - a_p)`` and
            ``-log(R_a^T R)`` (zero while not active).
        sent: Out: the slave's ``IN`` (2,).
    """
    if X[X_MODE] == OFF:
        return
    for i in range(6):
        effort[i] = 0.0
    if active:
        M = np.empty((3, 3))
        for i in range(3):
            effort[i] = -(T[0, i] * (T[0, 3] - anchor[0]) + T[1, i] * (T[1, 3] - anchor[1])
                          + T[2, i] * (T[2, 3] - anchor[2]))  # fmt: skip
            for j in range(3):
                M[i, j] = anchor[3 + i] * T[0, j] + anchor[6 + i] * T[1, j] + anchor[9 + i] * T[2, j]
        MK.rotvec_into(M, effort, 3)
        for i in range(3, 6):
            effort[i] = -effort[i]
        if X[X_MODE] == TDPA:
            for c in range(2):
                o = 3 * c
                n = math.sqrt(_dot3(effort, o, effort, o))
                g = damped[c] * min(DRIFT_GAIN, DRIFT_MAX[c] / n) if n > 0.0 else 0.0
                for i in range(o, o + 3):
                    applied[i] += g * effort[i]
    _control(X, effort, applied, recv, 1.0)
    sent[0], sent[1] = X[X_IN], X[X_IN + 1]
