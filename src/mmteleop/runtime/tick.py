"""The loop's tick, compiled: one master tick, one slave tick, and the tick order.

Every part keeps its state in arrays it owns (the controllers' ``state``, the delay
lines' ``state``, the watchdog's, the plant's ``arrays``, the recorder's buffer) and
steps through one compiled kernel. This module composes them:

- :func:`master_tick`: pen sample + the newest feedback row -> master step (4.13)-(4.18)
  -> :func:`master_outputs` (the passivity layer's master port, the command row, the
  predictor; the force stays in the master's outputs), after :func:`master_before_step`
  (the predictor's re-anchoring, the loop pose). The live master
  (:mod:`mmteleop.runtime.live_master`) steps its controller in Python between those two;
- :func:`slave_tick`: watchdog -> slave step under the hold rule -> feedback row. The
  live slave (:mod:`mmteleop.runtime.live_slave`) calls it between the Zenoh receive
  and send;
- :func:`run_ticks`: the tick order of :class:`~mmteleop.runtime.session.Session`,
  for a stretch of ticks (``Session.step`` is the same call for one tick):

  1. the plant's state at time t is measured;
  2. on a master tick: the pen sample of this tick, the newest feedback the backward
     line has delivered by t, the master tick, its command into the forward line;
  3. on a slave tick: the newest command the forward line has delivered by t, the
     slave tick, its feedback into the backward line;
  4. on a log tick: one row of the recorder;
  5. the plant advances one physics step under the held u.

Payload rows: ``FW_*`` (commands) and ``BW_*`` (feedback), with their codecs
:data:`COMMAND_ROWS` and :data:`FEEDBACK_ROWS` for the delay lines.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import numba
import numpy as np
from numba import njit

from mmteleop._unowned import borrowed
from mmteleop.channel._line_kernel import F_CUR_TSEND, NONE, line_receive, line_send
from mmteleop.control import _master_kernel as MK
from mmteleop.control import passivity as PV
from mmteleop.control.gain_schedule import round_trip, schedule_gains
from mmteleop.control.messages import COMMAND_PORT_WIDTH, FEEDBACK_PORT_WIDTH, MasterCommand, SlaveFeedback
from mmteleop.control.predictor import (
    O_ARRIVAL,
    O_NOW,
    predictor_advance,
    predictor_anchor,
    predictor_pose,
    predictor_sample,
)
from mmteleop.control.slave._fast import slave_step
from mmteleop.kinematics._chain import frame_pose
from mmteleop.runtime.recorder import OFFSETS, log_row
from mmteleop.runtime.watchdog import (
    WD_OK,
    WD_STOPPING,
    WF_MAX_AGE,
    WF_VALUE,
    WI_CODE,
    reason_text,
    watchdog_check,
)
from mmteleop.sim._kernels import DIVERGED as PLANT_DIVERGED
from mmteleop.sim._kernels import PLANT_EXTERNAL, plant_measure, plant_step

# forward payload row: twist (6), clutch, session; the passivity layer's anchor (12),
# master IN (2) and the fractions of its twist its damper took away (2)
FW_TWIST, FW_CLUTCH, FW_SESSION, FW_ANCHOR, FW_ENERGY, FW_DAMPED, FW_WIDTH = 0, 6, 7, 8, 20, 22, 24
# backward payload row: q (10), T_world_ee (16, row-major), base_moving, P_a,
# command_age, watchdog reason code, the number in the reason, max_age; the passivity
# layer's effort (6) and slave IN (2)
(BW_Q, BW_T, BW_MOVING, BW_PA, BW_CMD_AGE, BW_REASON, BW_REASON_VALUE, BW_MAX_AGE, BW_EFFORT,
 BW_ENERGY, BW_WIDTH) = (0, 10, 26, 27, 28, 29, 30, 31, 32, 38, 40)  # fmt: skip
# the messages carry the passivity layer's part of each row as one block
assert FW_WIDTH - FW_ANCHOR == COMMAND_PORT_WIDTH and BW_WIDTH - BW_EFFORT == FEEDBACK_PORT_WIDTH

# loop floats
SF_FWD_AGE, SF_BWD_AGE, SF_PA, SF_MASTER_AGE, SF_DT, SF_SLAVE_PERIOD, N_SF = range(7)
# loop ints
(SI_TICK, SI_HAS_MASTER, SI_HAS_PEN, SI_HAS_CMD, SI_N_ACTIVE, SI_MASTER_CODE, SI_WD_HOLD,
 SI_LOG_ROW, SI_K_MASTER, SI_K_SLAVE, SI_K_LOG, SI_FAIL_TICK, N_SI) = range(13)  # fmt: skip

#: Results of :func:`run_ticks`.
DONE, DIVERGED, LINE_FULL, SLAVE_INPUT = 0, 1, 2, 3


class LoopState(NamedTuple):
    """The session's own arrays: what the tick carries from one part to the next."""

    sf: np.ndarray  # SF_*
    si: np.ndarray  # SI_*
    u_cmd: np.ndarray  # (9,) the slave's command, held by the plant
    twist: np.ndarray  # (6,) the twist the slave applied
    pen_p: np.ndarray  # (3,) the pen of the last master tick
    pen_R: np.ndarray  # (3, 3)
    q: np.ndarray  # (10,) the plant's state at this tick
    u: np.ndarray  # (9,)
    fw_row: np.ndarray  # the command row being sent
    bw_row: np.ndarray  # the feedback row being sent


