"""Network transport of the two channels over Zenoh: one endpoint per process.

A :class:`MasterLink` (operator side) sends :class:`MasterCommand` and receives
:class:`SlaveFeedback`; a :class:`SlaveLink` (robot side) does the opposite. Both mirror
the in-process delay line: ``send(t, payload) -> Message``, ``receive(t) -> Delivery |
None`` (the newest message by sequence number, with its age), ``stats``.

Key expressions, for a robot named ``<robot>``::

    mmteleop/<robot>/cmd                 master -> slave   MasterCommand
    mmteleop/<robot>/state               slave -> master   SlaveFeedback
    mmteleop/<robot>/ping/master         master -> slave   Ping  (slave answers)
    mmteleop/<robot>/pong/<session>      slave -> master   Pong
    mmteleop/<robot>/ping/slave          slave -> master   Ping  (masters answer)
    mmteleop/<robot>/pong/slave          master -> slave   Pong
    mmteleop/<robot>/control/hello       master -> slave   Hello, Bye
    mmteleop/<robot>/control/reply/<session>  slave -> master  HelloReply

(``<session>`` is the master's session id in 16 hex digits.)

The slave listens on ``config.endpoint`` and the master connects to it; multicast and
gossip scouting are off and nothing else listens, so the link goes where it is told and
nowhere else (two machines: give the slave's address).

Receiving. Zenoh keeps arrivals in a ring of ``max_inbox`` samples (in Rust: no Python
thread on the data path). :meth:`receive` (the caller's thread) takes them, stamped with
the link's clock as arrival time, passes them through the :class:`ReceiverGuard` (bad
schema, non-finite values, a command from a master that does not hold the robot, an old
or replayed sequence number, a stamp later than the arrival after offset correction:
dropped and counted; :mod:`~mmteleop.channel.intake` reads of each arrival only what
the guard checks and decodes in full only the newest accepted one), then through the optional delay
injection (a hold-back queue: a message becomes visible at its arrival plus ``delay +
U(0, jitter)``, redrawn per message, with loss and duplication, seedable), and keeps the
newest. The age it reports is ``t - (t_send - offset)`` with the clock offset measured
by pings (:mod:`~mmteleop.channel.clock_sync`): the network's own delay plus the
injected one plus the time the message has waited to be read or replaced. While the
clock is not synchronised yet, arrivals wait in the inbox, so nothing is lost and the
ages are right once it is. A receiver that stops reading for so long that the ring fills
loses the oldest arrivals; they show as ``missing`` sequence numbers.
"""

from __future__ import annotations

import heapq
import json
import math
import os
import secrets
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Generic, Literal, Self, TypeVar

import numpy as np

from mmteleop._frozen import maker
from mmteleop.channel.clock_sync import ClockSync, Ping, Pong
from mmteleop.channel.codec import DecodeError, decode, encode, encode_fields
from mmteleop.channel.config import ChannelConfig
from mmteleop.channel.intake import Intake
from mmteleop.channel.message import Delivery, Message
from mmteleop.channel.receiver_guard import (
    Bye,
    GuardConfig,
    Hello,
    HelloReply,
    MasterLock,
    ReceiverGuard,
)
from mmteleop.configtools import require
from mmteleop.control.messages import MasterCommand, SlaveFeedback
from mmteleop.errors import InvalidInputError, MMTeleopError

Congestion = Literal["block", "drop"]
S = TypeVar("S")
R = TypeVar("R")

MSG_NO_SLAVE = (
    "no slave answered the hello on '{key}' within {timeout:g} s; is the slave of robot "
    "'{robot}' running and listening on {endpoint}?"
)
MSG_NOT_SYNCED = (
    "clock of the peer not synchronised within {timeout:g} s (no pong on '{key}'); is the peer running?"
)
MSG_NOT_CONNECTED = "master session {session:#018x} does not hold robot '{robot}': call connect() first"
MSG_TIME_BACKWARDS = "a finite time [s] not earlier than the previous {what} at {last!r} s"
_BAD_KEY_CHARS = set("/*$?#")


_message, _delivery, _command = maker(Message), maker(Delivery), maker(MasterCommand)


