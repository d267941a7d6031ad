"""The operator's end of the Zenoh transport: sends commands, receives feedback."""

from __future__ import annotations

import os
import socket
import time
from typing import Any

from mmteleop._frozen import maker
from mmteleop.channel.auth import Mac
from mmteleop.channel.receiver_guard import Hello
from mmteleop.channel.zenoh.config import Clock, Events, TransportError, ZenohLinkConfig
from mmteleop.channel.zenoh.endpoint import Endpoint, _no_events
from mmteleop.channel.zenoh.handshake import Greeter
from mmteleop.control.messages import MasterCommand, SlaveFeedback

MSG_NOT_CONNECTED = "master session {session:#018x} does not hold robot '{robot}': call connect() first"

_command = maker(MasterCommand)


class MasterLink(Endpoint[MasterCommand, SlaveFeedback]):
    """Operator-side endpoint: sends commands, receives the slave's feedback.

    Use: ``with MasterLink(config) as link: link.connect(); link.send(t, cmd); ...``.
    Every command sent carries this link's session id (a ``MasterCommand`` with another
    ``session`` is re-stamped). What the slave told this master while it held the robot
    (drops of forged messages, ...) is in :attr:`notices`.
    Arguments and errors: as :class:`~mmteleop.channel.zenoh.endpoint.Endpoint`.
    """

    _send_type = MasterCommand
    _recv_type = SlaveFeedback
    _role = "master"
    _peer = "the slave"
    _greeter: Greeter  # from open() on

    def __init__(
        self,
        config: ZenohLinkConfig | None = None,
        clock: Clock = time.monotonic,
        events: Events = _no_events,
    ) -> None:
        super().__init__(config, clock, events)
        self.session = self.id
        self.name = self.config.name or f"{socket.gethostname()}:{os.getpid()}"
        self.holds_robot = False
        self._connects = 0
        self._pong_key = f"pong/{self.session:016x}"

    def _declare(self) -> Any:
        hello = Hello(self.session, self.name)
        self._greeter = Greeter(
            self._session,
            self._prefix,
            hello,
            self._secret,
            self.clock,
            self._granted,
            self._drop,
            self.events,
        )
        return self._greeter.subscriber

    def _granted(self, keys: tuple[Mac, Mac]) -> None:
        with self._mutex:
            self._tx, self._rx = keys
            self._pinger.restart()

    def _on_ping(self, sample: Any) -> None:
        key = f"{self._prefix}/pong/slave"
        self._pinger.answer(sample.payload.to_bytes(), lambda _: key, self.session)

    @property
    def notices(self) -> tuple[int, list[str]]:
        """What the slave told this master: how many notices, the last ten."""
        g = getattr(self, "_greeter", None)  # kept after close()
        return (g.notice_count, list(g.notices)) if g is not None else (0, [])

    def connect(self, timeout: float | None = None) -> None:
        """Ask the slave for the robot; return once this master holds it and the clock is synced.

        Raises:
            MasterRefusedError: Another master holds the robot (the message says which).
            TransportError: No slave answered within ``timeout`` [s] (default
                ``config.hello_timeout``), or the clock did not synchronise.
        """
        if self._session is None:
            self.open()
        c = self.config
        self._greeter.hello(c.hello_timeout if timeout is None else timeout, c.robot, c.endpoint)
        for _ in iter(self._data.try_recv, None):
            pass  # what came before the grant was for another session (or none): not ours
        self.holds_robot = True
        self._connects += 1  # the slave may have restarted: its seq starts again
        self.wait_synced()
        self.events("connected", f"holds robot '{c.robot}' as master '{self.name}' (via {c.endpoint})")

    def _domain(self) -> int:
        return self._connects

    def _prepare(self, payload: MasterCommand) -> int | None:
        if not self.holds_robot:
            raise TransportError(MSG_NOT_CONNECTED.format(session=self.session, robot=self.config.robot))
        return self.session

    def _stamped(self, payload: MasterCommand, session: int | None) -> MasterCommand:
        # Every command sent carries this link's session id.
        if payload.session != session:
            payload = _command(payload.twist_ee, payload.clutch, self.session)
        return payload

    def _before_close(self) -> None:
        if self.holds_robot and self._tx is not None:
            self._greeter.bye(self._tx)
            self.holds_robot = False
