"""The robot side of a live run: plant + slave controller + watchdog behind a Zenoh link.

One :class:`SlaveProcess` holds the simulated robot (``make_plant(config.plant)``), the
:class:`~mmteleop.control.slave.SlaveController` and the command
:class:`~mmteleop.runtime.watchdog.Watchdog`, and listens on a
:class:`~mmteleop.channel.zenoh.SlaveLink`. It runs in real time at
``rates.slave_period`` on a :class:`~mmteleop.runtime.clock.WallClock`. One tick:

1. the plant's state at ``t`` is measured;
2. the newest command the link has delivered is checked by the watchdog (no new
   sequence number for ``watchdog.timeout``, or older than the stale limit: hold);
3. applied: ``u`` from the slave controller for the commanded twist (zero twist while the
   clutch is released, thesis 4.2.1); held: the hold rule, a controlled stop within the
   acceleration limits, then zero (:func:`~mmteleop.control.slave.limits.hold_brake`);
   fresh commands start again from the current u under the same limits;
4. :class:`~mmteleop.control.messages.SlaveFeedback` (q, ``T_world_ee``, base mode, P_a,
   command age, status) goes back to the master.

Steps 2-4 are :func:`mmteleop.runtime.tick.slave_tick`, the slave tick of the headless
session too, with the passivity layer of ``link.passivity`` (docs/delay.md: the command
carries the anchor, the master's ``IN`` and its damped fractions, the feedback the
effort and the slave's ``IN``); then

5.
 the plant advances by the wall time since the previous tick (one slave period, or
   more after a stall), holding ``u``.

A new master taking the robot starts a fresh watchdog: nothing it did not send is ever
applied, and since its master controller stores its start poses only when its clutch is
pressed (4.2.1), the robot does not move before that.

Stopping (Ctrl-C, SIGTERM or ``duration``): the slave holds (the same rule) and keeps stepping
the plant in real time until every measured speed is below ``rest_speed`` (or
``stop_timeout`` passes), publishing feedback with status ``"stopping"``, then closes
the link and writes its statistics and log.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mmteleop.channel.zenoh import SlaveLink, TransportError, ZenohLinkConfig
from mmteleop.control import passivity as PV
from mmteleop.control.slave import SlaveController
from mmteleop.errors import MMTeleopError
from mmteleop.kinematics import MobileManipulator
from mmteleop.model import load_robot
from mmteleop.runtime.clock import WallClock
from mmteleop.runtime.config import RunConfig
from mmteleop.runtime.events import Console
from mmteleop.runtime.realtime import FixedRateLoop, StopFlag, received_stats, write_stats
from mmteleop.runtime.rt_sched import RealtimeOptions, ThreadReport, loop_thread
from mmteleop.runtime.tick import BW_WIDTH, FEEDBACK_ROWS, FW_ANCHOR, FW_WIDTH, compiled_entry, slave_tick
from mmteleop.runtime.watchdog import Watchdog
from mmteleop.sim import make_plant

STATUS_STOPPING = "stopping"
MSG_LISTEN = "cannot listen on {endpoint}: {error} (is another slave using that port?)"

#: Columns of the slave's log (name -> width); units and frames as docs/conventions.md.
LOG_COLUMNS: dict[str, int] = {
    "t": 1,  # slave clock [s] when the tick started
    "t_plant": 1,  # simulated time [s] of the measured state (tracks the clock)
    "seq": 1,  # sequence number of the command delivered (-1: none)
    "clutch": 1,  # 1 if the command applied had the clutch pressed
    "watchdog": 1,  # 1 while the slave holds (no, stale or absent command; stopping)
    "fwd_age": 1,  # age [s] of the delivered command (nan: none)
    "u_cmd": 9,  # u commanded to the plant [m/s, rad/s, rad/s...]
    "u_meas": 9,  # measured u
    "ee_pos": 3,  # end-effector position, world [m] (config.slave.ee_frame)
    "q": 10,  # measured configuration
}
#: Columns added with the passivity layer on (``link.passivity``), per channel (linear,
#: angular): this slave's ledgers (control/passivity.py), after the tick.
PASSIVITY_COLUMNS: dict[str, int] = {
    "tdpa_in": 2,  # the slave's IN [J]: energy into the link at its port
    "tdpa_out": 2,  # the slave's OUT [J]: energy out of the link at its port
    "tdpa_recv": 2,  # RECV [J]: the newest master IN received (the slave's budget is RECV - OUT)
    "tdpa_damper_power": 1,  # power [W] the slave's damper dissipated in the tick
}
# Log rows per allocation (1 s at 1 kHz): under --mlock a chunk is faulted in whole when
# allocated, in the tick that needs it (60 s of rows, 18 MB: 12-15 ms measured).
_CHUNK = 1_000


class _Log:
    """Rows of ``columns`` (name -> width) in chunks of preallocated memory (no copying at 1 kHz)."""

    def __init__(self, columns: dict[str, int]) -> None:
        self.columns = columns
        self.width = sum(columns.values())
        self._chunks: list[np.ndarray] = []
        self._i = _CHUNK

    def row(self) -> np.ndarray:
        if self._i == _CHUNK:
            self._chunks.append(np.empty((_CHUNK, self.width)))
            self._i = 0
        r = self._chunks[-1][self._i]
        self._i += 1
        return r

    def arrays(self) -> dict[str, np.ndarray]:
        if not self._chunks:
            data = np.empty((0, self.width))
        else:
            data = np.concatenate([*self._chunks[:-1], self._chunks[-1][: self._i]])
        out, c = {}, 0
        for name, w in self.columns.items():
            out[name] = data[:, c] if w == 1 else data[:, c : c + w]
            c += w
        return out


@dataclass(frozen=True)
class SlaveOptions:
    """How a live slave runs (the control options are in the :class:`RunConfig`).

    Attributes:
        duration: Stop after this long [s] of wall time; ``None``: until Ctrl-C/SIGTERM.
        stats_path: Write the final statistics (JSON) here; empty for none.
        log_path: Write the time series (``.npz``, :data:`LOG_COLUMNS`, and
            :data:`PASSIVITY_COLUMNS` with the passivity layer on) here, and the
            console's events beside it (``<stem>.events.mcap``, :mod:`.events`); empty for none.
        ready_path: Create this file once the link is open and the loop about to start
            (for a parent process that waits); empty for none.
        stop_timeout: Longest time [s] the stopping phase waits for the robot to rest.
        rest_speed: Every measured ``|u_i|`` below this [m/s, rad/s] counts as at rest.
        realtime: Real-time scheduling of the loop thread (:mod:`.rt_sched`); ``None``: none.
    """

    duration: float | None = None
    stats_path: str = ""
    log_path: str = ""
    ready_path: str = ""
    stop_timeout: float = 3.0
    rest_speed: float = 1e-3
    realtime: RealtimeOptions | None = None


class SlaveProcess:
    """Plant + slave controller + watchdog + :class:`SlaveLink`, in real time.

    Args:
        config: The run configuration (plant, slave, rates, watchdog, link delays).
        link: The Zenoh endpoint (see :func:`~mmteleop.runtime.realtime.live_link_config`).
        options: Duration, output files, stopping.

    Raises:
        ConfigError: A bad configuration.
    """

    def __init__(self, config: RunConfig, link: ZenohLinkConfig, options: SlaveOptions | None = None) -> None:
        self.config = config
        self.options = options or SlaveOptions()
        model = load_robot(config.robot_model or None)
        self.robot = MobileManipulator(model)
        self.plant = make_plant(config.plant, model)
        self.slave = SlaveController(config.slave, robot=self.robot)
        q0 = np.asarray(config.q0, dtype=float) if config.q0 else model.q_home
        # one step before the clock runs, then back to q0: the first step's kernel
        # loading took 8 ms of the loop's first tick
        self.plant.step(np.zeros(9), 1)
        self.plant.reset(q0)
        self.slave.reset(base_moving=False)
        self.period = config.rates.slave_period
        self._n_phys = config.rates.ticks(self.period)  # physics steps per slave period
        self._ee = config.slave.ee_frame
        self._max_age = config.max_command_age()
        self.watchdog = Watchdog(config.watchdog.timeout, self._max_age)
        self.clock = WallClock()
        self.link_config = link
        lp = self.options.log_path
        self.events = Console(
            "slave", self.clock.now, str(Path(lp).with_suffix("")) + ".events.mcap" if lp else ""
        )
        self.link = SlaveLink(link, clock=self.clock.now, events=self.events)
        self.loop = FixedRateLoop(self.period, self.clock)
        self.stop = StopFlag()
        self._passivity = PV.new_state(config.link.passivity, self.period)
        self._passivity_on = config.link.passivity != "off"
        columns = LOG_COLUMNS | (PASSIVITY_COLUMNS if self._passivity_on else {})
        self.log = _Log(columns) if self.options.log_path else None
        self._k_prev = -1
        self._grants = 0
        self._stopping = False
        self.hold_ticks = 0
        self.applied_ticks = 0
        self.last_hold_reason = ""  # the watchdog's reason at the last hold (stats)
        self._rest_ticks = 0
        self.thread = ThreadReport(tid=0)  # what the loop thread went through (set by run)
        self._u, self._applied, self._cmd, self._row = (
            np.zeros(9),
            np.zeros(6),
            np.zeros(FW_WIDTH),  # the newest command's row
            np.zeros(BW_WIDTH),
        )
        self._twist, self._port = self._cmd[:6], self._cmd[FW_ANCHOR:]
        self._pose = self.robot.pose_args(self._ee)
        # resolved once (and loaded from numba's cache) before the clock runs
        self._slave_tick = compiled_entry(
            slave_tick, *self._tick_args(0.0, -1, math.inf, False, self.plant.state().q)
        )

    def _tick_args(self, t: float, seq: int, age: float, clutch: bool, q: np.ndarray) -> tuple:  # type: ignore[type-arg]
        return (t, seq, age, clutch, self._cmd, self._stopping, q, self.period, self.watchdog.state,
                self.slave.state, self._pose, self._u, self._applied, self._row, self._passivity)  # fmt: skip

    def tick(self, k: int, t: float) -> None:
        """One slave period at clock time ``t`` [s] (deadline ``k``)."""
        state = self.plant.state()
        q = state.q
        grants = self.link.lock.grants
        if grants != self._grants:  # a new master: its commands only, from now on
            self._grants = grants
            self.watchdog.reset()
            # and the passivity layer's books of its session only (its IN starts from 0)
            self._port[:] = 0.0
            X = self._passivity
            X[PV.X_IN :] = 0.0
        d = self.link.receive(t)
        if d is None:
            seq, age, clutch = -1, math.nan, False
        else:
            cmd = d.message.payload
            seq, age, clutch = d.message.seq, d.age, bool(cmd.clutch)
            self._twist[:] = cmd.twist_ee
            self._port[:] = cmd.passivity
        code, ok, _, _, T = self._slave_tick(
            *self._tick_args(t, seq, math.inf if d is None else age, clutch, q)
        )
        if code != 0:  # a non-finite twist or q: the controller's checks name it
            self.slave.step(q, self._twist, self.period)
        if ok:
            self.applied_ticks += 1
        else:
            self.hold_ticks += 1
            if not self._stopping:
                self.last_hold_reason = self.watchdog.reason
        self.events.watchdog(ok, STATUS_STOPPING if self._stopping else self.watchdog.reason)
        self.link.send(t, FEEDBACK_ROWS.decode(self._row))
        u = self._u.copy()
        dk = k - self._k_prev if self._k_prev >= 0 else 1
        self._k_prev = k
        self.plant.step(u, dk * self._n_phys)
        if self._stopping:
            at_rest = float(np.max(np.abs(state.u))) < self.options.rest_speed
            self._rest_ticks = self._rest_ticks + 1 if at_rest else 0
        if self.log is not None:
            r = self.log.row()
            r[0] = t
            r[1] = state.t
            r[2] = seq
            r[3] = 1.0 if (ok and clutch) else 0.0
            r[4] = 0.0 if ok else 1.0
            r[5] = age
            r[6:15] = u
            r[15:24] = state.u
            r[24:27] = T[:3, 3]
            r[27:37] = q
            if self._passivity_on:  # PASSIVITY_COLUMNS
                X = self._passivity
                r[37:43] = X[PV.X_IN : PV.X_RECV + 2]
                r[43] = X[PV.X_PDISS]

    def run(self) -> dict[str, Any]:
        """Listen, run until stopped, bring the robot to rest; returns the statistics.

        Raises:
            TransportError: The endpoint cannot be opened (e.g. its port is taken).
        """
        opt = self.options
        try:
            self.link.open()
        except Exception as e:  # zenoh raises its own ZError, not an MMTeleopError
            self.link.close()
            if isinstance(e, MMTeleopError):
                raise
            msg = MSG_LISTEN.format(endpoint=self.link_config.endpoint, error=e)
            raise TransportError(msg) from None
        # monotonic time of the clock's zero, so other processes' events can be placed
        epoch = time.monotonic() - self.clock.now()
        try:
            with self.stop.installed(), loop_thread(opt.realtime) as self.thread:
                if opt.ready_path:
                    Path(opt.ready_path).touch()
                t_start = self.clock.now()
                until = t_start + opt.duration if opt.duration is not None else None
                self.loop.run(self.tick, self.stop, until)
                # Stopping: zero command, plant still stepped until it rests.
                self._stopping = True
                t_stop = self.clock.now()
                rest_for = max(1, int(round(0.05 / self.period)))  # 50 ms at rest
                self.loop.run(
                    self.tick,
                    lambda: self._rest_ticks >= rest_for,
                    until=t_stop + opt.stop_timeout,
                )
                rest_time = self.clock.now() - t_stop
        finally:
            self.link.close()
            self.events.close()
        stats = self.statistics(epoch, rest_time)
        write_stats(opt.stats_path, stats)
        if self.log is not None:
            columns: dict[str, Any] = dict(self.log.arrays(), clock_epoch_monotonic=epoch)
            np.savez_compressed(opt.log_path, **columns)
        return stats

    def statistics(self, epoch: float, rest_time: float) -> dict[str, Any]:
        """Return the counts of the loop and of both channels as this process saw them."""
        s = self.link.stats
        loop = self.loop.stats()
        return {
            "role": "slave",
            "robot": self.link_config.robot,
            "endpoint": self.link_config.endpoint,
            "loop": loop.as_dict(),
            "loop_thread": self.thread.as_dict(),
            "commands": received_stats(s),
            "feedback": {"sent": s.sent},
            "masters": {"grants": self.link.lock.grants, "refused": self.link.lock.refused},
            "events": dict(self.events.counts),
            "applied_ticks": self.applied_ticks,
            "hold_ticks": self.hold_ticks,
            "watchdog": {"last_hold_reason": self.last_hold_reason},
            "passivity": PV.ledger(self._passivity),
            "stop": {
                "reason": self.stop.signal or "duration",
                "rest_time": rest_time,
                "at_rest": self._rest_ticks > 0,
                "u_meas_max": float(np.max(np.abs(self.plant.state().u))),
            },
            "clock_epoch_monotonic": epoch,
        }


def run_slave(config: RunConfig, link: ZenohLinkConfig, options: SlaveOptions) -> dict[str, Any]:
    """Build and run a :class:`SlaveProcess`; print a summary line to stderr."""
    proc = SlaveProcess(config, link, options)
    print(
        f"slave: robot '{link.robot}' listening on {link.endpoint} "
        f"({config.plant.kind} plant, {1.0 / proc.period:g} Hz); Ctrl-C stops the robot and exits",
        file=sys.stderr,
        flush=True,
    )
    stats = proc.run()
    loop = proc.loop.stats()
    c = stats["commands"]
    print(loop.summary("slave"), file=sys.stderr)
    print(
        f"slave: commands accepted {c['accepted']}, missing {c['missing']}, dropped "
        f"{sum(c['dropped'].values())}; feedback sent {stats['feedback']['sent']}; stopped "
        f"({stats['stop']['reason']}) and at rest after {stats['stop']['rest_time']:.2f} s",
        file=sys.stderr,
        flush=True,
    )
    return stats