class TransportError(MMTeleopError, RuntimeError):
    """The network transport cannot do what was asked (no peer, not connected)."""


class MasterRefusedError(TransportError):
    """The slave refused this master: another master holds the robot.

    Attributes:
        holder: Session id of the master that holds the robot.
    """

    def __init__(self, message: str, holder: int) -> None:
        self.holder = holder
        super().__init__(message)


@dataclass(frozen=True)
class InjectionConfig:
    """Delay added on top of the network's own, at the receiver (hold-back queue).

    The semantics of the in-process delay line's ``"ordered"`` policy: each message (and
    each duplicate) gets ``delay + U(0, jitter)`` when it arrives; the newest sequence
    number that has become visible wins.

    Attributes:
        delay: Constant part [s].
        jitter: Width [s] of the uniform random part.
        loss: Probability that a message is dropped, in ``[0, 1)``.
        duplicate: Probability that a message is seen twice, in ``[0, 1]``.
        seed: Seed of the random generator.
    """

    delay: float = 0.0
    jitter: float = 0.0
    loss: float = 0.0
    duplicate: float = 0.0
    seed: int = 0

    def validate(self) -> None:
        """Range checks: the delay line's own (:class:`ChannelConfig`), one set of rules.

        Raises:
            ConfigError: A negative delay or jitter, or a probability out of range.
        """
        ChannelConfig(
            delay=self.delay, jitter=self.jitter, loss=self.loss, duplicate=self.duplicate
        ).validate()

    @property
    def active(self) -> bool:
        """Whether anything is injected at all."""
        return self.delay > 0 or self.jitter > 0 or self.loss > 0 or self.duplicate > 0


@dataclass(frozen=True)
class ZenohLinkConfig:
    """One endpoint of the network transport.

    Attributes:
        robot: Name of the robot: the second segment of every key expression.
        endpoint: Zenoh locator the slave listens on and the master connects to. The
            default stays on this machine.
        name: Name of this master in refusal messages (default ``host:pid``).
        ping_period: Time [s] between pings once the clock is synchronised (faster,
            every 10 ms, until ``sync_min`` exchanges are in).
        sync_window: Ping exchanges the clock estimate looks back over.
        sync_min: Exchanges before the burst of pings slows to ``ping_period``.
        sync_timeout: How long [s] opening waits for the first exchange.
        hello_timeout: How long [s] a master waits for the slave's answer.
        lock_timeout: A master silent for longer than this [s] loses the robot.
        congestion: What a send does when Zenoh's transmit queue is full: ``"block"``
            waits (no loss; the default, as the loop's zero-loss requirement on a loaded
            machine needs it: with ``"drop"`` a 2-core machine lost messages), ``"drop"``
            drops after Zenoh's short wait (the loop never stalls on the network; the
            receiver counts the gap as ``missing``).
        max_inbox: Arrivals the Zenoh ring keeps between two :meth:`receive` calls; beyond
            it the oldest are lost (counted as ``missing``).
        low_latency: Use Zenoh's low-latency unicast transport: no transmit queue and no
            transmit thread, a send writes to the socket in the caller's thread. Zenoh
            requires QoS off for it, so the REAL_TIME priority is not kept and
            ``congestion = "drop"`` has no queue to drop from (a send waits for the
            socket); a message must fit one batch (64 KiB: only a feedback with a huge
            ``extra`` would not). Used only where both ends enable it (else Zenoh falls
            back to its usual transport).
        guard: Receiver checks.
        inject: Delay injection on top of the network.
    """

    robot: str = "robot"
    endpoint: str = "tcp/127.0.0.1:7447"
    name: str = ""
    ping_period: float = 0.2
    sync_window: int = 16
    sync_min: int = 4
    sync_timeout: float = 5.0
    hello_timeout: float = 2.0
    lock_timeout: float = 1.0
    congestion: Congestion = "block"
    max_inbox: int = 100_000
    low_latency: bool = False
    guard: GuardConfig = field(default_factory=GuardConfig)
    inject: InjectionConfig = field(default_factory=InjectionConfig)

    def validate(self) -> None:
        """Range checks.

        Raises:
            ConfigError: An empty robot name or one with a key-expression character, a
                non-positive period or timeout, a ping period not below the lock timeout.
        """
        require(
            bool(self.robot) and not (_BAD_KEY_CHARS & set(self.robot)),
            "robot",
            f"expected a non-empty name without any of '/*$?#', got {self.robot!r}",
        )
        require(
            "/" in self.endpoint,
            "endpoint",
            f"expected a locator like 'tcp/127.0.0.1:7447', got {self.endpoint!r}",
        )
        for key in ("ping_period", "sync_timeout", "hello_timeout", "lock_timeout"):
            v = getattr(self, key)
            require(v > 0, key, f"expected a time > 0 s, got {v!r}")
        require(
            self.ping_period < self.lock_timeout,
            "ping_period",
            f"expected less than lock_timeout ({self.lock_timeout!r} s), got {self.ping_period!r}",
        )
        require(self.sync_window >= 1, "sync_window", f"expected >= 1, got {self.sync_window!r}")
        require(self.sync_min >= 1, "sync_min", f"expected >= 1, got {self.sync_min!r}")
        require(
            self.congestion in ("block", "drop"),
            "congestion",
            f"expected one of ['block', 'drop'], got {self.congestion!r}",
        )
        require(self.max_inbox >= 1, "max_inbox", f"expected >= 1, got {self.max_inbox!r}")
        require(
            isinstance(self.low_latency, bool), "low_latency", f"expected a bool, got {self.low_latency!r}"
        )
        self.guard.validate()
        self.inject.validate()


