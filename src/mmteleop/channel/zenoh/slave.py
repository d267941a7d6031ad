"""The robot's end of the Zenoh transport: receives commands, sends feedback."""

from __future__ import annotations

import math
import time
from typing import Any

from mmteleop.channel.auth import Mac
from mmteleop.channel.message import Message
from mmteleop.channel.receiver_guard import MasterLock
from mmteleop.channel.zenoh.config import Clock, Events, ZenohLinkConfig
from mmteleop.channel.zenoh.endpoint import Endpoint, _no_events
from mmteleop.channel.zenoh.handshake import Porter
from mmteleop.control.messages import MasterCommand, SlaveFeedback


class SlaveLink(Endpoint[SlaveFeedback, MasterCommand]):
    """Robot-side endpoint: receives commands from the one master that holds the robot.

    Listens on ``config.endpoint``. A master's hello (with the secret's tag, answering the
    slave's challenge: :mod:`.handshake`) is granted when no master holds the robot (or
    the holder has been silent for ``config.lock_timeout``), refused with
    :data:`~mmteleop.channel.receiver_guard.MSG_MASTER_REFUSED` otherwise. Only messages
    with the holder's session tag count; it is told of every drop report
    (:meth:`~.handshake.Porter.notify`). No feedback goes out while no master holds it.
    Arguments and errors: as :class:`~mmteleop.channel.zenoh.endpoint.Endpoint`.
    """

    _send_type = SlaveFeedback
    _recv_type = MasterCommand
    _role = "slave"
    _peer = "the master"
    _pong_key = "pong/slave"
    _porter: Porter  # from open() on

    def __init__(
        self,
        config: ZenohLinkConfig | None = None,
        clock: Clock = time.monotonic,
        events: Events = _no_events,
    ) -> None:
        super().__init__(config, clock, events)
        self.lock = MasterLock(self.config.robot, self.config.lock_timeout)
        self._pinging = False

    def _declare(self) -> Any:
        self._porter = Porter(
            self._session,
            self._prefix,
            self.lock,
            self._mutex,
            self._secret,
            self.clock,
            self._granted,
            self._announced,
            lambda: self._rx,
            self._drop,
            self.events,
        )
        return self._porter.subscriber

    def _granted(self, keys: tuple[Mac, Mac] | None) -> None:
        # A new session (or none, after a bye): its keys; its clock and seqs are new. No
        # ping until the grant is out: the master has no keys before it.
        self._rx, self._tx = keys or (None, None)
        self._pinging = False
        if keys is None:
            self._t_heard = math.inf  # gone, not lost

    def _announced(self) -> None:
        self._pinging = True
        self._pinger.restart()

    def _ping_target(self) -> bool:
        return self._pinging and self.lock.holder is not None

    def _on_pong(self, sample: Any) -> None:
        holder = self.lock.holder
        if holder is not None:
            self._pinger.take_pong(sample.payload.to_bytes(), answerer=holder)

    def _on_ping(self, sample: Any) -> None:
        p = self._prefix
        ping = self._pinger.answer(sample.payload.to_bytes(), lambda g: f"{p}/pong/{g.origin:016x}", self.id)
        if ping is not None:
            self._seen(ping.origin, self.clock())

    def _seen(self, session: int, t: float) -> None:
        with self._mutex:
            self.lock.seen(session, t)

    def _holder(self) -> int | None:
        return self.lock.holder

    def _accepted(self, msg: Message[MasterCommand], t_arrival: float) -> None:
        self._seen(msg.payload.session, t_arrival)

    def _domain(self) -> int:
        return self.lock.grants

    def _dropped(self, text: str) -> None:
        super()._dropped(text)
        if self._session is not None:
            self._porter.notify(text)
