"""What both ends of the Zenoh transport share: session, data path, injection, counts, events."""

from __future__ import annotations

import math
import secrets
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, ClassVar, Generic, Self, TypeVar

from mmteleop._frozen import maker
from mmteleop.channel.auth import TAG_SIZE, Mac
from mmteleop.channel.clock_sync import ClockSync
from mmteleop.channel.codec import encode_fields
from mmteleop.channel.delay_line import DelayLine
from mmteleop.channel.intake import Intake
from mmteleop.channel.message import Delivery, Message
from mmteleop.channel.receiver_guard import DropReason, ReceiverGuard
from mmteleop.channel.zenoh.config import Clock, Events, TransportError, ZenohLinkConfig, zenoh_config
from mmteleop.channel.zenoh.sync import Pinger
from mmteleop.errors import InvalidInputError

S = TypeVar("S")
R = TypeVar("R")

MSG_TIME_BACKWARDS = "a finite time [s] not earlier than the previous {what} at {last!r} s"
_message, _delivery = maker(Message), maker(Delivery)
_INJECTED = ("lost", "duplicated", "dropped_old")  # the counts the injection's delay line keeps
#: How often [s] a link reports its drops (an event, while there are new ones).
REPORT_PERIOD = 2.0


def _no_events(kind: str, text: str) -> None:
    pass


