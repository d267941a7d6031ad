"""Shared pieces of the live processes: a fixed-rate loop, stop on signals, link setup.

:class:`FixedRateLoop` calls a body once per period on a
:class:`~mmteleop.runtime.clock.WallClock` (which sleeps coarsely and spins the last
fraction of a millisecond). Deadlines are ``k * period`` from the start, so a late tick
does not shift the ones after it: the loop catches up with back-to-back ticks. After a
stall longer than ``max_catchup`` periods (the machine froze, a debugger stopped it) it
gives up on the missed deadlines, counts them as ``skipped`` and goes on from the present;
the body learns from its tick index ``k`` how many periods passed, so a plant can still
advance by the real time elapsed.

What it measures costs two clock reads, a read of the thread's CPU time and a store per
tick: the body's own time goes into a ring of the latest :data:`BODY_WINDOW` ticks for the
percentiles of the summary, and every tick longer than :data:`SLOW_TICK` is kept with its
start on the machine's monotonic clock and the CPU time it used, so a long tick can be
told apart (off the CPU: preempted or waiting for the GIL; on it: work) and set beside
the other process's (:class:`SlowTick`).

:class:`StopFlag` turns SIGINT (Ctrl-C) and SIGTERM into a flag the loop polls, so a
process ends its loop between two ticks and can stop the robot before it exits;
:func:`live_link_config` builds a process's Zenoh endpoint from the run configuration.
"""

from __future__ import annotations

import json
import math
import signal
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, fields, replace
from typing import Any, Literal

import numpy as np

from mmteleop.channel.config import ChannelConfig
from mmteleop.channel.receiver_guard import GuardConfig
from mmteleop.channel.zenoh import InjectionConfig, ZenohLinkConfig
from mmteleop.configtools import require
from mmteleop.runtime.clock import WallClock
from mmteleop.runtime.config import RunConfig

#: Where the slave listens by default: this machine only (docs/transport.md).
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
#: How far [s] a message's send stamp may lie after its arrival stamp in a live process.
#: The link stamps a batch of arrivals with the clock read before it takes them, so a
#: message that comes in while the taking thread waits for the GIL (switch interval
#: 5 ms) or is descheduled looks that much younger than zero; the transport's 2 ms
#: dropped a few such messages per 30 s at 1 kHz on a loaded 2-core machine. A clock
#: that is wrong by more than this is still caught.
LIVE_FUTURE_TOLERANCE = 0.05
#: Robot name of the live processes by default (the second segment of every key).
DEFAULT_ROBOT = "seekur"

#: Ticks whose body times are kept for the percentiles (60 s at 1 kHz).
BODY_WINDOW = 60_000

#: A tick whose body takes longer than this [s] is kept in :attr:`LoopStats.slow`.
SLOW_TICK = 0.002
#: At most this many slow ticks are kept (the first ones).
SLOW_KEEP = 2000

Body = Callable[[int, float], None]


@dataclass(frozen=True)
class SlowTick:
    """A tick whose body took longer than :data:`SLOW_TICK`.

    Attributes:
        start: When its body started [s], on ``time.perf_counter`` (the machine's
            monotonic clock on Linux, shared by all processes).
        wall: How long its body took [s].
        cpu: The CPU time [s] the loop thread used meanwhile (``time.thread_time``):
            much less than ``wall`` means the thread was off the CPU.
    """

    start: float
    wall: float
    cpu: float


