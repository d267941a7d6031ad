"""The ping loop of one endpoint: its pings, the peer's pongs, and the clock estimate they feed."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from mmteleop.channel.auth import Mac
from mmteleop.channel.clock_sync import ClockSync, Ping, Pong
from mmteleop.channel.codec import DecodeError, decode, encode
from mmteleop.channel.message import Message
from mmteleop.channel.receiver_guard import DropReason
from mmteleop.channel.zenoh.config import Clock, TransportError, ZenohLinkConfig

MSG_NOT_SYNCED = (
    "clock of the peer not synchronised within {timeout:g} s (no pong on '{key}'); is the peer running?"
)


class Pinger:
    """Pings the peer from a thread of its own and keeps the clock estimate (:class:`ClockSync`).

    The same thread ends an endpoint's ``wait()`` once its deadline :attr:`waiting_until`
    has passed (the ``end`` given to :meth:`start`): a wait costs no thread of its own.
    Pings and pongs carry the session's tags: a ping without one gets no answer (nothing
    of this clock leaks), a ping not newer than the last answered one neither.

    Args:
        config: The endpoint's configuration (periods, window).
        clock: The endpoint's clock [s].
        origin: The endpoint's id, sent in each ping.
        keys: The session's keys ``(to the peer, from it)``, ``None`` without a session.
        drop: Counts a ping or pong dropped, by reason.
    """

    def __init__(
        self,
        config: ZenohLinkConfig,
        clock: Clock,
        origin: int,
        keys: Callable[[], tuple[Mac | None, Mac | None]],
        drop: Callable[[DropReason], None],
    ) -> None:
        self.config, self.clock, self.origin, self._keys, self._drop = config, clock, origin, keys, drop
        self._answered = 0  # seq of the last ping answered (this session)
        self.sync = ClockSync(config.sync_window)
        self.waiting_until: float | None = None  # deadline of a wait() in progress
        self._next_tick = 0.0  # when the thread wakes next (time.monotonic)
        self._soon = False  # ask the thread for a ping now
        self._seq = 0
        self._stop, self._wake = threading.Event(), threading.Event()
        self._thread: threading.Thread | None = None
        self._session: Any = None

    def start(self, session: Any, key: str, target: Callable[[], bool], end: Callable[[], None]) -> None:
        """Ping on ``key`` whenever ``target()`` says there is a peer; ``end()`` ends a wait."""
        self._session = session
        pub = session.declare_publisher(key, express=True)
        args = (pub, target, end)
        self._thread = threading.Thread(target=self._loop, args=args, name="mmteleop-ping", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the thread (idempotent)."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def restart(self) -> None:
        """A new peer: forget the estimate and ping it now."""
        self.sync = ClockSync(self.config.sync_window)
        self._answered = 0
        self._soon = True
        self._wake.set()

    def wake_for(self, deadline: float) -> None:
        """A wait ends at ``deadline`` (time.monotonic): end it then (set :attr:`waiting_until`)."""
        if deadline < self._next_tick:
            self._wake.set()  # the thread sleeps past this deadline: let it know

    def wait_synced(self, timeout: float, key: str) -> None:
        """Block until the first exchange is in.

        Raises:
            TransportError: None within ``timeout`` [s] (no pong on ``key``).
        """
        deadline = time.monotonic() + timeout
        while not self.sync.synced:
            if time.monotonic() > deadline:
                raise TransportError(MSG_NOT_SYNCED.format(timeout=timeout, key=key))
            time.sleep(0.002)

    def _loop(self, pub: Any, target: Callable[[], bool], wait_over: Callable[[], None]) -> None:
        # Pings go out every 10 ms until sync_min exchanges are in, then every
        # ping_period; in between the thread sleeps, waking early only to end a wait()
        # whose deadline has passed (no extra pings then: each exchange costs both
        # processes a callback and a send, which would land on the data path).
        next_ping = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if self._soon:
                self._soon, next_ping = False, now
            if now >= next_ping:
                tx = self._keys()[0]
                if tx is not None and target():
                    self._seq += 1
                    pub.put(tx.seal(encode(Message(self._seq, self.clock(), Ping(self.origin)))))
                fast = self.sync.count < self.config.sync_min
                next_ping = now + (0.01 if fast else self.config.ping_period)
            tick = next_ping
            until = self.waiting_until
            if until is not None:
                if time.monotonic() >= until:
                    wait_over()
                tick = min(tick, max(until, now + 0.001))
            self._next_tick = tick
            self._wake.wait(max(tick - time.monotonic(), 0.0))
            self._wake.clear()

    def _open(self, data: bytes, expect: type) -> Message[Any] | None:
        tx, rx = self._keys()
        if rx is None:  # no session (yet: the grant may still be on its way): nothing to judge
            return None
        body = rx.open(data)
        if body is None:
            self._drop(DropReason.AUTH)
            return None
        try:
            return decode(body, expect)
        except DecodeError:
            self._drop(DropReason.SCHEMA)
            return None

    def answer(self, data: bytes, key: Callable[[Ping], str], answerer: int) -> Ping | None:
        """Answer the ping ``data`` on ``key(ping)``; return it (``None``: not answered)."""
        t1 = self.clock()
        msg, tx = self._open(data, Ping), self._keys()[0]
        if msg is None or tx is None:
            return None
        if msg.seq <= self._answered:
            self._drop(DropReason.REPLAY)
            return None
        self._answered = msg.seq
        pong = Message(msg.seq, self.clock(), Pong(msg.seq, msg.t_send, t1, answerer))
        self._session.put(key(msg.payload), tx.seal(encode(pong)), express=True)
        return msg.payload  # type: ignore[no-any-return]

    def take_pong(self, data: bytes, answerer: int | None = None) -> None:
        """Add the exchange of the pong ``data`` (only ``answerer``'s, if given)."""
        t3 = self.clock()
        msg = self._open(data, Pong)
        if msg is None:
            return
        p: Pong = msg.payload
        if answerer is None or p.answerer == answerer:
            self.sync.add(p.t0, p.t1, msg.t_send, t3)
