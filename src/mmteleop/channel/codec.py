"""Binary wire format of channel messages: a fixed little-endian layout per schema.

Every message is the envelope :class:`~mmteleop.channel.message.Message` (``seq``,
``t_send``, ``payload``) behind a two-byte schema tag::

    offset size  field
    0      1     schema id   (SCHEMA_IDS: 1 command, 2 feedback, 3 ping, 4 pong,
                              5 hello, 6 hello reply, 7 bye)
    1      1     version     (VERSION; a receiver refuses any other)
    2      8     seq         uint64
    10     8     t_send      float64 [s], sender's clock
    18     ...   payload, by schema:

    command   twist_ee 6 x float64, clutch uint8 (0/1), session uint64,
              passivity 16 x float64                                     (185 bytes)
    feedback  q 10 x float64, T_world_ee 16 x float64 (row-major), base_moving
              uint8 (0/1), manipulability float64, command_age float64,
              passivity 8 x float64, status (uint16 length + UTF-8), extra (uint16
              count, then per entry uint8 key length + UTF-8 key + float64 value)
              (295 bytes for "ok", no extra)
    ping      origin uint64
    pong      ping_seq uint64, t0 float64, t1 float64, answerer uint64
    hello     session uint64, nonce uint64, challenge uint64, name (uint16 length + UTF-8)
    reply     session uint64, accepted uint8 (0/1), nonce uint64,
              reason (uint16 length + UTF-8)
    bye       session uint64

``passivity`` is the passivity layer's block as the compiled tick's rows hold it
(:data:`~mmteleop.control.messages.COMMAND_PORT_WIDTH`,
:data:`~mmteleop.control.messages.FEEDBACK_PORT_WIDTH`; docs/delay.md). Version 1 had
no such block (commands of 75 bytes, feedback of 243 + status): its messages are refused
by their version byte, never read as this layout.

Decoding is strict: a wrong length, an unknown schema or version, a bool byte other than
0 or 1, invalid UTF-8 or trailing bytes raise :class:`DecodeError` naming the field.
On the link every message is followed by a tag (:mod:`mmteleop.channel.auth`), checked
and taken off before these bytes are decoded.
Non-finite floats are carried as they are (``command_age`` is legitimately ``inf``); the
receiver's guard (:mod:`mmteleop.channel.receiver_guard`) decides what is acceptable.

The functions of the hot path (:func:`scan_command`, :func:`scan_feedback`,
:func:`build_command`, :func:`build_feedback`, :func:`encode_fields`) have C versions in
``mmteleop.channel._wire``, which serve where it was built (:data:`COMPILED`); the Python
functions here stay the reference and take every case but the common layout.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from typing import Any

import numpy as np

from mmteleop._frozen import maker
from mmteleop.channel.clock_sync import Ping, Pong
from mmteleop.channel.message import Message
from mmteleop.channel.receiver_guard import Bye, Hello, HelloReply, payload_is_finite
from mmteleop.control.messages import COMMAND_PORT_WIDTH, FEEDBACK_PORT_WIDTH, MasterCommand, SlaveFeedback
from mmteleop.errors import InvalidInputError, MMTeleopError

VERSION = 2  # 2: the passivity blocks (1: without them)
SCHEMA_IDS: dict[type, int] = {
    MasterCommand: 1,
    SlaveFeedback: 2,
    Ping: 3,
    Pong: 4,
    Hello: 5,
    HelloReply: 6,
    Bye: 7,
}
SCHEMA_NAMES = {v: k.__name__ for k, v in SCHEMA_IDS.items()}

MSG_DECODE = "message field '{field}': expected {expected}; got {got}"

_HEAD = struct.Struct("<BBQd")
_CMD = struct.Struct(f"<BBQd6dBQ{COMMAND_PORT_WIDTH}d")
_FB = struct.Struct(f"<BBQd26dBdd{FEEDBACK_PORT_WIDTH}d")
_PING = struct.Struct("<BBQdQ")
_PONG = struct.Struct("<BBQdQddQ")
_HELLO = struct.Struct("<BBQdQQQ")
_REPLY = struct.Struct("<BBQdQBQ")
_BYE = struct.Struct("<BBQdQ")
_U16 = struct.Struct("<H")
_U8 = struct.Struct("<B")
_F64 = struct.Struct("<d")
_OK_TAIL = b"\x02\x00ok\x00\x00"  # status "ok", no extra: the common case, prebuilt
_HEAD_SIZE, _CMD_SIZE, _FB_SIZE = _HEAD.size, _CMD.size, _FB.size
_FB_OK_SIZE = _FB.size + len(_OK_TAIL)
_CMD_TAIL = struct.Struct("<BQ")  # clutch, session
_CMD_PORT, _FB_PORT = _HEAD_SIZE + 57, _HEAD_SIZE + 225  # offsets of the passivity blocks
_FB_TAIL = struct.Struct("<Bdd")  # base_moving, manipulability, command_age
# From offset 2, the fields that are not arrays (the arrays are skipped, "x" padding).
_CMD_FIELDS = struct.Struct("<Qd48xBQ")  # seq, t_send, clutch, session
_FB_FIELDS = struct.Struct("<Qd208xBdd")  # seq, t_send, base_moving, manipulability, command_age
_frombuffer = np.frombuffer
# the receive path builds these for every message it hands out (see _frozen)
_message, _command, _feedback = maker(Message), maker(MasterCommand), maker(SlaveFeedback)
_ndarray = np.ndarray
_LE_F8 = np.dtype("<f8")
_U64_END = 2**64


class DecodeError(MMTeleopError, ValueError):
    """Bytes that are not a valid message of a known schema.

    Attributes:
        field: The offending field, e.g. ``"header.version"``, ``"feedback.status"``.
        expected: The expected form, in words.
    """

    def __init__(self, field: str, expected: str, got: str) -> None:
        self.field = field
        self.expected = expected
        super().__init__(MSG_DECODE.format(field=field, expected=expected, got=got))


# --------------------------------------------------------------------------- encode


def _array(value: Any, shape: tuple[int, ...], argument: str) -> np.ndarray:
    a = np.asarray(value, dtype=_LE_F8)  # little-endian: its tobytes() is the wire form
    if a.shape != shape:
        raise InvalidInputError(argument, f"an array of shape {shape}", f"shape {a.shape}")
    return a


def _text(value: Any, argument: str, max_bytes: int = 0xFFFF) -> bytes:
    if not isinstance(value, str):
        raise InvalidInputError(argument, "a string", repr(value))
    b = value.encode("utf-8")
    if len(b) > max_bytes:
        raise InvalidInputError(argument, f"at most {max_bytes} bytes of UTF-8", f"{len(b)} bytes")
    return b


def _string(value: Any, argument: str) -> bytes:
    b = _text(value, argument)
    return _U16.pack(len(b)) + b


def _uint64(value: Any, argument: str) -> int:
    if type(value) is int and 0 <= value < 2**64:  # the common case, checked cheaply
        return value
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or not 0 <= value < 2**64:
        raise InvalidInputError(argument, "an integer in [0, 2**64)", repr(value))
    return int(value)


def encode(msg: Message[Any]) -> bytes:
    """Encode ``msg`` as wire bytes (layout in the module docstring).

    Raises:
        InvalidInputError: A payload of unknown type, an array of the wrong shape, a
            sequence number or session id out of ``[0, 2**64)``, a text too long.
    """
    return encode_fields(msg.seq, msg.t_send, msg.payload)


def encode_fields(seq: int, t_send: float, payload: Any, session: int | None = None) -> bytes:
    """Encode the message ``Message(seq, t_send, payload)`` without building it first.

    What a sender uses to put the bytes on the wire before it spends time on the
    envelope object it returns.

    Args:
        seq: Sequence number.
        t_send: Send stamp [s].
        payload: The payload.
        session: For a :class:`MasterCommand`: the session id to encode in place of
            ``payload.session`` (``None``: the payload's own).

    Raises:
        InvalidInputError: As :func:`encode`.
    """
    p = payload
    if type(seq) is not int or not 0 <= seq < _U64_END:  # the common case, checked cheaply
        seq = _uint64(seq, "message.seq")
    t = float(t_send)
    kind = type(p)
    # Arrays go on the wire as their little-endian float64 bytes (tobytes, C order:
    # row-major for T_world_ee), next to the fields struct packs: a third of the cost
    # of packing them number by number.
    if kind is MasterCommand:
        tw = p.twist_ee
        if type(tw) is not _ndarray or tw.dtype is not _LE_F8 or tw.shape != (6,):
            tw = _array(tw, (6,), "command.twist_ee")
        sess = p.session if session is None else session
        if type(sess) is not int or not 0 <= sess < _U64_END:
            sess = _uint64(sess, "command.session")
        pv = p.passivity
        if type(pv) is not _ndarray or pv.dtype is not _LE_F8 or pv.shape != (COMMAND_PORT_WIDTH,):
            pv = _array(pv, (COMMAND_PORT_WIDTH,), "command.passivity")
        return b"".join((_HEAD.pack(1, VERSION, seq, t), tw.tobytes(),
                         _CMD_TAIL.pack(1 if p.clutch else 0, sess), pv.tobytes()))  # fmt: skip
    if kind is SlaveFeedback:
        q, T = p.q, p.T_world_ee
        if type(q) is not _ndarray or q.dtype is not _LE_F8 or q.shape != (10,):
            q = _array(q, (10,), "feedback.q")
        if type(T) is not _ndarray or T.dtype is not _LE_F8 or T.shape != (4, 4):
            T = _array(T, (4, 4), "feedback.T_world_ee")
        pv = p.passivity
        if type(pv) is not _ndarray or pv.dtype is not _LE_F8 or pv.shape != (FEEDBACK_PORT_WIDTH,):
            pv = _array(pv, (FEEDBACK_PORT_WIDTH,), "feedback.passivity")
        head = b"".join(
            (
                _HEAD.pack(2, VERSION, seq, t),
                q.tobytes(),
                T.tobytes(),
                _FB_TAIL.pack(1 if p.base_moving else 0, float(p.manipulability), float(p.command_age)),
                pv.tobytes(),
            )
        )
        if p.status == "ok" and not p.extra:
            return head + _OK_TAIL
        parts = [head, _string(p.status, "feedback.status"), _U16.pack(len(p.extra))]
        if len(p.extra) > 0xFFFF:
            raise InvalidInputError("feedback.extra", "at most 65535 entries", str(len(p.extra)))
        for k, v in p.extra.items():
            kb = _text(k, "feedback.extra key", 0xFF)
            parts += (_U8.pack(len(kb)), kb, _F64.pack(float(v)))
        return b"".join(parts)
    if kind is Ping:
        return _PING.pack(3, VERSION, seq, t, _uint64(p.origin, "ping.origin"))
    if kind is Pong:
        return _PONG.pack(
            4,
            VERSION,
            seq,
            t,
            _uint64(p.ping_seq, "pong.ping_seq"),
            float(p.t0),
            float(p.t1),
            _uint64(p.answerer, "pong.answerer"),
        )
    if kind is Hello:
        ids = (_uint64(getattr(p, k), f"hello.{k}") for k in ("session", "nonce", "challenge"))
        return _HELLO.pack(5, VERSION, seq, t, *ids) + _string(p.name, "hello.name")
    if kind is HelloReply:
        return _REPLY.pack(
            6,
            VERSION,
            seq,
            t,
            _uint64(p.session, "reply.session"),
            1 if p.accepted else 0,
            _uint64(p.nonce, "reply.nonce"),
        ) + _string(p.reason, "reply.reason")
    if kind is Bye:
        return _BYE.pack(7, VERSION, seq, t, _uint64(p.session, "bye.session"))
    raise InvalidInputError(
        "message.payload", "one of " + ", ".join(c.__name__ for c in SCHEMA_IDS), kind.__name__
    )


# --------------------------------------------------------------------------- decode


def _bool(b: int, field: str) -> bool:
    if b > 1:
        raise DecodeError(field, "a bool byte 0 or 1", str(b))
    return b == 1


def _read_string(data: bytes, pos: int, field: str) -> tuple[str, int]:
    if pos + 2 > len(data):
        raise DecodeError(field, "a uint16 length", f"{len(data) - pos} bytes left")
    (n,) = _U16.unpack_from(data, pos)
    pos += 2
    return _read_utf8(data, pos, n, field), pos + n


def _read_utf8(data: bytes, pos: int, n: int, field: str) -> str:
    if pos + n > len(data):
        raise DecodeError(field, f"{n} bytes of UTF-8", f"{len(data) - pos} bytes left")
    try:
        return data[pos : pos + n].decode("utf-8")
    except UnicodeDecodeError as e:
        raise DecodeError(field, "valid UTF-8", f"invalid byte at {e.start}") from None


def _exact(data: bytes, size: int, name: str) -> None:
    if len(data) != size:
        raise DecodeError(f"{name}.length", f"{size} bytes", f"{len(data)} bytes")


def _at_least(data: bytes, size: int, name: str) -> None:
    if len(data) < size:
        raise DecodeError(f"{name}.length", f"at least {size} bytes", f"{len(data)} bytes")


def _end(data: bytes, pos: int, name: str) -> None:
    if pos != len(data):
        raise DecodeError(f"{name}.length", f"{pos} bytes", f"{len(data)} bytes (trailing data)")


def schema_of(data: bytes) -> int:
    """Read the schema id of wire bytes, checking the header is there and its version.

    Raises:
        DecodeError: Shorter than the header, unknown schema id or another version.
    """
    if len(data) < _HEAD.size:
        raise DecodeError("header.length", f"at least {_HEAD.size} bytes", f"{len(data)} bytes")
    sid, ver = data[0], data[1]
    if sid not in SCHEMA_NAMES:
        raise DecodeError("header.schema", f"one of {sorted(SCHEMA_NAMES)}", str(sid))
    if ver != VERSION:
        raise DecodeError("header.version", f"version {VERSION}", str(ver))
    return sid


def _all_finite(values: tuple[float, ...]) -> bool:
    # A sum of floats is finite only if every term is (an inf or a NaN propagates, and
    # inf - inf is NaN): one C-level pass. A finite sum can still overflow to inf, so a
    # non-finite sum is confirmed term by term.
    s = sum(values)
    return s - s == 0.0 or all(map(math.isfinite, values))


def decode(data: bytes, expect: type | None = None) -> Message[Any]:
    """Decode the message in wire bytes ``data``.

    Args:
        data: The bytes.
        expect: If given, the payload type the caller accepts (e.g. a slave accepts only
            :class:`MasterCommand` on its command key).

    Raises:
        DecodeError: The bytes are not a valid message (of type ``expect``): the error
            names the field.
    """
    return decode_checked(data, expect)[0]


def decode_checked(data: bytes, expect: type | None = None) -> tuple[Message[Any], bool]:
    """Decode like :func:`decode` and say whether the message's numbers are acceptable.

    The second value is what
    :func:`~mmteleop.channel.receiver_guard.payload_is_finite` says of the payload, and
    ``t_send`` finite, computed from the unpacked numbers while they are at hand (so the
    receiver's guard need not walk the arrays again).

    Raises:
        DecodeError: As :func:`decode`.
    """
    # The two data-path layouts first (scan, then build: the receiver's own route);
    # anything unusual takes the general path (same errors).
    if expect is MasterCommand or expect is None:
        h = scan_command(data)
        if h is not None:
            return build_command(data), h[2]
    if expect is SlaveFeedback or expect is None:
        h = scan_feedback(data)
        if h is not None:
            return build_feedback(data), h[2]
    msg = _decode_general(data, expect)
    return msg, math.isfinite(msg.t_send) and payload_is_finite(msg.payload)


def scan_command(data: bytes) -> tuple[int, float, bool, int] | None:
    """What a receiver checks of a command, read without building it.

    Checks the bytes byte for byte as :func:`decode` would for the common layout (the
    only layout of a command: schema 1, this version, 203 bytes, a clutch byte 0 or 1).

    Returns:
        ``(seq, t_send, finite, session)``, ``finite`` as :func:`decode_checked` says
        it; ``None`` if the bytes are not a valid command (:func:`decode` says why).
    """
    if len(data) == _CMD_SIZE and data[0] == 1 and data[1] == VERSION:
        v = _CMD.unpack(data)
        if v[10] <= 1:
            s = sum(v[3:10]) + sum(v[12:])  # t_send, twist, passivity block: see _all_finite
            return v[2], v[3], s - s == 0.0 or _all_finite(v[3:10] + v[12:]), v[11]
    return None


def scan_feedback(data: bytes) -> tuple[int, float, bool, int] | None:
    """What a receiver checks of a feedback in the common layout, read without building it.

    The common layout: status ``"ok"``, no extra entries, a base_moving byte 0 or 1.

    Returns:
        ``(seq, t_send, finite, 0)`` (a feedback carries no session), ``finite`` as
        :func:`decode_checked` says it; ``None`` for any other bytes, valid or not
        (:func:`decode_checked` decides).
    """
    if len(data) == _FB_OK_SIZE and data[0] == 2 and data[1] == VERSION and data[_FB_SIZE:] == _OK_TAIL:
        v = _FB.unpack_from(data)
        if v[30] <= 1:
            s = sum(v[3:30]) + v[31] + sum(v[33:])  # t_send, q, T, manipulability, passivity
            finite = (s - s == 0.0 or _all_finite(v[3:30] + v[31:32] + v[33:])) and v[32] >= 0.0  # NaN: False
            return v[2], v[3], finite, 0
    return None


def build_command(data: bytes) -> Message[MasterCommand]:
    """The command message of bytes :func:`scan_command` accepted (not checked again)."""
    seq, t_send, clutch, session = _CMD_FIELDS.unpack_from(data, 2)
    tw = _frombuffer(data, "<f8", 6, _HEAD_SIZE).copy()
    pv = _frombuffer(data, "<f8", COMMAND_PORT_WIDTH, _CMD_PORT).copy()
    return _message(seq, t_send, _command(tw, clutch == 1, session, pv))


def build_feedback(data: bytes) -> Message[SlaveFeedback]:
    """The feedback message of bytes :func:`scan_feedback` accepted (not checked again)."""
    seq, t_send, moving, manip, age = _FB_FIELDS.unpack_from(data, 2)
    a = _frombuffer(data, "<f8", 26, _HEAD_SIZE).copy()  # q and T in one copy
    pv = _frombuffer(data, "<f8", FEEDBACK_PORT_WIDTH, _FB_PORT).copy()
    payload = _feedback(a[:10], a[10:].reshape(4, 4), moving == 1, manip, age, "ok", {}, pv)
    return _message(seq, t_send, payload)


def _decode_general(data: bytes, expect: type | None) -> Message[Any]:
    sid = schema_of(data)
    if expect is not None and SCHEMA_IDS.get(expect) != sid:
        raise DecodeError(
            "header.schema",
            f"{SCHEMA_IDS.get(expect)} ({expect.__name__})",
            f"{sid} ({SCHEMA_NAMES[sid]})",
        )
    payload: Any
    if sid == 1:
        _exact(data, _CMD.size, "command")
        v = _CMD.unpack(data)
        payload = MasterCommand(
            twist_ee=np.frombuffer(data, "<f8", 6, _HEAD.size).copy(),
            clutch=_bool(v[10], "command.clutch"),
            session=v[11],
            passivity=np.frombuffer(data, "<f8", COMMAND_PORT_WIDTH, _CMD_PORT).copy(),
        )
    elif sid == 2:
        _at_least(data, _FB.size + 4, "feedback")
        v = _FB.unpack_from(data)
        pos = _FB.size
        status, pos = _read_string(data, pos, "feedback.status")
        if pos + 2 > len(data):
            raise DecodeError("feedback.extra", "a uint16 count", f"{len(data) - pos} bytes left")
        (n,) = _U16.unpack_from(data, pos)
        pos += 2
        extra: dict[str, float] = {}
        for i in range(n):
            if pos + 1 > len(data):
                raise DecodeError(f"feedback.extra[{i}]", "a key length", "end of data")
            k = data[pos]
            key = _read_utf8(data, pos + 1, k, f"feedback.extra[{i}].key")
            pos += 1 + k
            if pos + 8 > len(data):
                raise DecodeError(f"feedback.extra[{i}].value", "a float64", "end of data")
            (extra[key],) = _F64.unpack_from(data, pos)
            pos += 8
        _end(data, pos, "feedback")
        a = np.frombuffer(data, "<f8", 26, _HEAD.size).copy()  # q and T in one copy
        payload = SlaveFeedback(
            q=a[:10],
            T_world_ee=a[10:].reshape(4, 4),
            base_moving=_bool(v[30], "feedback.base_moving"),
            manipulability=v[31],
            command_age=v[32],
            status=status,
            extra=extra,
            passivity=np.frombuffer(data, "<f8", FEEDBACK_PORT_WIDTH, _FB_PORT).copy(),
        )
    elif sid == 3:
        _exact(data, _PING.size, "ping")
        v = _PING.unpack(data)
        payload = Ping(origin=v[4])
    elif sid == 4:
        _exact(data, _PONG.size, "pong")
        v = _PONG.unpack(data)
        payload = Pong(ping_seq=v[4], t0=v[5], t1=v[6], answerer=v[7])
    elif sid == 5:
        _at_least(data, _HELLO.size + 2, "hello")
        v = _HELLO.unpack_from(data)
        name, pos = _read_string(data, _HELLO.size, "hello.name")
        _end(data, pos, "hello")
        payload = Hello(session=v[4], name=name, nonce=v[5], challenge=v[6])
    elif sid == 6:
        _at_least(data, _REPLY.size + 2, "reply")
        v = _REPLY.unpack_from(data)
        reason, pos = _read_string(data, _REPLY.size, "reply.reason")
        _end(data, pos, "reply")
        payload = HelloReply(session=v[4], accepted=_bool(v[5], "reply.accepted"), nonce=v[6], reason=reason)
    else:  # sid == 7, schema_of admits nothing else
        _exact(data, _BYE.size, "bye")
        v = _BYE.unpack(data)
        payload = Bye(session=v[4])
    return Message(seq=v[2], t_send=v[3], payload=payload)


# --------------------------------------------------------------------------- the C layer

#: The Python functions of the receive and send path, by name: the reference for their C
#: versions (``tests/test_wire.py``) and what serves where those were not built.
PYTHON_HOT_PATH: dict[str, Callable[..., Any]] = {
    "scan_command": scan_command,
    "scan_feedback": scan_feedback,
    "build_command": build_command,
    "build_feedback": build_feedback,
    "encode_fields": encode_fields,
}

# As heapq with _heapq: where the extension was built (setup.py; it is optional), the
# names above are rebound to its C versions, which hand any case but the common layout
# to these Python functions, so results, errors and messages stay theirs.
try:
    from mmteleop.channel import _wire
except ImportError:  # no C compiler at install, or a numpy it was not built for
    _wire = None  # type: ignore[assignment]
_LAYOUT = (VERSION, _CMD_SIZE, _FB_OK_SIZE, _OK_TAIL)
if _wire is not None and (_wire.VERSION, _wire.CMD_SIZE, _wire.FB_OK_SIZE, _wire.OK_TAIL) != _LAYOUT:
    # A build for another layout than this module's (stale): it must never encode.
    _wire = None  # type: ignore[assignment]
if _wire is not None:
    _wire.setup(
        Message,
        MasterCommand,
        SlaveFeedback,
        scan_command,
        scan_feedback,
        build_command,
        build_feedback,
        encode_fields,
    )
    scan_command = _wire.scan_command  # type: ignore[assignment]
    scan_feedback = _wire.scan_feedback  # type: ignore[assignment]
    build_command = _wire.build_command  # type: ignore[assignment]
    build_feedback = _wire.build_feedback  # type: ignore[assignment]
    encode_fields = _wire.encode_fields  # type: ignore[assignment]

#: Whether the C versions serve (False: the Python functions of this module).
COMPILED = _wire is not None
