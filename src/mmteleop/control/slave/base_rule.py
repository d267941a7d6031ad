"""Base fixed/moving rule with hysteresis (thesis section 6.3.2).

The base is released when the arm manipulability P_a (4.8) drops below ``delta_l`` and
fixed again when it rises above ``delta_h > delta_l``. Between the two thresholds the
previous state holds, so noise on P_a cannot toggle the base; the rule is evaluated
once per control period, so the base switches at most once per period. alpha (4.9)
switches with it (``c_alpha`` while moving, 0 while fixed). The thresholds are
re-derived for the real LWA3 in docs/slave.md.
"""

from __future__ import annotations

from numba import njit


@njit(cache=True)
def next_base_moving(moving: bool, p_a: float, delta_l: float, delta_h: float) -> bool:
    """Return the base state after one evaluation of the rule.

    Args:
        moving: Whether the base was moving in the previous period.
        p_a: Arm manipulability P_a (4.8) now.
        delta_l: Release threshold (strict: the base moves when ``p_a < delta_l``).
        delta_h: Fix threshold (strict: the base stops when ``p_a > delta_h``).

    Returns:
        True if the base moves in this period.
    """
    if moving:
        return not (p_a > delta_h)
    return p_a < delta_l


def alpha_of(moving: bool, c_alpha: float) -> float:
    """Alpha of (4.9): ``c_alpha`` while the base moves, 0 while it is fixed."""
    return c_alpha if moving else 0.0
