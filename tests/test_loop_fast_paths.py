"""The delay line's fast path gives the same results as the path it shortcuts.

A "thesis" delay line with no loss and no duplication appends without reading its send
draws (the kernel's plain flag); it must deliver the same messages, ages and counts as
the general path, which reads them.
"""

from __future__ import annotations

import numpy as np
import pytest

from mmteleop.channel import DelayLine
from mmteleop.channel import _line_kernel as K
from mmteleop.channel.config import ChannelConfig


@pytest.mark.parametrize("seed", [0, 1, 7])
@pytest.mark.parametrize("jitter", [0.0, 0.05])
def test_plain_thesis_line_matches_the_general_path(seed: int, jitter: float) -> None:
    cfg = ChannelConfig(delay=0.02, jitter=jitter, policy="thesis", seed=seed)
    fast, general = DelayLine(cfg), DelayLine(cfg)
    assert fast.state.li[K.I_PLAIN]
    general.state.li[K.I_PLAIN] = 0  # the path that reads the loss and duplicate draws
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
