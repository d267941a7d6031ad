"""The receive path that reads only what the guard checks (channel/intake.py).

Reference for every test: decoding each arrival in full (codec.decode) and passing it to
ReceiverGuard.check, which then judges finiteness itself (payload_is_finite) rather than
from the flag the codec computes.
"""

from __future__ import annotations

import math
import struct
from collections import deque
from typing import Any

import numpy as np
import pytest

from mmteleop.channel.clock_sync import Ping
from mmteleop.channel.codec import DecodeError, decode, encode, encode_fields
from mmteleop.channel.intake import Intake
from mmteleop.channel.message import Message
from mmteleop.channel.receiver_guard import DropReason, ReceiverGuard
from mmteleop.control.messages import MasterCommand, SlaveFeedback
from mmteleop.errors import InvalidInputError

HOLDER = 0x1234_5678_9ABC_DEF1
OFFSET, UNC = 0.25, 0.001  # peer clock minus local clock [s]; its uncertainty [s]


def _random_payload(rng: np.random.Generator, kind: type) -> Any:
    """A payload, sometimes with a NaN, an infinity or an odd (legal) tail."""
    if kind is MasterCommand:
        tw = rng.normal(size=6)
        if rng.random() < 0.1:
            tw[rng.integers(6)] = rng.choice([np.nan, np.inf, -np.inf])
        session = HOLDER if rng.random() < 0.85 else int(rng.integers(1, 2**62))
        return MasterCommand(tw, bool(rng.random() < 0.5), session)
    q, T = rng.normal(size=10), rng.normal(size=(4, 4))
    if rng.random() < 0.08:
        (q if rng.random() < 0.5 else T).flat[0] = rng.choice([np.nan, np.inf])
    manip = float(rng.choice([0.3, np.nan, np.inf])) if rng.random() < 0.08 else 0.3
    age = float(rng.choice([np.inf, np.nan, -0.5, 0.0])) if rng.random() < 0.15 else 0.01
    status, extra = "ok", {}
    if rng.random() < 0.1:  # a layout only the full decoder reads
        status = "joint limit"
        extra = {"u": float(rng.choice([1.0, np.nan]))}
    return SlaveFeedback(q, T, bool(rng.random() < 0.5), manip, age, status, extra)


def _corrupt(rng: np.random.Generator, data: bytes) -> bytes:
    b = bytearray(data)
    how = rng.integers(5)
    if how == 0:
        return bytes(b[: rng.integers(len(b))])  # truncated
    if how == 1:
        b[0] = int(rng.choice([0, 3, 9]))  # another schema
    elif how == 2:
        b[1] = 99  # another version
    elif how == 3:
        # The bool byte (clutch / base_moving): 2 is not a bool.
        b[66 if b[0] == 1 else 226] = 2
    else:
        return bytes(b) + b"\x00"  # trailing data
    return bytes(b)


def _stream(seed: int, kind: type, n: int = 400) -> list[tuple[float, bytes]]:
    """Arrivals of one stream: mostly good, with replays, gaps, future stamps and junk."""
    rng = np.random.default_rng(seed)
    out: list[tuple[float, bytes]] = []
    seq, t_arr = 0, 10.0
    other = SlaveFeedback if kind is MasterCommand else MasterCommand
    for _ in range(n):
        t_arr += float(rng.uniform(0.0, 0.002))
        r = rng.random()
        if r < 0.1 and seq > 2:
            s = int(rng.integers(0, seq))  # a replay or an old copy
        else:
            seq += int(rng.choice([1, 1, 1, 2, 5]))  # sometimes a gap (loss)
            s = seq
        t_send = t_arr + OFFSET - float(rng.uniform(0.0, 0.001))  # sent before it arrived
        if rng.random() < 0.05:
            t_send += float(rng.choice([0.01, 1.0]))  # from the future
        if rng.random() < 0.02:
            t_send = float(rng.choice([np.nan, np.inf]))
        data = encode(Message(s, t_send, _random_payload(rng, kind)))
        r = rng.random()
        if r < 0.08:
            data = _corrupt(rng, data)
        elif r < 0.1:
            data = encode(Message(s, t_send, _random_payload(rng, other)))  # wrong stream
        elif r < 0.11:
            data = encode(Message(s, t_send, Ping(7)))
        out.append((t_arr, data))
    return out


def _reference(
    guard: ReceiverGuard, kind: type, arrivals: list[tuple[float, bytes]]
) -> list[tuple[float, Message[Any]]]:
    accepted = []
    for t_arr, data in arrivals:
        try:
            msg = decode(data, kind)
        except DecodeError:
            guard.drop(DropReason.SCHEMA)
            continue
        if guard.check(msg, msg.t_send - OFFSET, t_arr, UNC, HOLDER) is None:
            accepted.append((t_arr, msg))
    return accepted


def _same(a: Message[Any], b: Message[Any]) -> bool:
    # Field by field, arrays by value (Message.__eq__ cannot compare arrays).
    return type(a.payload) is type(b.payload) and encode(a) == encode(b)


def _counts(g: ReceiverGuard) -> tuple[int, int, int, dict[str, int]]:
    return g.accepted, g.missing, g.last_seq, dict(g.dropped)


