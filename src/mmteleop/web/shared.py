"""Numbers shared between two processes without locks: sequence-counted blocks.

A :class:`SeqBlock` is ``n`` float64 values in shared memory behind a counter (a
seqlock): the one writer makes the counter odd, writes, makes it even; a reader copies
the values and keeps the copy only if the counter was even and unchanged around it,
else it retries and, after :data:`READ_TRIES`, keeps its previous copy. Neither side
ever waits for the other, so a stalled page process cannot stall the 1 kHz loop (nor
the loop the page). The order of the stores is the CPU's program order (x86-64's
total store order; the writer's numpy stores are separate C calls).
"""

from __future__ import annotations

import threading

import numpy as np

#: Copies a reader tries before it keeps its previous one (a write takes microseconds).
READ_TRIES = 8


class SeqBlock:
    """``n`` float64 values at ``offset`` of a shared buffer (see the module docstring).

    Args:
        buf: The shared buffer (``SharedMemory.buf``), zeroed when created.
        offset: Byte offset of the block (its counter first).
        n: Number of values.
    """

    def __init__(self, buf: memoryview, offset: int, n: int) -> None:
        self._a = np.ndarray((n + 1,), np.float64, buffer=buf, offset=offset)
        self._last = self._a[1:].copy()
        self._seen = 0.0  # the counter of the last copy read_new() handed out
        self._lock = threading.Lock()  # the writer's threads (viser's and the view's)

    @staticmethod
    def nbytes(n: int) -> int:
        """Bytes a block of ``n`` values takes."""
        return 8 * (n + 1)

    def write(self, values: np.ndarray) -> None:
        """Publish ``values`` (n,)."""
        a = self._a
        with self._lock:
            a[0] += 1.0  # odd: being written
            a[1:] = values
            a[0] += 1.0

    def read(self) -> np.ndarray:
        """The newest consistent values (n,) (a copy: the caller may keep it)."""
        a = self._a
        for _ in range(READ_TRIES):
            seq = a[0]
            if seq % 2.0 == 0.0:
                v = a[1:].copy()
                if a[0] == seq:
                    self._last = v
                    self._seen = seq
                    break
        return self._last

    def read_new(self) -> np.ndarray | None:
        """Like :meth:`read`, but ``None`` when nothing was written since the last call."""
        if self._a[0] == self._seen:
            return None
        seen = self._seen
        v = self.read()
        return None if self._seen == seen else v

    def close(self) -> None:
        """Drop the views into the buffer (before the shared memory is closed)."""
        self._a = self._last = np.zeros(0)
