"""The closed teleoperation loop in one process (thesis chapters 4-6, DESIGN.md "The loop").

device -> master -> forward channel -> slave -> plant -> backward channel -> master,
at the configured rates, each a whole multiple of the physics step. The tick order is
:func:`mmteleop.runtime.tick.run_ticks` (its module docstring lists it); a
:class:`Session` owns the parts and runs that one compiled call, for a stretch of ticks
in :meth:`Session.run` and for one in :meth:`Session.step`.

Parts compiled code cannot run (a device other than the scripted one, a device that
watches the robot, a custom plant) are served by one Python path around the same call:
before a tick Python reads the device into the loop's pen arrays (and a custom plant's
state into its q and u); after it, the device observes the feedback the master used and
gets its force, and the custom plant is stepped.

Time is simulated (t = k dt), so a run goes as fast as the computer allows; live runs
use the same ticks with a wall clock (:mod:`mmteleop.runtime.live_slave`).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from mmteleop.channel import DelayLine
from mmteleop.channel._line_kernel import capacity
from mmteleop.channel.delay_line import check_delay
from mmteleop.control import _master_kernel as MK
from mmteleop.control import passivity
from mmteleop.control.master import MasterController, MasterOutput
from mmteleop.control.messages import SlaveFeedback
from mmteleop.control.predictor import PredictorState, new_predictor, prediction
from mmteleop.control.slave import SlaveController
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
from mmteleop.runtime import tick as TK
from mmteleop.runtime.config import RunConfig
from mmteleop.runtime.recorder import LOG_OFFSETS, Recorder
from mmteleop.runtime.watchdog import Watchdog
from mmteleop.sim import (
    KinematicPlant,
    MujocoPlant,
    Plant,
    PlantDivergedError,
    _kernels,
    _mj_native,
    make_plant,
)

#: Ticks per compiled call of :meth:`Session.run` (its progress and stop callbacks run
#: in between).
STRETCH = 1000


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


def make_predictor(config: RunConfig, robot: MobileManipulator) -> PredictorState:
    """The predictive display's shadow of the slave for ``config`` (off: period 0).

    Its history reaches back over the longest round trip the link's delays allow.
    """
    link = config.link
    steps_max = max((d for _, d in link.delay_steps), default=0.0) + link.channel.jitter
    return new_predictor(
        SlaveController(config.slave, robot=robot).state,
        config.master.predict_period,
        link.forward().max_delay + link.backward().max_delay + 2 * steps_max + 1.0,
    )


class Session:
    """One headless teleoperation run, built from a :class:`RunConfig`.

    Args:
        config: The run configuration.
        device: Override the scripted device (e.g. a simulated operator).
        plant: Override the plant built from ``config.plant``.
    """

    def __init__(self, config: RunConfig, device: Device | None = None, plant: Plant | None = None) -> None:
        self.config = config
        model = load_robot(config.robot_model or None)
        self.robot = MobileManipulator(model)
        self.plant = plant or make_plant(config.plant, model)
        self.device = device or make_device(config)
        self.master = MasterController(config.master)
        self.slave = SlaveController(config.slave, robot=self.robot)
        self.forward: DelayLine = DelayLine(config.link.forward(), TK.COMMAND_ROWS)
        self.backward: DelayLine = DelayLine(config.link.backward(), TK.FEEDBACK_ROWS)
        self.watchdog = Watchdog(config.watchdog.timeout, config.max_command_age())
        q0 = np.asarray(config.q0, dtype=float) if config.q0 else model.q_home
        self.plant.reset(q0)
        self.slave.reset(base_moving=False)
        self._preroll_feedback(q0)
        #: The predictive display's shadow of the slave (master side; off: period 0).
        self.predictor = make_predictor(config, self.robot)
        self._delay_steps = list(config.link.delay_steps)
        rates = config.rates
        self._dt = rates.physics_dt
        self._k_master = rates.ticks(rates.master_period)
        self._k_log = rates.ticks(rates.log_period)
        k_slave = rates.ticks(rates.slave_period)
        self._k_between = max(self._k_master, k_slave)
        self._n_ticks = int(round(config.duration / rates.physics_dt))
        self.recorder = Recorder(self._n_ticks // self._k_log + 1)
        #: The loop's own arrays (:class:`~mmteleop.runtime.tick.LoopState`).
        self.loop = TK.new_loop_state(self._dt, rates.slave_period, self._k_master, k_slave, self._k_log)
        #: The passivity layer's (master side, slave side) states (docs/delay.md).
        mode = config.link.passivity
        self.passivity = (passivity.new_state(mode, rates.master_period),
                          passivity.new_state(mode, rates.slave_period))  # fmt: skip
        self.tick = 0
        self._pose = self.robot.pose_args(config.slave.ee_frame)
        self._observe = getattr(self.device, "observe", None)
        self._pen1 = (np.zeros((1, 3)), np.zeros((1, 3, 3)), np.zeros(1, dtype=np.int64))
        stock = type(self.plant) is KinematicPlant or (
            type(self.plant) is MujocoPlant and _mj_native.AVAILABLE
        )
        self._plant_arrays = None if stock else _EXTERNAL
        self._kernel: Callable[..., int] | None = None  # run_ticks for these parts' types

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
        """Why Python serves a part between ticks (None: whole stretches run compiled)."""
        if type(self.device) is not ScriptedDevice or self._observe is not None:
            return f"device {type(self.device).__name__} is read in Python every master tick"
        if self._plant_arrays is not None:
            return f"plant {type(self.plant).__name__} is stepped in Python every tick"
        return None

    @property
    def n_ticks(self) -> int:
        """Physics steps in the whole run."""
        return self._n_ticks

    @property
    def master_output(self) -> MasterOutput | None:
        """What the master's last step produced (``None`` before its first)."""
        L = self.loop
        if not L.si[TK.SI_HAS_MASTER]:
            return None
        return self.master.output(int(L.si[TK.SI_MASTER_CODE]), float(L.sf[TK.SF_MASTER_AGE]))

    @property
    def prediction(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The predictor's last sample: ``(q now (10,), ee now (3,), ee at arrival (3,))``.

        World frame [m]; ``None`` while it is off or has not started.
        """
        return prediction(self.predictor)

    def retune(
        self,
        *,
        k3: float | None = None,
        k4: float | None = None,
        frame: str | None = None,
        delay: float | None = None,
        jitter: float | None = None,
    ) -> None:
        """Change master gains, frame or link delay while running (from the next tick on).

        The gains and frame go to :meth:`MasterController.set_gains`. A delay or jitter
        [s] goes to the lines the configuration delays (:meth:`DelayLine.set_delay`): the
        backward line, and the forward one too in ``link.mode = "both"``; a derived
        watchdog ``max_age`` follows the forward line's.

        Raises:
            InvalidInputError: A bad value (checked before anything changes).
        """
        check_delay("delay", delay)
        check_delay("jitter", jitter)
        self.master.set_gains(k3=k3, k4=k4, frame=frame)
        if delay is None and jitter is None:
            return
        lines = [self.backward, self.forward] if self.config.link.mode == "both" else [self.backward]
        for line in lines:
            line.set_delay(line.config.delay if delay is None else delay, jitter)
        if self.config.watchdog.max_age is None:
            fwd = self.forward.config
            self.watchdog.max_age = fwd.delay + fwd.jitter + self.watchdog.timeout

    def step(self) -> None:
        """Advance the loop by one physics step."""
        self._advance(self.tick + 1)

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
            asked, hold, dt = should_stop, self.config.device.end_after_done, self._dt

            def should_stop() -> bool:
                if asked is not None and asked():
                    return True
                done = log.done_time
                return done is not None and self.tick * dt >= done + hold

        n = self._n_ticks
        while self.tick < n:
            self._advance(min(n, (self.tick // STRETCH + 1) * STRETCH))
            if self.tick % 1000 == 0:
                if progress is not None:
                    progress(self.tick, n)
                if should_stop is not None and should_stop():
                    break
        return self.recorder

    def _advance(self, k_end: int) -> None:
        """Run the ticks up to ``k_end`` (exclusive), retuning at ``link.delay_steps``."""
        while self._delay_steps and self.tick < k_end:
            t_step, delay = self._delay_steps[0]
            k_step = max(int(round(t_step / self._dt)), self.tick)
            if k_step > self.tick:
                self._advance_to(min(k_end, k_step))
                continue
            self._delay_steps.pop(0)
            self.retune(delay=delay)
        if self.tick < k_end:
            self._advance_to(k_end)

    def _advance_to(self, k_end: int) -> None:
        """Run the ticks up to ``k_end`` (exclusive).

        All parts compiled: one call for the stretch. Otherwise (and for a single tick,
        where the device is read) tick by tick, the Python parts around each call.
        """
        dt, km = self._dt, self._k_master
        if self.compiled_unsupported is None and k_end - self.tick > 1:
            device: ScriptedDevice = self.device  # type: ignore[assignment]
            ks = np.arange(-(-self.tick // km) * km, k_end, km)
            p, R, clutch = device.samples(ks * dt)
            self._run(k_end, (p, R, np.where(clutch != 0, MK.F_CLUTCH, 0)))
            if ks.size:  # the scripted device keeps only the last force
                device.write_force(float(ks[-1] * dt), self._force())
            return
        L, plant, pen, external = self.loop, self.plant, self._pen1, self._plant_arrays is not None
        for k in range(self.tick, k_end):
            t = k * dt
            master = k % km == 0
            if master:
                _pen_into(self.device.read(t), pen)
            if external:
                st = plant.state()
                L.q[:], L.u[:] = st.q, st.u
            self._run(k + 1, pen)
            if master:
                if self._observe is not None:
                    self._observe(t, self.backward.in_use(t))
                self.device.write_force(t, self._force())
            if external:
                plant.step(L.u_cmd.copy())

    def _run(self, k_end: int, pen: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
        """One compiled call of ticks ``tick .. k_end - 1``."""
        k0, L, rec = self.tick, self.loop, self.recorder
        for line in (self.forward, self.backward):
            line.reserve(capacity(line.config.max_delay, self._dt, self._k_between))
            line.ensure_uniforms(5 * (k_end - k0) + 16)
        rec.reserve((k_end - k0) // self._k_log + 1)
        L.si[TK.SI_LOG_ROW] = rec.n
        args = (k0, k_end, pen, self.master.state, self.slave.state, self.watchdog.state, self._pose,
                self._plant_arrays or self.plant.arrays, self.forward.state, self.backward.state,  # type: ignore[attr-defined]
                (rec.buffer, LOG_OFFSETS), L, self.predictor, self.passivity)  # fmt: skip
        if self._kernel is None:
            self._kernel = TK.compiled_entry(TK.run_ticks, *args)
        code = self._kernel(*args)
        self.tick, rec.n = int(L.si[TK.SI_TICK]), int(L.si[TK.SI_LOG_ROW])
        if code == TK.DIVERGED:
            raise PlantDivergedError(self.plant.time, "MuJoCo reported a bad acceleration (BADQACC)")
        if code == TK.SLAVE_INPUT:  # the slave's own checks name the bad entry
            self.slave.step(L.q, np.zeros(6), self.config.rates.slave_period)
        if code != TK.DONE:
            raise RuntimeError(f"loop stopped at tick {int(L.si[TK.SI_FAIL_TICK])} (code {code})")

    def _force(self) -> np.ndarray:
        res = self.master.state.res
        return res[MK.O_FORCE : MK.O_FORCE + 3].copy()


def _pen_into(pen: DeviceState, arrays: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
    """A device sample into the loop's one-row pen arrays (a wrong shape as the master's flag)."""
    p = np.asarray(pen.position, dtype=float)
    R = np.asarray(pen.rotation, dtype=float)
    flags = MK.F_CLUTCH if pen.clutch else 0
    if p.shape == (3,):
        arrays[0][0] = p
    else:
        flags |= MK.F_POSITION_SHAPE
    if R.shape == (3, 3):
        arrays[1][0] = R
    else:
        flags |= MK.F_ROTATION_SHAPE
    arrays[2][0] = flags


# the PlantArrays of a plant that Python steps
_EXTERNAL = _kernels.kinematic_arrays(
    np.zeros(9),
    np.zeros((9, 9)),
    np.zeros(6),
    np.zeros(10),
    np.zeros(10),
    np.zeros(9),
    np.zeros(1, dtype=np.int64),
)._replace(kind=_kernels.PLANT_EXTERNAL)


def run_session(config: RunConfig, **kwargs) -> tuple[Session, dict[str, np.ndarray]]:  # type: ignore[no-untyped-def]
    """Build and run a :class:`Session`; returns it and its time series."""
    s = Session(config, device=kwargs.pop("device", None), plant=kwargs.pop("plant", None))
    rec = s.run(**kwargs)
    return s, rec.arrays()