def new_loop_state(dt: float, slave_period: float, k_master: int, k_slave: int, k_log: int) -> LoopState:
    """A loop before its first tick."""
    sf, si = np.zeros(N_SF), np.zeros(N_SI, dtype=np.int64)
    sf[SF_FWD_AGE] = sf[SF_BWD_AGE] = np.nan
    sf[SF_DT], sf[SF_SLAVE_PERIOD] = dt, slave_period
    si[SI_K_MASTER], si[SI_K_SLAVE], si[SI_K_LOG] = k_master, k_slave, k_log
    si[SI_WD_HOLD] = 1
    return LoopState(sf, si, np.zeros(9), np.zeros(6), np.zeros(3), np.eye(3), np.zeros(10), np.zeros(9),
                     np.zeros(FW_WIDTH), np.zeros(BW_WIDTH))  # fmt: skip


class _CommandRows:
    """Row codec of :class:`MasterCommand` (``FW_*``)."""

    width = FW_WIDTH

    @staticmethod
    def encode(c: MasterCommand, row: np.ndarray) -> None:
        row[FW_TWIST : FW_TWIST + 6] = c.twist_ee
        row[FW_CLUTCH] = bool(c.clutch)
        row[FW_SESSION] = c.session
        row[FW_ANCHOR:] = c.passivity

    @staticmethod
    def decode(r: np.ndarray) -> MasterCommand:
        return MasterCommand(twist_ee=r[FW_TWIST : FW_TWIST + 6].copy(), clutch=bool(r[FW_CLUTCH]),
                             session=int(r[FW_SESSION]), passivity=r[FW_ANCHOR:].copy())  # fmt: skip


class _FeedbackRows:
    """Row codec of :class:`SlaveFeedback` (``BW_*``; the status travels as its code)."""

    width = BW_WIDTH

    @staticmethod
    def encode(f: SlaveFeedback, row: np.ndarray) -> None:
        row[BW_Q : BW_Q + 10] = f.q
        row[BW_T : BW_T + 16] = np.asarray(f.T_world_ee).reshape(16)
        row[BW_MOVING] = bool(f.base_moving)
        row[BW_PA] = f.manipulability
        row[BW_CMD_AGE] = f.command_age
        row[BW_REASON] = WD_OK  # (an object sent from Python comes back as itself)
        row[BW_EFFORT:] = f.passivity

    @staticmethod
    def decode(r: np.ndarray) -> SlaveFeedback:
        return SlaveFeedback(
            q=r[BW_Q : BW_Q + 10].copy(),
            T_world_ee=r[BW_T : BW_T + 16].reshape(4, 4).copy(),
            base_moving=bool(r[BW_MOVING]),
            manipulability=float(r[BW_PA]),
            command_age=float(r[BW_CMD_AGE]),
            status=reason_text(int(r[BW_REASON]), float(r[BW_REASON_VALUE]), float(r[BW_MAX_AGE])),
            passivity=r[BW_EFFORT:].copy(),
        )


COMMAND_ROWS, FEEDBACK_ROWS = _CommandRows(), _FeedbackRows()


