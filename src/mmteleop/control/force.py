"""Force feedback of the master (thesis 4.17-4.18) and the velocity estimate it damps.

These are the reference routes: :class:`~mmteleop.control.master.MasterController` runs
the same rules compiled, inside its one-call step
(:mod:`mmteleop.control._master_kernel`); ``tests/test_fast_paths.py`` holds the two
equal.
"""

from __future__ import annotations

from collections import deque

import numpy as np


class RunningVelocity:
    """Running average of the pen velocity over the last ``window`` samples.

    The average of the last ``window`` finite differences telescopes to
    ``(p_k - p_{k-window}) / (t_k - t_{k-window})``, which is what the thesis' omni-node
    publishes as "the average linear joystick velocity" (section 6.2.1). Fewer samples
    than the window use what there is; one sample (or no elapsed time) gives zero.

    Args:
        window: Number of differences averaged, >= 1.
    """

    def __init__(self, window: int) -> None:
        self.window = int(window)
        self._samples: deque[tuple[float, np.ndarray]] = deque(maxlen=self.window + 1)

    def reset(self) -> None:
        """Forget the history (after a bad sample: never difference across it)."""
        self._samples.clear()

    def update(self, t: float, position: np.ndarray) -> np.ndarray:
        """Add the sample ``position`` (3,) [m] at ``t`` [s]; return the velocity [m/s]."""
        if self._samples and t <= self._samples[-1][0]:
            # A repeated time stamp replaces the sample instead of dividing by zero.
            self._samples.pop()
        self._samples.append((float(t), np.array(position, dtype=float)))
        t0, p0 = self._samples[0]
        if len(self._samples) < 2 or t <= t0:
            return np.zeros(3)
        return (self._samples[-1][1] - p0) / (t - t0)


def feedback_force(
    epsilon_m: np.ndarray, velocity: np.ndarray, Km: float, Bm: float, max_force: float
) -> tuple[np.ndarray, bool]:
    """Master force (4.17) ``F_m = -Km eps_m - Bm p_dot``, norm saturated at ``max_force``.

    Args:
        epsilon_m: Position error (3,) [m] in the joystick frame, (4.18).
        velocity: Pen velocity (3,) [m/s] in the joystick frame.
        Km: Stiffness [N/m].
        Bm: Damping [N s/m].
        max_force: Limit of the force norm [N]; the direction is kept.

    Returns:
        ``(force (3,) [N] in the joystick frame, saturated)``.
    """
    F = -Km * np.asarray(epsilon_m, dtype=float) - Bm * np.asarray(velocity, dtype=float)
    n = float(np.linalg.norm(F))
    if n > max_force:
        return F * (max_force / n), True
    return F, False
