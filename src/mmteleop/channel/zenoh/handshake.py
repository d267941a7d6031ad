"""Who may drive the robot: a master's hello and bye, the slave's challenge, grant or refusal.

The master says :class:`Hello` (its session id and a fresh nonce) on ``control/hello``
under the secret's tag; the slave answers on ``control/reply/<session>`` with a challenge
(its nonce), the master says hello again with it, and only then does the slave's
:class:`MasterLock` grant or refuse. A recorded hello is thus worth nothing later: its
challenge is spent. Both ends derive the session's keys from the secret, the session id
and the two nonces (:func:`~mmteleop.channel.auth.session_macs`). Replies are tagged
under a key bound to the connect's nonce; hellos without a valid tag get no answer
at all, so a stranger learns nothing (they are counted, ``auth``).

A hello with a valid tag in another wire version (:data:`~mmteleop.channel.codec.VERSION`,
a master of another mmteleop release) is refused with a reply that master can read, in
its own version (the hello and the reply have kept their layout since version 1): it
says both versions, and so does the slave's console.
"""

from __future__ import annotations

import secrets
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

from mmteleop.channel.auth import Mac, reply_mac, session_macs
from mmteleop.channel.codec import VERSION, DecodeError, decode, encode
from mmteleop.channel.message import Message
from mmteleop.channel.receiver_guard import Bye, DropReason, Hello, HelloReply, MasterLock
from mmteleop.channel.zenoh.config import Clock, Events, MasterRefusedError, TransportError

MSG_NO_SLAVE = (
    "no slave answered the hello on '{key}' within {timeout:g} s; is the slave of robot "
    "'{robot}' running and listening on {endpoint}, with the same secret and wire version "
    f"({VERSION})?"
)
MSG_VERSION = (
    "master '{name}' speaks wire version {theirs} and this slave {ours}: run the same "
    "mmteleop version on both machines"
)
MAX_CHALLENGES = 16  # outstanding challenges the slave keeps (the oldest goes)
Drop = Callable[[DropReason], None]  # counts a control message dropped, by reason


def _open(mac: Mac, sample: Any, expect: type, drop: Drop) -> Message[Any] | None:
    body = mac.open(sample.payload.to_bytes())
    if body is None:
        drop(DropReason.AUTH)
        return None
    try:
        return decode(body, expect)
    except DecodeError:
        drop(DropReason.SCHEMA)
        return None


class Greeter:
    """The master's side, on the open Zenoh session ``zs``: ask for the robot, give it up.

    ``on_grant(keys)`` gets the session's keys (to, from the slave) as soon as the grant
    arrives, before the slave's first ping can.
    """

    def __init__(
        self,
        zs: Any,
        prefix: str,
        hello: Hello,
        secret: bytes,
        clock: Clock,
        on_grant: Callable[[tuple[Mac, Mac]], None],
        drop: Drop,
        events: Events,
    ) -> None:
        self._zs, self._key, self._hello, self._clock = zs, f"{prefix}/control/hello", hello, clock
        self._secret, self._drop, self._events, self._mac = secret, drop, events, Mac(secret)
        self._on_grant, self._granted = on_grant, 0
        self._reply_mac = Mac(b"")
        self._reply: HelloReply | None = None
        self._replied = threading.Event()
        self._seq = 0
        self.notices: list[str] = []  # what the slave told this master while it held the robot
        self.notice_count = 0
        self.subscriber = zs.declare_subscriber(
            f"{prefix}/control/reply/{hello.session:016x}", self._on_reply
        )

    def _on_reply(self, sample: Any) -> None:
        msg = _open(self._reply_mac, sample, HelloReply, self._drop)
        if msg is None or msg.payload.session != self._hello.session:
            return
        r: HelloReply = msg.payload
        h = self._hello
        if r.accepted and r.nonce == h.challenge:
            if r.reason:  # a notice to the holder
                self.notices = [*self.notices[-9:], r.reason]
                self.notice_count += 1
                self._events("notice", f"the slave says: {r.reason}")
                return
            if self._granted != h.challenge:  # once per grant (the slave may answer a repeat)
                self._granted = h.challenge
                self._on_grant(session_macs(self._secret, h.session, h.nonce, h.challenge))
        self._reply = r
        self._replied.set()

    def _say(self, payload: Hello | Bye, mac: Mac) -> None:
        self._seq += 1
        self._zs.put(self._key, mac.seal(encode(Message(self._seq, self._clock(), payload))))

    def hello(self, timeout: float, robot: str, endpoint: str) -> None:
        """Say hello until the slave grants the robot.

        Raises:
            MasterRefusedError: Another master holds the robot (the message says which).
            TransportError: No answer within ``timeout`` [s].
        """
        h = self._hello = Hello(self._hello.session, self._hello.name, secrets.randbits(64))
        self._reply_mac = reply_mac(self._secret, h.session, h.nonce)
        deadline = time.monotonic() + timeout
        self._replied.clear()
        # The slave's subscriber may not be matched yet: repeat the hello until answered.
        while True:
            self._say(self._hello, self._mac)
            if self._replied.wait(0.05):
                self._replied.clear()
                r = self._reply
                assert r is not None  # set before the event
                if not r.accepted and not r.reason:  # a challenge: answer it
                    if not self._hello.challenge:
                        self._hello = Hello(h.session, h.name, h.nonce, r.nonce)
                elif r.nonce == self._hello.challenge:
                    break
            if time.monotonic() > deadline:
                msg = MSG_NO_SLAVE.format(key=self._key, timeout=timeout, robot=robot, endpoint=endpoint)
                raise TransportError(msg)
        if not r.accepted:
            self._events("refused", r.reason)
            raise MasterRefusedError(r.reason)

    def bye(self, mac: Mac) -> None:
        """Give the robot up (``mac``: the session's key to the slave)."""
        self._say(Bye(self._hello.session), mac)