def zenoh_config(
    listen: tuple[str, ...] = (), connect: tuple[str, ...] = (), low_latency: bool = False
) -> Any:
    """Build a peer-mode Zenoh configuration that listens and connects exactly where told.

    Multicast and gossip scouting are off, and the default listener (every interface)
    is replaced by ``listen``, so no traffic goes anywhere else. ``low_latency``: Zenoh's
    low-latency unicast transport, with QoS off as it requires
    (:attr:`ZenohLinkConfig.low_latency`).
    """
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if low_latency:
        c.insert_json5("transport/unicast/lowlatency", "true")
        c.insert_json5("transport/unicast/qos/enabled", "false")
    return c


@dataclass(frozen=True)
class LinkStats:
    """Counts of one endpoint (the first six as in the in-process delay line).

    Attributes:
        sent: Messages this endpoint sent.
        lost: Arrivals dropped by injected loss.
        duplicated: Extra copies made by injected duplication.
        delivered: Distinct messages :meth:`receive` has returned at least once.
        dropped_old: Accepted messages never used because a newer one became visible
            first (or a duplicate of one in use).
        reordered: Always 0 (the newest sequence number wins; kept for the same shape).
        received: Samples that arrived from the network.
        accepted: Of those, passed by the guard.
        missing: Sequence numbers skipped between accepted messages (network loss).
        dropped: Samples the guard dropped, by reason (:class:`DropReason` values).
    """

    sent: int
    lost: int
    duplicated: int
    delivered: int
    dropped_old: int
    reordered: int
    received: int
    accepted: int
    missing: int
    dropped: dict[str, int]


def _new_id() -> int:
    return secrets.randbits(63) | 1  # never 0: 0 is MasterCommand's "no session"


def _hex(i: int) -> str:
    return f"{i:016x}"


