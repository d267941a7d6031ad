"""The pen sample the master controller consumes (:class:`DeviceState`), from any device."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Bit of :attr:`DeviceState.buttons` that is the clutch (the Omni's blue/grey button,
#: thesis 4.2.1).
CLUTCH_BIT = 1


@dataclass(frozen=True)
class DeviceState:
    """One sample of a master device, in the joystick frame of thesis 3.4.1.

    A device reports what it measured, even when that is not finite: judging a sample
    (non-finite, a jump larger than the workspace) is the master controller's job, so
    that one place decides to hold and says why.

    Attributes:
        t: Time of the sample [s].
        position: Pen position (3,) [m] in the joystick frame (3.40).
        rotation: Pen orientation (3, 3) in the joystick frame (3.42),
            ``R_joystick_pen``.
        buttons: Button bitmask; bit 0 (:data:`CLUTCH_BIT`) is the clutch.
        velocity: The device's own estimate of the pen velocity (3,) [m/s] in the
            joystick frame, for logs. The master controller does not use it: it
            computes the running average of (4.17) itself from the positions it
            receives, so every device is damped alike (see ``MasterConfig``).
        joint_angles: ``[J1..J6]`` [rad] in the thesis' conventions where the device
            has joints, else ``None``.
    """

    t: float
    position: np.ndarray
    rotation: np.ndarray
    buttons: int = 0
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    joint_angles: np.ndarray | None = None

    @property
    def clutch(self) -> bool:
        """Whether the clutch button is held."""
        return bool(self.buttons & CLUTCH_BIT)
