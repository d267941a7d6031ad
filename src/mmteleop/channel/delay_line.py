"""An in-process delay line: one direction of the link, with delay, loss and duplication.

The same class serves both directions (the runtime makes one per direction, see
:class:`~mmteleop.channel.config.LinkConfig`). Time is passed in; nothing reads a clock.

Two delivery policies (:class:`~mmteleop.channel.config.ChannelConfig`):

``"thesis"``
    The thesis' master looks the end-effector pose up in tf at ``now - T(t)`` with
    ``T(t)`` redrawn at every look-up (section 6.2.2, REFERENCE.md item 11). The line keeps
    the history of sent messages (those a look-up can still reach) and, at each
    :meth:`DelayLine.receive`, draws ``T = delay + U(0, jitter)`` and returns the newest
    message with ``t_send <= t - T``. Successive look-ups can therefore go back in time
    (counted in :attr:`ChannelStats.reordered`). tf interpolates between samples; we hold
    the sample at or before ``t - T``, which differs by at most one send period. A lost
    message never enters the history; a duplicate has the same ``t_send`` as its original,
    so it changes nothing under this policy (it is still counted). Before the first
    reachable message the result is ``None``; afterwards, a look-up that reaches before
    the oldest kept message returns the last one used (the receiver still has it).

``"ordered"``
    The delay of each message (and of each duplicate) is drawn when it is sent; it
    arrives at ``t_send + delay``. :meth:`DelayLine.receive` takes everything that has
    arrived; the newest sequence number wins, and an arrival not newer than the message
    in use is dropped (:attr:`ChannelStats.dropped_old`). The receiver keeps using the
    newest message until a newer one arrives, and the age in the :class:`Delivery` grows.

Random draws: every :meth:`DelayLine.send` takes exactly four uniforms (loss, delay,
duplicate, delay of the duplicate) and every thesis look-up one, whatever the outcome, so
one seed gives one run and changing ``loss`` does not reshuffle the delays.
"""

from __future__ import annotations

import bisect
import heapq
import math
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np

from mmteleop.channel.config import ChannelConfig
from mmteleop.channel.message import Delivery, Message
from mmteleop.errors import InvalidInputError

P = TypeVar("P")

#: Slack [s] on arrival times: ``t_send + delay`` computed in floating point may land a
#: hair after the receiver's ``t = k dt``; without it a 1 s delay at 1 ms steps would
#: sometimes cost a whole extra step.
TIME_EPS = 1e-9

MSG_TIME_BACKWARDS = "a finite time [s] not earlier than the previous {what} at {last!r} s"


@dataclass(frozen=True)
class ChannelStats:
    """Counts of what a delay line did.

    Attributes:
        sent: Messages given to :meth:`DelayLine.send`.
        lost: Of those, lost on the way.
        duplicated: Extra copies made.
        delivered: Distinct messages the receiver has used at least once.
        dropped_old: Arrivals discarded because a newer message was already in use
            (``"ordered"``), including late duplicates.
        reordered: Look-ups that returned an older message than the previous look-up
            (``"thesis"``).
    """

    sent: int = 0
    lost: int = 0
    duplicated: int = 0
    delivered: int = 0
    dropped_old: int = 0
    reordered: int = 0