class _Endpoint(Generic[S, R]):
    """What both ends share: session, inbox, guard, clock sync, injection, pings."""

    _send_type: type
    _recv_type: type
    _send_suffix: str
    _recv_suffix: str

    def __init__(self, config: ZenohLinkConfig | None, clock: Callable[[], float]) -> None:
        self.config = config or ZenohLinkConfig()
        self.config.validate()
        self.clock = clock
        self.id = _new_id()
        self._prefix = f"mmteleop/{self.config.robot}"
        self._guard = ReceiverGuard(self.config.guard)
        self._intake = Intake(self._guard, self._recv_type)
        self._inject = self.config.inject.active  # the config is frozen
        self._sync = ClockSync(self.config.sync_window)
        self._inbox: deque[tuple[float, bytes]] = deque()
        self._data: Any = None
        self._waiting_until: float | None = None  # deadline of a wait() in progress
        self._next_tick = 0.0  # when the ping thread wakes next (time.monotonic)
        self._ping_soon = False  # ask the ping thread for a ping now
        self._rng = np.random.default_rng(self.config.inject.seed)
        self._flight: list[tuple[float, int, int, Message[R]]] = []
        self._current: Message[R] | None = None
        self._returned = -1  # seq of the message receive() last handed out
        self._seq = 0
        self._ping_seq = 0
        self._last_send = -math.inf
        self._last_receive = -math.inf
        self._counts = {k: 0 for k in ("sent", "lost", "duplicated", "delivered", "dropped_old", "received")}
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._ping_thread: threading.Thread | None = None
        self._session: Any = None
        self._subs: list[Any] = []
        self._pub: Any = None
        self._ping_pub: Any = None

    # ---------------------------------------------------------------- lifecycle

    def _zenoh_config(self) -> Any:
        raise NotImplementedError

    def _declare(self) -> None:
        raise NotImplementedError

    def open(self) -> Self:
        """Open the Zenoh session and declare publishers and subscribers."""
        import zenoh

        self._session = zenoh.open(self._zenoh_config())
        self._pub = self._session.declare_publisher(
            f"{self._prefix}/{self._send_suffix}",
            express=True,
            congestion_control=zenoh.CongestionControl.BLOCK
            if self.config.congestion == "block"
            else zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.REAL_TIME,
        )
        # A ring in Zenoh (Rust) holds arrivals until receive() takes them: no Python
        # thread on the data path, and a receiver that stops polling loses the oldest
        # (seen as missing sequence numbers) instead of stalling the session.
        self._data = self._session.declare_subscriber(
            f"{self._prefix}/{self._recv_suffix}", zenoh.handlers.RingChannel(self.config.max_inbox)
        )
        self._subs.append(self._data)
        self._declare()
        self._ping_thread = threading.Thread(target=self._ping_loop, name="mmteleop-ping", daemon=True)
        self._ping_thread.start()
        return self

    def close(self) -> None:
        """Stop pinging, undeclare everything and close the session (idempotent)."""
        self._stop.set()
        self._wake.set()
        if self._ping_thread is not None:
            self._ping_thread.join(timeout=2.0)
            self._ping_thread = None
        if self._session is not None:
            self._before_close()
            for s in self._subs:
                s.undeclare()
            self._subs.clear()
            self._session.close()
            self._session = None

    def _before_close(self) -> None:
        pass

    def __enter__(self) -> Self:
        return self.open() if self._session is None else self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def zenoh_session(self) -> Any:
        """The endpoint's Zenoh session (``None`` while closed), e.g. for extra keys."""
        return self._session

    # ---------------------------------------------------------------- clock

    @property
    def clock_sync(self) -> ClockSync:
        """The current estimate of the peer's clock offset and round trip."""
        return self._sync

    def wait_synced(self, timeout: float | None = None) -> None:
        """Block until the first ping exchange is in.

        Raises:
            TransportError: None within ``timeout`` [s] (default ``config.sync_timeout``).
        """
        timeout = self.config.sync_timeout if timeout is None else timeout
        deadline = time.monotonic() + timeout
        while not self._sync.synced:
            if time.monotonic() > deadline:
                raise TransportError(
                    MSG_NOT_SYNCED.format(timeout=timeout, key=f"{self._prefix}/{self._pong_key()}")
                )
            time.sleep(0.002)

    def _pong_key(self) -> str:
        raise NotImplementedError

    def _ping_target(self) -> bool:
        return True

    def _ping_loop(self) -> None:
        # Pings go out every 10 ms until sync_min exchanges are in, then every
        # ping_period; in between the thread sleeps, waking early only to end a wait()
        # whose deadline has passed (no extra pings then: each exchange costs both
        # processes a callback and a send, which would land on the data path).
        next_ping = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if self._ping_soon:
                self._ping_soon, next_ping = False, now
            if now >= next_ping:
                if self._ping_target():
                    self._ping_seq += 1
                    self._ping_pub.put(encode(Message(self._ping_seq, self.clock(), Ping(self.id))))
                fast = self._sync.count < self.config.sync_min
                next_ping = now + (0.01 if fast else self.config.ping_period)
            self._end_wait()
            tick = next_ping
            until = self._waiting_until
            if until is not None:
                tick = min(tick, max(until, now + 0.001))
            self._next_tick = tick
            self._wake.wait(max(tick - time.monotonic(), 0.0))
            self._wake.clear()

    def _answer_ping(self, data: bytes, key: str, answerer: int) -> Ping | None:
        t1 = self.clock()
        try:
            msg = decode(data, Ping)
        except DecodeError:
            return None
        pong = Message(msg.seq, self.clock(), Pong(msg.seq, msg.t_send, t1, answerer))
        self._session.put(key, encode(pong), express=True)
        return msg.payload  # type: ignore[no-any-return]

    def _take_pong(self, data: bytes, answerer: int | None = None) -> None:
        t3 = self.clock()
        try:
            msg = decode(data, Pong)
        except DecodeError:
            return
        p: Pong = msg.payload
        if answerer is not None and p.answerer != answerer:
            return
        self._sync.add(p.t0, p.t1, msg.t_send, t3)

    # ---------------------------------------------------------------- data

    def _take_arrivals(self) -> None:
        # Stamped with the clock now, not the caller's t: a t read before a descheduled
        # stretch would make fresh messages look as if they came from the future. The
        # clock is read once, after the ring is drained, so that no message (not even
        # one that lands during the drain) is stamped earlier than it arrived.
        take = self._data.try_recv
        sample = take()
        if sample is None:
            return
        taken = []
        while sample is not None:
            if p := sample.payload:  # empty: a wake-up of wait(), not a message
                taken.append(p.to_bytes())
            sample = take()
        if taken:
            t = self.clock()
            self._inbox.extend([(t, b) for b in taken])

    def wait(self, timeout: float) -> bool:
        """Block until something has arrived; whether something did within ``timeout`` [s].

        For event-driven callers (tests, benchmarks); a fixed-rate loop just calls
        :meth:`receive` every period. It blocks inside Zenoh without holding the GIL;
        the ping thread ends a wait that is over by a local, empty sample, so the bound
        is ``timeout`` plus up to one ping period.
        """
        if self._inbox:
            return True
        deadline = time.monotonic() + timeout
        sample = self._data.try_recv()
        while sample is None or not sample.payload:
            if time.monotonic() >= deadline:
                return False
            self._waiting_until = deadline
            if deadline < self._next_tick:
                self._wake.set()  # the ping thread sleeps past this deadline: let it know
            try:
                sample = self._data.recv()
            finally:
                self._waiting_until = None
        self._inbox.append((self.clock(), sample.payload.to_bytes()))
        return True

    def _end_wait(self) -> None:
        # The ping thread's side of wait(): an empty sample that only this session sees.
        import zenoh

        until = self._waiting_until
        if until is not None and time.monotonic() >= until:
            self._session.put(
                f"{self._prefix}/{self._recv_suffix}",
                b"",
                allowed_destination=zenoh.Locality.SESSION_LOCAL,
            )

    def send(self, t: float, payload: S) -> Message[S]:
        """Send ``payload`` stamped ``t`` [s] (this endpoint's clock); return the message.

        Raises:
            InvalidInputError: ``payload`` of the wrong type, ``t`` not finite or earlier
                than the previous send.
            TransportError: The endpoint is not open (or, for a master, does not hold
                the robot).
        """
        if type(payload) is not self._send_type:
            raise InvalidInputError("payload", f"a {self._send_type.__name__}", type(payload).__name__)
        if type(t) is not float or not t >= self._last_send or t - t != 0.0:  # fast path first
            t = _check_time(t, self._last_send, "send")
        session = self._prepare(payload)
        self._last_send = t
        seq = self._seq
        # The bytes go out first; the envelope returned to the caller is built after the
        # put, off the path of the message.
        self._pub.put(encode_fields(seq, t, payload, session))
        self._seq = seq + 1
        self._counts["sent"] += 1
        return _message(seq, t, self._stamped(payload, session))

    def _prepare(self, payload: S) -> int | None:
        # Checks before a send; returns the session id to stamp into the payload (None: as it is).
        if self._pub is None:
            raise TransportError("the link is not open: call open() or use it in a with block")
        return None

    def _stamped(self, payload: S, session: int | None) -> S:
        return payload

    def _holder(self) -> int | None:
        return None

    def _accepted(self, msg: Message[R], t_arrival: float) -> None:
        pass

    def receive(self, t: float) -> Delivery[R] | None:
        """Return the newest message at local time ``t`` [s] with its age (``None`` before any).

        ``t`` must be read from this endpoint's :attr:`clock` (arrivals are stamped with it).

        Raises:
            InvalidInputError: ``t`` not finite or earlier than the previous receive.
        """
        if type(t) is not float or not t >= self._last_receive or t - t != 0.0:  # fast path first
            t = _check_time(t, self._last_receive, "receive")
        self._last_receive = t
        self._start_domain()
        self._take_arrivals()
        sync = self._sync
        inbox, inject = self._inbox, self._inject
        if inbox and sync.synced:
            self._counts["received"] += len(inbox)
            # Only what the guard checks is read of each arrival; the newest accepted
            # one is built (with injection every accepted one: each gets its own delay).
            newest, t_arr, accepted = self._intake.drain(
                inbox, sync.offset, sync.uncertainty, self._holder(), self._hold_back if inject else None
            )
            if newest is not None:
                # Stamps do not decrease along the inbox: the last accepted one says it all.
                self._accepted(newest, t_arr)
                if not inject:
                    # Each accepted arrival would have replaced the one before it.
                    self._counts["dropped_old"] += accepted - 1
                    self._offer(newest)
        if inject and sync.synced:
            self._release(t)
        cur = self._current
        if cur is None:
            return None
        if cur.seq != self._returned:
            self._returned = cur.seq
            self._counts["delivered"] += 1
        return _delivery(cur, sync.age(t, cur.t_send))

    def _start_domain(self) -> None:
        pass

    def _offer(self, msg: Message[R]) -> None:
        cur = self._current
        if cur is not None:
            if msg.seq <= cur.seq:  # an injected duplicate or a late, reordered one
                self._counts["dropped_old"] += 1
                return
            if cur.seq != self._returned:  # superseded before receive() handed it out
                self._counts["dropped_old"] += 1
        self._current = msg

    def _hold_back(self, t_arr: float, msg: Message[R]) -> None:
        # Four draws per message whatever the outcome, as the in-process delay line does.
        inj = self.config.inject
        u_loss, u_delay, u_dup, u_dup_delay = self._rng.random(4)
        if u_loss < inj.loss:
            self._counts["lost"] += 1
            return
        heapq.heappush(self._flight, (t_arr + inj.delay + inj.jitter * u_delay, msg.seq, 0, msg))
        if u_dup < inj.duplicate:
            self._counts["duplicated"] += 1
            heapq.heappush(self._flight, (t_arr + inj.delay + inj.jitter * u_dup_delay, msg.seq, 1, msg))

    def _release(self, t: float) -> None:
        while self._flight and self._flight[0][0] <= t:
            self._offer(heapq.heappop(self._flight)[3])

    @property
    def stats(self) -> LinkStats:
        """What this endpoint has done so far."""
        g, c = self._guard, self._counts
        return LinkStats(
            sent=c["sent"],
            lost=c["lost"],
            duplicated=c["duplicated"],
            delivered=c["delivered"],
            dropped_old=c["dropped_old"],
            reordered=0,
            received=c["received"],
            accepted=g.accepted,
            missing=g.missing,
            dropped=dict(g.dropped),
        )