class Porter:
    """The slave's side: challenges, grants or refuses hellos with ``lock``, takes byes.

    ``on_grant(keys)`` runs (under ``mutex``) on each grant with the session's keys (from,
    to the master), before the grant goes out, and with ``None`` when the holder says bye;
    ``ping()`` after a grant went out (a ping before it would reach a master without keys);
    ``rx()`` is the holder's key (to the slave) a bye must carry.
    """

    def __init__(
        self,
        zs: Any,
        prefix: str,
        lock: MasterLock,
        mutex: threading.RLock,
        secret: bytes,
        clock: Clock,
        on_grant: Callable[[tuple[Mac, Mac] | None], None],
        ping: Callable[[], None],
        rx: Callable[[], Mac | None],
        drop: Drop,
        events: Events,
    ) -> None:
        self._zs, self._prefix, self.lock, self._mutex, self._secret = zs, prefix, lock, mutex, secret
        self._clock, self._on_grant, self._rx, self._drop, self._events = clock, on_grant, rx, drop, events
        self._ping = ping
        self._mac = Mac(secret)
        self._challenges: OrderedDict[tuple[int, int], int] = OrderedDict()
        self.holder_hello: Hello | None = None  # the hello that was granted
        self.subscriber = zs.declare_subscriber(f"{prefix}/control/hello", self._on_control)

    def notify(self, text: str) -> None:
        """Tell the holder ``text`` (a notice: an accepted reply with a reason)."""
        h = self.holder_hello
        if h is not None and self.lock.holder == h.session:
            self._reply(h, HelloReply(h.session, True, h.challenge, text))

    def _reply(self, h: Hello, reply: HelloReply, version: int = VERSION) -> None:
        data = encode(Message(0, self._clock(), reply))
        if version != VERSION:  # the same layout, the peer's version byte (see the module docstring)
            data = data[:1] + bytes([version]) + data[2:]
        out = reply_mac(self._secret, h.session, h.nonce).seal(data)
        self._zs.put(f"{self._prefix}/control/reply/{h.session:016x}", out)

    def _refuse_version(self, body: bytes) -> None:
        """Refuse a hello of another wire version (its tag checked) in words its master reads."""
        theirs = body[1]
        try:  # the hello's layout has not changed since version 1
            h: Hello = decode(body[:1] + bytes([VERSION]) + body[2:], Hello).payload
        except DecodeError:
            return
        reason = MSG_VERSION.format(name=h.name, theirs=theirs, ours=VERSION)
        self._events("refused", reason)
        # nonce = its challenge: what a master takes as the answer to this hello
        self._reply(h, HelloReply(h.session, False, h.challenge, reason), theirs)

    def _on_control(self, sample: Any) -> None:
        data = sample.payload.to_bytes()
        rx = self._rx()
        if rx is not None and (body := rx.open(data)) is not None:  # the holder's bye
            with self._mutex:
                try:
                    name = self.lock.holder_name
                    if self.lock.bye(decode(body, Bye).payload):
                        self._on_grant(None)
                        self._events("bye", f"master '{name}' released the robot")
                except DecodeError:
                    self._drop(DropReason.SCHEMA)
            return
        body = self._mac.open(data)
        if body is None:
            self._drop(DropReason.AUTH)
            return
        try:
            h: Hello = decode(body, Hello).payload
        except DecodeError as e:
            self._drop(DropReason.SCHEMA)
            if e.field == "header.version" and body[0] == 5:  # a hello of another version
                self._refuse_version(body)
            return
        with self._mutex:
            reply = self._answer(h)
        if reply is not None:
            self._reply(h, reply)
            if reply.accepted and self.holder_hello is h:  # a new grant, not a repeat
                self._ping()

    def _answer(self, h: Hello) -> HelloReply | None:
        lock, key = self.lock, (h.session, h.nonce)
        if not h.challenge:  # the first hello: challenge it (the same challenge for a repeat)
            c = self._challenges.get(key) or secrets.randbits(64) | 1
            self._challenges[key] = c
            while len(self._challenges) > MAX_CHALLENGES:
                self._challenges.popitem(last=False)
            return HelloReply(h.session, False, c, "")
        held = self.holder_hello
        if (
            held is not None
            and lock.holder == h.session
            and (held.nonce, held.challenge) == (h.nonce, h.challenge)
        ):
            return HelloReply(h.session, True, h.challenge, "")  # a repeat of the granted hello
        if self._challenges.pop(key, None) != h.challenge:
            self._drop(DropReason.REPLAY)  # a spent or unknown challenge: a recorded hello
            return None
        before = lock.holder
        reply = lock.hello(h, self._clock())
        if reply.accepted:
            self.holder_hello = h
            self._on_grant(session_macs(self._secret, h.session, h.nonce, h.challenge))
            if before != h.session:
                self._events("connected", f"master '{h.name}' connected and holds the robot")
        else:
            self._events("refused", reply.reason)
        return reply
