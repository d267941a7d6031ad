"""The :class:`Device` protocol and :func:`clip_force` (the sample is ``control.pen``'s)."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from mmteleop.control.pen import CLUTCH_BIT, DeviceState

__all__ = ["CLUTCH_BIT", "Device", "DeviceState", "clip_force"]


@runtime_checkable
class Device(Protocol):
    """A master device: read its state, write a force.

    Attributes:
        max_force: The largest force norm [N] the device accepts; :meth:`write_force`
            clips to it.
    """

    max_force: float

    def read(self, t: float) -> DeviceState:
        """Return the device's state at time ``t`` [s]."""
        ...

    def write_force(self, t: float, force: np.ndarray) -> None:
        """Command ``force`` (3,) [N] in the joystick frame from time ``t`` [s] on."""
        ...

    def close(self) -> None:
        """Release the device (zero force first)."""
        ...


def clip_force(force: object, max_force: float) -> np.ndarray:
    """``force`` (3,) [N] with its norm clipped to ``max_force``, direction kept.

    Anything that is not a finite (3,) vector becomes zero: a device never receives
    more than its limit, whatever the input (DESIGN.md, "Failure").
    """
    try:
        f = np.asarray(force, dtype=float).reshape(3)
    except (TypeError, ValueError):
        return np.zeros(3)
    if not np.all(np.isfinite(f)):
        return np.zeros(3)
    n = float(np.linalg.norm(f))
    if n > max_force:
        f = f * (max_force / n)
    return f