def _check_time(t: float, last: float, what: str) -> float:
    try:
        t = float(t)
    except (TypeError, ValueError):
        raise InvalidInputError("t", "a finite time [s]", repr(t)) from None
    if not math.isfinite(t) or t < last:
        raise InvalidInputError("t", MSG_TIME_BACKWARDS.format(what=what, last=last), repr(t))
    return t


class MasterLink(_Endpoint[MasterCommand, SlaveFeedback]):
    """Operator-side endpoint: sends commands, receives the slave's feedback.

    Use: ``with MasterLink(config) as link: link.connect(); link.send(t, cmd); ...``.
    Every command sent carries this link's session id (a ``MasterCommand`` with another
    ``session`` is re-stamped).

    Args:
        config: Endpoint configuration; checked here.
        clock: The local clock [s] the caller's ``t`` comes from.

    Raises:
        ConfigError: ``config`` fails its range checks.
    """

    _send_type = MasterCommand
    _recv_type = SlaveFeedback
    _send_suffix = "cmd"
    _recv_suffix = "state"

    def __init__(
        self, config: ZenohLinkConfig | None = None, clock: Callable[[], float] = time.monotonic
    ) -> None:
        super().__init__(config, clock)
        self.session = self.id
        self.name = self.config.name or f"{socket.gethostname()}:{os.getpid()}"
        self.holds_robot = False
        self._reply: HelloReply | None = None
        self._replied = threading.Event()
        self._control_seq = 0

    def _zenoh_config(self) -> Any:
        return zenoh_config(connect=(self.config.endpoint,), low_latency=self.config.low_latency)

    def _pong_key(self) -> str:
        return f"pong/{_hex(self.session)}"

    def _declare(self) -> None:
        p, s = self._prefix, self._session
        self._ping_pub = s.declare_publisher(f"{p}/ping/master", express=True)
        self._subs.append(s.declare_subscriber(f"{p}/{self._pong_key()}", self._on_pong))
        self._subs.append(s.declare_subscriber(f"{p}/ping/slave", self._on_ping))
        self._subs.append(s.declare_subscriber(f"{p}/control/reply/{_hex(self.session)}", self._on_reply))

    def _on_pong(self, sample: Any) -> None:
        self._take_pong(sample.payload.to_bytes())

    def _on_ping(self, sample: Any) -> None:
        self._answer_ping(sample.payload.to_bytes(), f"{self._prefix}/pong/slave", self.session)

    def _on_reply(self, sample: Any) -> None:
        try:
            msg = decode(sample.payload.to_bytes(), HelloReply)
        except DecodeError:
            return
        if msg.payload.session == self.session:
            self._reply = msg.payload
            self._replied.set()

    def _control(self, payload: Hello | Bye) -> None:
        self._control_seq += 1
        msg = Message(self._control_seq, self.clock(), payload)
        self._session.put(f"{self._prefix}/control/hello", encode(msg))

    def connect(self, timeout: float | None = None) -> None:
        """Ask the slave for the robot; return once this master holds it and the clock is synced.

        Raises:
            MasterRefusedError: Another master holds the robot (the message says which).
            TransportError: No slave answered within ``timeout`` [s] (default
                ``config.hello_timeout``), or the clock did not synchronise.
        """
        if self._session is None:
            self.open()
        timeout = self.config.hello_timeout if timeout is None else timeout
        deadline = time.monotonic() + timeout
        self._replied.clear()
        # The slave's subscriber may not be matched yet: repeat the hello until answered.
        while True:
            self._control(Hello(self.session, self.name))
            if self._replied.wait(0.05):
                break
            if time.monotonic() > deadline:
                raise TransportError(
                    MSG_NO_SLAVE.format(
                        key=f"{self._prefix}/control/hello",
                        timeout=timeout,
                        robot=self.config.robot,
                        endpoint=self.config.endpoint,
                    )
                )
        reply = self._reply
        if reply is None or not reply.accepted:
            holder = reply.holder if reply is not None else 0
            raise MasterRefusedError(reply.reason if reply else "refused", holder)
        self.holds_robot = True
        self._new_domain = True  # the slave may have restarted: its seq starts again
        self.wait_synced()

    _new_domain = False

    def _start_domain(self) -> None:
        if self._new_domain:
            self._new_domain = False
            self._guard.reset()
            self._current, self._returned = None, -1
            self._flight.clear()

    def _prepare(self, payload: MasterCommand) -> int | None:
        super()._prepare(payload)
        if not self.holds_robot:
            raise TransportError(MSG_NOT_CONNECTED.format(session=self.session, robot=self.config.robot))
        return self.session

    def _stamped(self, payload: MasterCommand, session: int | None) -> MasterCommand:
        # Every command sent carries this link's session id.
        if payload.session != session:
            payload = _command(payload.twist_ee, payload.clutch, self.session)
        return payload

    def _before_close(self) -> None:
        if self.holds_robot:
            self._control(Bye(self.session))
            self.holds_robot = False


