"""Clock offset and round trip between two machines from a ping exchange (NTP style).

The clocks of master and slave are not assumed synchronised. Each endpoint of the
network transport pings its peer now and then and keeps the last few exchanges:

```
local   t0 ----- Ping ----->            t3 (local clock, Pong arrives)
remote             t1 (receives) ... t2 (answers)  ---- Pong(t0, t1, t2) ---->
```

For one exchange (RFC 5905, section 8, the on-wire protocol of NTP):

- offset  ``theta = ((t1 - t0) + (t2 - t3)) / 2``: remote clock minus local clock [s];
- round trip ``delta = (t3 - t0) - (t2 - t1)``: time on the wire both ways [s], the
  remote's processing time removed.

If the two one-way times are equal, ``theta`` is exact; whatever the asymmetry, the true
offset lies in ``theta +- delta / 2``. Of the last ``window`` exchanges the estimator uses
the one with the smallest round trip (NTP's clock filter): queueing only ever adds delay,
so the fastest exchange is the one least spoilt by it and has the tightest bound.

The age of a message stamped ``t_send`` on the remote clock and looked at ``t`` on the
local clock is then ``t - (t_send - theta)``, uncertain by ``+- delta_min / 2``.
Clock drift (tens of ppm for quartz) moves the offset by ~ 1e-5 s per second; the
window of recent exchanges (a few seconds at the default ping period) keeps that below
the round-trip bound.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from mmteleop.errors import InvalidInputError


@dataclass(frozen=True)
class Ping:
    """Payload of a ping; the envelope's ``t_send`` is ``t0`` on the pinger's clock.

    Attributes:
        origin: Identifier of the pinging endpoint (a master's session id, or the
            slave's), so the answer goes back to it and the master lock sees it alive.
    """

    origin: int


@dataclass(frozen=True)
class Pong:
    """Payload of the answer to a ping; the envelope's ``t_send`` is ``t2``.

    Attributes:
        ping_seq: Sequence number of the ping answered.
        t0: The ping's send stamp [s] on the pinger's clock, echoed.
        t1: When the ping arrived [s] on the answerer's clock.
        answerer: Identifier of the answering endpoint (a slave uses only the pongs of
            the master that holds the robot).
    """

    ping_seq: int
    t0: float
    t1: float
    answerer: int = 0


@dataclass(frozen=True)
class ClockSample:
    """One ping exchange (times [s]; t0, t3 local clock, t1, t2 remote clock)."""

    t0: float
    t1: float
    t2: float
    t3: float

    @property
    def offset(self) -> float:
        """Remote clock minus local clock [s], ``((t1 - t0) + (t2 - t3)) / 2``."""
        return 0.5 * ((self.t1 - self.t0) + (self.t2 - self.t3))

    @property
    def rtt(self) -> float:
        """Round trip on the wire [s], ``(t3 - t0) - (t2 - t1)``."""
        return (self.t3 - self.t0) - (self.t2 - self.t1)


class ClockSync:
    """Offset and round-trip estimate from the last ``window`` ping exchanges.

    Args:
        window: How many recent exchanges to keep (the estimate uses the fastest).

    Raises:
        InvalidInputError: ``window`` is not a positive integer.
    """

    def __init__(self, window: int = 16) -> None:
        if isinstance(window, bool) or not isinstance(window, int) or window < 1:
            raise InvalidInputError("window", "a positive integer", repr(window))
        self._samples: deque[ClockSample] = deque(maxlen=window)
        self._best: ClockSample | None = None
        # Cached from _best on each add: read per received message on the hot path.
        self._offset = 0.0
        self._rtt = math.inf
        self.rejected = 0  # exchanges refused (non-finite or negative round trip)

    def add(self, t0: float, t1: float, t2: float, t3: float) -> ClockSample | None:
        """Add one exchange; return it, or ``None`` if it is refused.

        An exchange is refused (and counted in :attr:`rejected`) when a stamp is not
        finite, the answer left before the ping arrived (``t2 < t1``), or the round trip
        comes out negative: such a pong is corrupt or from another exchange, and would
        poison the estimate.
        """
        s = ClockSample(float(t0), float(t1), float(t2), float(t3))
        if not all(math.isfinite(v) for v in (s.t0, s.t1, s.t2, s.t3)) or s.t2 < s.t1 or s.rtt < 0:
            self.rejected += 1
            return None
        self._samples.append(s)
        best = min(self._samples, key=lambda x: x.rtt)
        self._best, self._offset, self._rtt = best, best.offset, best.rtt
        return s

    @property
    def synced(self) -> bool:
        """Whether at least one exchange has been accepted."""
        return self._best is not None

    @property
    def count(self) -> int:
        """Exchanges in the window."""
        return len(self._samples)

    @property
    def offset(self) -> float:
        """Remote minus local clock [s] (0 before the first exchange)."""
        return self._offset

    @property
    def rtt(self) -> float:
        """Smallest round trip in the window [s] (``inf`` before the first exchange)."""
        return self._rtt

    @property
    def rtt_last(self) -> float:
        """Round trip of the most recent exchange [s] (``inf`` before the first)."""
        return self._samples[-1].rtt if self._samples else math.inf

    @property
    def uncertainty(self) -> float:
        """Bound on the error of :attr:`offset` [s]: half the smallest round trip."""
        return 0.5 * self._rtt

    def to_local(self, t_remote: float) -> float:
        """Put a remote-clock time [s] on the local clock."""
        return t_remote - self._offset

    def age(self, t_local: float, t_send_remote: float) -> float:
        """Estimate the age [s] at local ``t_local`` of a message stamped on the remote clock."""
        return t_local - (t_send_remote - self._offset)
