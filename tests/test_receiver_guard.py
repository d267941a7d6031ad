"""Receiver checks (drop and count, never apply) and the single-master lock."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mmteleop.channel.message import Message
from mmteleop.channel.receiver_guard import (
    MSG_MASTER_REFUSED,
    Bye,
    DropReason,
    GuardConfig,
    Hello,
    MasterLock,
    ReceiverGuard,
)
from mmteleop.control.messages import MasterCommand, SlaveFeedback
from mmteleop.errors import ConfigError

HOLDER = 0xABC


def cmd(
    seq: int, t: float = 1.0, session: int = HOLDER, twist: np.ndarray | None = None
) -> Message[MasterCommand]:
    return Message(seq, t, MasterCommand(np.zeros(6) if twist is None else twist, True, session))


def fb(seq: int, **kw: object) -> Message[SlaveFeedback]:
    base: dict[str, object] = dict(
        q=np.zeros(10), T_world_ee=np.eye(4), base_moving=False, manipulability=0.2
    )
    base.update(kw)
    return Message(seq, 1.0, SlaveFeedback(**base))  # type: ignore[arg-type]


def check(g: ReceiverGuard, m: Message, t_arr: float = 1.0, unc: float = 0.0) -> DropReason | None:
    return g.check(m, m.t_send, t_arr, unc, holder=HOLDER)


def test_increasing_sequence_is_accepted_and_gaps_are_counted() -> None:
    g = ReceiverGuard()
    for s in (0, 1, 2, 5, 6, 10):
        assert check(g, cmd(s)) is None
    assert g.accepted == 6 and g.missing == 2 + 3 and g.last_seq == 10


def test_replayed_and_old_sequence_numbers_are_dropped() -> None:
    g = ReceiverGuard()
    assert check(g, cmd(4)) is None
    assert check(g, cmd(4)) is DropReason.REPLAY
    assert check(g, cmd(2)) is DropReason.REPLAY
    assert g.dropped["replay"] == 2 and g.last_seq == 4
    g.reset()  # a new master: numbering starts again
    assert check(g, cmd(0)) is None


def test_stamp_from_the_future_beyond_tolerance_plus_uncertainty_is_dropped() -> None:
    g = ReceiverGuard(GuardConfig(future_tolerance=0.002))
    assert check(g, cmd(0, t=1.0019), t_arr=1.0) is None
    assert check(g, cmd(1, t=1.0021), t_arr=1.0) is DropReason.FUTURE
    assert check(g, cmd(2, t=1.0021), t_arr=1.0, unc=0.001) is None  # offset uncertain by 1 ms
    assert g.dropped["future"] == 1


@pytest.mark.parametrize(
    "msg",
    [
        cmd(0, twist=np.array([0, 0, math.nan, 0, 0, 0.0])),
        cmd(0, t=math.inf),
        fb(0, q=np.r_[np.zeros(9), math.inf]),
        fb(0, T_world_ee=np.full((4, 4), math.nan)),
        fb(0, manipulability=math.nan),
        fb(0, command_age=math.nan),
        fb(0, command_age=-0.1),
        fb(0, extra={"x": math.inf}),
    ],
)
def test_non_finite_values_are_dropped(msg: Message) -> None:
    g = ReceiverGuard()
    assert check(g, msg) is DropReason.NON_FINITE
    assert g.accepted == 0 and g.last_seq == -1  # a bad message does not move the numbering


def test_no_command_yet_is_a_legal_infinite_age() -> None:
    assert check(ReceiverGuard(), fb(0, command_age=math.inf)) is None


def test_commands_of_another_master_are_dropped_without_moving_the_numbering() -> None:
    g = ReceiverGuard()
    assert check(g, cmd(100, session=0x999)) is DropReason.NOT_HOLDER
    assert check(g, cmd(0)) is None  # the holder's seq 0 is still new
    assert g.check(cmd(1), 1.0, 1.0, holder=None) is DropReason.NOT_HOLDER


def test_guard_config_is_checked() -> None:
    with pytest.raises(ConfigError, match="'future_tolerance': expected a tolerance >= 0 s, got -1.0"):
        ReceiverGuard(GuardConfig(future_tolerance=-1.0))


def test_second_master_is_refused_with_a_clear_message() -> None:
    lock = MasterLock("seekur", timeout=1.0)
    assert lock.hello(Hello(1, "alice@op1"), t=0.0).accepted
    r = lock.hello(Hello(2, "bob@op2"), t=0.5)
    assert not r.accepted and lock.refused == 1
    fields = dict(robot="seekur", holder_name="alice@op1", name="bob@op2", timeout=1.0)
    assert r.reason == MSG_MASTER_REFUSED.format(**fields)
    # No session id in a refusal (issue #13: it let a refused peer forge the holder's commands).
    assert r.reason == (
        "robot 'seekur' is held by master 'alice@op1'; refused master 'bob@op2': try again "
        "after it disconnects or has been silent for 1 s"
    )
    assert lock.hello(Hello(1, "alice@op1"), t=0.6).accepted  # the holder may say hello again
    assert lock.grants == 1


def test_lock_is_released_by_bye_or_silence() -> None:
    lock = MasterLock("r", timeout=1.0)
    lock.hello(Hello(1, "a"), t=0.0)
    assert lock.seen(1, t=0.9) and not lock.seen(2, t=0.9)
    assert not lock.hello(Hello(2, "b"), t=1.8).accepted  # seen at 0.9: still alive
    assert lock.hello(Hello(2, "b"), t=2.0).accepted  # silent for 1.1 s
    lock.bye(Bye(1))  # not the holder any more: nothing happens
    assert lock.holder == 2
    lock.bye(Bye(2))
    assert lock.holder is None and lock.hello(Hello(3, "c"), t=2.1).accepted and lock.grants == 3
