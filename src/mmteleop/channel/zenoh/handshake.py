"""Who may drive the robot: a master's hello and bye, the slave's grant or refusal.

The master says :class:`Hello` on ``control/hello`` until the slave answers on
``control/reply/<session>``; the slave's :class:`MasterLock` grants the robot to one
master at a time. (Authentication of the peers belongs here.)
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from mmteleop.channel.codec import DecodeError, decode, encode
from mmteleop.channel.message import Message
from mmteleop.channel.receiver_guard import Bye, Hello, HelloReply, MasterLock
from mmteleop.channel.zenoh.config import Clock, MasterRefusedError, TransportError

MSG_NO_SLAVE = (
    "no slave answered the hello on '{key}' within {timeout:g} s; is the slave of robot "
    "'{robot}' running and listening on {endpoint}?"
)


class Greeter:
    """The master's side, on the open Zenoh session ``zs``: ask for the robot, give it up."""

    def __init__(self, zs: Any, prefix: str, hello: Hello, clock: Clock) -> None:
        self._zs, self._key, self._hello, self._clock = zs, f"{prefix}/control/hello", hello, clock
        self._reply: HelloReply | None = None
        self._replied = threading.Event()
        self._seq = 0
        self.subscriber = zs.declare_subscriber(
            f"{prefix}/control/reply/{hello.session:016x}", self._on_reply
        )

    def _on_reply(self, sample: Any) -> None:
        try:
            msg = decode(sample.payload.to_bytes(), HelloReply)
        except DecodeError:
            return
        if msg.payload.session == self._hello.session:
            self._reply = msg.payload
            self._replied.set()

    def _say(self, payload: Hello | Bye) -> None:
        self._seq += 1
        self._zs.put(self._key, encode(Message(self._seq, self._clock(), payload)))

    def hello(self, timeout: float, robot: str, endpoint: str) -> None:
        """Say hello until the slave answers; return once it has granted the robot.

        Raises:
            MasterRefusedError: Another master holds the robot (the message says which).
            TransportError: No answer within ``timeout`` [s].
        """
        deadline = time.monotonic() + timeout
        self._replied.clear()
        # The slave's subscriber may not be matched yet: repeat the hello until answered.
        while True:
            self._say(self._hello)
            if self._replied.wait(0.05):
                break
            if time.monotonic() > deadline:
                msg = MSG_NO_SLAVE.format(key=self._key, timeout=timeout, robot=robot, endpoint=endpoint)
                raise TransportError(msg)
        reply = self._reply  # set before the event
        if reply is None or not reply.accepted:
            raise MasterRefusedError(reply.reason if reply else "refused", reply.holder if reply else 0)

    def bye(self) -> None:
        """Give the robot up."""
        self._say(Bye(self._hello.session))


def serve_hellos(
    zs: Any, prefix: str, lock: MasterLock, mutex: threading.Lock, clock: Clock, on_grant: Callable[[], None]
) -> Any:
    """The slave's side: answer hellos with ``lock`` (under ``mutex``), take byes; return the subscriber.

    ``on_grant()`` runs when the robot changes hands (a new master: new clock, new seqs).
    """

    def on_control(sample: Any) -> None:
        try:
            msg = decode(sample.payload.to_bytes())
        except DecodeError:
            return
        p = msg.payload
        with mutex:
            if isinstance(p, Bye):
                lock.bye(p)
                return
            if not isinstance(p, Hello):
                return
            before = lock.holder
            reply = lock.hello(p, clock())
            if reply.accepted and before != p.session:
                on_grant()
        out = Message(msg.seq, clock(), reply)
        zs.put(f"{prefix}/control/reply/{p.session:016x}", encode(out))

    return zs.declare_subscriber(f"{prefix}/control/hello", on_control)
