"""The robot's end of the Zenoh transport: receives commands, sends feedback."""

from __future__ import annotations

import threading
import time
from typing import Any

from mmteleop.channel.message import Message
from mmteleop.channel.receiver_guard import MasterLock
from mmteleop.channel.zenoh.config import Clock, ZenohLinkConfig
from mmteleop.channel.zenoh.endpoint import Endpoint
from mmteleop.channel.zenoh.handshake import serve_hellos
from mmteleop.control.messages import MasterCommand, SlaveFeedback


class SlaveLink(Endpoint[SlaveFeedback, MasterCommand]):
    """Robot-side endpoint: receives commands from the one master that holds the robot.

    Listens on ``config.endpoint``. A master's hello is granted when no master holds the
    robot (or the holder has been silent for ``config.lock_timeout``), refused with
    :data:`~mmteleop.channel.receiver_guard.MSG_MASTER_REFUSED` otherwise. Commands of
    any other session are dropped (reason ``"not_holder"``).
    Arguments and errors: as :class:`~mmteleop.channel.zenoh.endpoint.Endpoint`.
    """

    _send_type = SlaveFeedback
    _recv_type = MasterCommand
    _role = "slave"
    _pong_key = "pong/slave"

    def __init__(self, config: ZenohLinkConfig | None = None, clock: Clock = time.monotonic) -> None:
        super().__init__(config, clock)
        self.lock = MasterLock(self.config.robot, self.config.lock_timeout)
        self._lock_mutex = threading.Lock()

    def _declare(self) -> Any:
        # A new master: its clock and its sequence numbers are new.
        return serve_hellos(
            self._session, self._prefix, self.lock, self._lock_mutex, self.clock, self._pinger.restart
        )

    def _ping_target(self) -> bool:
        return self.lock.holder is not None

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
        with self._lock_mutex:
            self.lock.seen(session, t)

    def _holder(self) -> int | None:
        return self.lock.holder

    def _accepted(self, msg: Message[MasterCommand], t_arrival: float) -> None:
        self._seen(msg.payload.session, t_arrival)

    def _domain(self) -> int:
        return self.lock.grants
