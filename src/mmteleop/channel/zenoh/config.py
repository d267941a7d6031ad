"""Configuration of one Zenoh endpoint, its delay injection, and the transport's errors."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

from mmteleop.channel.config import ChannelConfig
from mmteleop.channel.receiver_guard import GuardConfig
from mmteleop.configtools import require
from mmteleop.errors import MMTeleopError

Clock = Callable[[], float]  # a clock [s]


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
    """Delay added on top of the network's own, at the receiver.

    Each accepted arrival is sent down an in-process delay line (:meth:`channel`,
    ``"ordered"`` policy) at its arrival time: it (and a duplicate, with its own delay)
    becomes visible at its arrival plus ``delay + U(0, jitter)``; the newest visible wins.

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

    def channel(self) -> ChannelConfig:
        """The delay line's configuration: the same numbers, policy ``"ordered"``."""
        return ChannelConfig(policy="ordered", **asdict(self))

    def validate(self) -> None:
        """Range checks: the delay line's own (:class:`ChannelConfig`), one set of rules.

        Raises:
            ConfigError: A negative delay or jitter, or a probability out of range.
        """
        self.channel().validate()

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
        congestion: When Zenoh's transmit queue is full, ``"block"``: wait (no loss; the
            default: with ``"drop"`` a loaded 2-core machine lost messages), ``"drop"``:
            drop after Zenoh's short wait (the receiver counts the gap as ``missing``).
        max_inbox: Arrivals the Zenoh ring keeps between two :meth:`receive` calls; beyond
            it the oldest are lost (counted as ``missing``).
        low_latency: Zenoh's low-latency unicast transport (a send writes to the socket
            in the caller's thread; QoS off, so no REAL_TIME priority and nothing for
            ``"drop"`` to drop; a message must fit 64 KiB), where both ends enable it
            (docs/transport.md).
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
    congestion: Literal["block", "drop"] = "block"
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
        ok = bool(self.robot) and not (set("/*$?#") & set(self.robot))
        require(ok, "robot", f"expected a non-empty name without any of '/*$?#', got {self.robot!r}")
        e = self.endpoint
        require("/" in e, "endpoint", f"expected a locator like 'tcp/127.0.0.1:7447', got {e!r}")
        for key in ("ping_period", "sync_timeout", "hello_timeout", "lock_timeout"):
            v = getattr(self, key)
            require(v > 0, key, f"expected a time > 0 s, got {v!r}")
        pp, lt = self.ping_period, self.lock_timeout
        require(pp < lt, "ping_period", f"expected less than lock_timeout ({lt!r} s), got {pp!r}")
        for key in ("sync_window", "sync_min", "max_inbox"):
            v = getattr(self, key)
            require(v >= 1, key, f"expected >= 1, got {v!r}")
        ok = self.congestion in ("block", "drop")
        require(ok, "congestion", f"expected one of ['block', 'drop'], got {self.congestion!r}")
        ll = self.low_latency
        require(isinstance(ll, bool), "low_latency", f"expected a bool, got {ll!r}")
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
