"""Run a :class:`~mmteleop.runtime.session.Session` through the compiled loop.

``Session.step`` is one Python call per part per tick: about 30 us of a 60 us tick went
to calls and conversions, not to the arithmetic. :func:`run_fused` instead reads the
parts' state into arrays once, runs stretches of up to 1000 ticks in one call of
:func:`mmteleop.runtime._fused_kernel.run_ticks`, and writes the state back into the
objects (the controllers, the delay lines, the plant, the device, the watchdog and the
recorder), so that afterwards the session is exactly where ``step`` would have left it:
same numbers, same counters, same messages in the lines.

It serves the parts it knows: a :class:`~mmteleop.devices.scripted.ScriptedDevice`
(whose pen is a function of time, so its samples for a stretch are computed ahead),
the in-process :class:`~mmteleop.channel.delay_line.DelayLine` in either policy, the
stock controllers, and the MuJoCo or kinematic plant. :func:`fused_unsupported` says why
a session falls back to the per-tick loop (a device that watches the robot, a custom
part, profiling).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np

from mmteleop.channel import DelayLine
from mmteleop.channel import _line_kernel as LK
from mmteleop.channel.delay_line import LineArrays
from mmteleop.control import _master_kernel as MK
from mmteleop.control.master import MasterController
from mmteleop.control.messages import MasterCommand, SlaveFeedback
from mmteleop.control.slave import SlaveController
from mmteleop.devices.scripted import ScriptedDevice
from mmteleop.runtime import _fused_kernel as FK
from mmteleop.runtime.watchdog import WD_OK, reason_text
from mmteleop.sim import _mj_native
from mmteleop.sim.base import PlantDivergedError
from mmteleop.sim.kinematic_plant import KinematicPlant
from mmteleop.sim.mujoco_plant import MujocoPlant

if TYPE_CHECKING:
    from mmteleop.runtime.session import Session

#: Ticks per compiled call (the session's progress and stop callbacks run in between).
STRETCH = 1000


def fused_unsupported(s: Session) -> str | None:
    """Why ``s`` cannot run compiled (None if it can)."""
    if s._profile:
        return "profiling times each part per tick"
    if type(s.device) is not ScriptedDevice:
        return f"device {type(s.device).__name__} is not a ScriptedDevice"
    if s._observe is not None:
        return "the device observes the feedback"
    if type(s.plant) is MujocoPlant:
        if not _mj_native.AVAILABLE:
            return "MuJoCo's shared library was not found for compiled stepping"
    elif type(s.plant) is not KinematicPlant:
        return f"plant {type(s.plant).__name__} is not one of the stock plants"
    if type(s.forward) is not DelayLine or type(s.backward) is not DelayLine:
        return "a channel is not an in-process DelayLine"
    if type(s.master) is not MasterController or type(s.slave) is not SlaveController:
        return "a controller is not the stock one"
    return None


def _cmd_row(c: MasterCommand) -> np.ndarray:
    r = np.zeros(FK.FW_WIDTH)
    r[FK.FW_TWIST : FK.FW_TWIST + 6] = c.twist_ee
    r[FK.FW_CLUTCH] = bool(c.clutch)
    r[FK.FW_SESSION] = c.session
    return r


def _cmd_of(r: np.ndarray) -> MasterCommand:
    return MasterCommand(
        twist_ee=r[FK.FW_TWIST : FK.FW_TWIST + 6].copy(),
        clutch=bool(r[FK.FW_CLUTCH]),
        session=int(r[FK.FW_SESSION]),
    )


def _fb_row(f: SlaveFeedback) -> np.ndarray:
    r = np.zeros(FK.BW_WIDTH)
    r[FK.BW_Q : FK.BW_Q + 10] = f.q
    r[FK.BW_T : FK.BW_T + 16] = np.asarray(f.T_world_ee).reshape(16)
    r[FK.BW_MOVING] = bool(f.base_moving)
    r[FK.BW_PA] = f.manipulability
    r[FK.BW_CMD_AGE] = f.command_age
    # (the status string is not carried: the object itself comes back, see _payloads)
    r[FK.BW_REASON] = WD_OK
    return r


def run_fused(
    s: Session,
    progress: Callable[[int, int], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> None:
    """Run ``s`` from its current tick to the end (or ``should_stop()``), compiled.

    Raises:
        PlantDivergedError: As ``Session.step`` would, with the session's state written
            back up to the failing tick.
    """
    dt = s._dt
    km, ks, kl = s._k_master, s._k_slave, s._k_log
    wd = s.watchdog

    # --- read the objects into arrays
    sf = np.zeros(FK.N_SF)
    si = np.zeros(FK.N_SI, dtype=np.int64)
    sf[FK.SF_FWD_AGE], sf[FK.SF_BWD_AGE] = s._fwd_age, s._bwd_age
    sf[FK.SF_WD_LAST_ARRIVAL], sf[FK.SF_WD_TIMEOUT], sf[FK.SF_WD_MAX_AGE] = (
        wd.last_arrival,
        wd.timeout,
        wd.max_age,
    )
    sf[FK.SF_SLAVE_PERIOD], sf[FK.SF_DT] = s._slave_period, dt
    has_cmd, _, pa, n_active = s._slave_sc  # (its base mode is the slave's own)
    sf[FK.SF_PA] = pa
    si[FK.SI_TICK], si[FK.SI_WD_LAST_SEQ], si[FK.SI_WD_HOLD] = s.tick, wd.last_seq, s._watchdog_hold
    si[FK.SI_MOVING] = s.slave._moving
    si[FK.SI_HAS_CMD], si[FK.SI_N_ACTIVE] = has_cmd, n_active
    si[FK.SI_K_MASTER], si[FK.SI_K_SLAVE], si[FK.SI_K_LOG] = km, ks, kl
    si[FK.SI_LOG_ROW] = s.recorder.n
    mo = np.zeros(FK.N_MO)
    out = s._master_out
    if out is not None:
        si[FK.SI_HAS_MASTER] = 1
        mo[FK.MO_TWIST : FK.MO_TWIST + 6] = out.command.twist_ee
        for col, x in ((FK.MO_FORCE, out.force), (FK.MO_DESIRED, out.desired_change),
                       (FK.MO_MEASURED, out.measured_change), (FK.MO_ERROR, out.error)):  # fmt: skip
            mo[col : col + 3] = x
        si[FK.SI_CLUTCH_CMD] = bool(out.command.clutch)
        si[FK.SI_MASTER_HOLD] = out.status.startswith("hold")
    pen_p, pen_R = np.zeros(3), np.eye(3)
    if s._pen is not None:
        si[FK.SI_HAS_PEN] = 1
        pen_p[:], pen_R[:] = s._pen.position, s._pen.rotation
    m = s.master
    res = np.zeros(MK.N_O)
    M = (m._P, m._S, m._I, m._window, m._frame, float(m.config.session), res, mo)
    sl = s.slave
    SL = (
        sl._R_pe, sl._rotate, sl.config.allow_base_motion, sl._method, sl._p, sl._dh, sl._jtype,
        sl._qidx, sl._target, sl._q_lo, sl._q_hi, sl._vmax, sl._amax, sl._u, sl._active, sl._diag,
    )  # fmt: skip
    u_prev = np.array(sl._u_prev, dtype=float)
    plant: Any = s.plant  # one of the two stock plants (fused_unsupported)
    if type(plant) is MujocoPlant:
        qpos, qvel, bias, ctrl = plant._views
        warn = plant.mj_data.warning.number  # a view: MuJoCo's warning counters
        PL = (FK.PLANT_MUJOCO, plant.mj_model._address, plant.mj_data._address, qpos, qvel, bias, ctrl,
              warn, int(mujoco.mjtWarning.mjWARN_BADQACC), int(plant._bad0), plant._ref, plant._integ,
              plant._tau, plant._P, plant._S, _DUMMY10, _DUMMY10, _DUMMY9)  # fmt: skip
    else:
        PL = (FK.PLANT_KINEMATIC, 0, 0, _DUMMY10, _DUMMY10, _DUMMY10, _DUMMY10, _DUMMY_WARN, 0, 0,
              plant._ref, np.zeros(7), np.zeros(7), plant._P, plant._S, plant._q, plant._q_dot,
              plant._um)  # fmt: skip
    k_between = max(km, ks)
    fw_cfg, bw_cfg = s.forward.config, s.backward.config
    n_uni = 5 * STRETCH + 16
    # payloads already in the lines come back as the objects they were
    originals = (_payloads(s.forward), _payloads(s.backward))
    FW = s.forward.to_arrays(FK.FW_WIDTH, _cmd_row, LK.capacity(fw_cfg.max_delay, dt, k_between), n_uni)
    BW = s.backward.to_arrays(FK.BW_WIDTH, _fb_row, LK.capacity(bw_cfg.max_delay, dt, k_between), n_uni)
    u_cmd = np.array(s._u_cmd, dtype=float)
    tw_applied = np.array(s._twist_applied, dtype=float)
    scratch = (np.zeros(10), np.zeros(9), np.zeros(6), np.zeros(FK.FW_WIDTH), np.zeros(FK.BW_WIDTH))
    v = (u_cmd, u_prev, tw_applied, pen_p, pen_R, *scratch, np.eye(4))
    device: Any = s.device  # a ScriptedDevice (fused_unsupported)
    rec = s.recorder
    off = s._log_off
    k_start = s.tick
    n_total = s._n_ticks
    code = FK.DONE
    try:
        while s.tick < n_total:
            k0 = s.tick
            k1 = min(n_total, (k0 // STRETCH + 1) * STRETCH)
            ks_master = np.arange(-(-k0 // km) * km, k1, km)
            dev_p, dev_R, dev_c = device.samples(ks_master * dt)
            rec.reserve((k1 - k0) // kl + 1)
            FW, BW = _top_up(s.forward, FW, n_uni), _top_up(s.backward, BW, n_uni)
            code = FK.run_ticks(k0, k1, dev_p, dev_R, dev_c, M, SL, s._fk_args, PL, FW, BW,
                                (rec.buffer, off), sf, si, v)  # fmt: skip
            s.tick = int(si[FK.SI_TICK])
            rec.n = int(si[FK.SI_LOG_ROW])
            if code != FK.DONE:
                break
            if s.tick % 1000 == 0:
                if progress is not None:
                    progress(s.tick, n_total)
                if should_stop is not None and should_stop():
                    break
    finally:
        _write_back(s, sf, si, res, u_cmd, u_prev, tw_applied, FW, BW, k_start, code, originals)
    if code == FK.DIVERGED:
        raise PlantDivergedError(plant.time, "MuJoCo reported a bad acceleration (BADQACC)")
    if code == FK.LINE_FULL:
        raise RuntimeError(
            f"compiled loop: a delay line's ring overflowed at tick {int(si[FK.SI_FAIL_TICK])}"
        )
    if code == FK.SLAVE_INPUT:
        raise RuntimeError(f"compiled loop: non-finite plant state at tick {int(si[FK.SI_FAIL_TICK])}")


def _top_up(line: DelayLine, a: LineArrays, n: int) -> LineArrays:
    """``a`` with at least ``n`` unused uniforms, the new ones the next of the line's stream."""
    used = int(a.li[LK.I_UNEXT])
    if a.uniforms.shape[0] - used >= n:
        return a
    a.li[LK.I_UNEXT] = 0
    # to_arrays moved every number the line had drawn into the arrays: the generator's
    # next draws continue the same stream
    return a._replace(uniforms=np.concatenate([a.uniforms[used:], line._rng.random(max(n, 1024))]))