@dataclass(frozen=True)
class LoopStats:
    """What a fixed-rate loop did.

    Attributes:
        period: Loop period [s].
        ticks: Times the body ran.
        elapsed: Wall time [s] from the first deadline to the end of the last tick.
        rate: ``ticks / elapsed`` [Hz].
        overruns: Ticks that started later than the clock's tolerance after their deadline.
        skipped: Deadlines given up after a stall longer than ``max_catchup`` periods.
        worst_lateness: Largest start lateness [s].
        body_median: Median time [s] the body took (latest :data:`BODY_WINDOW` ticks).
        body_p99: Its 99th percentile [s].
        body_max: The longest body [s] of the whole run.
        slow_ticks: Ticks whose body took longer than :data:`SLOW_TICK`.
        slow: The first :data:`SLOW_KEEP` of them.
    """

    period: float
    ticks: int
    elapsed: float
    rate: float
    overruns: int
    skipped: int
    worst_lateness: float
    body_median: float
    body_p99: float
    body_max: float
    slow_ticks: int = 0
    slow: tuple[SlowTick, ...] = ()

    def as_dict(self) -> dict[str, float | int]:
        """Return the stats as plain numbers (JSON-ready)."""
        return asdict(self)

    def summary(self, name: str) -> str:
        """One line for the end of a run, e.g. ``slave loop: 30000 ticks at 1000.0 Hz ...``."""
        return (
            f"{name} loop: {self.ticks} ticks in {self.elapsed:.2f} s ({self.rate:.1f} Hz, "
            f"period {self.period * 1e3:g} ms); overruns {self.overruns}, skipped "
            f"{self.skipped}, worst lateness {self.worst_lateness * 1e3:.2f} ms; body median "
            f"{self.body_median * 1e6:.0f} us, p99 {self.body_p99 * 1e6:.0f} us, max "
            f"{self.body_max * 1e6:.0f} us"
        )


