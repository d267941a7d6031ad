"""Gains that follow the measured round trip (``master.gain_schedule = "delay"``).

The position loop of (4.13) under a round trip ``T`` is a delayed integrator, stable for
``k3 T < pi/2``; the full robot's boundary lies lower, and lower still at short delays,
because the slave's velocity and acceleration limits add a lag of their own
(docs/metrics.md: with ``k4 = 1.5 k3`` the boundary is k3 = 1.0-1.4 at 0.5 s, 0.8-1.0 at
1 s, 0.5-0.6 at 2 s). ``k3 (T + T_s) = b`` with the slave's lag ``T_s = 0.5`` s fits all
three with ``b = 1.25-1.4``, i.e. ``0.8-0.9 x pi/2``. The rule (docs/delay.md):

    k3 = min(K3_FAST, c (pi/2) / (T + T_s)),  k4 = k3 K4_FAST / K3_FAST

with ``c = master.schedule_margin`` (0.6 by default: about 0.7 of that boundary; at
T = 1 s it gives k3 = 0.63, the thesis' 0.5 plus a little) and the thesis' fast gains as
the cap (``K3_FAST = 2``, ``K4_FAST = 3``; at T = 0 the rule gives 1.88).

``T`` is the master's filtered reading of the round trip: the backward age of the
feedback it uses plus the forward age that feedback reports (``command_age``). The
filter is first order, fast on a rise (:data:`RISE`, so the gains drop as soon as the
delay grows) and slow on a fall (``master.schedule_fall``, so they come back up only
once a shorter delay has lasted).

State (``G``, float): the parameters ``G_ON .. G_FALL`` and the filter's ``G_T``,
``G_T_LAST``. The master kernel's parameter vector ``P`` receives the gains.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mmteleop.control import _master_kernel as MK

#: The thesis' gains without delay (section 7.3), the cap of the rule.
K3_FAST, K4_FAST = 2.0, 3.0
#: Time constant [s] of the filter when the round trip grows.
RISE = 0.1

G_ON, G_MARGIN, G_SLAVE_LAG, G_FALL, G_T, G_T_LAST, N_G = range(7)


def schedule_array(on: bool, margin: float, slave_lag: float, fall: float) -> np.ndarray:
    """The schedule's state ``G`` before the first feedback."""
    G = np.zeros(N_G)
    G[G_ON], G[G_MARGIN], G[G_SLAVE_LAG], G[G_FALL] = float(on), margin, slave_lag, fall
    G[G_T] = G[G_T_LAST] = np.nan
    return G


@njit(cache=True)
def round_trip(backward_age, command_age):  # type: ignore[no-untyped-def]
    """Round trip [s]: the feedback's age plus the age of the command it reports (0 if none)."""
    if math.isfinite(command_age) and command_age > 0.0:
        return backward_age + command_age
    return backward_age


@njit(cache=True)
def scheduled_k3(T, margin, slave_lag):  # type: ignore[no-untyped-def]
    """The rule of the module docstring for a round trip ``T`` [s]."""
    return min(K3_FAST, margin * 0.5 * math.pi / (T + slave_lag))


@njit(cache=True)
def schedule_gains(t, T_meas, G, P):  # type: ignore[no-untyped-def]
    """Filter the measured round trip ``T_meas`` [s] at time ``t`` [s]; set k3, k4 in ``P``.

    Nothing happens when the schedule is off or ``T_meas`` is not a finite time >= 0.
    """
    if G[G_ON] == 0.0 or not (math.isfinite(T_meas) and T_meas >= 0.0):
        return
    T = G[G_T]
    if not math.isfinite(T):
        T = T_meas
    elif t > G[G_T_LAST]:
        tau = RISE if T_meas > T else G[G_FALL]
        T += (1.0 - math.exp(-(t - G[G_T_LAST]) / tau)) * (T_meas - T)
    G[G_T] = T
    G[G_T_LAST] = t
    k3 = scheduled_k3(T, G[G_MARGIN], G[G_SLAVE_LAG])
    P[MK.P_K3] = k3
    P[MK.P_K4] = k3 * (K4_FAST / K3_FAST)
