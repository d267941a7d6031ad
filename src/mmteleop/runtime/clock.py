"""One clock interface for simulated and wall time (DESIGN.md, "Time").

The loops ask a :class:`Clock` for the time and wait on it; a :class:`SimClock` jumps
to the next period at once, so a case runs headless faster than real time, and a
:class:`WallClock` sleeps until the next period and counts overruns, so the same loop
runs live at real rates.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Protocol


class Clock(Protocol):
    """Time source of a loop."""

    def now(self) -> float:
        """Current time [s] since the clock started."""
        ...

    def wait_until(self, t: float) -> None:
        """Return at time ``t`` [s] (at once if it has passed)."""
        ...


class SimClock:
    """Simulated time: :meth:`wait_until` advances the time to ``t`` at once."""

    def __init__(self, t0: float = 0.0) -> None:
        self._t = t0

    def now(self) -> float:
        """Current simulated time [s]."""
        return self._t

    def wait_until(self, t: float) -> None:
        """Jump to ``t`` (never backwards)."""
        if t > self._t:
            self._t = t


@dataclass
class OverrunStats:
    """How often a real-time loop missed its period.

    Attributes:
        periods: Periods waited for.
        overruns: Periods that had already passed when the loop asked to wait.
        worst_lateness: Largest lateness [s] seen.
    """

    periods: int = 0
    overruns: int = 0
    worst_lateness: float = 0.0


class WallClock:
    """Wall time from ``time.perf_counter``, sleeping until each deadline.

    Sleeps coarsely with ``time.sleep`` and spins the last ``spin`` seconds, because the
    operating system's sleep overshoots by 50-100 us, more than a 1 kHz loop can give.

    Args:
        spin: Busy-wait margin [s] before each deadline.
        overrun_tolerance: Lateness [s] that still counts as on time.
    """

    def __init__(self, spin: float = 0.0002, overrun_tolerance: float = 0.0005) -> None:
        self._t0 = time.perf_counter()
        self.spin = spin
        self.overrun_tolerance = overrun_tolerance
        self.stats = OverrunStats()

    def now(self) -> float:
        """Seconds since this clock was made."""
        return time.perf_counter() - self._t0

    def wait_until(self, t: float) -> None:
        """Sleep until ``t``; count an overrun if ``t`` had already passed."""
        self.stats.periods += 1
        late = self.now() - t
        if late > 0:
            if late > self.overrun_tolerance:
                self.stats.overruns += 1
            self.stats.worst_lateness = max(self.stats.worst_lateness, late)
            return
        remaining = -late
        if remaining > self.spin:
            time.sleep(remaining - self.spin)
        while self.now() < t:
            pass
