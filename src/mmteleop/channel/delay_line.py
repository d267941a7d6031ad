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

The line's state is the arrays of :mod:`mmteleop.channel._line_kernel` (its
:attr:`DelayLine.state`) and both calls are that module's kernels, which the session's
compiled tick calls on the same arrays. Any payload object can travel: a line with a row
codec (commands, feedback) carries payloads as rows; every object handed to
:meth:`DelayLine.send` is also kept by sequence number until it can no longer be
delivered, so :meth:`DelayLine.receive` gives back the very object that was sent.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Generic, NamedTuple, Protocol, TypeVar

import numpy as np

from mmteleop._frozen import maker
from mmteleop.channel import _line_kernel as K
from mmteleop.channel.config import ChannelConfig
from mmteleop.channel.message import Delivery, Message
from mmteleop.errors import InvalidInputError

P = TypeVar("P")

#: Slack [s] on arrival times (see the kernel module).
TIME_EPS = K.TIME_EPS

MSG_TIME_BACKWARDS = "a finite time [s] not earlier than the previous {what} at {last!r} s"

#: Uniforms drawn from the generator at a time (the stream is the same whatever the
#: block: numpy fills a block draw by draw).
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


class RowCodec(Protocol[P]):
    """How a payload type travels as a row of floats inside compiled code."""

    width: int

    def encode(self, payload: P, row: np.ndarray) -> None:
        """Write ``payload`` into ``row`` (width,)."""
        ...

    def decode(self, row: np.ndarray) -> P:
        """The payload of ``row`` (a new object)."""
        ...


class LineState(NamedTuple):
    """A delay line's arrays, in the argument order of the line kernels."""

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
_NO_ROW = np.zeros(0)