def compiled_entry(kernel: Any, *args: object) -> Callable[..., Any]:
    """The compiled function of ``kernel`` for the types of ``args`` (loaded or compiled).

    Calling a numba dispatcher resolves the types of every argument first: tens of
    microseconds for the parts' named tuples of arrays, more than a tick's arithmetic.
    A caller whose argument types never change (a session, a live slave) resolves them
    once here and calls the result directly.
    """
    sig = tuple(numba.typeof(a) for a in args)
    if sig not in kernel.overloads:
        kernel.compile(sig)
    return kernel.overloads[sig].entry_point  # type: ignore[no-any-return]


@njit(cache=True, error_model="numpy", inline="always")
def master_tick(t, p, R, flags, fb_row, has_fb, t_fb, M, cmd_row, T, q, Tl, PX, PR, FK):  # type: ignore[no-untyped-def]
    """The master step on the pen ``p``, ``R`` and the feedback row; returns its code.

    ``flags`` are the master kernel's ``F_*`` (the feedback is read only with
    ``F_HAS_FEEDBACK``, into the work arrays ``T`` (4, 4) and ``q`` (10,)). The predictor
    ``PR`` re-anchors on the feedback first (:func:`master_before_step`), so that with
    ``master.loop_pose = "predicted"`` (4.13)-(4.14) act on its pose at arrival (into
    ``Tl`` (4, 4)). Then :func:`master_outputs`.
    """
    if flags & MK.F_HAS_FEEDBACK:
        for r in range(4):
            for c in range(4):
                T[r, c] = fb_row[BW_T + 4 * r + c]
        for i in range(10):
            q[i] = fb_row[BW_Q + i]
    due = False
    if PR.i[0] != 0:  # (a call hands every array of its tuples on: none when it does nothing)
        due, flags = master_before_step(t, flags, fb_row, has_fb, t_fb, M, Tl, PR, FK)
    code = MK.master_step(t, p, R, flags, T, q, Tl, M.P, M.S, M.I, M.res)
    if due or PX[PV.X_MODE] != PV.OFF:
        master_outputs(t, code == MK.OK, T, M, fb_row, cmd_row, PX, PR, FK, due)
    else:  # what master_outputs does with the port off and no predictor step
        _command_row(code == MK.OK, M, cmd_row)
    return code


@njit(cache=True, error_model="numpy")
def master_before_step(t, flags, fb_row, has_fb, t_fb, M, Tl, PR, FK):  # type: ignore[no-untyped-def]
    """Before the master's step at ``t`` [s]: the predictor's re-anchoring; ``(due, flags)``.

    With the predictor on, it re-anchors on the feedback row (``has_fb``: there is one,
    sent at ``t_fb`` [s]) and says whether its step is due (:func:`master_outputs` takes
    it); under ``master.loop_pose = "predicted"`` the pose at arrival goes into ``Tl``
    (4, 4) and ``flags`` (the master kernel's ``F_*``) gain ``F_LOOP_POSE`` when they have
    ``F_HAS_FEEDBACK``. Shared by :func:`master_tick` and the live master.
    """
    due = False
    if PR.i[0] != 0:  # the predictor is on: re-anchored before the master reads it
        due = predictor_anchor(t, has_fb, fb_row[BW_Q : BW_Q + 10], fb_row[BW_T : BW_T + 16], t_fb,
                               fb_row[BW_CMD_AGE], PR, FK)  # fmt: skip
        # master.loop_pose = "predicted": (4.13)-(4.14) on the pose at arrival
        if M.P[MK.P_LOOP] != 0.0 and flags & MK.F_HAS_FEEDBACK and predictor_pose(t, PR, FK, Tl):
            flags |= MK.F_LOOP_POSE
    return due, flags


@njit(cache=True, error_model="numpy", inline="always")
def _command_row(ok, M, cmd_row):  # type: ignore[no-untyped-def]
    """The master's step into the command row (``FW_*``): its twist, the clutch, the session."""
    for i in range(6):
        cmd_row[FW_TWIST + i] = M.res[MK.O_TWIST + i]
    cmd_row[FW_CLUTCH] = 1.0 if ok else 0.0
    cmd_row[FW_SESSION] = M.P[MK.P_SESSION]


