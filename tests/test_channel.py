"""Delay lines: exact delays, ordering, loss accounting, reproducibility, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mmteleop.channel import ChannelConfig, DelayLine, LinkConfig, make_link
from mmteleop.configtools import from_dict
from mmteleop.errors import ConfigError, InvalidInputError

DT = 1e-3  # [s] the 1 kHz rate of the thesis' loops

policies = st.sampled_from(["thesis", "ordered"])


def run(line: DelayLine, n_steps: int, dt: float = DT, extra: int = 0) -> list:
    """Send at every step ``k dt`` and receive at the same step; return the deliveries."""
    out = []
    for k in range(n_steps + extra):
        t = k * dt
        if k < n_steps:
            line.send(t, k)
        out.append(line.receive(t))
    return out


@settings(max_examples=40, deadline=None)
@given(n_delay=st.integers(0, 300), policy=policies, steps=st.integers(1, 600))
def test_constant_delay_is_exact(n_delay: int, policy: str, steps: int) -> None:
    """With jitter 0 the message in use at t = k dt is the one sent at (k - n) dt, age n dt."""
    delay = n_delay * DT
    line = DelayLine(ChannelConfig(delay=delay, policy=policy))
    for k, d in enumerate(run(line, steps)):
        if k < n_delay:
            assert d is None
        else:
            assert d is not None
            assert d.message.seq == k - n_delay
            assert d.age == pytest.approx(delay, abs=1e-9)


@settings(max_examples=40, deadline=None)
@given(
    delay=st.floats(0.0, 0.2),
    policy=policies,
    gaps=st.lists(st.floats(1e-4, 0.05), min_size=1, max_size=60),
    lags=st.lists(st.floats(0.0, 0.3), min_size=1, max_size=60),
)
def test_constant_delay_irregular_times(delay, policy, gaps, lags) -> None:
    """Irregular send and receive times: the newest message sent at or before t - delay."""
    send_times = np.cumsum(gaps)
    line = DelayLine(ChannelConfig(delay=delay, policy=policy))
    events = [(ts, 0, i) for i, ts in enumerate(send_times)]
    events += [(send_times[i % len(send_times)] + lag, 1, -1) for i, lag in enumerate(lags)]
    for t, kind, i in sorted(events):
        if kind == 0:
            line.send(t, i)
            continue
        d = line.receive(t)
        reachable = np.nonzero(send_times <= t - delay + 1e-9)[0]
        if reachable.size == 0:
            assert d is None
        else:
            assert d is not None
            assert d.message.seq == reachable[-1]
            assert d.age >= delay - 1e-9


@settings(max_examples=60, deadline=None)
@given(
    delay=st.floats(0.0, 0.1),
    jitter=st.floats(0.0, 0.2),
    loss=st.floats(0.0, 0.9),
    duplicate=st.floats(0.0, 1.0),
    seed=st.integers(0, 2**31),
)
def test_ordered_never_goes_back(delay, jitter, loss, duplicate, seed) -> None:
    """Ordered: the sequence number in use never decreases; every arrival is accounted."""
    cfg = ChannelConfig(delay, jitter, loss, duplicate, policy="ordered", seed=seed)
    line = DelayLine(cfg)
    steps = 400
    deliveries = run(line, steps, extra=int(math.ceil(cfg.max_delay / DT)) + 2)
    seqs = [d.message.seq for d in deliveries if d is not None]
    assert all(a <= b for a, b in zip(seqs, seqs[1:], strict=False))
    for d in deliveries:
        if d is not None:
            assert cfg.delay - 1e-9 <= d.age
    s = line.stats
    assert s.sent == steps
    # After the longest delay nothing is in flight: every copy was used or dropped.
    assert s.sent - s.lost + s.duplicated == s.delivered + s.dropped_old
    assert s.reordered == 0


@settings(max_examples=30, deadline=None)
@given(
    delay=st.floats(0.0, 0.1),
    jitter=st.floats(0.0, 0.2),
    duplicate=st.floats(0.0, 1.0),
    policy=policies,
    seed=st.integers(0, 2**31),
)
def test_zero_loss_loses_nothing(delay, jitter, duplicate, policy, seed) -> None:
    """loss = 0: nothing lost; ordered with constant delay delivers every message."""
    line = DelayLine(ChannelConfig(delay, jitter, 0.0, duplicate, policy=policy, seed=seed))
    deliveries = run(line, 300, extra=int(math.ceil((delay + jitter) / DT)) + 2)
    assert line.stats.lost == 0
    if policy == "ordered" and jitter == 0.0:
        seqs = {d.message.seq for d in deliveries if d is not None}
        assert seqs == set(range(300))


def test_loss_rate_matches_config() -> None:
    line = DelayLine(ChannelConfig(loss=0.3, policy="ordered", seed=3))
    run(line, 20000)
    assert line.stats.lost / line.stats.sent == pytest.approx(0.3, abs=0.015)


@settings(max_examples=20, deadline=None)
@given(
    jitter=st.floats(0.0, 0.2),
    loss=st.floats(0.0, 0.5),
    duplicate=st.floats(0.0, 1.0),
    policy=policies,
    seed=st.integers(0, 2**31),
)
def test_same_seed_same_run(jitter, loss, duplicate, policy, seed) -> None:
    cfg = ChannelConfig(0.05, jitter, loss, duplicate, policy=policy, seed=seed)
    a, b = DelayLine(cfg), DelayLine(cfg)
    ra = [(d.message.seq, d.age) if d else None for d in run(a, 300)]
    rb = [(d.message.seq, d.age) if d else None for d in run(b, 300)]
    assert ra == rb
    assert a.stats == b.stats


def test_different_seed_different_run() -> None:
    cfg = ChannelConfig(0.05, 0.1, 0.1, 0.1, policy="ordered")
    ra = [d.message.seq if d else None for d in run(DelayLine(cfg), 500)]
    rb = [
        d.message.seq if d else None
        for d in run(DelayLine(ChannelConfig(0.05, 0.1, 0.1, 0.1, policy="ordered", seed=1)), 500)
    ]
    assert ra != rb


def test_thesis_policy_goes_back_in_time_with_uniform_ages() -> None:
    """Thesis case 3 (0.5 s + U(0, 0.5) s): ages spread uniformly, samples out of order."""
    line = DelayLine(ChannelConfig(delay=0.5, jitter=0.5, policy="thesis", seed=7))
    deliveries = run(line, 6000)
    ages = np.array([d.age for d in deliveries[1000:]])
    assert ages.min() >= 0.5 - 1e-9 and ages.max() <= 1.0 + 1e-9
    assert ages.mean() == pytest.approx(0.75, abs=0.01)
    assert np.std(ages) == pytest.approx(0.5 / math.sqrt(12), abs=0.01)
    seqs = np.array([d.message.seq for d in deliveries[1000:]])
    assert np.count_nonzero(np.diff(seqs) < 0) > 1000
    assert line.stats.reordered > 1000


def test_ordered_jitter_drops_old_arrivals() -> None:
    line = DelayLine(ChannelConfig(delay=0.5, jitter=0.5, policy="ordered", seed=7))
    deliveries = run(line, 3000)
    assert line.stats.dropped_old > 100
    seqs = [d.message.seq for d in deliveries if d is not None]
    assert seqs == sorted(seqs)


def test_zero_delay_delivers_at_once() -> None:
    for policy in ("thesis", "ordered"):
        line = DelayLine(ChannelConfig(policy=policy))
        assert line.receive(0.0) is None
        msg = line.send(0.25, "x")
        d = line.receive(0.25)
        assert d is not None and d.message is msg and d.age == 0.0
        assert (msg.seq, msg.t_send, msg.payload) == (0, 0.25, "x")


def test_receiver_keeps_newest_and_age_grows() -> None:
    line = DelayLine(ChannelConfig(delay=0.1, policy="ordered"))
    line.send(0.0, "a")
    assert line.receive(0.05) is None
    d1, d2 = line.receive(0.1), line.receive(0.4)
    assert d1.message.payload == d2.message.payload == "a"
    assert d2.age == pytest.approx(0.4)


def test_history_is_pruned() -> None:
    line = DelayLine(ChannelConfig(delay=0.01, jitter=0.01, policy="thesis"))
    run(line, 20000)
    assert len(line) < 40  # what a look-up can still reach: about max_delay / dt
    assert line.state.rows.shape[0] <= 64  # the ring did not grow with the run


def test_link_feedback_mode_leaves_forward_ideal() -> None:
    link = LinkConfig(mode="feedback", channel=ChannelConfig(delay=1.0, loss=0.2, seed=4))
    fwd, bwd = make_link(link)
    assert (fwd.config.delay, fwd.config.loss) == (0.0, 0.0)
    assert (bwd.config.delay, bwd.config.loss, bwd.config.seed) == (1.0, 0.2, 5)
    fwd2, _ = make_link(LinkConfig(mode="both", channel=ChannelConfig(delay=1.0)))
    assert fwd2.config.delay == 1.0


@pytest.mark.parametrize(
    ("table", "key", "text"),
    [
        ({"delay": -0.1}, "delay", "expected a delay >= 0 s, got -0.1"),
        ({"jitter": -1.0}, "jitter", "expected a jitter >= 0 s, got -1.0"),
        ({"loss": 1.0}, "loss", "expected a probability in [0, 1), got 1.0"),
        ({"duplicate": 2.0}, "duplicate", "expected a probability in [0, 1], got 2.0"),
        ({"policy": "fifo"}, "policy", "expected one of ['thesis', 'ordered'], got 'fifo'"),
    ],
)
def test_bad_config(table, key, text) -> None:
    with pytest.raises(ConfigError) as e:
        from_dict(ChannelConfig, table)
    assert e.value.key == key
    assert str(e.value) == f"configuration '{key}': {text}"
    with pytest.raises(ConfigError):
        DelayLine(ChannelConfig(**table))


def test_nested_link_config_names_dotted_key() -> None:
    with pytest.raises(ConfigError) as e:
        from_dict(LinkConfig, {"channel": {"delay": -1.0}})
    assert e.value.key == "channel.delay"


def test_time_must_not_go_back() -> None:
    line = DelayLine()
    line.send(1.0, 0)
    with pytest.raises(InvalidInputError, match="argument 't': expected a finite time"):
        line.send(0.5, 1)
    line.receive(2.0)
    with pytest.raises(InvalidInputError, match="previous receive at 2.0 s"):
        line.receive(1.0)
    with pytest.raises(InvalidInputError, match="got nan"):
        line.receive(float("nan"))
