"""NTP-style offset and round-trip estimate against simulated exchanges with known truth."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mmteleop.channel.clock_sync import ClockSync
from mmteleop.errors import InvalidInputError


def exchange(
    theta: float, t0: float, up: float, proc: float, down: float
) -> tuple[float, float, float, float]:
    """Stamps of one ping: remote clock = local + theta; one-way times up and down [s]."""
    t1 = t0 + up + theta
    t2 = t1 + proc
    t3 = t2 - theta + down
    return t0, t1, t2, t3


def test_symmetric_paths_give_the_exact_offset_and_round_trip() -> None:
    s = ClockSync()
    s.add(*exchange(theta=123.456, t0=10.0, up=0.003, proc=0.5, down=0.003))
    assert s.offset == pytest.approx(123.456, abs=1e-9)
    assert s.rtt == pytest.approx(0.006, abs=1e-9)  # the 0.5 s at the remote is removed


@settings(max_examples=200, deadline=None)
@given(
    theta=st.floats(-1e4, 1e4),
    ups=st.lists(st.floats(1e-5, 0.2), min_size=1, max_size=20),
    downs=st.lists(st.floats(1e-5, 0.2), min_size=20, max_size=20),
)
def test_true_offset_is_within_half_the_best_round_trip(
    theta: float, ups: list[float], downs: list[float]
) -> None:
    s = ClockSync(window=8)
    for i, up in enumerate(ups):
        s.add(*exchange(theta, t0=100.0 + i, up=up, proc=1e-4, down=downs[i]))
    assert abs(s.offset - theta) <= s.uncertainty + 1e-6
    window = list(zip(ups, downs[: len(ups)], strict=True))[-8:]
    assert s.rtt == pytest.approx(min(u + d for u, d in window), abs=1e-6)


def test_the_fastest_exchange_wins_and_ages_use_it() -> None:
    s = ClockSync(window=4)
    s.add(*exchange(5.0, 0.0, up=0.050, proc=0.0, down=0.001))  # queued: offset off by 24.5 ms
    assert s.offset == pytest.approx(5.0245)
    s.add(*exchange(5.0, 1.0, up=0.001, proc=0.0, down=0.001))
    assert s.offset == pytest.approx(5.0) and s.rtt == pytest.approx(0.002)
    # A message stamped 2.0 on the remote clock was sent at local -3.0; at local 0.0 it is 3 s old.
    assert s.to_local(2.0) == pytest.approx(-3.0)
    assert s.age(0.0, 2.0) == pytest.approx(3.0)


def test_corrupt_exchanges_are_refused() -> None:
    s = ClockSync()
    assert s.add(0.0, 1.0, 0.5, 2.0) is None  # answered before it arrived
    assert s.rejected == 1 and not s.synced
    s2 = ClockSync()
    assert s2.add(0.0, 0.0, 10.0, 1.0) is None  # negative round trip
    assert s2.add(math.nan, 0.0, 0.0, 1.0) is None
    assert s2.rejected == 2 and not s2.synced
    assert s2.rtt == math.inf and s2.offset == 0.0


def test_window_must_be_positive() -> None:
    with pytest.raises(InvalidInputError, match="argument 'window': expected a positive integer; got 0"):
        ClockSync(0)
