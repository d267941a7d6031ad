"""What a receiver refuses: bad messages are dropped and counted, never applied.

Two pieces, both free of I/O and clocks (time comes in as an argument):

- :class:`ReceiverGuard` checks each decoded message before it may reach the controller:
  non-finite values, a twist beyond what any robot could do, a command from a master that
  does not hold the robot, a sequence
  number not newer than the last accepted one (a replay or an old copy), and a send stamp
  from the future (after the clock offset is taken off). Messages that fail to decode are
  counted here too (reason ``"schema"``). It also counts gaps in the sequence numbers of
  accepted messages: the messages the network lost.
- :class:`MasterLock` lets one master session hold the robot at a time; a second master
  that says hello gets a refusal with a clear message. A holder that falls silent for
  ``timeout`` seconds loses the lock, so a crashed master does not lock the robot forever.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np

from mmteleop.channel.clock_sync import Pong
from mmteleop.channel.message import Message
from mmteleop.configtools import require
from mmteleop.control.messages import MasterCommand, SlaveFeedback

MSG_MASTER_REFUSED = (
    "robot '{robot}' is held by master '{holder_name}'; refused master '{name}': try again "
    "after it disconnects or has been silent for {timeout:g} s"
)


class DropReason(StrEnum):
    """Why a received message was dropped."""

    AUTH = "auth"  # no valid tag of this session's key (forged, another key, another session)
    OVERSIZE = "oversize"  # longer than max_message_bytes, dropped unread
    OVERFLOW = "overflow"  # more arrivals than max_inbox between two reads: the oldest
    SCHEMA = "schema"  # did not decode: unknown schema or version, bad length or field
    NON_FINITE = "non_finite"  # a NaN or infinity where a finite number belongs
    IMPLAUSIBLE = "implausible"  # a twist beyond GuardConfig's bounds (finite but absurd)
    NOT_HOLDER = "not_holder"  # a command from a master that does not hold the robot
    REPLAY = "replay"  # sequence number not newer than the last accepted one
    FUTURE = "future"  # send stamp later than the arrival, beyond the tolerance


@dataclass(frozen=True)
class GuardConfig:
    """Checks of one receiver.

    Attributes:
        future_tolerance: How far [s] a send stamp, put on the local clock with the
            estimated offset, may lie after the arrival time before the message counts as
            from the future. The offset's own uncertainty (half the best round trip) is
            added to it at each check.
        max_linear, max_angular: A command whose twist has a component beyond these
            [m/s, rad/s] is dropped (``"implausible"``): far above what the robot can do
            (base 1.2 m/s, joints 2 rad/s: docs/thesis.md), so only nonsense is refused.
    """

    future_tolerance: float = 0.002
    max_linear: float = 10.0
    max_angular: float = 20.0

    def validate(self) -> None:
        """Range checks.

        Raises:
            ConfigError: A negative tolerance, a bound not > 0.
        """
        ft = self.future_tolerance
        require(ft >= 0.0, "future_tolerance", f"expected a tolerance >= 0 s, got {ft!r}")
        for k in ("max_linear", "max_angular"):
            require(getattr(self, k) > 0, k, f"expected a bound > 0, got {getattr(self, k)!r}")

    def plausible(self, twist: Sequence[float]) -> bool:
        """Whether a (finite) twist ``(v, omega)`` [m/s, rad/s] is within the bounds."""
        vx, vy, vz, wx, wy, wz = twist
        lin, ang = self.max_linear, self.max_angular
        return (
            -lin <= vx <= lin
            and -lin <= vy <= lin
            and -lin <= vz <= lin
            and -ang <= wx <= ang
            and -ang <= wy <= ang
            and -ang <= wz <= ang
        )


def _finite(a: np.ndarray) -> bool:
    return bool(np.isfinite(a).all())


def payload_is_finite(payload: Any) -> bool:
    """Whether every number of a payload that must be finite is.

    ``SlaveFeedback.command_age`` may be ``+inf`` (the slave has no command yet) but not
    NaN or negative.
    """
    if isinstance(payload, MasterCommand):
        return _finite(payload.twist_ee) and _finite(payload.passivity)
    if isinstance(payload, SlaveFeedback):
        age = payload.command_age
        return (
            _finite(payload.q)
            and _finite(payload.passivity)
            and _finite(payload.T_world_ee)
            and math.isfinite(payload.manipulability)
            and not math.isnan(age)
            and age >= 0.0
            and all(math.isfinite(v) for v in payload.extra.values())
        )
    if isinstance(payload, Pong):
        return math.isfinite(payload.t0) and math.isfinite(payload.t1)
    return True


class ReceiverGuard:
    """Accepts or drops each message of one receiving stream, and counts why.

    Args:
        config: Tolerances; checked here.

    Raises:
        ConfigError: ``config`` fails its range checks.
    """

    def __init__(self, config: GuardConfig | None = None) -> None:
        self.config = config or GuardConfig()
        self.config.validate()
        self._tolerance = self.config.future_tolerance  # the config is frozen
        self.last_seq = -1
        self.accepted = 0
        self.missing = 0  # seq numbers skipped between accepted messages (network loss)
        self.dropped: dict[str, int] = {r.value: 0 for r in DropReason}

    def reset(self) -> None:
        """Start a new sequence-number domain (a new master took the robot, a reconnect)."""
        self.last_seq = -1

    def drop(self, reason: DropReason) -> None:
        """Count a message dropped for ``reason`` outside :meth:`check` (a decode error)."""
        self.dropped[reason.value] += 1

    def check(
        self,
        msg: Message[Any],
        t_send_local: float,
        t_arrival: float,
        uncertainty: float = 0.0,
        holder: int | None = None,
        finite: bool | None = None,
    ) -> DropReason | None:
        """Accept ``msg`` (return ``None``) or drop it (return why, and count it).

        Args:
            msg: The decoded message.
            t_send_local: Its send stamp on the local clock [s] (offset taken off).
            t_arrival: When it arrived [s], local clock.
            uncertainty: Bound [s] on the error of the clock offset, added to the
                tolerance of the future check.
            holder: For commands: the master session that holds the robot (``None``: no
                master holds it, every command is refused).
            finite: Whether ``msg.t_send`` and the payload are finite where they must be,
                if the caller already knows (:func:`~mmteleop.channel.codec.decode_checked`
                says so while decoding); ``None``: checked here
                (:func:`payload_is_finite`).

        Returns:
            ``None`` if accepted, else the :class:`DropReason`.
        """
        if finite is None:
            finite = math.isfinite(msg.t_send) and payload_is_finite(msg.payload)
        p = msg.payload
        command = isinstance(p, MasterCommand)
        return self.check_fields(
            msg.seq,
            t_send_local,
            t_arrival,
            uncertainty,
            finite,
            command and p.session != holder,
            not (command and finite) or self.config.plausible(p.twist_ee),
        )

    def check_fields(
        self,
        seq: int,
        t_send_local: float,
        t_arrival: float,
        uncertainty: float,
        finite: bool,
        other_master: bool,
        plausible: bool = True,
    ) -> DropReason | None:
        """:meth:`check` on the fields it looks at, for a receiver that has not built the message.

        The one body of the checks (:meth:`check` comes here too).

        Args:
            seq: The message's sequence number.
            t_send_local: Its send stamp on the local clock [s] (offset taken off).
            t_arrival: When it arrived [s], local clock.
            uncertainty: Bound [s] on the error of the clock offset.
            finite: Whether its send stamp and payload are finite where they must be.
            other_master: Whether it is a command from a session other than the holder
                (or any command while no master holds the robot).
            plausible: Whether its twist is within the bounds (:meth:`GuardConfig.plausible`).

        Returns:
            ``None`` if accepted, else the :class:`DropReason`.
        """
        if not finite:
            reason = DropReason.NON_FINITE
        elif not plausible:
            reason = DropReason.IMPLAUSIBLE
        # Holder before replay: a refused master's numbers must not move last_seq.
        elif other_master:
            reason = DropReason.NOT_HOLDER
        elif seq <= self.last_seq:
            reason = DropReason.REPLAY
        elif t_send_local > t_arrival + self._tolerance + uncertainty:
            reason = DropReason.FUTURE
        else:
            if self.last_seq >= 0:
                self.missing += seq - self.last_seq - 1
            self.last_seq = seq
            self.accepted += 1
            return None
        self.dropped[reason.value] += 1
        return reason


@dataclass(frozen=True)
class Hello:
    """A master asks to hold the robot.

    Attributes:
        session: The master's session id (random, 64 bits).
        name: A human-readable name of the master (host, user), for refusal messages.
        nonce: The master's nonce of this connect (random, 64 bits).
        challenge: The slave's nonce from its challenge; 0 to ask for one.
    """

    session: int
    name: str
    nonce: int = 0
    challenge: int = 0


@dataclass(frozen=True)
class HelloReply:
    """The slave's answer to a :class:`Hello`.

    Attributes:
        session: The session that asked.
        accepted: Whether it now holds the robot.
        nonce: The slave's nonce: the challenge to answer, or the one the grant used.
        reason: Not accepted: the refusal in words (:data:`MSG_MASTER_REFUSED`), empty
            for a challenge. Accepted: empty for the grant, else a notice to the holder.
    """

    session: int
    accepted: bool
    nonce: int
    reason: str


@dataclass(frozen=True)
class Bye:
    """A master gives the robot up.

    Attributes:
        session: The master's session id.
    """

    session: int


class MasterLock:
    """One master session holds the robot at a time.

    Args:
        robot: Name of the robot, for messages.
        timeout: A holder silent (no command, ping or hello) for longer than this [s]
            loses the lock to the next master that says hello.
    """

    def __init__(self, robot: str, timeout: float = 1.0) -> None:
        self.robot = robot
        self.timeout = float(timeout)
        self.holder: int | None = None
        self.holder_name = ""
        self._last_seen = -math.inf
        self.refused = 0
        self.grants = 0  # times the lock changed hands (a new seq domain each time)

    def hello(self, hello: Hello, t: float) -> HelloReply:
        """Grant the robot to ``hello.session`` or refuse it, at local time ``t`` [s]."""
        holder = self.holder
        if holder is None or t - self._last_seen > self.timeout or holder == hello.session:
            if self.holder != hello.session:
                self.grants += 1
            self.holder = hello.session
            self.holder_name = hello.name
            self._last_seen = t
            return HelloReply(hello.session, True, hello.challenge, "")
        self.refused += 1
        reason = MSG_MASTER_REFUSED.format(
            robot=self.robot, holder_name=self.holder_name, name=hello.name, timeout=self.timeout
        )
        return HelloReply(hello.session, False, hello.challenge, reason)

    def silent(self, t: float) -> bool:
        """Whether a holder has been silent for longer than :attr:`timeout` at ``t`` [s]."""
        return self.holder is not None and t - self._last_seen > self.timeout

    def seen(self, session: int, t: float) -> bool:
        """Note that ``session`` is alive at ``t`` [s]; return whether it holds the robot."""
        if session == self.holder:
            self._last_seen = t
            return True
        return False

    def bye(self, bye: Bye) -> bool:
        """Release the robot if ``bye.session`` holds it; return whether it did."""
        if bye.session != self.holder:
            return False
        self.holder, self.holder_name, self._last_seen = None, "", -math.inf
        return True
