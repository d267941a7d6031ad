"""The operator side of a live run: device + master controller behind a Zenoh link.

One :class:`MasterProcess` reads a master device, runs the
:class:`~mmteleop.control.master.MasterController` (clutch, desired twist (4.13)-(4.15),
force (4.17)-(4.18)) on the newest :class:`~mmteleop.control.messages.SlaveFeedback` the
:class:`~mmteleop.channel.zenoh.MasterLink` has delivered, sends the command and
writes the force to the device, every ``rates.master_period`` in real time. One tick at
clock time ``t``:

1. the device is read (at device time ``t - t_start``: a scripted device plays from 0);
2. the newest feedback is taken (its ``T_world_ee`` is the delayed pose of (4.13));
3. the master steps and the command is sent;
4. the force is written: every tick, so that a device whose servo runs at the same rate
   (the Phantom Omni's 1 kHz) gets a fresh force every servo cycle.

Around 3's step, with ``link.passivity`` on or ``master.predict_period > 0``: the
compiled parts of the headless master tick around its step,
:func:`mmteleop.runtime.tick.master_before_step` (the predictor re-anchors; under
``master.loop_pose = "predicted"`` the step acts on its pose at arrival, as headless) and
:func:`mmteleop.runtime.tick.master_outputs` (the passivity layer's master port: the
anchor, the master's ``IN``, the damper on the command, docs/delay.md; the command row
the command is sent from; the predictor's step, :attr:`MasterProcess.prediction`, drawn
by the page's ghost).

Devices (:func:`open_device`): ``"scripted"`` plays the run configuration's
``[device]`` input (the thesis' predefined inputs; a simulated operator), ``"omni"`` the
Phantom Omni through OpenHaptics (its master period must be the servo's 1 ms). Whatever
else a run needs each tick (a simulated operator watching the robot, the browser page of
:mod:`mmteleop.web`) the command line composes in as :data:`MasterHook` functions, so
this module knows no device beyond the :class:`~mmteleop.devices.Device` protocol.

Connecting: the master asks the slave for the robot; if another master holds it the
slave refuses and :class:`~mmteleop.channel.zenoh.MasterRefusedError` says who.
Stopping (Ctrl-C, SIGTERM or ``duration``): one last command with the clutch released,
zero force, the device closed, then ``Bye`` (the slave frees the robot at once and its
watchdog stops the robot).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mmteleop._frozen import maker
from mmteleop.channel.message import Delivery
from mmteleop.channel.zenoh import MasterLink, ZenohLinkConfig
from mmteleop.control import _master_kernel as MK
from mmteleop.control import passivity as PV
from mmteleop.control.master import STATUS_OK, MasterController, MasterOutput
from mmteleop.control.messages import MasterCommand, SlaveFeedback
from mmteleop.control.pen import DeviceState
from mmteleop.control.predictor import prediction, predictor_sample
from mmteleop.devices import Device
from mmteleop.errors import ConfigError
from mmteleop.runtime.clock import WallClock
from mmteleop.runtime.config import RunConfig
from mmteleop.runtime.events import Console
from mmteleop.runtime.realtime import FixedRateLoop, StopFlag, received_stats, write_stats
from mmteleop.runtime.rt_sched import RealtimeOptions, ThreadReport, loop_thread
from mmteleop.runtime.tick import (
    BW_T,
    BW_WIDTH,
    FEEDBACK_ROWS,
    FW_ANCHOR,
    FW_WIDTH,
    compiled_entry,
    master_before_step,
    master_outputs,
)

#: The devices :func:`open_device` opens (the command line adds ``"web"``, the page).
DEVICE_KINDS: tuple[str, ...] = ("omni", "scripted")

#: Margin [s] on top of a round trip before feedback counts as sent after a command arrived.
DRAIN_MARGIN = 0.02
#: The Phantom Omni's servo period [s] (OpenHaptics runs its scheduler at 1 kHz).
OMNI_SERVO_PERIOD = 0.001
MSG_OMNI_PERIOD = (
    "must be the Phantom Omni's servo period {servo} s with --device omni (the force is "
    "written every servo cycle), got {value} s"
)
MSG_DEVICE = "expected one of {kinds}, got {value!r}"


def open_device(kind: str, config: RunConfig) -> Device:
    """Open the master device that ``kind`` names.

    Args:
        kind: ``"scripted"`` (``config.device``) or ``"omni"``.
        config: The run configuration.

    Raises:
        ConfigError: An unknown kind, or ``omni`` with a master period other than 1 ms.
        DeviceUnavailableError: The Omni's library is missing (one line that says what to
            use instead).
    """
    if kind == "scripted":
        from mmteleop.runtime.session import make_device

        return make_device(config)
    if kind == "omni":
        period = config.rates.master_period
        if abs(period - OMNI_SERVO_PERIOD) > 1e-12:
            raise ConfigError(
                "rates.master_period",
                MSG_OMNI_PERIOD.format(servo=OMNI_SERVO_PERIOD, value=period),
            )
        from mmteleop.devices import PhantomOmni

        return PhantomOmni(max_force=config.master.max_force)
    raise ConfigError("--device", MSG_DEVICE.format(kinds=list(DEVICE_KINDS), value=kind))


#: Run after every tick of a :class:`MasterProcess`: ``hook(k, t, feedback, output,
#: process)`` with the tick's number, clock time [s], the feedback it used and the master's
#: output; it may change the running controller (``process.master``) for the next tick.
MasterHook = Callable[[int, float, "Delivery[SlaveFeedback] | None", MasterOutput, "MasterProcess"], None]


def feedback_observer(observe: Callable[[float, Delivery[SlaveFeedback] | None], None]) -> MasterHook:
    """A hook that hands every tick's feedback to ``observe(device time, feedback)``.

    For a device that watches the robot (a simulated operator aims by what it sees): it
    sees the feedback before its next read, as in the headless session.
    """
    return lambda k, t, feedback, output, process: observe(t - process.t_device0, feedback)


@dataclass(frozen=True)
class MasterOptions:
    """How a live master runs (the control options are in the :class:`RunConfig`).

    Attributes:
        duration: Stop after this long [s] of wall time; ``None``: until Ctrl-C/SIGTERM.
        stats_path: Write the final statistics (JSON) here; empty for none.
        linger: Longest wait [s] between the last command and ``Bye`` for feedback that
            shows the slave has read it.
        ready_path: Create this file once this master holds the robot; empty for none.
        realtime: Real-time scheduling of the loop thread (:mod:`.rt_sched`); ``None``: none.
    """

    duration: float | None = None
    stats_path: str = ""
    linger: float = 2.0
    ready_path: str = ""
    realtime: RealtimeOptions | None = None


class MasterProcess:
    """Device + :class:`MasterController` + :class:`MasterLink`, in real time.

    Args:
        config: The run configuration (master gains, rates, the backward path's delay).
        link: The Zenoh endpoint (see :func:`~mmteleop.runtime.realtime.live_link_config`).
        device: The master device (closed by :meth:`run`).
        options: Duration and output.
        hooks: Called after every tick, in order (:data:`MasterHook`).

    Raises:
        ConfigError: A bad configuration.
    """

    def __init__(
        self,
        config: RunConfig,
        link: ZenohLinkConfig,
        device: Device,
        options: MasterOptions | None = None,
        hooks: Sequence[MasterHook] = (),
    ) -> None:
        self.config = config
        self.options = options or MasterOptions()
        self.device = device
        self.master = MasterController(config.master)
        self.period = config.rates.master_period
        self.clock = WallClock()
        self.link_config = link
        self.events = Console("master", self.clock.now)
        self.link = MasterLink(link, clock=self.clock.now, events=self.events)
        self.loop = FixedRateLoop(self.period, self.clock)
        self.stop = StopFlag()
        self.hooks = tuple(hooks)
        self.t_device0 = 0.0  # clock time [s] at which the device's time is 0 (set at start)
        self.force_writes = 0
        self.clutch_ticks = 0
        self.hold_ticks = 0
        self.feedback_ticks = 0
        self.last_status = ""
        self.thread = ThreadReport(tid=0)  # what the loop thread went through (set by run)
        #: The passivity layer's master side (docs/delay.md; ``link.passivity``).
        self.passivity = PV.new_state(config.link.passivity, self.period)
        self._outputs: Any = None  # master_outputs, resolved for its arguments (None: not run)
        if config.link.passivity != "off" or config.master.predict_period > 0:
            self._init_outputs(config)

    def _init_outputs(self, config: RunConfig) -> None:
        """The arrays of the compiled parts of the master tick around its step (runtime/tick.py)."""
        from mmteleop.kinematics import MobileManipulator
        from mmteleop.model import load_robot
        from mmteleop.runtime.session import make_predictor

        robot = MobileManipulator(load_robot(config.robot_model or None))
        #: The predictive display's shadow of the slave (period 0: off).
        self.predictor = make_predictor(config, robot)
        self._fb_row, self._cmd_row = np.zeros(BW_WIDTH), np.zeros(FW_WIDTH)
        self._T = self._fb_row[BW_T : BW_T + 16].reshape(4, 4)  # a view: the row's pose
        self._T[:] = np.eye(4)
        self._pose = robot.pose_args(config.slave.ee_frame)
        self._Tl = np.eye(4)  # the predictor's pose at arrival (master.loop_pose = "predicted")
        st = self.master.state
        self._before = compiled_entry(master_before_step, 0.0, 0, self._fb_row, False, 0.0, st, self._Tl,
                                      self.predictor, self._pose)  # fmt: skip
        self._outputs = compiled_entry(master_outputs, 0.0, False, self._T, st, self._fb_row, self._cmd_row,
                                       self.passivity, self.predictor, self._pose, False)  # fmt: skip
        self._sample = compiled_entry(predictor_sample, 0.0, self.predictor)
        self._t_last = 0.0  # clock time [s] of the last tick

    @property
    def prediction(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The predictor at the last tick: ``(q now (10,), ee now (3,), ee at arrival (3,))``.

        World frame [m]; ``None`` while it is off or has not started. Sampled when read
        (the page reads it at its own rate), as the headless log samples it.
        """
        if self._outputs is None:
            return None
        self._sample(self._t_last, self.predictor)
        return prediction(self.predictor)

    def _step(self, t: float, pen: DeviceState, fb: Delivery[SlaveFeedback] | None) -> MasterOutput:
        """The master's step in :func:`~mmteleop.runtime.tick.master_tick`'s order; the output as sent.

        Between :func:`~mmteleop.runtime.tick.master_before_step` and
        :func:`~mmteleop.runtime.tick.master_outputs` when either part is on.
        """
        if self._outputs is None:
            return self.master.step(t, pen, fb)
        t_fb = math.nan
        if fb is not None:
            FEEDBACK_ROWS.encode(fb.message.payload, self._fb_row)
            t_fb = t - fb.age
        self._t_last = t
        st = self.master.state
        has = MK.F_HAS_FEEDBACK if fb is not None and pen.clutch else 0
        due, flags = self._before(t, has, self._fb_row, fb is not None, t_fb, st, self._Tl, self.predictor,
                                  self._pose)  # fmt: skip
        out = self.master.step(t, pen, fb, self._Tl if flags & MK.F_LOOP_POSE else None)
        self._outputs(t, out.status == STATUS_OK, self._T, st, self._fb_row, self._cmd_row, self.passivity,
                      self.predictor, self._pose, due)  # fmt: skip
        if self.passivity[PV.X_MODE] == PV.OFF:  # the command is the step's own
            return out
        row, c = self._cmd_row, out.command
        command = _command(row[0:6].copy(), c.clutch, c.session, row[FW_ANCHOR:].copy())
        return _output(**(vars(out) | {"command": command}))

    def tick(self, k: int, t: float) -> None:
        """One master period at clock time ``t`` [s] (deadline ``k``)."""
        t_dev = t - self.t_device0
        pen = self.device.read(t_dev)
        fb = self.link.receive(t)
        out = self._step(t, pen, fb)
        self.link.send(t, out.command)
        self.device.write_force(t_dev, out.force)
        self.force_writes += 1
        if fb is not None:
            self.feedback_ticks += 1
        if out.command.clutch:
            self.clutch_ticks += 1
        self.last_status = out.status
        if out.status.startswith("hold"):
            self.hold_ticks += 1
        for hook in self.hooks:
            hook(k, t, fb, out, self)

    def run(self) -> dict[str, Any]:
        """Connect, run until stopped, release the robot; returns the statistics.

        Raises:
            MasterRefusedError: Another master holds the robot.
            TransportError: No slave answered, or the clocks did not synchronise.
        """
        try:
            with self.stop.installed():
                self.link.connect()
                if self.options.ready_path:
                    Path(self.options.ready_path).touch()
                # the last command too: it must follow the loop's at once (watchdog)
                with loop_thread(self.options.realtime) as self.thread:
                    self._warm_up()  # in here: nothing between its last receive and the loop
                    self.t_device0 = self.clock.now()
                    until = self.t_device0 + self.options.duration if self.options.duration else None
                    self.loop.run(self.tick, self.stop, until)
                    # Leave the robot still: clutch released, then Bye (in close()).
                    t_last = self.clock.now()
                    self.link.send(t_last, MasterCommand(np.zeros(6), clutch=False))
                    self.device.write_force(t_last - self.t_device0, np.zeros(3))
                self._drain(t_last)
        finally:
            self.device.close()
            self.link.close()
        stats = self.statistics()
        write_stats(self.options.stats_path, stats)
        return stats

    def _warm_up(self) -> None:
        """Run the parts of a tick once before the clock does, for their first calls' sake.

        A first call loads numba's compiled kernels from its cache (the device's sample,
        the master step, the link's intake and delay line): measured 0.3-1.1 s in the
        first tick of a loaded machine (12 ms for the first feedback's receive alone),
        a second and more of deadlines skipped at the start. Reading the device and the
        link takes nothing from them (the loop's first tick reads again); the master
        steps a controller of its own, so the running one keeps its state. The first
        send and force write stay in the loop: they would send a command and drive the
        device (and cost well under a millisecond).
        """
        pen = self.device.read(0.0)
        # the first feedback too (its intake and delay line), if it comes within a second
        deadline = self.clock.now() + 1.0
        while (fb := self.link.receive(t := self.clock.now())) is None and t < deadline:
            time.sleep(0.001)
        MasterController(self.config.master).step(t, pen, fb)
        # what came in meanwhile: a backlog of feedback made the first tick's receive 10 ms
        self.link.receive(self.clock.now())

    def _drain(self, t_last: float) -> None:
        """Wait until the slave has read the last command, before ``Bye`` frees the robot.

        The slave reads commands once per period but handles ``Bye`` at once, so commands
        still in its inbox would be dropped as from a master that no longer holds the
        robot. Feedback the slave sent at a (local) time later than ``t_last`` plus a
        round trip and a margin comes from a tick that had the last command already.
        """
        sync = self.link.clock_sync
        margin = DRAIN_MARGIN + (sync.rtt if math.isfinite(sync.rtt) else 0.0)
        deadline = t_last + self.options.linger
        while (now := self.clock.now()) < deadline:
            d = self.link.receive(now)
            if d is not None and now - d.age > t_last + margin:
                return
            time.sleep(0.001)

    def statistics(self) -> dict[str, Any]:
        """Return the counts of the loop and of both channels as this process saw them."""
        s, (n_notices, notices) = self.link.stats, self.link.notices
        return {
            "role": "master",
            "robot": self.link_config.robot,
            "endpoint": self.link_config.endpoint,
            "session": f"{self.link.session:#018x}",
            "device": type(self.device).__name__,
            "loop": self.loop.stats().as_dict(),
            "loop_thread": self.thread.as_dict(),
            "commands": {"sent": s.sent},
            "feedback": received_stats(s),
            "force_writes": self.force_writes,
            "clutch_ticks": self.clutch_ticks,
            "hold_ticks": self.hold_ticks,
            "feedback_ticks": self.feedback_ticks,
            "slave_notices": {"count": n_notices, "last": notices},  # what the slave told us
            "passivity": PV.ledger(self.passivity),
            "events": dict(self.events.counts),
            "stop": {"reason": self.stop.signal or "duration"},
            "clock_epoch_monotonic": time.monotonic() - self.clock.now(),
        }


_command, _output = maker(MasterCommand), maker(MasterOutput)


def run_master(
    config: RunConfig,
    link: ZenohLinkConfig,
    device: Device,
    options: MasterOptions,
    hooks: Sequence[MasterHook] = (),
) -> dict[str, Any]:
    """Build and run a :class:`MasterProcess`; print a summary line to stderr."""
    proc = MasterProcess(config, link, device, options, hooks)
    print(
        f"master: {type(device).__name__} at {1.0 / proc.period:g} Hz, connecting to robot "
        f"'{link.robot}' on {link.endpoint}; Ctrl-C releases the robot and exits",
        file=sys.stderr,
        flush=True,
    )
    stats = proc.run()
    f = stats["feedback"]
    print(proc.loop.stats().summary("master"), file=sys.stderr)
    print(
        f"master: commands sent {stats['commands']['sent']}; feedback accepted "
        f"{f['accepted']}, missing {f['missing']}, dropped {sum(f['dropped'].values())}; "
        f"notices from the slave {stats['slave_notices']['count']}",
        file=sys.stderr,
        flush=True,
    )
    return stats


__all__ = [
    "DEVICE_KINDS",
    "MasterHook",
    "MasterOptions",
    "MasterProcess",
    "feedback_observer",
    "open_device",
    "run_master",
]
