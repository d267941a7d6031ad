"""Kinematic plant: ``q_dot = M(q) u`` (3.56) integrated directly, for tests and sweeps.

The same interface and the same command shaping as the MuJoCo plant (velocity limits,
base acceleration limits, arm acceleration limits if configured, the joint-limit
velocity damper), then an optional first-order lag (``kinematic_lag``) and the unicycle
step along the mid-step heading. No dynamics: ``tau`` is always zero. The whole ``n``
step loop runs in one compiled call (about 0.1 us per step).
"""

from __future__ import annotations

import numpy as np

from mmteleop.model import RobotModel, load_robot
from mmteleop.sim import _kernels
from mmteleop.sim.base import PlantState, check_n, check_q0, check_u_cmd, new_state
from mmteleop.sim.config import PlantConfig


class KinematicPlant:
    """An ideal (or first-order lagged) velocity-controlled robot.

    Args:
        config: Plant options (``dt``, limits flags, ``kinematic_lag``); ``kind`` is not
            looked at.
        robot_model: Robot description (the packaged Seekur Jr + LWA3 by default).

    Attributes:
        dt: Physics step [s].
    """

    def __init__(self, config: PlantConfig | None = None, robot_model: RobotModel | None = None):
        self.config = config or PlantConfig(kind="kinematic")
        self.robot = robot_model or load_robot()
        self.dt = self.config.dt
        r, c = self.robot, self.config
        self._P = _kernels.plant_params(r, c)
        self._S = _kernels.pack_scalars(
            c.dt, c.joint_limit_gain, c.arm_acceleration_limited, False, c.kinematic_lag
        )
        #: The plant's state for compiled code (``sim._kernels.plant_step``).
        self.arrays = _kernels.kinematic_arrays(
            np.zeros(9),
            self._P,
            self._S,
            np.zeros(10),
            np.zeros(10),
            np.zeros(9),
            np.zeros(1, dtype=np.int64),
        )
        self.reset(r.q_home)

    def reset(self, q0: np.ndarray) -> None:
        """Put the robot at ``q0`` (10,) at rest with ``t = 0``.

        Raises:
            InvalidInputError: ``q0`` has the wrong shape, a non-finite entry, or an arm
                joint outside its position limits.
        """
        a = self.arrays
        a.q[:] = check_q0(q0, self.robot)
        a.q_dot[:] = a.ref[:] = a.um[:] = a.steps[:] = 0

    def step(self, u_cmd: np.ndarray, n: int = 1) -> None:
        """Hold ``u_cmd = [v, omega, qa_dot]`` (9,) for ``n`` steps (saturated at the limits).

        Raises:
            InvalidInputError: ``u_cmd`` has the wrong shape or a non-finite entry, or
                ``n`` is not a positive integer; nothing is stepped.
        """
        u = check_u_cmd(u_cmd)
        n = check_n(n)
        _kernels.plant_step(self.arrays, u, n)

    @property
    def time(self) -> float:
        """Simulated time [s] since the last reset."""
        return int(self.arrays.steps[0]) * self.dt

    def state(self) -> PlantState:
        """Return the current state (copies); ``tau`` is zero (no dynamics)."""
        a = self.arrays
        return new_state(self.time, a.q.copy(), a.um.copy(), a.q_dot.copy(), np.zeros(7))
