"""The slave's command watchdog: no fresh or only stale commands -> hold.

One rule, :func:`watchdog_check`, compiled; the slave tick of
:mod:`mmteleop.runtime.tick` calls it headless and live, and :class:`Watchdog` is its
typed face over the state arrays. What a hold does to the robot is the hold rule of
:func:`mmteleop.control.slave.limits.hold_brake`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: Why the watchdog holds (or "ok"): the codes of :func:`reason_text`; STOPPING is the
#: live slave's own hold while it shuts down.
WD_OK, WD_NONE, WD_SILENT, WD_OLD, WD_STOPPING = 0, 1, 2, 3, 4
# float state: timeout, max_age, last arrival, the number in the reason; int: last seq, code
WF_TIMEOUT, WF_MAX_AGE, WF_LAST_ARRIVAL, WF_VALUE = range(4)
WI_LAST_SEQ, WI_CODE = range(2)


def reason_text(code: int, value: float, max_age: float) -> str:
    """:attr:`Watchdog.reason` of a code; ``value`` is the silence or the age [s]."""
    if code == WD_OK:
        return "ok"
    if code == WD_NONE:
        return "no command yet"
    if code == WD_SILENT:
        return f"no fresh command for {value:.3f} s"
    if code == WD_STOPPING:
        return "stopping"
    return f"command {value:.3f} s old (max {max_age:.3f} s)"


@njit(cache=True)
def watchdog_check(t, seq, age, wf, wi):  # type: ignore[no-untyped-def]
    """True if the command ``seq`` (-1: none delivered), ``age`` [s] old, may be applied at ``t``."""
    if seq < 0:
        wi[WI_CODE] = WD_NONE
        return False
    if seq != wi[WI_LAST_SEQ]:
        wi[WI_LAST_SEQ] = seq
        wf[WF_LAST_ARRIVAL] = t
    if t - wf[WF_LAST_ARRIVAL] > wf[WF_TIMEOUT]:
        wi[WI_CODE] = WD_SILENT
        wf[WF_VALUE] = t - wf[WF_LAST_ARRIVAL]
        return False
    if age > wf[WF_MAX_AGE]:
        wi[WI_CODE] = WD_OLD
        wf[WF_VALUE] = age
        return False
    wi[WI_CODE] = WD_OK
    return True


class Watchdog:
    """Slave-side command watchdog: no fresh or only stale commands -> hold.

    Args:
        timeout: Longest silence [s] (no new sequence number) before holding.
        max_age: Oldest command [s] the slave still applies.

    Attributes:
        state: ``(floats, ints)``, the arrays of :func:`watchdog_check`.
    """

    def __init__(self, timeout: float, max_age: float) -> None:
        self.state = (np.array([timeout, max_age, -math.inf, 0.0]), np.array([-1, WD_NONE], dtype=np.int64))

    def check(self, t: float, seq: int | None, age: float) -> bool:
        """True if the command may be applied at time ``t``; else :attr:`reason` says why."""
        return bool(watchdog_check(float(t), -1 if seq is None else int(seq), float(age), *self.state))

    def reset(self) -> None:
        """Forget every command (a new master: only its own commands count)."""
        wf, wi = self.state
        wf[WF_LAST_ARRIVAL], wi[WI_LAST_SEQ], wi[WI_CODE] = -math.inf, -1, WD_NONE

    @property
    def timeout(self) -> float:
        """Longest silence [s]."""
        return float(self.state[0][WF_TIMEOUT])

    @property
    def max_age(self) -> float:
        """Oldest command [s] still applied (settable: a delay change moves it)."""
        return float(self.state[0][WF_MAX_AGE])

    @max_age.setter
    def max_age(self, value: float) -> None:
        self.state[0][WF_MAX_AGE] = value

    @property
    def last_seq(self) -> int:
        """Sequence number of the newest command seen (-1: none)."""
        return int(self.state[1][WI_LAST_SEQ])

    @property
    def last_arrival(self) -> float:
        """Time [s] the newest sequence number was first seen."""
        return float(self.state[0][WF_LAST_ARRIVAL])

    @property
    def reason(self) -> str:
        """Why the last check held (``"ok"`` if it did not)."""
        wf, wi = self.state
        return reason_text(int(wi[WI_CODE]), float(wf[WF_VALUE]), float(wf[WF_MAX_AGE]))