class DelayLine(Generic[P]):
    """One direction of the link (see the module docstring for the two policies).

    Args:
        config: Delay, jitter, loss, duplication, policy and seed; checked here.
        codec: How payloads travel as rows (needed where compiled code sends on the
            line); ``None``: rows are empty and payloads are kept as objects.

    Raises:
        ConfigError: ``config`` fails its range checks.
    """

    def __init__(self, config: ChannelConfig | None = None, codec: RowCodec[P] | None = None) -> None:
        self.config = config or ChannelConfig()
        self.config.validate()
        self.codec = codec
        c = self.config
        self._rng = np.random.default_rng(c.seed)
        width = codec.width if codec is not None else 0
        lf, li = np.zeros(K.N_LF), np.zeros(K.N_LI, dtype=np.int64)
        lf[K.F_LAST_SEND] = lf[K.F_LAST_RECEIVE] = -math.inf
        li[K.I_ORDERED] = c.policy == "ordered"
        li[K.I_CUR_SEQ] = -1
        self.state = LineState(lf, li, *_store(0, width), np.zeros(0), np.zeros(width))  # type: ignore[call-arg]
        self._set_channel(c)
        self._row = np.zeros(width)
        self._objects: dict[int, Message[P]] = {}  # seq -> message sent here, while deliverable
        self._prune_at = 64
        self._msg: Message[P] | None = None  # the last message built from a row
        self.reserve(64)

    def _set_channel(self, c: ChannelConfig) -> None:
        lf, li = self.state.lf, self.state.li
        lf[K.F_DELAY], lf[K.F_JITTER], lf[K.F_LOSS], lf[K.F_DUP] = c.delay, c.jitter, c.loss, c.duplicate
        lf[K.F_MAX_DELAY] = c.max_delay
        # thesis policy, nothing lost or duplicated: a send only appends (its four draws
        # are still consumed, so the stream of the look-ups is the same)
        li[K.I_PLAIN] = c.policy == "thesis" and c.loss <= 0.0 and c.duplicate <= 0.0

    @property
    def stats(self) -> ChannelStats:
        """What the line has done so far."""
        li = self.state.li
        return ChannelStats(*(int(li[i]) for i in (K.I_SENT, K.I_LOST, K.I_DUPLICATED, K.I_DELIVERED,
                                                   K.I_DROPPED_OLD, K.I_REORDERED)))  # fmt: skip

    def __len__(self) -> int:
        """Messages the line holds (a look-up can still reach, or in flight)."""
        li = self.state.li
        return int(li[K.I_HEAP] if li[K.I_ORDERED] else li[K.I_N] - li[K.I_START])

    def set_delay(self, delay: float, jitter: float | None = None) -> None:
        """Change the delay [s] (and the jitter [s], if given) from the next send or look-up on.

        Raises:
            InvalidInputError: ``delay`` or ``jitter`` not a finite number >= 0.
        """
        check_delay("delay", delay)
        check_delay("jitter", jitter)
        c = self.config
        self.config = replace(c, delay=float(delay), jitter=c.jitter if jitter is None else float(jitter))
        self._set_channel(self.config)

    def reserve(self, cap: int) -> None:
        """Make the ring hold at least ``cap`` live messages (rounded up to a power of two)."""
        st = self.state
        old = int(st.li[K.I_CAP])
        if old >= cap:
            return
        new = max(old, 1)
        while new < cap:
            new *= 2
        times, seqs, rows, used, ha, hs, hc = _store(new, st.rows.shape[1])
        li = st.li
        if li[K.I_ORDERED]:
            src = np.nonzero(st.used)[0]
            dst = st.seqs[src] & (new - 1)
            h = int(li[K.I_HEAP])
            ha[:h], hs[:h], hc[:h] = st.ha[:h], st.hs[:h], st.hc[:h]
        else:
            logical = np.arange(li[K.I_START], li[K.I_N])
            src, dst = logical & (old - 1), logical & (new - 1)
        for a, b in ((times, st.times), (seqs, st.seqs), (rows, st.rows), (used, st.used)):
            a[dst] = b[src]
        li[K.I_CAP] = new
        self.state = st._replace(times=times, seqs=seqs, rows=rows, used=used, ha=ha, hs=hs, hc=hc)

    def ensure_uniforms(self, n: int) -> None:
        """Make at least ``n`` unused uniforms available (the next of the line's stream)."""
        st = self.state
        used = int(st.li[K.I_UNEXT])
        if st.uniforms.shape[0] - used >= n:
            return
        st.li[K.I_UNEXT] = 0
        self.state = st._replace(
            uniforms=np.concatenate([st.uniforms[used:], self._rng.random(max(n, _BLOCK))])
        )

    def send(self, t: float, payload: P) -> Message[P]:
        """Send ``payload`` at time ``t`` [s]; return the message with its sequence number.

        Raises:
            InvalidInputError: ``t`` is not finite or earlier than the previous send.
        """
        if type(t) is not float:
            t = _as_time(t)
        row = self._row
        if self.codec is not None:
            self.codec.encode(payload, row)
        seq = K.line_send(t, row, *self.state[:-1])
        while seq < 0:
            self._make_room(seq, t, "send", K.F_LAST_SEND)
            seq = K.line_send(t, row, *self.state[:-1])
        msg = _message(seq, t, payload)
        objects = self._objects
        objects[seq] = msg
        if len(objects) > self._prune_at:
            self._prune()
        return msg

    def receive(self, t: float) -> Delivery[P] | None:
        """Return the message the receiver uses at ``t`` [s], with its age; ``None`` before any.

        Raises:
            InvalidInputError: ``t`` is not finite or earlier than the previous receive.
        """
        if type(t) is not float:
            t = _as_time(t)
        seq = K.line_receive(t, *self.state)
        while seq < K.NONE:
            self._make_room(seq, t, "receive", K.F_LAST_RECEIVE)
            seq = K.line_receive(t, *self.state)
        return None if seq == K.NONE else self.in_use(t)

    def in_use(self, t: float) -> Delivery[P] | None:
        """The message the receiver used at its last look-up, aged at ``t`` [s] (no new look-up)."""
        st = self.state
        seq = int(st.li[K.I_CUR_SEQ])
        if seq < 0:
            return None
        m = self._objects.get(seq) or self._msg
        if m is None or m.seq != seq:  # sent by compiled code: the row is the payload
            payload = self.codec.decode(st.cur_row.copy())  # type: ignore[union-attr]
            m = self._msg = _message(seq, float(st.lf[K.F_CUR_TSEND]), payload)
        return _delivery(m, t - m.t_send)

    def _make_room(self, code: int, t: float, what: str, last: int) -> None:
        """After a kernel refused a call: more uniforms or a larger ring, or raise for a bad time."""
        st = self.state
        if code == K.BACKWARDS:
            raise InvalidInputError(
                "t", MSG_TIME_BACKWARDS.format(what=what, last=float(st.lf[last])), repr(t)
            )
        if st.uniforms.shape[0] - st.li[K.I_UNEXT] < 4:
            self.ensure_uniforms(_BLOCK)
        else:
            self.reserve(2 * int(st.li[K.I_CAP]))

    def _prune(self) -> None:
        """Forget the objects of messages that can no longer be delivered."""
        st = self.state
        li = st.li
        cur = int(li[K.I_CUR_SEQ])
        if li[K.I_ORDERED]:
            h = int(li[K.I_HEAP])
            low = int(st.hs[:h].min()) if h else int(li[K.I_SEQ])
        else:
            start = int(li[K.I_START])
            low = int(st.seqs[start & (int(li[K.I_CAP]) - 1)]) if li[K.I_N] > start else int(li[K.I_SEQ])
        self._objects = {k: v for k, v in self._objects.items() if k >= low or k == cur}
        self._prune_at = 2 * len(self._objects) + 64


def check_delay(name: str, value: object) -> None:
    """Raise :class:`InvalidInputError` unless ``value`` is None or a finite time >= 0 [s]."""
    if value is not None and not (isinstance(value, int | float) and math.isfinite(value) and value >= 0.0):
        raise InvalidInputError(name, "a finite time >= 0 [s]", repr(value))


def _store(cap: int, width: int) -> tuple[np.ndarray, ...]:
    """Empty ring arrays: times, seqs, rows, used, and the heap (arrival, seq, copy)."""
    i64 = np.int64
    return (np.zeros(cap), np.full(cap, -1, dtype=i64), np.zeros((cap, width)), np.zeros(cap, dtype=np.int8),
            np.zeros(2 * cap), np.zeros(2 * cap, dtype=i64), np.zeros(2 * cap, dtype=i64))  # fmt: skip


def _as_time(t: object) -> float:
    try:
        return float(t)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InvalidInputError("t", "a finite time [s]", repr(t)) from None
