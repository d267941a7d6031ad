"""An in-process delay line: one direction of the link, with delay, loss and duplication.

The same class serves both directions (the runtime makes one per direction, see
:class:`~mmteleop.channel.config.LinkConfig`). Time is passed in; nothing reads a clock.

Two delivery policies (:class:`~mmteleop.channel.config.ChannelConfig`):

``"thesis"``
    The thesis' master looks the end-effector pose up in tf at ``now - T(t)`` with
    ``T(t)`` redrawn at every look-up (section 6.2.2, docs/thesis.md, reading 11). The line keeps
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
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, NamedTuple, TypeVar

import numpy as np

from mmteleop._frozen import maker
from mmteleop.channel import _line_kernel as _lk
from mmteleop.channel.config import ChannelConfig
from mmteleop.channel.message import Delivery, Message
from mmteleop.errors import InvalidInputError

P = TypeVar("P")

#: Slack [s] on arrival times: ``t_send + delay`` computed in floating point may land a
#: hair after the receiver's ``t = k dt``; without it a 1 s delay at 1 ms steps would
#: sometimes cost a whole extra step.
TIME_EPS = 1e-9

MSG_TIME_BACKWARDS = "a finite time [s] not earlier than the previous {what} at {last!r} s"

#: Uniforms drawn from the generator at a time.
_BLOCK = 1024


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


class LineArrays(NamedTuple):
    """A delay line's state as the arrays of :mod:`mmteleop.channel._line_kernel`."""

    lf: np.ndarray
    li: np.ndarray
    times: np.ndarray
    seqs: np.ndarray
    rows: np.ndarray
    used: np.ndarray
    ha: np.ndarray
    hs: np.ndarray
    hc: np.ndarray
    uniforms: np.ndarray
    cur_row: np.ndarray