@pytest.mark.parametrize("kind", [MasterCommand, SlaveFeedback])
@pytest.mark.parametrize("seed", range(6))
def test_intake_accepts_drops_and_counts_exactly_as_full_decoding(kind: type, seed: int) -> None:
    arrivals = _stream(seed, kind)
    ref_guard, guard = ReceiverGuard(), ReceiverGuard()
    intake = Intake(guard, kind)
    rng = np.random.default_rng(100 + seed)
    i = 0
    while i < len(arrivals):  # drained in chunks of random size, as polls find them
        chunk = arrivals[i : i + int(rng.integers(1, 8))]
        i += len(chunk)
        ref = _reference(ref_guard, kind, chunk)
        inbox = deque(chunk)
        newest, t_arr, accepted = intake.drain(inbox, OFFSET, UNC, HOLDER)
        assert not inbox
        assert accepted == len(ref)
        assert _counts(guard) == _counts(ref_guard)
        if ref:
            assert newest is not None and _same(newest, ref[-1][1])
            assert t_arr == ref[-1][0]
        else:
            assert newest is None
    # The streams do exercise every reason.
    dropped = ref_guard.dropped
    assert dropped["schema"] > 0 and dropped["non_finite"] > 0 and dropped["replay"] > 0
    assert dropped["future"] > 0 and ref_guard.accepted > 100
    if kind is MasterCommand:
        assert dropped["not_holder"] > 0


@pytest.mark.parametrize("kind", [MasterCommand, SlaveFeedback])
def test_intake_callback_sees_every_accepted_message_in_order(kind: type) -> None:
    arrivals = _stream(42, kind, 200)
    ref = _reference(ReceiverGuard(), kind, arrivals)
    seen: list[tuple[float, Message[Any]]] = []
    newest, _, accepted = Intake(ReceiverGuard(), kind).drain(
        deque(arrivals), OFFSET, UNC, HOLDER, lambda t, m: seen.append((t, m))
    )
    assert accepted == len(ref) == len(seen)
    assert all(t == tr and _same(m, r) for (t, m), (tr, r) in zip(seen, ref, strict=True))
    assert newest is seen[-1][1]


def test_commands_while_no_master_holds_the_robot_are_all_dropped() -> None:
    guard = ReceiverGuard()
    cmd = MasterCommand(np.zeros(6), True, HOLDER)
    inbox = deque((10.0 + i, encode(Message(i, 10.0 + OFFSET + i, cmd))) for i in range(5))
    assert Intake(guard, MasterCommand).drain(inbox, OFFSET, UNC, None) == (None, 0.0, 0)
    assert guard.dropped["not_holder"] == 5 and guard.last_seq == -1


def test_built_messages_own_their_arrays() -> None:
    # A message handed out must not change when later arrivals are read.
    guard = ReceiverGuard()
    intake = Intake(guard, SlaveFeedback)
    fb = SlaveFeedback(np.arange(10.0), np.eye(4), True, 0.3, 0.01)
    first, _, _ = intake.drain(deque([(10.0, encode(Message(0, 10.0 + OFFSET, fb)))]), OFFSET, UNC, None)
    other = SlaveFeedback(np.full(10, 7.0), np.full((4, 4), 7.0), False, 0.1, 0.02)
    intake.drain(deque([(11.0, encode(Message(1, 11.0 + OFFSET, other)))]), OFFSET, UNC, None)
    assert first is not None
    np.testing.assert_array_equal(first.payload.q, np.arange(10.0))
    np.testing.assert_array_equal(first.payload.T_world_ee, np.eye(4))
    assert first.payload.q.flags.writeable  # a copy of its own, not a view of the bytes


def test_intake_refuses_other_stream_types() -> None:
    with pytest.raises(InvalidInputError, match="expected MasterCommand or SlaveFeedback; got Ping"):
        Intake(ReceiverGuard(), Ping)


# --------------------------------------------------------------------- encoding


def _packed_number_by_number(seq: int, t: float, p: Any, session: int) -> bytes:
    """The wire bytes as the documented layout says, field by field (independent route)."""
    port = [*map(float, np.ravel(p.passivity))]
    if isinstance(p, MasterCommand):
        return struct.pack(
            "<BBQd6dBQ16d", 1, 2, seq, t, *map(float, np.ravel(p.twist_ee)), int(p.clutch), session, *port
        )
    nums = [*map(float, np.ravel(p.q)), *map(float, np.ravel(p.T_world_ee))]
    return struct.pack(
        "<BBQd26dBdd8d", 2, 2, seq, t, *nums, int(p.base_moving), p.manipulability, p.command_age, *port
    ) + (b"\x02\x00ok\x00\x00")


@pytest.mark.parametrize("seed", range(4))
def test_encoded_arrays_are_their_numbers_whatever_the_memory_layout(seed: int) -> None:
    rng = np.random.default_rng(seed)
    big = rng.normal(size=(8, 8))
    cases = [
        MasterCommand(big[0, :6].copy(), True, 5),
        MasterCommand(big[:6, 1], False, 5),  # strided view
        MasterCommand(big[0, :6].astype(">f8"), True, 5),  # big-endian
        MasterCommand(big[0, :6].astype(np.float32), True, 5),
        MasterCommand(list(big[1, :6]), True, 5),  # type: ignore[arg-type]
        MasterCommand(big[0, :6].copy(), True, 5, big[:, 2:4].ravel()),  # a strided passivity block
        MasterCommand(big[0, :6].copy(), True, 5, big[:2].ravel().astype(">f8")),
        SlaveFeedback(rng.normal(size=10), big[:4, :4], True, 0.2, 0.1),
        SlaveFeedback(rng.normal(size=10), big[:4, :4].T, False, 0.2, math.inf),  # Fortran order
        SlaveFeedback(rng.normal(size=20)[::2], big[::2, ::2].astype(">f8"), True, 0.2, 0.0),
        SlaveFeedback(rng.normal(size=10), big[:4, :4], True, 0.2, 0.1, passivity=big[:, 5]),
    ]
    for p in cases:
        assert encode_fields(11, 2.5, p, 5) == _packed_number_by_number(11, 2.5, p, 5)
