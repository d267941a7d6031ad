"""The slave's command watchdog: no fresh or only stale commands -> hold still.

One definition for the headless loop (:class:`~mmteleop.runtime.session.Session`, and
its compiled twin in :mod:`mmteleop.runtime._fused_kernel`, which reports a reason as
one of the codes below) and the live slave (:mod:`mmteleop.runtime.live_slave`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Why the watchdog holds (or "ok"): the codes of :func:`reason_text`.
WD_OK, WD_NONE, WD_SILENT, WD_OLD = 0, 1, 2, 3


def reason_text(code: int, value: float, max_age: float) -> str:
    """:attr:`Watchdog.reason` of a code; ``value`` is the silence or the age [s]."""
    if code == WD_OK:
        return "ok"
    if code == WD_NONE:
        return "no command yet"
    if code == WD_SILENT:
        return f"no fresh command for {value:.3f} s"
    return f"command {value:.3f} s old (max {max_age:.3f} s)"


@dataclass
class Watchdog:
    """Slave-side command watchdog: no fresh or only stale commands -> hold still.

    Attributes:
        timeout: Longest silence [s] (no new sequence number) before holding.
        max_age: Oldest command [s] the slave still applies.
    """

    timeout: float
    max_age: float
    last_seq: int = -1
    last_arrival: float = -np.inf
    reason: str = field(default="no command yet")

    def check(self, t: float, seq: int | None, age: float) -> bool:
        """True if the command may be applied at time ``t``; else :attr:`reason` says why."""
        if seq is None:
            self.reason = reason_text(WD_NONE, 0.0, self.max_age)
            return False
        if seq != self.last_seq:
            self.last_seq = seq
            self.last_arrival = t
        if t - self.last_arrival > self.timeout:
            self.reason = reason_text(WD_SILENT, t - self.last_arrival, self.max_age)
            return False
        if age > self.max_age:
            self.reason = reason_text(WD_OLD, age, self.max_age)
            return False
        self.reason = "ok"
        return True
