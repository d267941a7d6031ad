"""What the two channels carry between master and slave (DESIGN.md, "channels").

The forward channel carries a :class:`MasterCommand` (desired twist and clutch state);
the backward channel carries a :class:`SlaveFeedback` (the slave's measured state).
Both are plain frozen values of floats and arrays, so an in-process delay line passes
them as they are and a network transport encodes them field by field.

Each also carries the passivity layer's port variables (docs/delay.md, "Port
variables") as one float64 block, the layer's part of the compiled tick's payload row
as it is (``mmteleop.runtime.tick``: ``FW_ANCHOR`` on of a command row, ``BW_EFFORT`` on
of a feedback row); zeros where the layer is off.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Width of :attr:`MasterCommand.passivity`: anchor position (3) [m] and rotation (9,
#: row-major), world frame; the master's ``IN`` (2) [J]; the damped fractions (2).
COMMAND_PORT_WIDTH = 16
#: Width of :attr:`SlaveFeedback.passivity`: the effort (6), ee frame; the slave's ``IN`` (2) [J].
FEEDBACK_PORT_WIDTH = 8


def _command_port() -> np.ndarray:
    return np.zeros(COMMAND_PORT_WIDTH)


def _feedback_port() -> np.ndarray:
    return np.zeros(FEEDBACK_PORT_WIDTH)


@dataclass(frozen=True)
class MasterCommand:
    """Forward message: what the master asks of the slave.

    Attributes:
        twist_ee: Desired end-effector twist ``[v (3,) m/s; omega (3,) rad/s]`` in the ee
            frame (thesis 4.13-4.14); zero when the clutch is released.
        clutch: Whether the operator holds the clutch button.
        session: Identifier of the master session that issued it (one master holds the
            robot at a time).
        passivity: The passivity layer's part (:data:`COMMAND_PORT_WIDTH`,): the anchor,
            the master's ``IN`` per channel (linear, angular) and the fractions of its
            twist the master's damper took away (:func:`mmteleop.control.passivity.master_port`).
    """

    twist_ee: np.ndarray
    clutch: bool
    session: int = 0
    passivity: np.ndarray = field(default_factory=_command_port)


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
        extra: Named numbers beside the fixed fields.
        passivity: The passivity layer's part (:data:`FEEDBACK_PORT_WIDTH`,): the effort
            ``-(x - a)`` in the ee frame and the slave's ``IN`` per channel
            (:func:`mmteleop.control.passivity.slave_port`).
    """

    q: np.ndarray
    T_world_ee: np.ndarray
    base_moving: bool
    manipulability: float
    command_age: float = float("inf")
    status: str = "ok"
    extra: dict[str, float] = field(default_factory=dict)
    passivity: np.ndarray = field(default_factory=_feedback_port)
