"""The closed teleoperation loop in one process (thesis chapters 4-6, DESIGN.md "The loop").

device -> master -> forward channel -> slave -> plant -> backward channel -> master,
at the configured rates, each a whole multiple of the physics step. One physics tick:

1. the plant's state at time t is measured;
2. on a master tick: the device is read, the master uses the newest feedback the
   backward channel has delivered by t, sends its command forward and writes the force;
3. on a slave tick: the slave takes the newest command delivered by t (or holds still
   when the watchdog trips), computes u and sends its state backward;
4. the plant advances one physics step under the held u.

Time is simulated (:class:`~mmteleop.runtime.clock.SimClock`), so a run goes as fast as
the computer allows; live runs use the same pieces with a wall clock.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mmteleop._frozen import maker
from mmteleop.channel import DelayLine, Delivery
from mmteleop.control.master import MasterController, MasterOutput
from mmteleop.control.messages import MasterCommand, SlaveFeedback
from mmteleop.control.slave import SlaveController
from mmteleop.control.slave.controller import _N_ACTIVE
from mmteleop.devices import (
    Device,
    DeviceState,
    ScriptedDevice,
    thesis_input_fixed_base,
    thesis_input_moving_base,
)
from mmteleop.devices.random_input import random_device
from mmteleop.kinematics import MobileManipulator
from mmteleop.model import load_robot
from mmteleop.model.layout import quat_wxyz
from mmteleop.runtime._fused import fused_unsupported, run_fused
from mmteleop.runtime._loop_kernels import LOG_ORDER, ee_pose, log_row
from mmteleop.runtime.config import RunConfig
from mmteleop.runtime.recorder import OFFSETS, Recorder
from mmteleop.runtime.watchdog import Watchdog
from mmteleop.sim import Plant, make_plant

ZERO_TWIST = np.zeros(6)


def make_device(config: RunConfig) -> Device:
    """The device of a headless run (:class:`~mmteleop.runtime.config.DeviceConfig`)."""
    dev = config.device
    if dev.kind == "operator":
        from mmteleop.devices.operator import OPERATORS, SimulatedOperator

        return SimulatedOperator(
            np.asarray(config.scene.target()),
            OPERATORS[dev.operator - 1],
            k1=config.master.k1,
            seed=dev.seed,
        )
    if dev.input == "random":
        return random_device(dev.seed, config.duration)
    inputs: dict[str, Callable[[float], np.ndarray]] = {
        "fixed_base": thesis_input_fixed_base,
        "moving_base": thesis_input_moving_base,
        "still": lambda t: np.zeros(3),
    }
    start = dev.clutch_from
    return ScriptedDevice(inputs[dev.input], clutch=lambda t: t >= start)


@dataclass
class SessionTimings:
    """Wall time [s] spent per part over a run (the cost split of bench_loop)."""

    device: float = 0.0
    master: float = 0.0
    channel: float = 0.0
    slave: float = 0.0
    physics: float = 0.0
    logging: float = 0.0
    total: float = 0.0
    ticks: int = 0

    def as_dict(self) -> dict[str, float]:
        """The split as plain numbers."""
        return {k: float(v) for k, v in self.__dict__.items()}


class Session:
    """One headless teleoperation run, built from a :class:`RunConfig`.

    Args:
        config: The run configuration.
        device: Override the scripted device (e.g. a simulated operator).
        plant: Override the plant built from ``config.plant``.
        profile: Time each part of every step into :attr:`timings` (bench_loop's cost
            split). The timers cost a few microseconds a tick, so by default a step
            times nothing and :attr:`timings` counts only ticks and the total.
        compiled: Let :meth:`run` use the compiled loop (:mod:`mmteleop.runtime._fused`:
            the same numbers, 2-3 times faster) when the parts allow it;
            :attr:`compiled_unsupported` says why not otherwise. False always runs
            :meth:`step` tick by tick.
    """

    def __init__(
        self,
        config: RunConfig,
        device: Device | None = None,
        plant: Plant | None = None,
        profile: bool = False,
        compiled: bool = True,
    ) -> None:
        self.config = config
        self._compiled = bool(compiled)
        model = load_robot(config.robot_model or None)
        self.robot = MobileManipulator(model)
        self.plant = plant or make_plant(config.plant, model)
        self.device = device or make_device(config)
        self.master = MasterController(config.master)
        self.slave = SlaveController(config.slave, robot=self.robot)
        self.forward: DelayLine = DelayLine(config.link.forward())
        self.backward: DelayLine = DelayLine(config.link.backward())
        self.watchdog = Watchdog(config.watchdog.timeout, config.max_command_age())
        self.timings = SessionTimings()
        q0 = np.asarray(config.q0, dtype=float) if config.q0 else model.q_home
        self.plant.reset(q0)
        self.slave.reset(base_moving=False)
        self._preroll_feedback(q0)
        rates = config.rates
        self._k_master = rates.ticks(rates.master_period)
        self._k_slave = rates.ticks(rates.slave_period)
        self._k_log = rates.ticks(rates.log_period)
        self._n_ticks = int(round(config.duration / rates.physics_dt))
        self.recorder = Recorder(self._n_ticks // self._k_log + 1)
        self._u_cmd = np.zeros(9)
        self._twist_applied = ZERO_TWIST
        self._master_out: MasterOutput | None = None
        # (had a step, base_moving, manipulability, active limits) of the last slave step
        self._slave_sc: tuple[bool, bool, float, int] = (False, False, 0.0, 0)
        self._pen: DeviceState | None = None
        self._fwd_age = np.nan
        self._bwd_age = np.nan
        self._watchdog_hold = True
        self.tick = 0
        # devices that watch the robot (a simulated operator) get the delivered feedback
        self._observe = getattr(self.device, "observe", None)
        # Hot-loop shortcuts: bound methods, constants, the ee pose kernel's arguments.
        self._dt = rates.physics_dt
        self._slave_period = rates.slave_period
        self._state = self.plant.state
        self._plant_step = self.plant.step
        self._read = self.device.read
        self._write_force = self.device.write_force
        self._master_step = self.master.step
        self._slave_step = self.slave._step_raw
        self._profile = bool(profile)
        self._fwd_send, self._fwd_receive = self.forward.send, self.forward.receive
        self._bwd_send, self._bwd_receive = self.backward.send, self.backward.receive
        rb = self.robot
        ee = config.slave.ee_frame
        self._fk_args = (
            rb._a, rb._alpha, rb._d, rb._theta, rb._jtype, rb._qidx, rb.frame_row(ee),
            np.ascontiguousarray(rb.R_parent_ee, dtype=float), ee == rb.EE,
        )  # fmt: skip
        self._log_off = np.array([OFFSETS[k] for k in LOG_ORDER], dtype=np.int64)

    def _preroll_feedback(self, q0: np.ndarray) -> None:
        """Send the rest pose at ``q0`` as feedback from before t = 0.

        One message, sent early enough to have arrived by t = 0 whatever the delay, so
        the master can set its start at once (the thesis' robot was running before each
        case began).
        """
        link = self.config.link.backward()
        t_pre = -(link.delay + link.jitter) - self.config.rates.physics_dt
        T = self.robot.fk(q0, self.config.slave.ee_frame)
        pa = self.robot.manipulability(q0, "P_a")
        self.backward.send(
            t_pre, SlaveFeedback(q=q0.copy(), T_world_ee=T, base_moving=False, manipulability=pa)
        )

    @property
    def compiled_unsupported(self) -> str | None:
        """Why :meth:`run` steps tick by tick in Python (None: it runs compiled)."""
        if not self._compiled:
            return "compiled=False"
        return fused_unsupported(self)

    @property
    def n_ticks(self) -> int:
        """Physics steps in the whole run."""
        return self._n_ticks

    def ee_pose(self, q: np.ndarray) -> np.ndarray:
        """World pose (4, 4) of the slave's ee frame at the finite ``q`` (10,) (a new array).

        The same as ``self.robot.fk(q, config.slave.ee_frame)``, in one compiled call.
        """
        return ee_pose(q, *self._fk_args)

    def step(self) -> None:
        """Advance the loop by one physics step."""
        if self._profile:
            self._step_profiled()
            return
        k = self.tick
        t = k * self._dt
        state = self._state()
        T_ee = None

        if k % self._k_master == 0:
            pen = self._read(t)
            fb = self._bwd_receive(t)
            if self._observe is not None:
                self._observe(t, fb)
            out = self._master_step(t, pen, fb)
            self._fwd_send(t, out.command)
            self._write_force(t, out.force)
            self._master_out = out
            self._pen = pen
            self._bwd_age = fb.age if fb is not None else np.nan

        if k % self._k_slave == 0:
            d = self._fwd_receive(t)
            T_ee, feedback = self._slave_tick(t, d, state.q)
            self._bwd_send(t, feedback)

        if k % self._k_log == 0:
            self._log(t, state, T_ee)

        self._plant_step(self._u_cmd)
        self.timings.ticks += 1
        self.tick = k + 1

    def _slave_tick(self, t: float, d: Delivery | None, q: np.ndarray) -> tuple[np.ndarray, SlaveFeedback]:
        """Watchdog, slave step and feedback of one slave period (shared by both steps).

        Returns the ee pose (4, 4) computed once for the feedback and the log, and the
        feedback message to send.
        """
        wd = self.watchdog
        if d is not None:
            ok = wd.check(t, d.message.seq, d.age)
            self._fwd_age = d.age
        else:
            ok = wd.check(t, None, np.inf)
        twist = ZERO_TWIST
        if ok:  # ok implies a delivery
            cmd_msg: MasterCommand = d.message.payload  # type: ignore[union-attr]
            if cmd_msg.clutch:
                twist = cmd_msg.twist_ee
        self._watchdog_hold = not ok
        self._twist_applied = twist
        u, moving, pa, mask = self._slave_step(q, twist, self._slave_period)
        self._u_cmd = u
        self._slave_sc = (True, bool(moving), float(pa), _N_ACTIVE[mask])
        T_ee = ee_pose(q, *self._fk_args)
        return T_ee, _feedback(q, T_ee, moving, pa, self._fwd_age, "ok" if ok else wd.reason)

    def _step_profiled(self) -> None:
        """:meth:`step` with each part timed into :attr:`timings`."""
        k = self.tick
        t = k * self._dt
        clock = time.perf_counter
        tm = self.timings
        state = self._state()
        T_ee = None

        if k % self._k_master == 0:
            t0 = clock()
            pen = self._read(t)
            t1 = clock()
            fb = self._bwd_receive(t)
            if self._observe is not None:
                self._observe(t, fb)
            t2 = clock()
            out = self._master_step(t, pen, fb)
            t3 = clock()
            self._fwd_send(t, out.command)
            t4 = clock()
            self._write_force(t, out.force)
            t5 = clock()
            tm.device += (t1 - t0) + (t5 - t4)
            tm.channel += (t2 - t1) + (t4 - t3)
            tm.master += t3 - t2
            self._master_out = out
            self._pen = pen
            self._bwd_age = fb.age if fb is not None else np.nan

        if k % self._k_slave == 0:
            t0 = clock()
            d = self._fwd_receive(t)
            t1 = clock()
            T_ee, feedback = self._slave_tick(t, d, state.q)
            t2 = clock()
            self._bwd_send(t, feedback)
            t3 = clock()
            tm.channel += (t1 - t0) + (t3 - t2)
            tm.slave += t2 - t1

        if k % self._k_log == 0:
            t0 = clock()
            self._log(t, state, T_ee)
            tm.logging += clock() - t0

        t0 = clock()
        self._plant_step(self._u_cmd)
        tm.physics += clock() - t0
        tm.ticks += 1
        self.tick = k + 1

    def run(
        self,
        progress: Callable[[int, int], None] | None = None,
        should_stop: Callable[[], bool] | None = None,
    ) -> Recorder:
        """Run to the configured duration (or until ``should_stop()``); returns the data.

        A device that reports it is done (a simulated operator's ``log.done_time``) ends
        the run ``device.end_after_done`` seconds of run time later: a run time, so a
        saved configuration run again stops alike.

        Args:
            progress: Called as ``progress(done_ticks, total_ticks)`` every 1000 ticks.
            should_stop: Polled every 1000 ticks; True ends the run early (data kept).
        """
        log = getattr(self.device, "log", None)
        if log is not None and hasattr(log, "done_time"):
            asked, hold, dt = should_stop, self.config.device.end_after_done, self.config.rates.physics_dt

            def should_stop() -> bool:
                if asked is not None and asked():
                    return True
                done = log.done_time
                return done is not None and self.tick * dt >= done + hold

        t_start = time.perf_counter()
        if self.tick < self._n_ticks and self.compiled_unsupported is None:
            try:
                run_fused(self, progress, should_stop)
            finally:
                self.timings.total += time.perf_counter() - t_start
            return self.recorder
        while self.tick < self._n_ticks:
            self.step()
            if self.tick % 1000 == 0:
                if progress is not None:
                    progress(self.tick, self._n_ticks)
                if should_stop is not None and should_stop():
                    break
        self.timings.total += time.perf_counter() - t_start
        return self.recorder

    def _log(self, t: float, state, T_ee: np.ndarray | None = None) -> None:  # type: ignore[no-untyped-def]
        r = self.recorder
        i = r.row()
        if T_ee is None:  # no slave tick now: the pose of this tick's state
            T_ee = ee_pose(state.q, *self._fk_args)
        out, pen = self._master_out, self._pen
        sq, su = state.q, state.u
        # (the checks of _is_f64 written out: this runs every logged tick)
        if not (
            type(sq) is _NDARRAY
            and sq.dtype == _F64
            and sq.shape == (10,)
            and type(su) is _NDARRAY
            and su.dtype == _F64
            and su.shape == (9,)
            and (pen is None or (_is_f64(pen.position, (3,)) and _is_f64(pen.rotation, (3, 3))))
        ):
            # unusual inputs (a custom plant or device): numpy assignment, its own errors
            self._log_numpy(i, t, state, T_ee)
            return
        if out is not None:
            c = out.command
            m = (True, c.twist_ee, out.force, out.desired_change, out.measured_change, out.error,
                 bool(c.clutch), out.status.startswith("hold"))  # fmt: skip
        else:
            m = (False, ZERO_TWIST, _Z3, _Z3, _Z3, _Z3, False, False)
        pp = (True, pen.position, pen.rotation) if pen is not None else (False, _Z3, _EYE3)
        sc = self._slave_sc
        log_row(  # type: ignore[call-arg]
            r.buffer, i, self._log_off, float(t), sq, self._u_cmd, su,
            self._twist_applied, T_ee, *m, *pp, *sc,
            float(self._fwd_age), float(self._bwd_age), bool(self._watchdog_hold),
        )  # fmt: skip
        r.commit()

    def _log_numpy(self, i: int, t: float, state, T: np.ndarray) -> None:  # type: ignore[no-untyped-def]
        """Write the row of :meth:`_log` column by column (any array-likes numpy takes)."""
        r = self.recorder
        d = r.data
        d["t"][i, 0] = t
        d["q"][i] = state.q
        d["u_cmd"][i] = self._u_cmd
        d["u_meas"][i] = state.u
        d["twist_slave"][i] = self._twist_applied
        out = self._master_out
        if out is not None:
            d["twist_master"][i] = out.command.twist_ee
            d["force"][i] = out.force
            d["desired_change"][i] = out.desired_change
            d["measured_change"][i] = out.measured_change
            d["error"][i] = out.error
            d["clutch"][i, 0] = float(out.command.clutch)
            d["master_hold"][i, 0] = float(out.status.startswith("hold"))
        pen = self._pen
        if pen is not None:
            d["pen_pos"][i] = pen.position
            d["pen_quat"][i] = quat_wxyz(pen.rotation)
        d["ee_pos"][i] = T[:3, 3]
        d["ee_quat"][i] = quat_wxyz(T)
        has, moving, pa, n_active = self._slave_sc
        if has:
            d["base_moving"][i, 0] = float(moving)
            d["manipulability"][i, 0] = pa
            d["active_limits"][i, 0] = n_active
        d["fwd_age"][i, 0] = self._fwd_age
        d["bwd_age"][i, 0] = self._bwd_age
        d["watchdog"][i, 0] = float(self._watchdog_hold)
        r.commit()


def _is_f64(x: object, shape: tuple[int, ...]) -> bool:
    """Tell whether ``x`` is a float64 ndarray of ``shape`` (what the log kernel reads)."""
    return type(x) is np.ndarray and x.dtype == np.float64 and x.shape == shape


_NDARRAY, _F64 = np.ndarray, np.dtype(np.float64)
_Z3 = np.zeros(3)
_EYE3 = np.eye(3)
_feedback = maker(SlaveFeedback)


def run_session(config: RunConfig, **kwargs) -> tuple[Session, dict[str, np.ndarray]]:  # type: ignore[no-untyped-def]
    """Build and run a :class:`Session`; returns it and its time series."""
    s = Session(config, device=kwargs.pop("device", None), plant=kwargs.pop("plant", None))
    rec = s.run(**kwargs)
    return s, rec.arrays()
