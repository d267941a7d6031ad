"""The loop's fast paths give the same results as the paths they shortcut.

- ``Session(config)`` (no timers) and ``Session(config, profile=True)`` (each part timed)
  record the same time series; only the profiled run fills the per-part timings.
- A "thesis" delay line with no loss and no duplication (appends without reading its
  send draws) delivers the same messages, ages and counts as the general path.
"""

from __future__ import annotations

import numpy as np
import pytest

from mmteleop.channel import DelayLine
from mmteleop.channel.config import ChannelConfig
from mmteleop.experiments.cases import case_tables
from mmteleop.runtime.config import run_config_from_dict
from mmteleop.runtime.session import Session

PARTS = ("device", "master", "channel", "slave", "physics", "logging")


@pytest.mark.parametrize("case", ["case2", "case3"])
def test_plain_and_profiled_steps_record_the_same_series(case: str) -> None:
    config = run_config_from_dict(case_tables(case), ["duration=1.5", "plant.kind=kinematic"])
    plain, profiled = Session(config), Session(config, profile=True)
    a, b = plain.run().arrays(), profiled.run().arrays()
    assert sorted(a) == sorted(b)
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    assert np.ptp(a["ee_pos"][:, 0]) > 0.01  # the run really moves
    assert plain.timings.ticks == profiled.timings.ticks == plain.n_ticks
    assert all(getattr(plain.timings, p) == 0.0 for p in PARTS)
    assert all(getattr(profiled.timings, p) > 0.0 for p in PARTS)
    assert plain.slave.base_moving == profiled.slave.base_moving


@pytest.mark.parametrize("seed", [0, 1, 7])
@pytest.mark.parametrize("jitter", [0.0, 0.05])
def test_plain_thesis_line_matches_the_general_path(seed: int, jitter: float) -> None:
    cfg = ChannelConfig(delay=0.02, jitter=jitter, policy="thesis", seed=seed)
    fast, general = DelayLine(cfg), DelayLine(cfg)
    assert fast._plain
    general._plain = False  # the path that reads the loss and duplicate draws
    rng = np.random.default_rng(seed)
    t = 0.0
    for k in range(3000):
        t += 0.001
        if k % 3 != 1:  # sends at an uneven rate, so look-ups hit and miss new messages
            assert fast.send(t, k).seq == general.send(t, k).seq
        d1, d2 = fast.receive(t), general.receive(t)
        if d1 is None or d2 is None:
            assert d1 is d2
        else:
            assert (d1.message.seq, d1.message.payload, d1.age) == (
                d2.message.seq,
                d2.message.payload,
                d2.age,
            )
        t += float(rng.uniform(0.0, 0.0005))
    assert fast.stats == general.stats
    assert fast.stats.delivered > 100
    if jitter:
        assert fast.stats.reordered > 0