class SlaveLink(_Endpoint[SlaveFeedback, MasterCommand]):
    """Robot-side endpoint: receives commands from the one master that holds the robot.

    Listens on ``config.endpoint``. A master's hello is granted when no master holds the
    robot (or the holder has been silent for ``config.lock_timeout``), refused with
    :data:`~mmteleop.channel.receiver_guard.MSG_MASTER_REFUSED` otherwise. Commands of
    any other session are dropped (reason ``"not_holder"``).

    Args:
        config: Endpoint configuration; checked here.
        clock: The local clock [s] the caller's ``t`` comes from.

    Raises:
        ConfigError: ``config`` fails its range checks.
    """

    _send_type = SlaveFeedback
    _recv_type = MasterCommand
    _send_suffix = "state"
    _recv_suffix = "cmd"

    def __init__(
        self, config: ZenohLinkConfig | None = None, clock: Callable[[], float] = time.monotonic
    ) -> None:
        super().__init__(config, clock)
        self.lock = MasterLock(self.config.robot, self.config.lock_timeout)
        self._lock_mutex = threading.Lock()
        self._grants_seen = 0

    def _zenoh_config(self) -> Any:
        return zenoh_config(listen=(self.config.endpoint,), low_latency=self.config.low_latency)

    def _pong_key(self) -> str:
        return "pong/slave"

    def _declare(self) -> None:
        p, s = self._prefix, self._session
        self._ping_pub = s.declare_publisher(f"{p}/ping/slave", express=True)
        self._subs.append(s.declare_subscriber(f"{p}/pong/slave", self._on_pong))
        self._subs.append(s.declare_subscriber(f"{p}/ping/master", self._on_ping))
        self._subs.append(s.declare_subscriber(f"{p}/control/hello", self._on_control))

    def _ping_target(self) -> bool:
        return self.lock.holder is not None

    def _on_pong(self, sample: Any) -> None:
        holder = self.lock.holder
        if holder is not None:
            self._take_pong(sample.payload.to_bytes(), answerer=holder)

    def _on_ping(self, sample: Any) -> None:
        data = sample.payload.to_bytes()
        try:
            origin = decode(data, Ping).payload.origin
        except DecodeError:
            return
        self._answer_ping(data, f"{self._prefix}/pong/{_hex(origin)}", self.id)
        with self._lock_mutex:
            self.lock.seen(origin, self.clock())

    def _on_control(self, sample: Any) -> None:
        try:
            msg = decode(sample.payload.to_bytes())
        except DecodeError:
            return
        p = msg.payload
        with self._lock_mutex:
            if isinstance(p, Bye):
                self.lock.bye(p)
                return
            if not isinstance(p, Hello):
                return
            before = self.lock.holder
            reply = self.lock.hello(p, self.clock())
            if reply.accepted and before != p.session:
                # A new master: its clock and its sequence numbers are new.
                self._sync = ClockSync(self.config.sync_window)
                self._ping_soon = True
                self._wake.set()
        out = Message(msg.seq, self.clock(), reply)
        self._session.put(f"{self._prefix}/control/reply/{_hex(p.session)}", encode(out))

    def _holder(self) -> int | None:
        return self.lock.holder

    def _accepted(self, msg: Message[MasterCommand], t_arrival: float) -> None:
        with self._lock_mutex:
            self.lock.seen(msg.payload.session, t_arrival)

    def _start_domain(self) -> None:
        grants = self.lock.grants
        if grants != self._grants_seen:
            self._grants_seen = grants
            self._guard.reset()
            self._current, self._returned = None, -1
            self._flight.clear()
