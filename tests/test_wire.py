"""The C byte layer (mmteleop.channel._wire) against codec's Python functions.

Every C function must give what its Python reference gives: the same bytes, the same
scan result, a message with the same fields, the same error for what is not the common
case (the C code hands those to the Python function). Seeded random messages, edge values
and byte-level mutations.
"""

from __future__ import annotations

import math
import struct
import tracemalloc

import numpy as np
import pytest

from mmteleop.channel import codec
from mmteleop.channel.clock_sync import Ping
from mmteleop.channel.message import Message
from mmteleop.control.messages import MasterCommand, SlaveFeedback
from mmteleop.errors import InvalidInputError

if not codec.COMPILED:
    pytest.skip(
        "mmteleop.channel._wire was not built (no C compiler at install?): reinstall with "
        "`pip install -e .` where gcc or clang is on the PATH",
        allow_module_level=True,
    )

from mmteleop.channel import _wire  # noqa: E402

PY = codec.PYTHON_HOT_PATH
SPECIAL = [0.0, -0.0, 1e308, -1e308, 5e-324, math.inf, -math.inf, math.nan]
U64_EDGES = [0, 1, 2**32, 2**63, 2**64 - 1]


def _floats(rng: np.random.Generator, n: int, special: float = 0.1) -> np.ndarray:
    a = rng.normal(0.0, 10.0, n)
    for i in range(n):
        if rng.random() < special:
            a[i] = SPECIAL[rng.integers(len(SPECIAL))]
    return a


def _u64(rng: np.random.Generator) -> int:
    if rng.random() < 0.2:
        return U64_EDGES[rng.integers(len(U64_EDGES))]
    return int(rng.integers(0, 2**63)) * 2 + int(rng.integers(2))


def _command(rng: np.random.Generator) -> MasterCommand:
    return MasterCommand(_floats(rng, 6), bool(rng.integers(2)), _u64(rng), _floats(rng, 16))


def _feedback(rng: np.random.Generator) -> SlaveFeedback:
    a = _floats(rng, 26)
    return SlaveFeedback(
        a[:10].copy(),
        a[10:].reshape(4, 4).copy(),
        bool(rng.integers(2)),
        float(_floats(rng, 1)[0]),
        float(_floats(rng, 1)[0]),
        passivity=_floats(rng, 8),
    )


def _stamp(rng: np.random.Generator) -> float:
    return float(_floats(rng, 1, special=0.2)[0])


def _same_float(a: float, b: float) -> bool:
    return struct.pack("<d", a) == struct.pack("<d", b)


def _same_array(a: np.ndarray, b: np.ndarray) -> None:
    assert type(a) is np.ndarray and a.dtype == np.float64 and a.shape == b.shape
    assert a.tobytes() == b.tobytes()
    assert a.flags.writeable and a.flags.c_contiguous


def _same_message(c: Message, p: Message) -> None:
    assert type(c) is Message and type(c.payload) is type(p.payload)
    assert type(c.seq) is int and c.seq == p.seq and _same_float(c.t_send, p.t_send)
    if isinstance(p.payload, MasterCommand):
        _same_array(c.payload.twist_ee, p.payload.twist_ee)
        assert type(c.payload.clutch) is bool and c.payload.clutch == p.payload.clutch
        assert type(c.payload.session) is int and c.payload.session == p.payload.session
        _same_array(c.payload.passivity, p.payload.passivity)
    else:
        fc, fp = c.payload, p.payload
        _same_array(fc.q, fp.q)
        _same_array(fc.T_world_ee, fp.T_world_ee)
        assert type(fc.base_moving) is bool and fc.base_moving == fp.base_moving
        assert _same_float(fc.manipulability, fp.manipulability) and _same_float(
            fc.command_age, fp.command_age
        )
        assert fc.status == fp.status == "ok" and fc.extra == fp.extra == {}
        _same_array(fc.passivity, fp.passivity)


def _outcome(fn, *args):  # type: ignore[no-untyped-def]
    try:
        return ("ok", fn(*args))
    except Exception as e:  # noqa: BLE001 - the type and the text are what is compared
        return ("error", type(e), str(e))


def test_encode_matches_python_over_random_messages() -> None:
    rng = np.random.default_rng(20261215)
    for _ in range(1000):
        seq, t = _u64(rng), _stamp(rng)
        cmd, fb = _command(rng), _feedback(rng)
        session = _u64(rng) if rng.random() < 0.5 else None
        assert codec.encode_fields(seq, t, cmd, session) == PY["encode_fields"](seq, t, cmd, session)
        assert codec.encode_fields(seq, t, cmd) == PY["encode_fields"](seq, t, cmd)
        assert codec.encode_fields(seq, t, fb) == PY["encode_fields"](seq, t, fb)


class _Sub(np.ndarray):
    pass


