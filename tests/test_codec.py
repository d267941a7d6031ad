"""Wire format: round trips, the documented byte layout, strict decoding of bad bytes."""

from __future__ import annotations

import math
import shutil
import struct
import sysconfig

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mmteleop.channel import codec
from mmteleop.channel.clock_sync import Ping, Pong
from mmteleop.channel.codec import VERSION, DecodeError, decode, encode
from mmteleop.channel.message import Message
from mmteleop.channel.receiver_guard import Bye, Hello, HelloReply
from mmteleop.control.messages import MasterCommand, SlaveFeedback
from mmteleop.errors import InvalidInputError, MMTeleopError

floats = st.floats(allow_nan=True, allow_infinity=True, width=64)
u64 = st.integers(min_value=0, max_value=2**64 - 1)


def arrays(n: int) -> st.SearchStrategy[np.ndarray]:
    return st.lists(floats, min_size=n, max_size=n).map(np.array)


commands = st.builds(
    MasterCommand, twist_ee=arrays(6), clutch=st.booleans(), session=u64, passivity=arrays(16)
)
feedbacks = st.builds(
    SlaveFeedback,
    q=arrays(10),
    T_world_ee=arrays(16).map(lambda a: a.reshape(4, 4)),
    base_moving=st.booleans(),
    manipulability=floats,
    command_age=floats,
    status=st.text(max_size=40),
    extra=st.dictionaries(st.text(max_size=20), floats, max_size=5),
    passivity=arrays(8),
)
others = st.one_of(
    st.builds(Ping, origin=u64),
    st.builds(Pong, ping_seq=u64, t0=floats, t1=floats, answerer=u64),
    st.builds(Hello, session=u64, name=st.text(max_size=30), nonce=u64, challenge=u64),
    st.builds(HelloReply, session=u64, accepted=st.booleans(), nonce=u64, reason=st.text(max_size=80)),
    st.builds(Bye, session=u64),
)
messages = st.builds(Message, seq=u64, t_send=floats, payload=st.one_of(commands, feedbacks, others))


