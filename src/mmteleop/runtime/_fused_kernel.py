"""The whole loop of :class:`~mmteleop.runtime.session.Session`, a stretch of ticks a call.

:func:`run_ticks` does, tick for tick, what ``Session.step`` does (its module docstring
lists the order), by calling the same compiled kernels the Python objects call: the
master kernel, the delay lines of :mod:`mmteleop.channel._line_kernel`, the watchdog
(written out here), the slave's checked step, the pose and log kernels, and the plant's
control law with MuJoCo's ``mj_step1`` / ``mj_step2`` (or the kinematic integrator). The
Python objects are read into arrays before and written back after
(:mod:`mmteleop.runtime._fused`), so the numbers are the same as the per-tick loop's to
the last bit; a test holds the two to equality.

Layout of the session state (``sf`` floats, ``si`` ints) is given by the ``SF_*`` and
``SI_*`` indices below; the payload rows of the two lines by ``FW_*`` and ``BW_*``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mmteleop.channel._line_kernel import F_CUR_TSEND, FULL, NONE, line_receive, line_send
from mmteleop.control import _master_kernel as MK
from mmteleop.control.slave._fast import checked_step
from mmteleop.runtime._loop_kernels import ee_pose, log_row
from mmteleop.runtime.watchdog import WD_NONE, WD_OK, WD_OLD, WD_SILENT
from mmteleop.sim._kernels import kinematic_steps, measured_u, mujoco_control
from mmteleop.sim._mj_native import mj_step1, mj_step2

# forward payload row: twist (6), clutch, session
FW_TWIST, FW_CLUTCH, FW_SESSION, FW_WIDTH = 0, 6, 7, 8
# backward payload row: q (10), T_world_ee (16, row-major), base_moving, P_a,
# command_age, watchdog reason code, the number in the reason
BW_Q, BW_T, BW_MOVING, BW_PA, BW_CMD_AGE, BW_REASON, BW_REASON_VALUE, BW_WIDTH = (
    0, 10, 26, 27, 28, 29, 30, 31,
)  # fmt: skip


# session floats
(SF_FWD_AGE, SF_BWD_AGE, SF_WD_LAST_ARRIVAL, SF_WD_TIMEOUT, SF_WD_MAX_AGE, SF_SLAVE_PERIOD,
 SF_DT, SF_PA, SF_WD_VALUE, N_SF) = range(10)  # fmt: skip
# session ints
(SI_TICK, SI_WD_LAST_SEQ, SI_WD_HOLD, SI_WD_CODE, SI_MOVING, SI_HAS_MASTER, SI_HAS_PEN,
 SI_HAS_CMD, SI_N_ACTIVE, SI_MASTER_CODE, SI_CLUTCH_CMD, SI_MASTER_HOLD, SI_LOG_ROW,
 SI_K_MASTER, SI_K_SLAVE, SI_K_LOG, SI_FAIL_TICK, N_SI) = range(18)  # fmt: skip

#: Results of :func:`run_ticks`.
DONE, DIVERGED, LINE_FULL, SLAVE_INPUT = 0, 1, 2, 3

PLANT_MUJOCO, PLANT_KINEMATIC = 0, 1

# master-output columns kept for the log: twist (6), force, desired, measured, error
MO_TWIST, MO_FORCE, MO_DESIRED, MO_MEASURED, MO_ERROR, N_MO = 0, 6, 9, 12, 15, 18


@njit(cache=True)
def _popcount7(mask):  # type: ignore[no-untyped-def]
    n = 0
    for i in range(7):
        if mask >> i & 1:
            n += 1
    return n


@njit(cache=True)
def run_ticks(k0, k1, dev_p, dev_R, dev_c, M, SL, FK, PL, FW, BW, LOG, sf, si, v):  # type: ignore[no-untyped-def]
    """Run ticks ``k0 .. k1 - 1``; returns :data:`DONE` or the code of what stopped it.

    Args:
        k0: First tick.
        k1: One past the last tick.
        dev_p: Pen position (n, 3) [m] at the master ticks of the stretch, in order.
        dev_R: Pen rotation (n, 3, 3) at the same ticks.
        dev_c: Clutch (n,) 0/1 at the same ticks.
        M: Master ``(P, st_f, st_i, window, frame, session, res, mo)``.
        SL: Slave ``(R_pe, rotate, allow_base, method, p, dh, jtype, qidx, target, q_lo,
            q_hi, vmax, amax, u_work, active, diag)``.
        FK: The ee pose kernel's arguments after ``q``.
        PL: Plant ``(kind, model address, data address, qpos, qvel, qfrc_bias, ctrl,
            warning numbers, BADQACC index, bad count at reset, ref, integ, tau, P, S,
            q, q_dot, um)``.
        FW: The forward line's arrays (``LineArrays`` order).
        BW: The backward line's arrays.
        LOG: ``(buffer, offsets)``.
        sf: Session floats (``SF_*``).
        si: Session ints (``SI_*``).
        v: Session vectors ``(u_cmd (9), u_prev (9), twist_applied (6), pen_p (3),
            pen_R (3, 3), q (10), u (9), cmd_row (6), fw_row, bw_row, T4 (4, 4))``.
    """
    P_m, st_f, st_i, window, frame, session, res, mo = M
    (R_pe, rotate, allow_base, method, p_sl, dh, jtype, qidx, target, q_lo, q_hi, vmax, amax,
     u_work, active, diag) = SL  # fmt: skip
    (kind, m_addr, d_addr, qpos, qvel, bias, ctrl, warn, i_bad, bad0, ref, integ, tau, P_pl, S_pl,
     kq, kqdot, kum) = PL  # fmt: skip
    buf, off = LOG
    u_cmd, u_prev, tw_applied, pen_p, pen_R, q, u, cmd_row, fw_row, bw_row, T4 = v
    f_lf, f_li, f_times, f_seqs, f_rows, f_used, f_ha, f_hs, f_hc, f_uni, f_cur = FW
    b_lf, b_li, b_times, b_seqs, b_rows, b_used, b_ha, b_hs, b_hc, b_uni, b_cur = BW
    dt = sf[SF_DT]
    km, ks, kl = si[SI_K_MASTER], si[SI_K_SLAVE], si[SI_K_LOG]
    z10 = np.zeros(10)
    zero6 = np.zeros(6)
    eye4 = np.eye(4)
    fb4 = np.empty((4, 4))
    fbq = np.empty(10)
    j = 0  # master tick of the stretch
    for k in range(k0, k1):
        t = k * dt
        # 1. the plant's state at t
        if kind == PLANT_MUJOCO:
            for i in range(10):
                q[i] = qpos[i]
            measured_u(q, qvel, u)
        else:
            for i in range(10):
                q[i] = kq[i]
            for i in range(9):
                u[i] = kum[i]
        T_ee = T4
        have_T = False

        # 2. master tick: device, newest feedback, master step, command forward
        if k % km == 0:
            for i in range(3):
                pen_p[i] = dev_p[j, i]
                for c in range(3):
                    pen_R[i, c] = dev_R[j, i, c]
            clutch = dev_c[j] != 0
            j += 1
            seq = line_receive(t, b_lf, b_li, b_times, b_seqs, b_rows, b_used, b_ha, b_hs, b_hc, b_uni, b_cur)
            if seq == FULL:
                si[SI_FAIL_TICK] = k
                return LINE_FULL
            has_fb = seq != NONE
            flags = 0
            age = math.inf
            if clutch:
                flags |= MK.F_CLUTCH
                if has_fb:
                    flags |= MK.F_HAS_FEEDBACK
                    age = t - b_lf[F_CUR_TSEND]
            Tf = eye4
            qf = z10
            if has_fb and clutch:
                for r in range(4):
                    for c in range(4):
                        fb4[r, c] = b_cur[BW_T + r * 4 + c]
                for i in range(10):
                    fbq[i] = b_cur[BW_Q + i]
                Tf = fb4
                qf = fbq
            code = MK.master_step(t, pen_p, pen_R, flags, Tf, qf, frame, P_m, st_f, st_i, window, res)
            si[SI_MASTER_CODE] = code
            if code == MK.OK:
                for i in range(6):
                    mo[MO_TWIST + i] = res[MK.O_TWIST + i]
                for i in range(3):
                    mo[MO_FORCE + i] = res[MK.O_FORCE + i]
                    mo[MO_DESIRED + i] = res[MK.O_DESIRED + i]
                    mo[MO_MEASURED + i] = res[MK.O_MEASURED + i]
                    mo[MO_ERROR + i] = res[MK.O_ERROR + i]
                si[SI_CLUTCH_CMD] = 1
                si[SI_MASTER_HOLD] = 0
            else:
                st_i[0] = 0  # MasterController._output ends the clutch session
                for i in range(N_MO):
                    mo[i] = 0.0
                si[SI_CLUTCH_CMD] = 0
                si[SI_MASTER_HOLD] = 1 if code != MK.RELEASED else 0
            for i in range(6):
                fw_row[FW_TWIST + i] = mo[MO_TWIST + i]
            fw_row[FW_CLUTCH] = si[SI_CLUTCH_CMD]
            fw_row[FW_SESSION] = session
            if (
                line_send(t, fw_row, f_lf, f_li, f_times, f_seqs, f_rows, f_used, f_ha, f_hs, f_hc, f_uni)
                == FULL
            ):
                si[SI_FAIL_TICK] = k
                return LINE_FULL
            si[SI_HAS_MASTER] = 1
            si[SI_HAS_PEN] = 1
            sf[SF_BWD_AGE] = (t - b_lf[F_CUR_TSEND]) if has_fb else np.nan

        # 3. slave tick: newest command, watchdog, slave step, feedback backward
        if k % ks == 0:
            seq = line_receive(t, f_lf, f_li, f_times, f_seqs, f_rows, f_used, f_ha, f_hs, f_hc, f_uni, f_cur)
            if seq == FULL:
                si[SI_FAIL_TICK] = k
                return LINE_FULL
            # Watchdog.check
            ok = False
            if seq == NONE:
                si[SI_WD_CODE] = WD_NONE
            else:
                age = t - f_lf[F_CUR_TSEND]
                sf[SF_FWD_AGE] = age
                if seq != si[SI_WD_LAST_SEQ]:
                    si[SI_WD_LAST_SEQ] = seq
                    sf[SF_WD_LAST_ARRIVAL] = t
                if t - sf[SF_WD_LAST_ARRIVAL] > sf[SF_WD_TIMEOUT]:
                    si[SI_WD_CODE] = WD_SILENT
                    sf[SF_WD_VALUE] = t - sf[SF_WD_LAST_ARRIVAL]
                elif age > sf[SF_WD_MAX_AGE]:
                    si[SI_WD_CODE] = WD_OLD
                    sf[SF_WD_VALUE] = age
                else:
                    si[SI_WD_CODE] = WD_OK
                    ok = True
            tw = zero6
            if ok and f_cur[FW_CLUTCH] != 0.0:
                for i in range(6):
                    cmd_row[i] = f_cur[FW_TWIST + i]
                tw = cmd_row[:6]
            si[SI_WD_HOLD] = 0 if ok else 1
            for i in range(6):
                tw_applied[i] = tw[i]
            out = np.empty(9)
            res_s = checked_step(
                q, tw_applied, sf[SF_SLAVE_PERIOD], R_pe, rotate, allow_base, u_prev,
                si[SI_MOVING] != 0, method, p_sl, dh, jtype, qidx, target, q_lo, q_hi, vmax,
                amax, u_work, active, diag, out,
            )  # fmt: skip
            if res_s[0] != 0:
                si[SI_FAIL_TICK] = k
                return SLAVE_INPUT
            moving = res_s[1]
            for i in range(9):
                u_cmd[i] = out[i]
                u_prev[i] = out[i]
            si[SI_MOVING] = 1 if moving else 0
            sf[SF_PA] = res_s[2]
            si[SI_N_ACTIVE] = _popcount7(res_s[3])
            si[SI_HAS_CMD] = 1
            T_ee = ee_pose(q, *FK)
            have_T = True
            for i in range(10):
                bw_row[BW_Q + i] = q[i]
            for r in range(4):
                for c in range(4):
                    bw_row[BW_T + 4 * r + c] = T_ee[r, c]
            bw_row[BW_MOVING] = 1.0 if moving else 0.0
            bw_row[BW_PA] = res_s[2]
            bw_row[BW_CMD_AGE] = sf[SF_FWD_AGE]
            bw_row[BW_REASON] = si[SI_WD_CODE]
            bw_row[BW_REASON_VALUE] = sf[SF_WD_VALUE] if si[SI_WD_CODE] >= WD_SILENT else 0.0
            if (
                line_send(t, bw_row, b_lf, b_li, b_times, b_seqs, b_rows, b_used, b_ha, b_hs, b_hc, b_uni)
                == FULL
            ):
                si[SI_FAIL_TICK] = k
                return LINE_FULL

        # 4. log
        if k % kl == 0:
            if not have_T:
                T_ee = ee_pose(q, *FK)
            row = si[SI_LOG_ROW]
            log_row(
                buf, row, off, t, q, u_cmd, u, tw_applied, T_ee,
                si[SI_HAS_MASTER] != 0, mo[MO_TWIST : MO_TWIST + 6], mo[MO_FORCE : MO_FORCE + 3],
                mo[MO_DESIRED : MO_DESIRED + 3], mo[MO_MEASURED : MO_MEASURED + 3],
                mo[MO_ERROR : MO_ERROR + 3], si[SI_CLUTCH_CMD] != 0, si[SI_MASTER_HOLD] != 0,
                si[SI_HAS_PEN] != 0, pen_p, pen_R,
                si[SI_HAS_CMD] != 0, si[SI_MOVING] != 0, sf[SF_PA], si[SI_N_ACTIVE],
                sf[SF_FWD_AGE], sf[SF_BWD_AGE], si[SI_WD_HOLD] != 0,
            )  # fmt: skip
            si[SI_LOG_ROW] = row + 1

        # 5. physics
        if kind == PLANT_MUJOCO:
            mj_step1(m_addr, d_addr)
            mujoco_control(u_cmd, ref, integ, tau, P_pl, S_pl, qpos, qvel, bias, ctrl)
            mj_step2(m_addr, d_addr)
            if warn[i_bad] != bad0:
                si[SI_FAIL_TICK] = k
                return DIVERGED
        else:
            kinematic_steps(u_cmd, ref, kum, kq, kqdot, P_pl, S_pl, 1)
        si[SI_TICK] = k + 1
    return DONE