@pytest.mark.parametrize(
    "case",
    [
        "seq bool",
        "seq negative",
        "seq 2**64",
        "seq numpy",
        "t int",
        "t text",
        "t numpy",
        "ping",
        "twist list",
        "twist float32",
        "twist strided",
        "twist shape",
        "twist subclass",
        "twist big-endian",
        "command passivity list",
        "command passivity shape",
        "command passivity float32",
        "feedback passivity strided",
        "feedback passivity shape",
        "clutch numpy",
        "clutch int",
        "session numpy",
        "session negative",
        "session text",
        "status",
        "extra",
        "manipulability numpy",
        "manipulability int",
        "moving numpy",
        "T fortran",
        "T shape",
        "feedback with session",
        "too few args",
        "session keyword",
        "unknown keyword",
    ],
)
def test_uncommon_inputs_give_what_python_gives(case: str) -> None:
    tw = np.arange(6.0)
    q, T = np.arange(10.0), np.eye(4)
    seq, t = 5, 1.25
    cmd: object = MasterCommand(tw, True, 3)
    fb: object = SlaveFeedback(q, T, True, 0.3, 0.001)
    args: tuple = (seq, t, cmd)
    big = np.arange(12.0)
    if case.endswith("keyword"):
        kw = {"session": 4} if case == "session keyword" else {"sesion": 4}
        c = _outcome(lambda: codec.encode_fields(seq, t, cmd, **kw))
        assert c == _outcome(lambda: PY["encode_fields"](seq, t, cmd, **kw))
        assert (c[0] == "ok") is (case == "session keyword")
        return
    if case.startswith("seq"):
        args = (
            {"seq bool": True, "seq negative": -1, "seq 2**64": 2**64, "seq numpy": np.uint64(7)}[case],
            t,
            cmd,
        )
    elif case.startswith("t "):
        args = (seq, {"t int": 3, "t text": "x", "t numpy": np.float64(2.5)}[case], cmd)
    elif case == "ping":
        args = (seq, t, Ping(9))
    elif case.startswith("twist"):
        w = {
            "twist list": [0.0] * 6,
            "twist float32": tw.astype(np.float32),
            "twist strided": big[::2],
            "twist shape": np.arange(7.0),
            "twist subclass": tw.view(_Sub),
            "twist big-endian": tw.astype(">f8"),
        }[case]
        args = (seq, t, MasterCommand(w, True, 3))  # type: ignore[arg-type]
    elif case.startswith("command passivity"):
        pv = {"command passivity list": [0.5] * 16, "command passivity shape": np.zeros(8),
              "command passivity float32": np.ones(16, np.float32)}[case]  # fmt: skip
        args = (seq, t, MasterCommand(tw, True, 3, pv))  # type: ignore[arg-type]
    elif case.startswith("feedback passivity"):
        pv = {"feedback passivity strided": np.arange(16.0)[::2], "feedback passivity shape": np.zeros(16)}[
            case
        ]
        args = (seq, t, SlaveFeedback(q, T, True, 0.3, 0.001, passivity=pv))
    elif case.startswith("clutch"):
        args = (seq, t, MasterCommand(tw, {"clutch numpy": np.bool_(True), "clutch int": 1}[case], 3))  # type: ignore[arg-type]
    elif case.startswith("session"):
        s = {"session numpy": np.int64(4), "session negative": -2, "session text": "s"}[case]
        args = (seq, t, cmd, s)
    elif case == "status":
        args = (seq, t, SlaveFeedback(q, T, True, 0.3, 0.001, status="hold"))
    elif case == "extra":
        args = (seq, t, SlaveFeedback(q, T, True, 0.3, 0.001, extra={"k": 1.0}))
    elif case.startswith("manipulability"):
        m = {"manipulability numpy": np.float64(0.5), "manipulability int": 1}[case]
        args = (seq, t, SlaveFeedback(q, T, True, m, 0.001))  # type: ignore[arg-type]
    elif case == "moving numpy":
        args = (seq, t, SlaveFeedback(q, T, np.bool_(False), 0.3, 0.001))  # type: ignore[arg-type]
    elif case == "T fortran":
        args = (seq, t, SlaveFeedback(q, np.asfortranarray(np.arange(16.0).reshape(4, 4)), True, 0.3, 0.001))
    elif case == "T shape":
        args = (seq, t, SlaveFeedback(q, np.eye(3), True, 0.3, 0.001))
    elif case == "feedback with session":
        args = (seq, t, fb, 4)
    elif case == "too few args":
        args = (seq, t)
    c, p = _outcome(codec.encode_fields, *args), _outcome(PY["encode_fields"], *args)
    assert c == p
    if case in ("seq bool", "seq negative", "twist shape", "session text", "command passivity shape",
                "feedback passivity shape"):  # fmt: skip
        assert c[0] == "error" and c[1] is InvalidInputError  # what Python says of it


def _mutations(rng: np.random.Generator, data: bytes) -> list[object]:
    out: list[object] = [data, bytearray(data), memoryview(data), data[:-1], data + b"\x00", b"", data[:18]]
    for _ in range(12):
        b = bytearray(data)
        for _ in range(int(rng.integers(1, 3))):
            i = int(rng.integers(len(b)))
            b[i] = int(rng.integers(256)) if rng.random() < 0.7 else rng.choice([0, 1, 2, 255])
        out.append(bytes(b))
    return out