@njit(cache=True, error_model="numpy")
def master_outputs(t, ok, T, M, fb_row, cmd_row, PX, PR, FK, due):  # type: ignore[no-untyped-def]
    """After the master's step at ``t`` [s]: the master port, the command row, the predictor.

    The passivity layer's master port damps the step's twist and writes the anchor and
    the master's ``IN``; the command row takes the twist; the predictor steps on it.

    Args:
        t: Time [s] of the step.
        ok: The step commanded (its code was ``OK``; ``T`` holds the delivered pose).
        T: The delivered ``T_world_ee`` (4, 4) the step used.
        M: The master's state (its outputs ``M.res``: the port damps the twist there).
        fb_row: The feedback in use, as a row (``BW_*``).
        cmd_row: Out: the command row (``FW_*``).
        PX: The master side of the passivity layer
            (:func:`~mmteleop.control.passivity.master_port`).
        PR: The predictor's state (:func:`~mmteleop.control.predictor.predictor_advance`).
        FK: The ee pose kernel's arguments after ``q`` (for the predictor).
        due: The predictor's step is due (what ``predictor_anchor`` returned).
    """
    if PX[PV.X_MODE] != PV.OFF:  # (its five row slices cost even when the port is off)
        PV.master_port(PX, ok, T, M.res, fb_row[BW_EFFORT:BW_ENERGY], fb_row[BW_ENERGY:],
                       cmd_row[FW_ANCHOR:FW_ENERGY], cmd_row[FW_ENERGY:FW_DAMPED],
                       cmd_row[FW_DAMPED:])  # fmt: skip
    _command_row(ok, M, cmd_row)
    if due:
        predictor_advance(t, cmd_row[FW_TWIST : FW_TWIST + 6], ok, PR, FK)


@njit(cache=True, error_model="numpy", inline="always")
def _popcount7(mask):  # type: ignore[no-untyped-def]
    n = 0
    for i in range(7):
        if mask >> i & 1:
            n += 1
    return n


@njit(cache=True, error_model="numpy", inline="always")
def slave_tick(t, seq, age, clutch, cmd, stopping, q, dt, WD, SL, FK, u_cmd, applied, fb_row, PX):  # type: ignore[no-untyped-def]
    """Watchdog, slave step under the hold rule, feedback row: one slave period at ``t``.

    Args:
        t: Time [s].
        seq: Sequence number of the newest delivered command (-1: none yet).
        age: Its age [s].
        clutch: Its clutch.
        cmd: Its row (``FW_*``): the twist (6,) [m/s, rad/s], ee frame, and what the
            passivity layer sends.
        stopping: Hold whatever the watchdog says (a live slave shutting down).
        q: The measured configuration (10,).
        dt: Slave period [s].
        WD: The watchdog's state.
        SL: The slave's state.
        FK: The ee pose kernel's arguments after ``q``.
        u_cmd: Out: the command (9,).
        applied: Out: the twist applied (6,).
        fb_row: Out: the feedback row.
        PX: The slave side of the passivity layer (:func:`~mmteleop.control.passivity.slave_port`).

    Returns:
        ``(slave code, ok, P_a, active limits, T_world_ee)``; a code other than 0 is a
        non-finite input (nothing else written).
    """
    wf, wi = WD
    ok = watchdog_check(t, seq, age, wf, wi) and not stopping
    for i in range(6):
        applied[i] = cmd[FW_TWIST + i] if ok and clutch else 0.0
    T = frame_pose(q, *FK)
    if PX[PV.X_MODE] != PV.OFF:  # (its five row slices cost even when the port is off)
        PV.slave_port(PX, ok and clutch, T, cmd[FW_ANCHOR:FW_ENERGY], cmd[FW_ENERGY:FW_DAMPED],
                      cmd[FW_DAMPED:], applied, fb_row[BW_EFFORT:BW_ENERGY], fb_row[BW_ENERGY:])  # fmt: skip
    code, pa, mask = slave_step(q, applied, dt, not ok, SL, u_cmd)
    if code != 0:
        return code, ok, pa, 0, T
    for i in range(10):
        fb_row[BW_Q + i] = q[i]
    for r in range(4):
        for c in range(4):
            fb_row[BW_T + 4 * r + c] = T[r, c]
    fb_row[BW_MOVING] = SL.flags[0]
    fb_row[BW_PA] = pa
    # an arrival read just after t can look a few us younger than zero (live)
    fb_row[BW_CMD_AGE] = max(age, 0.0) if seq >= 0 else math.inf
    fb_row[BW_REASON] = WD_STOPPING if stopping else wi[WI_CODE]
    fb_row[BW_REASON_VALUE] = wf[WF_VALUE]
    fb_row[BW_MAX_AGE] = wf[WF_MAX_AGE]
    return code, ok, pa, _popcount7(mask), T