def _payloads(line: DelayLine) -> dict[int, object]:
    """Seq -> payload of every message a line holds (history or flight, and the current)."""
    msgs = [*line._history[line._start :], *(f[3] for f in line._flight)]
    if line._current is not None:
        msgs.append(line._current)
    return {m.seq: m.payload for m in msgs}


def _write_back(s: Session, sf, si, res, u_cmd, u_prev, tw_applied, FW, BW, k_start, code, originals) -> None:  # type: ignore[no-untyped-def]
    """Put the arrays' state back into the session's objects."""
    n = int(si[FK.SI_TICK]) - k_start
    plant: Any = s.plant
    plant._steps += n + (1 if code == FK.DIVERGED else 0)
    s.timings.ticks += n
    s._u_cmd = u_cmd.copy()
    s._twist_applied = tw_applied.copy()
    s._fwd_age, s._bwd_age = float(sf[FK.SF_FWD_AGE]), float(sf[FK.SF_BWD_AGE])
    s._watchdog_hold = bool(si[FK.SI_WD_HOLD])
    if si[FK.SI_HAS_CMD]:
        s._slave_sc = (True, bool(si[FK.SI_MOVING]), float(sf[FK.SF_PA]), int(si[FK.SI_N_ACTIVE]))
    wd = s.watchdog
    wd.last_seq, wd.last_arrival = int(si[FK.SI_WD_LAST_SEQ]), float(sf[FK.SF_WD_LAST_ARRIVAL])
    ks = s._k_slave
    if -(-k_start // ks) * ks < int(si[FK.SI_TICK]) or code == FK.DIVERGED:  # a slave tick ran
        wd.reason = reason_text(int(si[FK.SI_WD_CODE]), float(sf[FK.SF_WD_VALUE]), wd.max_age)
    sl = s.slave
    sl._moving = bool(si[FK.SI_MOVING])
    sl._u_prev = u_prev.copy()
    mk = s.master
    max_age = wd.max_age

    def fb_of(seq: int, r: np.ndarray) -> SlaveFeedback:
        if seq in originals[1]:
            return originals[1][seq]  # type: ignore[return-value]
        code_r = int(r[FK.BW_REASON])
        return SlaveFeedback(
            q=r[FK.BW_Q : FK.BW_Q + 10].copy(),
            T_world_ee=r[FK.BW_T : FK.BW_T + 16].reshape(4, 4).copy(),
            base_moving=bool(r[FK.BW_MOVING]),
            manipulability=float(r[FK.BW_PA]),
            command_age=float(r[FK.BW_CMD_AGE]),
            status=reason_text(code_r, float(r[FK.BW_REASON_VALUE]), max_age),
        )

    def cmd_of(seq: int, r: np.ndarray) -> MasterCommand:
        return originals[0].get(seq) or _cmd_of(r)  # type: ignore[return-value]

    s.forward.from_arrays(FW, cmd_of)
    s.backward.from_arrays(BW, fb_of)
    # the master's last output and the pen it read, if a master tick ran
    km = s._k_master
    k_last = (int(si[FK.SI_TICK]) - 1) // km * km
    if code == FK.DIVERGED:
        k_last = int(si[FK.SI_FAIL_TICK]) // km * km
    if k_last >= k_start:
        t_last = k_last * s._dt
        mk._start = None  # _finish builds it again from the kernel state if a session runs
        cur = s.backward._current
        pen = s.device.read(t_last)
        age = float("inf")
        if pen.clutch and cur is not None:
            age = t_last - cur.t_send
        s._master_out = mk._finish(t_last, int(si[FK.SI_MASTER_CODE]), res, age)
        s._pen = pen
        s.device.write_force(t_last, s._master_out.force)


_DUMMY10 = np.zeros(10)
_DUMMY9 = np.zeros(9)
_DUMMY_WARN = np.zeros(14, dtype=np.int32)[::2]