@dataclass(frozen=True)
class LinkStats:
    """Counts of one endpoint (the first six as in the in-process delay line's stats).

    Attributes:
        sent: Messages this endpoint sent.
        lost, duplicated: Accepted arrivals dropped, copied by the injection.
        delivered: Distinct messages :meth:`receive` has returned at least once.
        dropped_old: Accepted messages never used (a newer one became visible first)
            and duplicates of one in use.
        reordered: Always 0 (the newest sequence number wins; kept for the same shape).
        received, accepted: Samples that arrived on the data key; of those, passed by the guard.
        missing: Sequence numbers skipped between accepted messages (network loss).
        dropped: Samples dropped, by reason (:class:`DropReason` values): the data key's
            and the control keys' (hello, bye, ping, pong). Only messages with this
            session's tag count anywhere else: a forgery is ``"auth"`` and nothing more.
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


class Endpoint(Generic[S, R]):
    """One end: sends ``S``, receives ``R``; a role (:attr:`_role`) sets the keys.

    Args:
        config: Endpoint configuration; checked here.
        clock: The local clock [s] the caller's ``t`` comes from.
        events: Told ``(kind, text)`` of what happens: a master connected, refused, lost,
            drops (every :data:`REPORT_PERIOD` s while there are new ones); from any thread.

    Raises:
        ConfigError: ``config`` fails its range checks, or its key file cannot be used.
    """

    _send_type: ClassVar[type]
    _recv_type: ClassVar[type]
    _role: ClassVar[str]  # "master" (connects, sends on cmd) or "slave" (listens, sends on state)
    _pong_key: str  # where this end's pongs come (after the prefix)

    def __init__(
        self,
        config: ZenohLinkConfig | None = None,
        clock: Clock = time.monotonic,
        events: Events = _no_events,
    ) -> None:
        self.config = config or ZenohLinkConfig()
        self.config.validate()
        self.clock = clock
        self.events = events
        self.id = secrets.randbits(63) | 1  # never 0: 0 is MasterCommand's "no session"
        self._prefix = f"mmteleop/{self.config.robot}"
        self._secret = self.config.secret()
        # The session's keys (None: no session): what this end sends, what it receives.
        self._tx: Mac | None = None
        self._rx: Mac | None = None
        self._mutex = threading.RLock()  # the lock, the keys and the control counts, across threads
        self._control: dict[str, int] = {}  # control messages dropped (Zenoh's threads), by reason
        self._reported: dict[str, int] = {}
        self._next_report = -math.inf
        self._guard = ReceiverGuard(self.config.guard)
        self._intake = Intake(self._guard, self._recv_type)
        self._pinger = Pinger(self.config, clock, self.id, lambda: (self._tx, self._rx), self._drop)
        self._inbox: deque[tuple[float, bytes]] = deque()
        self._data: Any = None
        self._line: DelayLine[Message[R]] | None = None  # the injection (None: none)
        self._current: Message[R] | None = None
        self._returned = -1  # seq of the message receive() last handed out
        self._domain_seen = 0
        self._seq = 0
        self._last_send = -math.inf
        self._last_receive = -math.inf
        self._counts = {k: 0 for k in ("sent", "lost", "duplicated", "delivered", "dropped_old", "received")}
        self._session: Any = None
        self._subs: list[Any] = []
        self._pub: Any = None
        self._reset()

    def _declare(self) -> Any:
        raise NotImplementedError  # the role's control subscriber

    def _on_pong(self, sample: Any) -> None:
        self._pinger.take_pong(sample.payload.to_bytes())

    def _on_ping(self, sample: Any) -> None:
        raise NotImplementedError

    def open(self) -> Self:
        """Open the Zenoh session and declare publishers and subscribers."""
        import zenoh

        c, p, master = self.config, self._prefix, self._role == "master"
        listen, connect = ((), (c.endpoint,)) if master else ((c.endpoint,), ())
        s = self._session = zenoh.open(zenoh_config(listen, connect, c.low_latency, c.tls_dir, c.zenoh_file))
        cc = zenoh.CongestionControl.BLOCK if c.congestion == "block" else zenoh.CongestionControl.DROP
        send, recv, peer = ("cmd", "state", "slave") if master else ("state", "cmd", "master")
        self._pub = s.declare_publisher(
            f"{p}/{send}", express=True, congestion_control=cc, priority=zenoh.Priority.REAL_TIME
        )
        # A ring in Zenoh (Rust) holds arrivals until receive() takes them: no Python
        # thread on the data path, and a receiver that stops polling loses the oldest
        # (seen as missing sequence numbers) instead of stalling the session.
        data_key = f"{p}/{recv}"
        self._data = s.declare_subscriber(data_key, zenoh.handlers.RingChannel(c.max_inbox))
        self._subs.append(self._data)
        # The ping thread's side of wait(): an empty sample that only this session sees.
        local = zenoh.Locality.SESSION_LOCAL
        for key, on in ((self._pong_key, self._on_pong), (f"ping/{peer}", self._on_ping)):
            self._subs.append(s.declare_subscriber(f"{p}/{key}", on))
        self._subs.append(self._declare())
        end_wait = lambda: s.put(data_key, b"", allowed_destination=local)  # noqa: E731
        self._pinger.start(s, f"{p}/ping/{self._role}", self._ping_target, end_wait)
        return self

    def close(self) -> None:
        """Stop pinging, undeclare everything and close the session (idempotent)."""
        self._pinger.stop()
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

    @property
    def clock_sync(self) -> ClockSync:
        """The current estimate of the peer's clock offset and round trip."""
        return self._pinger.sync

    def wait_synced(self, timeout: float | None = None) -> None:
        """Block until the first ping exchange is in.

        Raises:
            TransportError: None within ``timeout`` [s] (default ``config.sync_timeout``).
        """
        timeout = self.config.sync_timeout if timeout is None else timeout
        self._pinger.wait_synced(timeout, f"{self._prefix}/{self._pong_key}")

    def _ping_target(self) -> bool:
        return True

    def _drop(self, reason: DropReason) -> None:
        # A control message dropped, on one of Zenoh's threads.
        with self._mutex:
            self._control[reason.value] = self._control.get(reason.value, 0) + 1

    def _take_arrivals(self) -> None:
        # Stamped with the clock now, not the caller's t: a t read before a descheduled
        # stretch would make fresh messages look as if they came from the future. Read
        # once, after the ring is drained: no message (not even one that lands during the
        # drain) is stamped earlier than it arrived. An empty sample is a wait()'s wake-up.
        taken = [p.to_bytes() for sample in iter(self._data.try_recv, None) if (p := sample.payload)]
        if taken:
            self._admit(self.clock(), taken)

    def _admit(self, t: float, taken: list[bytes]) -> None:
        # Into the inbox only what carries this session's tag (checked before anything is
        # decoded), and never more than max_inbox: the oldest go first.
        rx, limit, inbox, drop = (
            self._rx,
            self.config.max_message_bytes + TAG_SIZE,
            self._inbox,
            self._guard.drop,
        )
        self._counts["received"] += len(taken)
        for b in taken:
            if len(b) > limit:
                drop(DropReason.OVERSIZE)
            elif rx is None or (body := rx.open(b)) is None:
                drop(DropReason.AUTH)
            else:
                inbox.append((t, body))
        for _ in range(len(inbox) - self.config.max_inbox):
            inbox.popleft()
            drop(DropReason.OVERFLOW)

    def wait(self, timeout: float) -> bool:
        """Block until something has arrived; whether something did within ``timeout`` [s].

        For event-driven callers (tests, benchmarks); a fixed-rate loop just calls
        :meth:`receive` every period. It blocks inside Zenoh without holding the GIL;
        the ping thread ends a wait that is over by a local, empty sample, so the bound
        is ``timeout`` plus up to one ping period.
        """
        if self._inbox:
            return True
        deadline, pinger = time.monotonic() + timeout, self._pinger
        sample = self._data.try_recv()
        while sample is None or not sample.payload:
            if time.monotonic() >= deadline:
                return False
            pinger.waiting_until = deadline
            pinger.wake_for(deadline)
            try:
                sample = self._data.recv()
            finally:
                pinger.waiting_until = None
        self._admit(self.clock(), [sample.payload.to_bytes()])
        return True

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
        if self._pub is None:
            raise TransportError("the link is not open: call open() or use it in a with block")
        session = self._prepare(payload)
        self._last_send = t
        seq = self._seq
        # The bytes go out first; the envelope returned to the caller is built after the
        # put, off the path of the message. Without a session (a slave no master holds)
        # nothing goes out: nobody may read it.
        if (tx := self._tx) is not None:
            self._pub.put(tx.seal(encode_fields(seq, t, payload, session)))
            self._counts["sent"] += 1
        self._seq = seq + 1
        return _message(seq, t, self._stamped(payload, session))

    def _prepare(self, payload: S) -> int | None:
        # Checks before a send; returns the session id to stamp into the payload (None: as it is).
        return None

    def _stamped(self, payload: S, session: int | None) -> S:
        return payload

    def _holder(self) -> int | None:
        return None

    def _accepted(self, msg: Message[R], t_arrival: float) -> None:
        pass

    def _domain(self) -> int:
        # Changes when the peer's sequence numbers start again (a new master, a reconnect).
        return 0

    def _reset(self) -> None:
        # A new domain: the guard's last seq, the message in use and the injection's
        # messages in flight belong to the old one (the injection's counts are kept).
        self._guard.reset()
        self._current, self._returned, self._t_heard = None, -1, math.inf
        old, inj = self._line, self.config.inject
        if old is not None:
            self._counts.update({k: self._counts[k] + getattr(old.stats, k) for k in _INJECTED})
        self._line = DelayLine(inj.channel()) if inj.active else None

    def receive(self, t: float) -> Delivery[R] | None:
        """Return the newest message at local time ``t`` [s] with its age (``None`` before any).

        ``t`` must be read from this endpoint's :attr:`clock` (arrivals are stamped with it).

        Raises:
            InvalidInputError: ``t`` not finite or earlier than the previous receive.
        """
        if type(t) is not float or not t >= self._last_receive or t - t != 0.0:  # fast path first
            t = _check_time(t, self._last_receive, "receive")
        self._last_receive = t
        if (domain := self._domain()) != self._domain_seen:
            self._domain_seen = domain
            self._reset()
        self._take_arrivals()
        sync, inbox, line = self._pinger.sync, self._inbox, self._line
        if inbox and sync.synced:
            # Only what the guard checks is read of each arrival; the newest accepted
            # one is built (with injection every accepted one: each is sent down the
            # delay line at its arrival time, so each gets its own delay).
            newest, t_arr, accepted = self._intake.drain(
                inbox, sync.offset, sync.uncertainty, self._holder(), None if line is None else line.send
            )
            if newest is not None:
                # Stamps do not decrease along the inbox: the last accepted one says it all.
                self._accepted(newest, t_arr)
                if self._t_heard == -math.inf:
                    self.events("resumed", f"{self._peer} is heard again")
                self._t_heard = t_arr
                if line is None:
                    # Each accepted arrival would have replaced the one before it.
                    self._counts["dropped_old"] += accepted - 1
                    self._current = newest
        if line is not None and sync.synced and (d := line.receive(t)) is not None:
            self._current = d.message.payload
        if t >= self._next_report:
            self._report(t)
        if t - self._t_heard > self.config.lock_timeout and self._t_heard != -math.inf:
            self._t_heard = -math.inf  # reported once, until it is heard again
            self.events("lost", f"lost {self._peer}: silent for more than {self.config.lock_timeout:g} s")
        cur = self._current
        if cur is None:
            return None
        if cur.seq != self._returned:
            self._returned = cur.seq
            self._counts["delivered"] += 1
        return _delivery(cur, sync.age(t, cur.t_send))

    _peer = "the peer"  # in event texts

    def _report(self, t: float) -> None:
        # The drops since the last report, by reason: one event, and the slave tells its master.
        self._next_report = t + REPORT_PERIOD
        now, old = self.stats.dropped, self._reported
        new = {k: v - old.get(k, 0) for k, v in now.items() if v > old.get(k, 0)}
        if new:
            self._reported = now
            text = ", ".join(f"{k} {v}" for k, v in new.items())
            self._dropped(f"dropped {sum(new.values())} messages in {REPORT_PERIOD:g} s ({text})")

    def _dropped(self, text: str) -> None:
        self.events("dropped", text)

    @property
    def stats(self) -> LinkStats:
        """What this endpoint has done so far."""
        g, c, line = self._guard, self._counts, self._line
        inj = {k: c[k] + (0 if line is None else getattr(line.stats, k)) for k in _INJECTED}
        return LinkStats(
            sent=c["sent"],
            delivered=c["delivered"],
            reordered=0,
            **inj,
            received=c["received"],
            accepted=g.accepted,
            missing=g.missing,
            dropped={k: v + self._control.get(k, 0) for k, v in g.dropped.items()},
        )


def _check_time(t: float, last: float, what: str) -> float:
    try:
        t = float(t)
    except (TypeError, ValueError):
        raise InvalidInputError("t", "a finite time [s]", repr(t)) from None
    if not math.isfinite(t) or t < last:
        raise InvalidInputError("t", MSG_TIME_BACKWARDS.format(what=what, last=last), repr(t))
    return t