_PRED_NOW, _PRED_ARRIVAL = OFFSETS["pred_ee_now"], OFFSETS["pred_ee_arrival"]
_TRUE_CHANGE = OFFSETS["true_change"]


@njit(cache=True, error_model="numpy", inline="always")
def _log_true_change(r, code, T_ee, M):  # type: ignore[no-untyped-def]
    """The true ee change ``R_we^T (p_ee - p_ee(t0))`` into the log row ``r``.

    The master's measured change (4.13) applied to the true pose ``T_ee`` instead of the
    delivered one, from the same clutch start (the pose delivered at ``t0``): the robot's
    own motion, without the feedback path's delay (docs/metrics.md, ``lag_true``). Zero
    where the master holds, as the measured change.
    """
    for i in range(3):
        r[_TRUE_CHANGE + i] = 0.0
    if code != MK.OK:
        return
    S = M.S
    for i in range(3):
        v = 0.0
        for j in range(3):
            v += T_ee[j, i] * (T_ee[j, 3] - S[MK.S_PEE + j])
        r[_TRUE_CHANGE + i] = v


@njit(cache=True, error_model="numpy")
def _log_prediction(r, t, PR):  # type: ignore[no-untyped-def]
    """The predictor's sample at ``t`` into the log row ``r``."""
    predictor_sample(t, PR)
    for j in range(3):
        r[_PRED_NOW + j] = PR.out[O_NOW + j]
        r[_PRED_ARRIVAL + j] = PR.out[O_ARRIVAL + j]