_message = maker(Message)
_delivery = maker(Delivery)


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
        c = self.config
        self._rng = np.random.default_rng(c.seed)
        # Uniforms are drawn from the generator in blocks and used in order: the stream
        # is the one single draws would give (numpy fills a block draw by draw), at a
        # fraction of the cost per number.
        self._uniforms: list[float] = []
        self._u_next = 0
        self._thesis = c.policy == "thesis"
        self._delay0, self._jitter = c.delay, c.jitter
        self._loss, self._dup = c.loss, c.duplicate
        # thesis policy, nothing lost or duplicated: a send only appends (its four draws
        # are still consumed, so the stream of the look-ups is the same)
        self._plain = self._thesis and c.loss <= 0.0 and c.duplicate <= 0.0
        self._max_delay = c.max_delay
        self._seq = 0
        self._last_send = -math.inf
        self._last_receive = -math.inf
        self._current: Message[P] | None = None
        self._used: set[int] = set()  # seqs used at least once (for "delivered")
        self._delivered_before = 0  # delivered, not in _used (a compiled run's, see to_arrays)
        # "thesis": history, sorted by t_send; entries before _start are pruned lazily.
        self._times: list[float] = []
        self._history: list[Message[P]] = []
        self._start = 0
        # "ordered": (arrival, seq, copy, message) in flight.
        self._flight: list[tuple[float, int, int, Message[P]]] = []
        self._sent = self._lost = self._duplicated = self._dropped_old = self._reordered = 0

    @property
    def stats(self) -> ChannelStats:
        """What the line has done so far."""
        return ChannelStats(
            sent=self._sent,
            lost=self._lost,
            duplicated=self._duplicated,
            delivered=self._delivered_before + len(self._used),
            dropped_old=self._dropped_old,
            reordered=self._reordered,
        )

    def _delay(self, u: float) -> float:
        return self._delay0 + self._jitter * u

    def _refill(self, n: int) -> None:
        """Make at least ``n`` unused uniforms available."""
        rest = self._uniforms[self._u_next :]
        self._uniforms = rest + self._rng.random(max(_BLOCK, n)).tolist()
        self._u_next = 0

    def send(self, t: float, payload: P) -> Message[P]:
        """Send ``payload`` at time ``t`` [s]; return the message with its sequence number.

        Raises:
            InvalidInputError: ``t`` is not finite or earlier than the previous send.
        """
        if not (type(t) is float and math.isfinite(t) and t >= self._last_send):
            t = self._check_time(t, self._last_send, "send", "t")
        self._last_send = t
        seq = self._seq
        msg = _message(seq, t, payload)
        self._seq = seq + 1
        self._sent += 1
        i = self._u_next
        if i + 4 > len(self._uniforms):
            self._refill(4)
            i = 0
        if self._plain:  # u < 0 never holds for u in [0, 1): no loss, no duplicate
            self._u_next = i + 4
            self._times.append(t)
            self._history.append(msg)
            return msg
        u = self._uniforms
        u_loss, u_delay, u_dup, u_dup_delay = u[i], u[i + 1], u[i + 2], u[i + 3]
        self._u_next = i + 4
        if u_loss < self._loss:
            self._lost += 1
            return msg
        duplicate = u_dup < self._dup
        if duplicate:
            self._duplicated += 1
        if self._thesis:
            # t_send is non-decreasing, so appending keeps the history sorted.
            self._times.append(t)
            self._history.append(msg)
        else:
            heapq.heappush(self._flight, (t + self._delay(u_delay), seq, 0, msg))
            if duplicate:
                heapq.heappush(self._flight, (t + self._delay(u_dup_delay), seq, 1, msg))
        return msg

    def receive(self, t: float) -> Delivery[P] | None:
        """Return the message the receiver uses at ``t`` [s], with its age; ``None`` before any.

        Raises:
            InvalidInputError: ``t`` is not finite or earlier than the previous receive.
        """
        if not (type(t) is float and math.isfinite(t) and t >= self._last_receive):
            t = self._check_time(t, self._last_receive, "receive", "t")
        self._last_receive = t
        msg = self._lookup(t) if self._thesis else self._arrivals(t)
        if msg is None:
            return None
        cur = self._current
        if cur is not None and msg.seq < cur.seq:
            self._reordered += 1
        if msg is not cur:  # the same message again is already counted
            self._current = msg
            self._used.add(msg.seq)
        return _delivery(msg, t - msg.t_send)

    def _lookup(self, t: float) -> Message[P] | None:
        times = self._times
        horizon = t - self._max_delay + TIME_EPS
        # Keep the newest message at or before the horizon: every later look-up reaches
        # at least that far back, so anything older can never be used again.
        start = self._start
        n = len(times)
        while start + 1 < n and times[start + 1] <= horizon:
            start += 1
        self._start = start
        if start > 1024 and start > n // 2:  # amortised compaction
            del times[:start], self._history[:start]
            self._start = start = 0
        i = self._u_next
        if i >= len(self._uniforms):
            self._refill(1)
            i = 0
        self._u_next = i + 1
        T = self._delay0 + self._jitter * self._uniforms[i]
        j = bisect.bisect_right(times, t - T + TIME_EPS, lo=start) - 1
        if j < start:
            return self._current
        return self._history[j]

    def _arrivals(self, t: float) -> Message[P] | None:
        newest = self._current
        flight = self._flight
        while flight and flight[0][0] <= t + TIME_EPS:
            _, seq, _, msg = heapq.heappop(flight)
            if newest is not None and seq <= newest.seq:
                self._dropped_old += 1
            else:
                if newest is not None and newest is not self._current:
                    # Arrived in the same step as a newer one: never used, dropped.
                    self._dropped_old += 1
                newest = msg
        return newest

    # ------------------------------------------------------------ compiled runs

    def to_arrays(
        self, width: int, row_of: Callable[[P], np.ndarray], cap: int, n_uniforms: int
    ) -> LineArrays:
        """The line's state in the array form of :mod:`mmteleop.channel._line_kernel`.

        Args:
            width: Floats per payload row.
            row_of: Payload -> row (width,).
            cap: Ring slots, a power of two larger than the live messages.
            n_uniforms: Uniforms to make available (drawn from the line's own stream).
        """
        K = _lk
        if cap & (cap - 1) or cap < 1:
            raise ValueError(f"cap must be a power of two, got {cap}")
        c = self.config
        lf = np.zeros(K.N_LF)
        li = np.zeros(K.N_LI, dtype=np.int64)
        lf[K.F_DELAY], lf[K.F_JITTER], lf[K.F_LOSS], lf[K.F_DUP] = c.delay, c.jitter, c.loss, c.duplicate
        lf[K.F_LAST_SEND], lf[K.F_LAST_RECEIVE] = self._last_send, self._last_receive
        lf[K.F_MAX_DELAY] = self._max_delay
        li[K.I_ORDERED], li[K.I_PLAIN], li[K.I_SEQ] = (not self._thesis), self._plain, self._seq
        li[K.I_CAP] = cap
        for name, v in (("SENT", self._sent), ("LOST", self._lost), ("DUPLICATED", self._duplicated),
                        ("DROPPED_OLD", self._dropped_old), ("REORDERED", self._reordered)):  # fmt: skip
            li[getattr(K, "I_" + name)] = v
        li[K.I_DELIVERED] = self.stats.delivered
        mask = cap - 1
        times, seqs = np.zeros(cap), np.full(cap, -1, dtype=np.int64)
        rows, used = np.zeros((cap, width)), np.zeros(cap, dtype=np.int8)
        ha, hs, hc = np.zeros(2 * cap), np.zeros(2 * cap, dtype=np.int64), np.zeros(2 * cap, dtype=np.int64)
        cur_row = np.zeros(width)
        cur = self._current
        li[K.I_CUR_SEQ] = -1 if cur is None else cur.seq
        if cur is not None:
            lf[K.F_CUR_TSEND] = cur.t_send
            cur_row[:] = row_of(cur.payload)
        if self._thesis:
            live = self._history[self._start :]
            if len(live) > cap:
                raise ValueError(f"cap {cap} < {len(live)} live messages")
            for i, m in enumerate(live):
                times[i], seqs[i], rows[i] = m.t_send, m.seq, row_of(m.payload)
                used[i] = m.seq in self._used
            li[K.I_START], li[K.I_N] = 0, len(live)
        else:
            if len(self._flight) > 2 * cap:
                raise ValueError(f"cap {cap} too small for {len(self._flight)} in flight")
            for k, (arrival, seq, copy, m) in enumerate(self._flight):  # a heap stays a heap
                ha[k], hs[k], hc[k] = arrival, seq, copy
                s = seq & mask
                times[s], seqs[s], rows[s] = m.t_send, seq, row_of(m.payload)
            li[K.I_HEAP] = len(self._flight)
        need = n_uniforms - (len(self._uniforms) - self._u_next)
        if need > 0:
            self._refill(need)
        uniforms = np.array(self._uniforms[self._u_next :])
        return LineArrays(lf, li, times, seqs, rows, used, ha, hs, hc, uniforms, cur_row)

    def from_arrays(self, a: LineArrays, payload_of: Callable[[int, np.ndarray], P]) -> None:
        """Take over the state of :meth:`to_arrays`' arrays after a compiled run on them.

        ``payload_of(seq, row)`` turns a payload row back into a payload.
        """
        K = _lk
        lf, li = a.lf, a.li
        self._last_send, self._last_receive = float(lf[K.F_LAST_SEND]), float(lf[K.F_LAST_RECEIVE])
        self._seq = int(li[K.I_SEQ])
        self._sent, self._lost, self._duplicated = (
            int(li[K.I_SENT]),
            int(li[K.I_LOST]),
            int(li[K.I_DUPLICATED]),
        )
        self._dropped_old, self._reordered = int(li[K.I_DROPPED_OLD]), int(li[K.I_REORDERED])
        mask = int(li[K.I_CAP]) - 1
        cur_seq = int(li[K.I_CUR_SEQ])
        cur = (
            None
            if cur_seq < 0
            else _message(cur_seq, float(lf[K.F_CUR_TSEND]), payload_of(cur_seq, a.cur_row.copy()))
        )
        self._used = set()
        if self._thesis:
            times: list[float] = []
            history: list[Message[P]] = []
            for i in range(int(li[K.I_START]), int(li[K.I_N])):
                s = i & mask
                seq = int(a.seqs[s])
                msg = (
                    cur
                    if cur is not None and seq == cur.seq
                    else _message(seq, float(a.times[s]), payload_of(seq, a.rows[s].copy()))
                )
                times.append(msg.t_send)
                history.append(msg)
                if a.used[s]:
                    self._used.add(seq)
            self._times, self._history, self._start = times, history, 0
        else:
            flight = []
            for k in range(int(li[K.I_HEAP])):
                seq = int(a.hs[k])
                s = seq & mask
                m = _message(seq, float(a.times[s]), payload_of(seq, a.rows[s].copy()))
                flight.append((float(a.ha[k]), seq, int(a.hc[k]), m))
            self._flight = flight  # the kernel keeps the heap invariant
        if cur is not None:
            self._used.add(cur.seq)
        self._delivered_before = int(li[K.I_DELIVERED]) - len(self._used)
        self._current = cur
        self._uniforms = a.uniforms[int(li[K.I_UNEXT]) :].tolist()
        self._u_next = 0

    @staticmethod
    def _check_time(t: float, last: float, what: str, argument: str) -> float:
        try:
            t = float(t)
        except (TypeError, ValueError):
            raise InvalidInputError(argument, "a finite time [s]", repr(t)) from None
        if not math.isfinite(t) or t < last:
            raise InvalidInputError(argument, MSG_TIME_BACKWARDS.format(what=what, last=last), repr(t))
        return t
