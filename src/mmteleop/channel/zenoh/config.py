"""Configuration of one Zenoh endpoint, its delay injection, and the transport's errors."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

from mmteleop.channel.auth import LOOPBACK_SECRET, is_loopback, load_secret
from mmteleop.channel.config import ChannelConfig
from mmteleop.channel.receiver_guard import GuardConfig
from mmteleop.configtools import require
from mmteleop.errors import MMTeleopError

Clock = Callable[[], float]  # a clock [s]
#: What a link tells its process (kind, one line of text): console, event log.
Events = Callable[[str, str], None]
MSG_INSECURE = (
    "{endpoint!r} is not a loopback address: refusing an unauthenticated, unencrypted link; "
    "give --tls-dir DIR (written by `mmteleop keys new DIR`) and a tls/ locator, e.g. "
    "'tls/192.168.1.10:7447' (or --key-file FILE and --zenoh-config FILE with Zenoh's TLS settings)"
)
MSG_TLS_CERTS = (
    "a {proto}/ locator needs certificates: give --tls-dir DIR or --zenoh-config FILE, got {endpoint!r}"
)
#: Largest message Zenoh reassembles [bytes] (transport/link/rx/max_message_size): the
#: junk a peer can make a receiver hold is bounded by this times the ring's length.
ZENOH_MAX_MESSAGE = 65536


class TransportError(MMTeleopError, RuntimeError):
    """The network transport cannot do what was asked (no peer, not connected)."""


class MasterRefusedError(TransportError):
    """The slave refused this master: another master holds the robot."""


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
        key_file: The secret of the message authentication (:mod:`mmteleop.channel.auth`);
            empty: ``tls_dir``'s ``secret.key``, or with neither, on loopback only, the
            public loopback key.
        tls_dir: What ``mmteleop keys new`` wrote: Zenoh's mutual TLS (``ca.pem``, the
            role's ``slave.pem``/``slave.key`` or ``master.pem``/``master.key``) for a
            ``tls/`` locator, and the secret.
        zenoh_file: A Zenoh configuration (JSON5) the link's own settings go on top of.
        congestion: When Zenoh's transmit queue is full, ``"block"``: wait (no loss; the
            default: with ``"drop"`` a loaded 2-core machine lost messages), ``"drop"``:
            drop after Zenoh's short wait (the receiver counts the gap as ``missing``).
        max_inbox: Arrivals kept between two :meth:`receive` calls (in Zenoh's ring and
            in the inbox while the clock is not synchronised); beyond it the oldest are
            lost (``missing``, ``dropped["overflow"]``).
        max_message_bytes: Longer arrivals are dropped unread (``dropped["oversize"]``).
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
    key_file: str = ""
    tls_dir: str = ""
    zenoh_file: str = ""
    congestion: Literal["block", "drop"] = "block"
    max_inbox: int = 1000
    max_message_bytes: int = 4096
    low_latency: bool = False
    guard: GuardConfig = field(default_factory=GuardConfig)
    inject: InjectionConfig = field(default_factory=InjectionConfig)

    def validate(self) -> None:
        """Range checks.

        Raises:
            ConfigError: An empty robot name or one with a key-expression character, a
                non-positive period or timeout, a ping period not below the lock timeout,
                an address off this machine without a secret, TLS and its certificates
                (:data:`MSG_INSECURE`).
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
        proto, certs = e.split("/")[0], bool(self.tls_dir or self.zenoh_file)
        secure = proto in ("tls", "quic") and certs and bool(self.key_file or self.tls_dir)
        require(secure or is_loopback(e), "endpoint", MSG_INSECURE.format(endpoint=e))
        ok = certs or proto not in ("tls", "quic")
        require(ok, "endpoint", MSG_TLS_CERTS.format(proto=proto, endpoint=e))
        for key in ("sync_window", "sync_min", "max_inbox", "max_message_bytes"):
            v = getattr(self, key)
            require(v >= 1, key, f"expected >= 1, got {v!r}")
        ok = self.congestion in ("block", "drop")
        require(ok, "congestion", f"expected one of ['block', 'drop'], got {self.congestion!r}")
        ll = self.low_latency
        require(isinstance(ll, bool), "low_latency", f"expected a bool, got {ll!r}")
        self.guard.validate()
        self.inject.validate()

    def secret(self) -> bytes:
        """The secret of the message authentication (:attr:`key_file`).

        Raises:
            ConfigError: The key file is missing, open to others or malformed.
        """
        path = self.key_file or (str(Path(self.tls_dir) / "secret.key") if self.tls_dir else "")
        return load_secret(path) if path else LOOPBACK_SECRET


def zenoh_config(
    listen: tuple[str, ...] = (),
    connect: tuple[str, ...] = (),
    low_latency: bool = False,
    tls_dir: str = "",
    base: str = "",
) -> Any:
    """Build a peer-mode Zenoh configuration that listens and connects exactly where told.

    Multicast and gossip scouting are off, and the default listener (every interface)
    is replaced by ``listen``, so no traffic goes anywhere else. ``low_latency``: Zenoh's
    low-latency unicast transport, with QoS off as it requires
    (:attr:`ZenohLinkConfig.low_latency`). ``tls_dir``: mutual TLS with the certificates
    ``mmteleop keys new`` wrote there (a listener presents ``slave.pem``, a connector
    ``master.pem``). ``base``: a Zenoh JSON5 file these settings go on top of.
    """
    import zenoh

    c = zenoh.Config.from_file(base) if base else zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    c.insert_json5("transport/link/rx/max_message_size", str(ZENOH_MAX_MESSAGE))
    if low_latency:
        c.insert_json5("transport/unicast/lowlatency", "true")
        c.insert_json5("transport/unicast/qos/enabled", "false")
    if tls_dir:
        d = Path(tls_dir)
        tls = {"root_ca_certificate": d / "ca.pem", "enable_mtls": True}
        for side, role in (("listen", "slave"), ("connect", "master")):
            tls |= {f"{side}_certificate": d / f"{role}.pem", f"{side}_private_key": d / f"{role}.key"}
        for k, v in tls.items():
            c.insert_json5(f"transport/link/tls/{k}", json.dumps(v if isinstance(v, bool) else str(v)))
    return c