@njit(cache=True, nogil=True, error_model="numpy")  # sweeps run sessions in threads (experiments/batch.py)
def run_ticks(k0, k1, PEN, M, SL, WD, FK, PL, FW, BW, LOG, L, PR, PAS):  # type: ignore[no-untyped-def]
    """Run ticks ``k0 .. k1 - 1`` in the order of the module docstring.

    Args:
        k0: First tick.
        k1: One past the last.
        PEN: ``(positions (n, 3) [m], rotations (n, 3, 3), flags (n,))``: the pen at the
            master ticks of the stretch, in order; flags are the master's ``F_CLUTCH``
            and shape flags.
        M: The master's state.
        SL: The slave's state.
        WD: The watchdog's state.
        FK: The ee pose kernel's arguments after ``q``.
        PL: The plant's ``PlantArrays`` (``PLANT_EXTERNAL``: the caller measures it into
            ``L.q``, ``L.u`` and steps it).
        FW: The forward line's state.
        BW: The backward line's state.
        LOG: ``(buffer, offsets)`` of the recorder.
        L: The :class:`LoopState`.
        PR: The predictor's :class:`~mmteleop.control.predictor.PredictorState`.
        PAS: The passivity layer's ``(master side, slave side)`` states.

    Returns:
        :data:`DONE`, or the code of what stopped it at tick ``L.si[SI_FAIL_TICK]``.
    """
    # the caller holds every array of the state until this returns, and none of them
    # leaves it: borrowed views spare the atomic reference counts of each hand-over
    PEN, M, SL, WD, FK, PL, FW, BW, LOG, L, PR, PAS = borrowed(
        (PEN, M, SL, WD, FK, PL, FW, BW, LOG, L, PR, PAS)
    )
    dev_p, dev_R, dev_f = PEN
    sf, si, u_cmd, applied, pen_p, pen_R, q, u, fw_row, bw_row = L
    buf, off = LOG
    f_lf, f_li, f_times, f_seqs, f_rows, f_used, f_ha, f_hs, f_hc, f_uni, f_cur = FW
    b_lf, b_li, b_times, b_seqs, b_rows, b_used, b_ha, b_hs, b_hc, b_uni, b_cur = BW
    res = M.res
    dt = sf[SF_DT]
    km, ks, kl = si[SI_K_MASTER], si[SI_K_SLAVE], si[SI_K_LOG]
    stock_plant = PL.kind != PLANT_EXTERNAL
    T_fb, q_fb, T_ee, T_loop = np.eye(4), np.zeros(10), np.eye(4), np.eye(4)
    j = 0  # master tick of the stretch
    for k in range(k0, k1):
        t = k * dt
        if stock_plant:
            plant_measure(PL, q, u)
        have_T = False

        if k % km == 0:
            for i in range(3):
                pen_p[i] = dev_p[j, i]
                for c in range(3):
                    pen_R[i, c] = dev_R[j, i, c]
            flags = dev_f[j]
            j += 1
            seq = line_receive(t, b_lf, b_li, b_times, b_seqs, b_rows, b_used, b_ha, b_hs, b_hc, b_uni, b_cur)
            if seq < NONE:
                si[SI_FAIL_TICK] = k
                return LINE_FULL
            age = math.inf
            if seq >= 0 and M.G[0] != 0.0:  # the gain schedule is on
                schedule_gains(t, round_trip(t - b_lf[F_CUR_TSEND], b_cur[BW_CMD_AGE]), M.G, M.P)
            if flags & MK.F_CLUTCH and seq >= 0:
                flags |= MK.F_HAS_FEEDBACK
                age = t - b_lf[F_CUR_TSEND]
            si[SI_MASTER_CODE] = master_tick(t, pen_p, pen_R, flags, b_cur, seq >= 0, b_lf[F_CUR_TSEND], M,
                                             fw_row, T_fb, q_fb, T_loop, PAS[0], PR, FK)  # fmt: skip
            sf[SF_MASTER_AGE] = age
            if line_send(t, fw_row, f_lf, f_li, f_times, f_seqs, f_rows, f_used, f_ha, f_hs, f_hc, f_uni) < 0:
                si[SI_FAIL_TICK] = k
                return LINE_FULL
            si[SI_HAS_MASTER] = 1
            si[SI_HAS_PEN] = 1
            sf[SF_BWD_AGE] = (t - b_lf[F_CUR_TSEND]) if seq >= 0 else np.nan

        if k % ks == 0:
            seq = line_receive(t, f_lf, f_li, f_times, f_seqs, f_rows, f_used, f_ha, f_hs, f_hc, f_uni, f_cur)
            if seq < NONE:
                si[SI_FAIL_TICK] = k
                return LINE_FULL
            age = math.inf
            if seq >= 0:
                age = t - f_lf[F_CUR_TSEND]
                sf[SF_FWD_AGE] = age
            cmd = f_cur
            code, ok, pa, n_active, T_ee = slave_tick(
                t, seq, age, cmd[FW_CLUTCH] != 0.0, cmd, False, q,
                sf[SF_SLAVE_PERIOD], WD, SL, FK, u_cmd, applied, bw_row, PAS[1],
            )  # fmt: skip
            if code != 0:
                si[SI_FAIL_TICK] = k
                return SLAVE_INPUT
            have_T = True
            si[SI_WD_HOLD] = 0 if ok else 1
            sf[SF_PA] = pa
            si[SI_N_ACTIVE] = n_active
            si[SI_HAS_CMD] = 1
            if line_send(t, bw_row, b_lf, b_li, b_times, b_seqs, b_rows, b_used, b_ha, b_hs, b_hc, b_uni) < 0:
                si[SI_FAIL_TICK] = k
                return LINE_FULL

        if k % kl == 0:
            if not have_T:
                T_ee = frame_pose(q, *FK)
            row = si[SI_LOG_ROW]
            mcode = si[SI_MASTER_CODE]
            log_row(
                buf, row, off, t, q, u_cmd, u, applied, T_ee,
                si[SI_HAS_MASTER] != 0, res[MK.O_TWIST : MK.O_TWIST + 6], res[MK.O_FORCE : MK.O_FORCE + 3],
                res[MK.O_DESIRED : MK.O_DESIRED + 3], res[MK.O_MEASURED : MK.O_MEASURED + 3],
                res[MK.O_ERROR : MK.O_ERROR + 3], mcode == MK.OK, mcode != MK.OK and mcode != MK.RELEASED,
                si[SI_HAS_PEN] != 0, pen_p, pen_R,
                si[SI_HAS_CMD] != 0, SL.flags[0] != 0, sf[SF_PA], si[SI_N_ACTIVE],
                sf[SF_FWD_AGE], sf[SF_BWD_AGE], si[SI_WD_HOLD] != 0, PAS[0], PAS[1],
            )  # fmt: skip
            if si[SI_HAS_MASTER] != 0:
                _log_true_change(buf[row], mcode, T_ee, M)
            if PR.i[0] != 0:
                _log_prediction(buf[row], t, PR)
            si[SI_LOG_ROW] = row + 1

        if stock_plant and plant_step(PL, u_cmd, 1) == PLANT_DIVERGED:
            si[SI_FAIL_TICK] = k
            return DIVERGED
        si[SI_TICK] = k + 1
    return DONE