class DelayLine(Generic[P]):
    """One direction of the link (see the module docstring for the two policies).

    Args:
        config: Delay, jitter, loss, duplication, policy and seed; checked here.

    Raises:
        ConfigError: ``config`` fails its range checks.
    """

    def __init__(self, config: ChannelConfig | None = None) -> None:
        self.config = config or ChannelConfig()
        self.config.validate()
        self._rng = np.random.default_rng(self.config.seed)
        self._seq = 0
        self._last_send = -math.inf
        self._last_receive = -math.inf
        self._current: Message[P] | None = None
        self._used: set[int] = set()  # seqs used at least once (for "delivered")
        # "thesis": history, sorted by t_send; entries before _start are pruned lazily.
        self._times: list[float] = []
        self._history: list[Message[P]] = []
        self._start = 0
        # "ordered": (arrival, seq, copy, message) in flight.
        self._flight: list[tuple[float, int, int, Message[P]]] = []
        self._counts = {k: 0 for k in ("sent", "lost", "duplicated", "dropped_old", "reordered")}

    @property
    def stats(self) -> ChannelStats:
        """What the line has done so far."""
        return ChannelStats(delivered=len(self._used), **self._counts)

    def _delay(self, u: float) -> float:
        return self.config.delay + self.config.jitter * u

    def send(self, t: float, payload: P) -> Message[P]:
        """Send ``payload`` at time ``t`` [s]; return the message with its sequence number.

        Raises:
            InvalidInputError: ``t`` is not finite or earlier than the previous send.
        """
        t = self._check_time(t, self._last_send, "send", "t")
        self._last_send = t
        msg = Message(seq=self._seq, t_send=t, payload=payload)
        self._seq += 1
        self._counts["sent"] += 1
        u_loss, u_delay, u_dup, u_dup_delay = self._rng.random(4)
        if u_loss < self.config.loss:
            self._counts["lost"] += 1
            return msg
        duplicate = u_dup < self.config.duplicate
        if duplicate:
            self._counts["duplicated"] += 1
        if self.config.policy == "thesis":
            # t_send is non-decreasing, so appending keeps the history sorted.
            self._times.append(t)
            self._history.append(msg)
        else:
            heapq.heappush(self._flight, (t + self._delay(u_delay), msg.seq, 0, msg))
            if duplicate:
                heapq.heappush(self._flight, (t + self._delay(u_dup_delay), msg.seq, 1, msg))
        return msg

    def receive(self, t: float) -> Delivery[P] | None:
        """Return the message the receiver uses at ``t`` [s], with its age; ``None`` before any.

        Raises:
            InvalidInputError: ``t`` is not finite or earlier than the previous receive.
        """
        t = self._check_time(t, self._last_receive, "receive", "t")
        self._last_receive = t
        msg = self._lookup(t) if self.config.policy == "thesis" else self._arrivals(t)
        if msg is None:
            return None
        if self._current is not None and msg.seq < self._current.seq:
            self._counts["reordered"] += 1
        self._current = msg
        self._used.add(msg.seq)
        return Delivery(message=msg, age=t - msg.t_send)

    def _lookup(self, t: float) -> Message[P] | None:
        horizon = t - self.config.max_delay + TIME_EPS
        # Keep the newest message at or before the horizon: every later look-up reaches
        # at least that far back, so anything older can never be used again.
        start = self._start
        while start + 1 < len(self._times) and self._times[start + 1] <= horizon:
            start += 1
        self._start = start
        if start > 1024 and start > len(self._times) // 2:  # amortised compaction
            del self._times[:start], self._history[:start]
            self._start = 0
        T = self._delay(float(self._rng.random()))
        i = bisect.bisect_right(self._times, t - T + TIME_EPS, lo=self._start) - 1
        if i < self._start:
            return self._current
        return self._history[i]

    def _arrivals(self, t: float) -> Message[P] | None:
        newest = self._current
        while self._flight and self._flight[0][0] <= t + TIME_EPS:
            _, seq, _, msg = heapq.heappop(self._flight)
            if newest is not None and seq <= newest.seq:
                self._counts["dropped_old"] += 1
            else:
                if newest is not None and newest is not self._current:
                    # Arrived in the same step as a newer one: never used, dropped.
                    self._counts["dropped_old"] += 1
                newest = msg
        return newest

    @staticmethod
    def _check_time(t: float, last: float, what: str, argument: str) -> float:
        try:
            t = float(t)
        except (TypeError, ValueError):
            raise InvalidInputError(argument, "a finite time [s]", repr(t)) from None
        if not math.isfinite(t) or t < last:
            raise InvalidInputError(
                argument, MSG_TIME_BACKWARDS.format(what=what, last=last), repr(t)
            )
        return t