def test_scan_matches_python_over_random_and_mutated_bytes() -> None:
    rng = np.random.default_rng(7)
    for _ in range(400):
        seq, t = _u64(rng), _stamp(rng)
        for data in (
            codec.encode(Message(seq, t, _command(rng))),
            codec.encode(Message(seq, t, _feedback(rng))),
        ):
            for d in _mutations(rng, data):
                for name in ("scan_command", "scan_feedback"):
                    c, p = _outcome(getattr(codec, name), d), _outcome(PY[name], d)
                    if c[0] == "ok" and c[1] is not None:
                        assert p[0] == "ok" and p[1] is not None
                        assert c[1][0] == p[1][0] and _same_float(c[1][1], p[1][1])
                        assert c[1][2] is p[1][2] and c[1][3] == p[1][3]
                    else:
                        assert c == p


def test_scan_finiteness_of_each_field() -> None:
    # One non-finite number in each float field in turn: the flag says so, as in Python.
    cmd = codec.encode(Message(1, 1.0, MasterCommand(np.zeros(6), True, 2)))
    fb = codec.encode(Message(1, 1.0, SlaveFeedback(np.zeros(10), np.eye(4), False, 0.2, 0.0)))
    for data, name, offsets in (
        (cmd, "scan_command", [*range(10, 66, 8), *range(75, 203, 8)]),
        (fb, "scan_feedback", [*range(10, 226, 8), 227, 235, *range(243, 307, 8)]),
    ):
        for off in offsets:
            for bad in (math.nan, math.inf, -math.inf):
                d = data[:off] + struct.pack("<d", bad) + data[off + 8 :]
                c, p = getattr(codec, name)(d), PY[name](d)
                assert c is not None and c[2] is p[2]
                age_inf_ok = name == "scan_feedback" and off == 235 and bad == math.inf
                assert c[2] is age_inf_ok  # an infinite command age is legitimate


def test_build_matches_python() -> None:
    rng = np.random.default_rng(11)
    for _ in range(500):
        seq, t = _u64(rng), _stamp(rng)
        cmd = codec.encode(Message(seq, t, _command(rng)))
        fb = codec.encode(Message(seq, t, _feedback(rng)))
        _same_message(codec.build_command(cmd), PY["build_command"](cmd))
        _same_message(codec.build_feedback(fb), PY["build_feedback"](fb))
        for data, build in ((bytearray(cmd), "build_command"), (bytearray(fb), "build_feedback")):
            _same_message(getattr(codec, build)(data), PY[build](data))  # not bytes: Python builds


def test_built_messages_own_their_data() -> None:
    data = codec.encode(Message(3, 2.0, SlaveFeedback(np.arange(10.0), np.eye(4), True, 0.3, 0.001)))
    a, b = codec.build_feedback(data), codec.build_feedback(data)
    a.payload.q[0] = 99.0
    a.payload.T_world_ee[0, 0] = 99.0
    a.payload.extra["k"] = 1.0
    assert b.payload.q[0] == 0.0 and b.payload.T_world_ee[0, 0] == 1.0 and b.payload.extra == {}
    assert codec.build_feedback(data).payload.q[0] == 0.0  # the bytes were not written
    with pytest.raises(AttributeError):  # still frozen dataclasses
        a.payload.base_moving = False  # type: ignore[misc]
    assert repr(b) == repr(PY["build_feedback"](data))  # same fields, same order


def test_decode_through_the_c_layer_is_unchanged() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        m = Message(_u64(rng), _stamp(rng), _feedback(rng))
        _same_message(codec.decode(codec.encode(m), SlaveFeedback), m)


def test_no_references_leak() -> None:
    cmd = codec.encode(Message(1, 1.0, MasterCommand(np.zeros(6), True, 2)))
    fb_payload = SlaveFeedback(np.zeros(10), np.eye(4), False, 0.2, 0.0)
    fb = codec.encode(Message(1, 1.0, fb_payload))
    c = MasterCommand(np.zeros(6), True, 2)

    def work() -> None:
        codec.scan_command(cmd)
        codec.scan_feedback(fb)
        codec.build_command(cmd)
        codec.build_feedback(fb)
        codec.encode_fields(5, 1.0, c, 3)
        codec.encode_fields(5, 1.0, fb_payload)
        codec.scan_command(b"short")

    for _ in range(2000):
        work()
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        for _ in range(20000):
            work()
        grown = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    assert grown < 20_000  # a leaked object per call would be megabytes


def test_setup_refuses_what_is_not_a_class() -> None:
    with pytest.raises(TypeError, match="argument 1 must be a class"):
        _wire.setup(*([len] * 8))


def test_a_build_for_another_layout_is_not_used() -> None:
    # A stale extension (built for another version or size) must never encode: codec
    # checks the layout the C file was written for against its own and falls back.
    import subprocess
    import sys

    code = (
        "import importlib\n"
        "from mmteleop.channel import _wire, codec\n"
        "assert codec.COMPILED\n"
        "_wire.VERSION = codec.VERSION + 1\n"
        "importlib.reload(codec)\n"
        "assert not codec.COMPILED and codec.encode_fields is codec.PYTHON_HOT_PATH['encode_fields']\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