def same_float(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or a == b


def same_array(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and bool(np.array_equal(a, b, equal_nan=True))


def same_payload(a: object, b: object) -> bool:
    if type(a) is not type(b):
        return False
    for name, va in vars(a).items():
        vb = getattr(b, name)
        if isinstance(va, np.ndarray):
            ok = same_array(va, vb)
        elif isinstance(va, float):
            ok = same_float(va, vb)
        elif isinstance(va, dict):
            ok = va.keys() == vb.keys() and all(same_float(va[k], vb[k]) for k in va)
        else:
            ok = va == vb
        if not ok:
            return False
    return True


@settings(max_examples=300, deadline=None)
@given(messages)
def test_round_trip_is_exact(msg: Message) -> None:
    back = decode(encode(msg))
    assert back.seq == msg.seq
    assert same_float(back.t_send, msg.t_send)
    assert same_payload(back.payload, msg.payload)


def feedback(**kw: object) -> SlaveFeedback:
    base: dict[str, object] = dict(
        q=np.arange(10.0),
        T_world_ee=np.arange(16.0).reshape(4, 4) / 7,
        base_moving=True,
        manipulability=0.25,
        command_age=0.0125,
        passivity=np.arange(8.0) / 3,
    )
    base.update(kw)
    return SlaveFeedback(**base)  # type: ignore[arg-type]


def test_feedback_layout_matches_documented_offsets() -> None:
    # An independent reader: a numpy structured dtype built from the documented table.
    fb = feedback()
    data = encode(Message(12345, 6.5, fb))
    dt = np.dtype(
        [
            ("schema", "u1"),
            ("version", "u1"),
            ("seq", "<u8"),
            ("t_send", "<f8"),
            ("q", "<f8", 10),
            ("T", "<f8", 16),
            ("base_moving", "u1"),
            ("manip", "<f8"),
            ("age", "<f8"),
            ("passivity", "<f8", 8),
            ("status_len", "<u2"),
            ("status", "S2"),
            ("n_extra", "<u2"),
        ]
    )
    assert len(data) == dt.itemsize == 313
    r = np.frombuffer(data, dtype=dt)[0]
    assert (r["schema"], r["version"], r["seq"], r["t_send"]) == (2, VERSION, 12345, 6.5)
    np.testing.assert_array_equal(r["q"], fb.q)
    np.testing.assert_array_equal(r["T"].reshape(4, 4), fb.T_world_ee)  # row-major
    assert (r["base_moving"], r["manip"], r["age"]) == (1, 0.25, 0.0125)
    np.testing.assert_array_equal(r["passivity"], fb.passivity)
    assert (r["status_len"], r["status"], r["n_extra"]) == (2, b"ok", 0)


def test_command_layout_matches_documented_offsets() -> None:
    port = np.arange(16.0) - 7.5
    cmd = MasterCommand(
        twist_ee=np.array([1, 2, 3, 4, 5, 6.0]), clutch=True, session=2**63 + 5, passivity=port
    )
    data = encode(Message(7, -1.5, cmd))
    assert len(data) == 203
    assert struct.unpack("<BBQd6dBQ16d", data) == (1, VERSION, 7, -1.5, 1, 2, 3, 4, 5, 6, 1, 2**63 + 5, *port)


def test_version_1_messages_are_refused_by_their_version_not_misread() -> None:
    # A peer of version 1 (no passivity blocks: 75-byte commands, 249-byte feedback).
    v1_cmd = struct.pack("<BBQd6dBQ", 1, 1, 7, -1.5, 1, 2, 3, 4, 5, 6, 1, 9)
    v1_fb = struct.pack("<BBQd26dBdd", 2, 1, 3, 0.5, *range(26), 0, 0.25, 0.0) + b"\x02\x00ok\x00\x00"
    for data in (v1_cmd, v1_fb):
        with pytest.raises(DecodeError, match=r"'header\.version': expected version 2; got 1") as e:
            codec.decode_checked(data)
        assert e.value.field == "header.version"
    # the same bytes with this version's byte are refused by their length
    with pytest.raises(DecodeError, match=r"'command\.length': expected 203 bytes; got 75 bytes"):
        decode(v1_cmd[:1] + bytes([VERSION]) + v1_cmd[2:])
    with pytest.raises(DecodeError, match=r"'feedback\.length': expected at least 311 bytes; got 249 bytes"):
        decode(v1_fb[:1] + bytes([VERSION]) + v1_fb[2:])


def test_feedback_with_status_and_extra_round_trips() -> None:
    fb = feedback(status="joint limit qa4 ü", extra={"k3": 2.0, "p_a": 0.1})
    back = decode(encode(Message(1, 0.0, fb)), SlaveFeedback).payload
    assert back.status == fb.status and back.extra == fb.extra


def good_command_bytes() -> bytes:
    return encode(Message(3, 1.0, MasterCommand(np.zeros(6), False, 9)))


@pytest.mark.parametrize(
    ("mutate", "field", "text"),
    [
        (lambda b: b[:10], "header.length", "expected at least 18 bytes; got 10 bytes"),
        (
            lambda b: b"\x09" + b[1:],
            "header.schema",
            "expected one of [1, 2, 3, 4, 5, 6, 7]; got 9",
        ),
        (lambda b: b[:1] + b"\x01" + b[2:], "header.version", "expected version 2; got 1"),
        (
            lambda b: b[:66] + b"\x02" + b[67:],
            "command.clutch",
            "expected a bool byte 0 or 1; got 2",
        ),
        (lambda b: b + b"\x00", "command.length", "expected 203 bytes; got 204 bytes"),
        (lambda b: b[:-1], "command.length", "expected 203 bytes; got 202 bytes"),
    ],
)
def test_bad_command_bytes_name_the_field(mutate, field: str, text: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(DecodeError) as e:
        decode(mutate(good_command_bytes()))
    assert e.value.field == field
    assert str(e.value) == f"message field '{field}': {text}"
    assert isinstance(e.value, MMTeleopError)


def test_bad_feedback_tail_names_the_field() -> None:
    good = encode(Message(0, 0.0, feedback(status="ok")))
    with pytest.raises(DecodeError, match=r"'feedback\.status': expected valid UTF-8"):
        decode(good[:-6] + b"\x02\x00\xff\xfe\x00\x00")
    with pytest.raises(
        DecodeError, match=r"'feedback\.length': expected 313 bytes; got 314 bytes \(trailing"
    ):
        decode(good + b"\x00")
    with pytest.raises(DecodeError, match=r"'feedback\.extra\[0\]\.value': expected a float64"):
        decode(good[:-2] + b"\x01\x00\x01k\x00\x00")


def test_expected_schema_is_enforced() -> None:
    with pytest.raises(
        DecodeError,
        match=r"'header\.schema': expected 2 \(SlaveFeedback\); got 1 \(MasterCommand\)",
    ):
        decode(good_command_bytes(), SlaveFeedback)


@settings(max_examples=200, deadline=None)
@given(messages, st.data())
def test_any_truncation_or_corruption_is_a_decode_error_or_a_valid_message(
    msg: Message, data: st.DataObject
) -> None:
    raw = encode(msg)
    cut = data.draw(st.integers(0, len(raw) - 1))
    with pytest.raises(DecodeError):
        decode(raw[:cut])
    i = data.draw(st.integers(0, len(raw) - 1))
    flipped = bytearray(raw)
    flipped[i] ^= data.draw(st.integers(1, 255))
    try:
        got = decode(bytes(flipped))  # a flip inside a float is still a valid message
    except DecodeError:
        return
    # ... but then it is exactly the message those bytes spell: encoding it gives the
    # flipped bytes back (nothing ignored, nothing normalised away), and it differs
    # from the original (the flip was not lost)
    assert encode(got) == bytes(flipped)
    assert encode(got) != raw


def test_encode_refuses_bad_payloads() -> None:
    with pytest.raises(
        InvalidInputError,
        match=r"'feedback\.q': expected an array of shape \(10,\); got shape \(9,\)",
    ):
        encode(Message(0, 0.0, feedback(q=np.zeros(9))))
    with pytest.raises(InvalidInputError, match=r"'command\.twist_ee': expected an array of shape \(6,\)"):
        encode(Message(0, 0.0, MasterCommand(np.zeros(3), True)))
    with pytest.raises(InvalidInputError, match=r"'command\.passivity': expected an array of shape \(16,\)"):
        encode(Message(0, 0.0, MasterCommand(np.zeros(6), True, 0, np.zeros(8))))
    with pytest.raises(InvalidInputError, match=r"'feedback\.passivity': expected an array of shape \(8,\)"):
        encode(Message(0, 0.0, feedback(passivity=np.zeros(16))))
    with pytest.raises(InvalidInputError, match=r"'message\.seq': expected an integer in \[0, 2\*\*64\)"):
        encode(Message(-1, 0.0, MasterCommand(np.zeros(6), True)))
    with pytest.raises(InvalidInputError, match=r"'message\.payload': expected one of MasterCommand"):
        encode(Message(0, 0.0, "hello"))


def _sparse_bad(draw_floats: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    # Mostly finite, sometimes a NaN/inf/huge value at a random place.
    a = draw_floats.copy()
    for _ in range(rng.integers(0, 3)):
        a.flat[rng.integers(a.size)] = rng.choice([np.nan, np.inf, -np.inf, 1.7e308, -1.7e308])
    return a


def test_decode_checked_agrees_with_the_guard_finiteness_rule() -> None:
    # The flag decode_checked computes on the fast layouts must be what the guard's own
    # rule (t_send finite and payload_is_finite) says, including sums that overflow.
    from mmteleop.channel.codec import decode_checked
    from mmteleop.channel.receiver_guard import payload_is_finite

    rng = np.random.default_rng(7)
    flags = set()
    for i in range(3000):
        t_send = float(rng.choice([1.5, 1.5, 1.5, np.nan, np.inf, 1.7e308]))
        if i % 2:
            port = _sparse_bad(rng.normal(size=16), rng) if i % 3 == 0 else np.zeros(16)
            p: object = MasterCommand(_sparse_bad(rng.normal(size=6), rng), bool(i % 3), i, port)
        else:
            extra = {"k": float(rng.choice([0.1, np.nan]))} if i % 7 == 0 else {}
            p = SlaveFeedback(
                q=_sparse_bad(rng.normal(size=10), rng),
                T_world_ee=_sparse_bad(rng.normal(size=(4, 4)), rng),
                base_moving=bool(i % 3),
                manipulability=float(rng.choice([0.3, 0.3, np.nan, np.inf, 1.7e308])),
                command_age=float(rng.choice([0.001, np.inf, -0.001, np.nan, 0.0])),
                status="ok" if i % 5 else "estop",
                extra=extra,
                passivity=_sparse_bad(rng.normal(size=8), rng) if i % 4 == 0 else np.zeros(8),
            )
        data = encode(Message(i, t_send, p))
        msg, finite = decode_checked(data, type(p))
        assert finite == (math.isfinite(msg.t_send) and payload_is_finite(msg.payload))
        plain = decode(data, type(p))
        assert msg.seq == plain.seq and (msg.t_send == plain.t_send or math.isnan(msg.t_send))
        flags.add(finite)
    assert flags == {True, False}


def test_decode_checked_overflowing_sum_of_finite_values_is_finite() -> None:
    from mmteleop.channel.codec import decode_checked

    cmd = MasterCommand(np.full(6, 1.7e308), True, 3)  # the sum overflows, every value is finite
    assert decode_checked(encode(Message(0, 1.0, cmd)), MasterCommand)[1] is True


def test_c_byte_layer_built_where_a_compiler_is() -> None:
    # The extension is optional at install (setup.py) so that the package installs
    # anywhere; where a compiler is at hand, a missing one means a broken build.
    cc = (sysconfig.get_config_var("CC") or "cc").split()[0]
    if shutil.which(cc) is None:
        pytest.skip(f"no C compiler ({cc}): the Python byte layer serves")
    assert codec.COMPILED, f"{cc} is here but mmteleop.channel._wire did not build or is stale: reinstall"
