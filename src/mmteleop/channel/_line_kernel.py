"""The delay line's state and its compiled send and receive (the only implementation).

:class:`~mmteleop.channel.delay_line.DelayLine` is the typed face over these arrays; the
session's compiled tick (:mod:`mmteleop.runtime.tick`) calls the same two kernels on the
same arrays. A payload travels as a row of floats (its codec's, or none: the face then
keeps the object itself by sequence number).

State of one line (:data:`N_LF` floats ``lf``, :data:`N_LI` ints ``li``):

- message store: ring of ``cap`` slots (``cap`` a power of two). ``"thesis"``: the
  history, slot of logical index ``i`` is ``i & (cap - 1)``, entries ``[start, n)``
  live; ``used[slot]`` tells whether that message was delivered before. ``"ordered"``:
  slot ``seq & (cap - 1)`` holds message ``seq`` while ``used[slot]`` (its copies in
  flight) is not zero. ``times`` (send times), ``seqs``, ``rows`` (payloads);
- the message in use: ``cur_row`` with its seq and send time in ``li`` / ``lf``;
- ``"ordered"``: the flight heap, ordered by ``(arrival, seq, copy)``;
- ``uniforms``: the line's stream of U(0, 1) draws, used in order from ``li[I_UNEXT]``.

Random draws: every send takes exactly four uniforms (loss, delay, duplicate, delay of
the duplicate) and every thesis look-up one, whatever the outcome, so one seed gives one
run and changing ``loss`` does not reshuffle the delays.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: Slack [s] on arrival times: ``t_send + delay`` computed in floating point may land a
#: hair after the receiver's ``t = k dt``; without it a 1 s delay at 1 ms steps would
#: sometimes cost a whole extra step.
TIME_EPS = 1e-9

# float state lf
F_DELAY, F_JITTER, F_LOSS, F_DUP, F_LAST_SEND, F_LAST_RECEIVE, F_CUR_TSEND, F_MAX_DELAY = range(8)
N_LF = 8
# int state li
(I_ORDERED, I_PLAIN, I_SEQ, I_START, I_N, I_CUR_SEQ, I_SENT, I_LOST, I_DUPLICATED,
 I_DELIVERED, I_DROPPED_OLD, I_REORDERED, I_UNEXT, I_HEAP, I_CAP) = range(15)  # fmt: skip
N_LI = 15

#: Codes returned by :func:`line_send` / :func:`line_receive` besides a seq or "nothing".
FULL = -2  # the store or the uniforms ran out: nothing changed (make room, call again)
NONE = -1  # nothing delivered
BACKWARDS = -3  # t not finite, or earlier than the previous send / receive: nothing changed


@njit(cache=True)
def _heap_less(ha, hs, hc, i, j):  # type: ignore[no-untyped-def]
    if ha[i] != ha[j]:
        return ha[i] < ha[j]
    if hs[i] != hs[j]:
        return hs[i] < hs[j]
    return hc[i] < hc[j]


@njit(cache=True)
def _heap_swap(ha, hs, hc, i, j):  # type: ignore[no-untyped-def]
    ha[i], ha[j] = ha[j], ha[i]
    hs[i], hs[j] = hs[j], hs[i]
    hc[i], hc[j] = hc[j], hc[i]


@njit(cache=True)
def _heap_push(ha, hs, hc, size, arrival, seq, copy):  # type: ignore[no-untyped-def]
    i = size
    ha[i], hs[i], hc[i] = arrival, seq, copy
    while i > 0:
        parent = (i - 1) >> 1
        if _heap_less(ha, hs, hc, i, parent):
            _heap_swap(ha, hs, hc, i, parent)
            i = parent
        else:
            break
    return size + 1


@njit(cache=True)
def _heap_pop(ha, hs, hc, size):  # type: ignore[no-untyped-def]
    """Remove the smallest entry (moved to slot ``size - 1``); returns the new size."""
    last = size - 1
    _heap_swap(ha, hs, hc, 0, last)
    i = 0
    while True:
        left = 2 * i + 1
        if left >= last:
            break
        child = left
        if left + 1 < last and _heap_less(ha, hs, hc, left + 1, left):
            child = left + 1
        if _heap_less(ha, hs, hc, child, i):
            _heap_swap(ha, hs, hc, child, i)
            i = child
        else:
            break
    return last


@njit(cache=True, inline="always")  # (a call would incref each array it is handed)
def line_send(t, row, lf, li, times, seqs, rows, used, ha, hs, hc, uniforms):  # type: ignore[no-untyped-def]
    """``DelayLine.send(t, payload)`` with the payload ``row``; returns its seq or FULL."""
    if not (t >= lf[F_LAST_SEND] and abs(t) < np.inf):
        return BACKWARDS
    i = li[I_UNEXT]
    cap = li[I_CAP]
    mask = cap - 1
    seq = li[I_SEQ]
    if i + 4 > uniforms.shape[0]:
        return FULL
    if li[I_ORDERED]:
        if li[I_HEAP] + 2 > ha.shape[0] or used[seq & mask] != 0:
            return FULL
    elif li[I_N] - li[I_START] >= cap:
        return FULL
    lf[F_LAST_SEND] = t
    li[I_SEQ] = seq + 1
    li[I_SENT] += 1
    li[I_UNEXT] = i + 4
    u_loss, u_delay, u_dup, u_dup_delay = uniforms[i], uniforms[i + 1], uniforms[i + 2], uniforms[i + 3]
    if not li[I_PLAIN]:
        if u_loss < lf[F_LOSS]:
            li[I_LOST] += 1
            return seq
        duplicate = u_dup < lf[F_DUP]
        if duplicate:
            li[I_DUPLICATED] += 1
    else:
        duplicate = False
    if li[I_ORDERED]:
        s = seq & mask
        times[s] = t
        seqs[s] = seq
        rows[s, :] = row
        used[s] = 2 if duplicate else 1
        li[I_HEAP] = _heap_push(ha, hs, hc, li[I_HEAP], t + (lf[F_DELAY] + lf[F_JITTER] * u_delay), seq, 0)
        if duplicate:
            li[I_HEAP] = _heap_push(
                ha, hs, hc, li[I_HEAP], t + (lf[F_DELAY] + lf[F_JITTER] * u_dup_delay), seq, 1
            )
    else:
        n = li[I_N]
        s = n & mask
        times[s] = t
        seqs[s] = seq
        rows[s, :] = row
        used[s] = 0
        li[I_N] = n + 1
    return seq


@njit(cache=True, inline="always")  # (a call would incref each array it is handed)
def line_receive(t, lf, li, times, seqs, rows, used, ha, hs, hc, uniforms, cur_row):  # type: ignore[no-untyped-def]
    """``DelayLine.receive(t)``: the seq of the message in use, NONE before any, or FULL.

    The message's payload is then in ``cur_row``, its send time in ``lf[F_CUR_TSEND]``.

    """
    if not (t >= lf[F_LAST_RECEIVE] and abs(t) < np.inf):
        return BACKWARDS
    if not li[I_ORDERED] and li[I_UNEXT] >= uniforms.shape[0]:
        return FULL
    lf[F_LAST_RECEIVE] = t
    cap = li[I_CAP]
    mask = cap - 1
    cur = li[I_CUR_SEQ]
    if li[I_ORDERED]:
        # _arrivals: the newest seq that has arrived wins
        newest = cur
        newest_slot = -1  # slot of a new winner (-1: still the message in use)
        size = li[I_HEAP]
        while size > 0 and ha[0] <= t + TIME_EPS:
            seq = hs[0]
            size = _heap_pop(ha, hs, hc, size)
            used[seq & mask] -= 1
            if newest >= 0 and seq <= newest:
                li[I_DROPPED_OLD] += 1
            else:
                if newest >= 0 and newest_slot >= 0:
                    li[I_DROPPED_OLD] += 1  # arrived with a newer one: never used
                newest = seq
                newest_slot = seq & mask
        li[I_HEAP] = size
        if newest < 0:
            return NONE
        if newest_slot >= 0:  # a new message (seqs only grow: never one used before)
            li[I_DELIVERED] += 1
            li[I_CUR_SEQ] = newest
            lf[F_CUR_TSEND] = times[newest_slot]
            cur_row[:] = rows[newest_slot]  # (its slot may be reused once used is 0)
        return newest
    # _lookup (thesis): the newest message sent at or before t - T
    n = li[I_N]
    horizon = t - lf[F_MAX_DELAY] + TIME_EPS
    start = li[I_START]
    while start + 1 < n and times[(start + 1) & mask] <= horizon:
        start += 1
    li[I_START] = start
    i = li[I_UNEXT]
    li[I_UNEXT] = i + 1
    T = lf[F_DELAY] + lf[F_JITTER] * uniforms[i]
    x = t - T + TIME_EPS
    # bisect_right(times, x, lo=start) - 1 over the ring's logical indices
    lo, hi = start, n
    while lo < hi:
        mid = (lo + hi) >> 1
        if x < times[mid & mask]:
            hi = mid
        else:
            lo = mid + 1
    j = lo - 1
    if j < start:
        return cur if cur >= 0 else NONE  # the receiver keeps the last one it used
    s = j & mask
    seq = seqs[s]
    if cur >= 0 and seq < cur:
        li[I_REORDERED] += 1
    if seq != cur:
        if not used[s]:
            used[s] = 1
            li[I_DELIVERED] += 1
        li[I_CUR_SEQ] = seq
        lf[F_CUR_TSEND] = times[s]
        cur_row[:] = rows[s]
    return seq


def capacity(max_delay: float, dt: float, ticks_between: int) -> int:
    """Ring slots (a power of two) for a line: delays up to ``max_delay`` [s].

    At most one send per ``dt`` [s], and a receive at least every ``ticks_between`` sends.
    """
    need = 2 * (int(np.ceil(max_delay / dt)) + 2 * ticks_between + 16)
    cap = 1024
    while cap < need:
        cap *= 2
    return cap