class FixedRateLoop:
    """Run a body every ``period`` seconds of wall time.

    Args:
        period: Loop period [s].
        clock: The wall clock to sleep on (a fresh :class:`WallClock` by default); give
            the same clock to the links so that every time stamp shares one origin.
        max_catchup: Late by more than this many periods, the loop skips ahead instead
            of running the missed ticks back to back.

    Raises:
        ConfigError: A non-finite or non-positive period, or ``max_catchup < 1``.
    """

    def __init__(self, period: float, clock: WallClock | None = None, max_catchup: int = 10) -> None:
        require(math.isfinite(period) and period > 0, "period", f"must be a time > 0 s, got {period!r}")
        require(max_catchup >= 1, "max_catchup", f"expected >= 1 period, got {max_catchup!r}")
        self.period = float(period)
        self.clock = clock or WallClock()
        self.max_catchup = int(max_catchup)
        self.k = 0  # index of the next deadline
        self.ticks = 0
        self.skipped = 0
        self._t_start: float | None = None
        self._t_end = 0.0
        self._body = np.zeros(BODY_WINDOW)
        self._body_max = 0.0
        self._slow_ticks = 0
        self._slow: list[SlowTick] = []

    def run(
        self,
        body: Body,
        should_stop: Callable[[], bool],
        until: float | None = None,
    ) -> None:
        """Call ``body(k, t)`` once per period until ``should_stop()`` or clock time ``until``.

        ``k`` is the index of the deadline the tick belongs to (it jumps after skipped
        deadlines) and ``t`` the clock time [s] at which the body starts. A later call
        continues the same sequence of deadlines (e.g. a stopping phase after the main
        one).
        """
        clock = self.clock
        now = clock.now
        period = self.period
        if self._t_start is None:
            self._t_start = now()
        t0 = self._t_start
        window = self._body
        cpu_time = time.thread_time
        while not should_stop():
            target = t0 + self.k * period
            if until is not None and target >= until:
                break
            late = now() - target
            if late > self.max_catchup * period:
                # A stall: give up the missed deadlines and go on from the present.
                missed = int(late // period)
                self.skipped += missed
                self.k += missed
                target = t0 + self.k * period
            clock.wait_until(target)
            c = cpu_time()
            t = now()
            body(self.k, t)
            t_done = now()
            dt = t_done - t
            window[self.ticks % BODY_WINDOW] = dt
            if dt > self._body_max:
                self._body_max = dt
            if dt > SLOW_TICK:
                self._slow_tick(dt, cpu_time() - c)
            self.ticks += 1
            self.k += 1
            self._t_end = t_done

    def _slow_tick(self, wall: float, cpu: float) -> None:
        self._slow_ticks += 1
        if len(self._slow) < SLOW_KEEP:
            self._slow.append(SlowTick(time.perf_counter() - wall, wall, cpu))

    def stats(self) -> LoopStats:
        """Return the loop's counts and timings so far."""
        n = min(self.ticks, BODY_WINDOW)
        body = self._body[:n]
        elapsed = self._t_end - self._t_start if self._t_start is not None else 0.0
        cs = self.clock.stats
        return LoopStats(
            period=self.period,
            ticks=self.ticks,
            elapsed=elapsed,
            rate=self.ticks / elapsed if elapsed > 0 else 0.0,
            overruns=cs.overruns,
            skipped=self.skipped,
            worst_lateness=cs.worst_lateness,
            body_median=float(np.median(body)) if n else 0.0,
            body_p99=float(np.percentile(body, 99)) if n else 0.0,
            body_max=self._body_max,
            slow_ticks=self._slow_ticks,
            slow=tuple(self._slow),
        )


class StopFlag:
    """Set by SIGINT/SIGTERM (while :meth:`installed`) or by :meth:`set`; read each tick."""

    def __init__(self) -> None:
        self.signal: str | None = None
        self._event = threading.Event()

    def __call__(self) -> bool:
        """Whether a stop was asked for."""
        return self._event.is_set()

    def set(self, reason: str = "stop") -> None:
        """Ask the loop to stop."""
        if self.signal is None:
            self.signal = reason
        self._event.set()

    @contextmanager
    def installed(self) -> Iterator[StopFlag]:
        """Route SIGINT and SIGTERM to this flag (main thread only); restore them after."""
        if threading.current_thread() is not threading.main_thread():
            yield self
            return
        previous: dict[int, Any] = {}

        def handler(signum: int, frame: object) -> None:
            self.set(signal.Signals(signum).name)

        for s in (signal.SIGINT, signal.SIGTERM):
            previous[s] = signal.signal(s, handler)
        try:
            yield self
        finally:
            for sig, h in previous.items():
                signal.signal(sig, h)


def write_stats(path: str | None, stats: dict[str, Any]) -> None:
    """Write ``stats`` as JSON to ``path`` (nothing if ``path`` is falsy)."""
    if path:
        with open(path, "w") as f:
            json.dump(stats, f, indent=1, default=float)
            f.write("\n")


def injection(channel: ChannelConfig) -> InjectionConfig:
    """Return the Zenoh receiver's injection for one path of a run's ``[link]`` table.

    The network transport has one policy, the delay line's ``"ordered"`` one (the newest
    sequence number that has become visible wins); ``channel.policy`` is not used.
    """
    return InjectionConfig(**{f.name: getattr(channel, f.name) for f in fields(InjectionConfig)})


def live_link_config(
    config: RunConfig,
    side: Literal["master", "slave"],
    endpoint: str = DEFAULT_ENDPOINT,
    robot: str = DEFAULT_ROBOT,
    name: str = "",
    timeout: float | None = None,
) -> ZenohLinkConfig:
    """Build the Zenoh endpoint of a live process, the run's delay on top of the network.

    The slave injects the forward path's delay (``config.link.forward()``) on the
    commands it receives, the master the backward path's on the feedback, so a live run
    sees the delays of the same configuration run headless, plus the network's own.

    Args:
        config: The run configuration.
        side: Which process.
        endpoint: Zenoh locator the slave listens on and the master connects to.
        robot: Robot name (the second segment of every key).
        name: The master's name in refusal messages (default ``host:pid``).
        timeout: How long [s] a master waits for the slave's answer and the first clock
            exchange (the link's defaults if ``None``).
    """
    path = config.link.forward() if side == "slave" else config.link.backward()
    cfg = ZenohLinkConfig(
        robot=robot,
        endpoint=endpoint,
        name=name,
        inject=injection(path),
        guard=GuardConfig(future_tolerance=LIVE_FUTURE_TOLERANCE),
    )
    if timeout is not None:
        cfg = replace(cfg, hello_timeout=timeout, sync_timeout=timeout)
    return cfg


def received_stats(s: Any) -> dict[str, Any]:
    """What a live process received over its link, as its statistics JSON reports it.

    Args:
        s: The link's ``LinkStats``.
    """
    return {
        "received": s.received,
        "accepted": s.accepted,
        "missing": s.missing,
        "dropped": s.dropped,
        "delivered": s.delivered,
        "dropped_old": s.dropped_old,
        "lost_injected": s.lost,
    }
