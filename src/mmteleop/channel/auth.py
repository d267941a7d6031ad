"""Message authentication of the link: a keyed BLAKE2b tag behind every message's bytes.

The operator provisions one secret (``mmteleop keys new DIR`` writes ``DIR/secret.key``).
Hellos and the slave's replies carry a tag under the secret itself; everything of a
session (commands, feedback, pings, pongs, bye) a tag under that session's keys, derived
from the secret, the master's session id and both sides' nonces of the handshake, one key
per direction. So a recorded session replays into no other, a message cannot be reflected
back to its sender, and without the secret nothing can be forged.

Keyed BLAKE2b (:func:`hashlib.blake2b` with ``key=``) rather than HMAC-SHA256: on a
75-byte command it took about a third of the time here (docs/transport.md). The tag is
:data:`TAG_SIZE` bytes after the message's encoded bytes and is checked before anything
of them is decoded.

Without a secret, on loopback only, the link uses :data:`LOOPBACK_SECRET`, which is
public: the same code path, no setup, no protection against programs on this machine.
"""

from __future__ import annotations

import hashlib
import hmac
import ipaddress
import os
import stat
from pathlib import Path

from mmteleop.errors import ConfigError

TAG_SIZE = 16
SECRET_SIZE = 32
#: The key of a link with no secret configured, allowed on loopback only (it is public).
LOOPBACK_SECRET = b"mmteleop: loopback, no secret configured"
MSG_KEY_FILE = "expected {what}, got {got} (write one with `mmteleop keys new DIR`)"


class Mac:
    """Seals and opens messages under one key (a keyed BLAKE2b, :data:`TAG_SIZE` bytes)."""

    def __init__(self, key: bytes) -> None:
        self._h = hashlib.blake2b(key=key, digest_size=TAG_SIZE)  # copied per message: keyed once

    def seal(self, data: bytes) -> bytes:
        """``data`` followed by its tag."""
        h = self._h.copy()
        h.update(data)
        return data + h.digest()

    def open(self, data: bytes) -> bytes | None:
        """The message of sealed ``data``; ``None`` if its tag is not this key's."""
        body = data[:-TAG_SIZE]
        h = self._h.copy()
        h.update(body)
        return body if len(data) > TAG_SIZE and hmac.compare_digest(h.digest(), data[-TAG_SIZE:]) else None


def derive(secret: bytes, purpose: bytes, *values: int) -> Mac:
    """A key for ``purpose`` (at most 16 bytes) bound to ``values`` (uint64), from ``secret``."""
    salt = b"".join(v.to_bytes(8, "little") for v in values)
    return Mac(hashlib.blake2b(salt, key=secret, person=purpose).digest())


def session_macs(secret: bytes, session: int, nonce_m: int, nonce_s: int) -> tuple[Mac, Mac]:
    """The keys of one session: ``(master to slave, slave to master)``."""
    return derive(secret, b"mmteleop m2s", session, nonce_m, nonce_s), derive(
        secret, b"mmteleop s2m", session, nonce_m, nonce_s
    )


def reply_mac(secret: bytes, session: int, nonce_m: int) -> Mac:
    """The key of the slave's replies to one connect: no reply replays into another."""
    return derive(secret, b"mmteleop reply", session, nonce_m)


def load_secret(path: str | Path) -> bytes:
    """The secret in ``path`` (hex); the file must be readable by its owner only.

    Raises:
        ConfigError: No such file, open to group or others, or not a hex secret.
    """
    p = Path(path)
    try:
        mode = p.stat().st_mode
        text = p.read_text().strip()
    except OSError as e:
        raise ConfigError(str(p), MSG_KEY_FILE.format(what="a secret key file", got=e.strerror)) from None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise ConfigError(
            str(p), MSG_KEY_FILE.format(what="mode 0600 (owner only)", got=f"mode {mode & 0o777:04o}")
        )
    try:
        secret = bytes.fromhex(text)
    except ValueError:
        secret = b""
    if len(secret) < SECRET_SIZE:
        raise ConfigError(
            str(p), MSG_KEY_FILE.format(what=f"{SECRET_SIZE} bytes in hex", got=f"{len(text)} characters")
        )
    return secret


def write_private(path: Path, data: bytes) -> None:
    """Write ``data`` to a new file ``path`` readable and writable by its owner only."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def is_loopback(endpoint: str) -> bool:
    """Whether a Zenoh locator (``proto/host:port``) stays on this machine.

    Loopback addresses, ``localhost`` and Unix sockets do; ``0.0.0.0`` and ``[::]`` (every
    interface), other addresses and host names do not.
    """
    proto, _, addr = endpoint.partition("/")
    addr = addr.split("#")[0].split("?")[0]
    if proto.startswith("unixsock"):
        return True
    host = addr.rsplit(":", 1)[0].strip("[]")
    try:
        return host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False
