"""What the two channels carry between master and slave (DESIGN.md, "channels").

The forward channel carries a :class:`MasterCommand` (desired twist and clutch state);
the backward channel carries a :class:`SlaveFeedback` (the slave's measured state).
Both are plain frozen values of floats and arrays, so an in-process delay line passes
them as they are and a network transport encodes them field by field.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class MasterCommand:
    """Forward message: what the master asks of the slave.

    Attributes:
        twist_ee: Desired end-effector twist ``[v (3,) m/s; omega (3,) rad/s]`` in the ee
            frame (thesis 4.13-4.14); zero when the clutch is released.
        clutch: Whether the operator holds the clutch button.
        session: Identifier of the master session that issued it (one master holds the
            robot at a time).
    """

    twist_ee: np.ndarray
    clutch: bool
    session: int = 0


@dataclass(frozen=True)
class SlaveFeedback:
    """Backward message: the slave's measured state, as the master will see it.

    Attributes:
        q: Configuration ``[x, y, phi, qa1..qa7]`` (10,).
        T_world_ee: Pose (4, 4) of the ee frame in the world frame.
        base_moving: Base mode (True while the base may move).
        manipulability: ``P_a`` of (4.8) at ``q``.
        command_age: Age [s] of the forward command the slave applied, as it measured it
            (``inf`` if it has none).
        status: Why the slave holds still, or ``"ok"``.
    """

    q: np.ndarray
    T_world_ee: np.ndarray
    base_moving: bool
    manipulability: float
    command_age: float = float("inf")
    status: str = "ok"
    extra: dict[str, float] = field(default_factory=dict)
