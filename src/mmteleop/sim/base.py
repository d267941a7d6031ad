"""The plant interface: what the runtime steps, whatever simulates the robot.

A plant holds the robot's state and advances it under a commanded ``u = [v, omega,
qa1_dot..qa7_dot]`` (9,) (thesis 6.3; docs/conventions.md). Two plants implement it:
:class:`~mmteleop.sim.mujoco_plant.MujocoPlant` (rigid-body physics with the low-level
PI velocity controllers of (4.19)) and
:class:`~mmteleop.sim.kinematic_plant.KinematicPlant` (``q_dot = M(q) u`` (3.56)).

Bad input: ``step`` refuses a command of the wrong shape or with a non-finite entry with
:class:`~mmteleop.errors.InvalidInputError` and leaves the state untouched; a finite
command beyond the velocity limits is saturated at them (as the drives do). Holding zero
on bad input and saying why is the slave controller's job (DESIGN.md, Failure); the plant
only guarantees that nothing non-finite is ever integrated.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from mmteleop._frozen import maker
from mmteleop.errors import InvalidInputError, MMTeleopError
from mmteleop.kinematics import check_vector
from mmteleop.model import RobotModel
from mmteleop.sim._kernels import all_finite

#: Expected forms, in the words of the error messages (tests match them).
U_CMD_FORM = "[v, omega, qa1_dot..qa7_dot] in [m/s, rad/s, rad/s...]"
Q0_FORM = "[x, y, phi, qa1..qa7] in [m, m, rad, rad...]"
MSG_N = "a positive integer number of physics steps"
MSG_Q0_LIMITS = "arm joints inside their position limits [{lo!r}, {hi!r}]"


class PlantDivergedError(MMTeleopError, RuntimeError):
    """The physics became unstable (MuJoCo reported a bad acceleration).

    Attributes:
        time: Simulated time [s] at which it was detected.
    """

    def __init__(self, time: float, detail: str) -> None:
        self.time = time
        super().__init__(f"plant diverged at t = {time:.6f} s: {detail}")


@dataclass(frozen=True)
class PlantState:
    """A snapshot of the simulated robot (arrays are copies, safe to keep).

    Attributes:
        t: Simulated time [s] since the last reset.
        q: ``[x, y, phi, qa1..qa7]`` (10,) [m, m, rad, rad...].
        u: Measured ``[v, omega, qa1_dot..qa7_dot]`` (9,): ``v`` is the base velocity
            along its current heading [m/s], ``omega`` the yaw rate [rad/s].
        q_dot: Generalized velocity (10,) that moved ``q`` over the last step (the base
            displacement of a step is along the mid-step heading, so
            ``x_dot sin(phi) - y_dot cos(phi)`` at the end-of-step ``phi`` is
            ``v omega dt / 2``, not zero: a discretisation effect, not slip).
        tau: Arm joint torques applied in the last step [N m] (7,) (zero for the
            kinematic plant).
    """

    t: float
    q: np.ndarray
    u: np.ndarray
    q_dot: np.ndarray
    tau: np.ndarray


@runtime_checkable
class Plant(Protocol):
    """The simulated robot as the runtime sees it.

    Attributes:
        dt: Physics step [s].
    """

    dt: float

    def reset(self, q0: np.ndarray) -> None:
        """Put the robot at ``q0`` (10,) at rest, with ``t = 0`` and controllers cleared."""
        ...

    def step(self, u_cmd: np.ndarray, n: int = 1) -> None:
        """Hold the command ``u_cmd`` (9,) for ``n`` physics steps."""
        ...

    @property
    def time(self) -> float:
        """Simulated time [s] since the last reset."""
        ...

    def state(self) -> PlantState:
        """Return the current state (copies)."""
        ...


def new_state(t: float, q: np.ndarray, u: np.ndarray, q_dot: np.ndarray, tau: np.ndarray) -> PlantState:
    """Build a :class:`PlantState` (same object as ``PlantState(...)``, built faster)."""
    return _new_state(t, q, u, q_dot, tau)


_new_state = maker(PlantState)


def check_u_cmd(u_cmd: object) -> np.ndarray:
    """``u_cmd`` as a finite float64 array (9,), or raise.

    The fast path (a float64 array of the right shape) costs one compiled scan.

    Raises:
        InvalidInputError: Wrong shape or a non-finite entry (the message names the index).
    """
    if type(u_cmd) is np.ndarray and u_cmd.dtype == np.float64 and u_cmd.shape == (9,) and all_finite(u_cmd):
        return u_cmd
    return _check_finite(u_cmd, 9, "u_cmd", U_CMD_FORM)


def _check_finite(value: object, n: int, argument: str, form: str) -> np.ndarray:
    """``value`` as a finite float array (n,), or :class:`InvalidInputError` (the shared check)."""
    return check_vector(value, n, argument, form)


def check_n(n: object) -> int:
    """``n`` as a positive int, or raise :class:`InvalidInputError`."""
    if type(n) is int and n >= 1:  # the loop's case, without the isinstance chain
        return n
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise InvalidInputError("n", MSG_N, repr(n))
    return int(n)


def check_q0(q0: object, model: RobotModel) -> np.ndarray:
    """Check a start configuration (10,): finite, the arm inside its limits.

    Raises:
        InvalidInputError: Wrong shape, a non-finite entry, or an arm joint outside its
            position limits (the message names the joint index of ``q0``).
    """
    q = _check_finite(q0, 10, "q0", Q0_FORM).copy()
    lo, hi = model.arm.position_lower, model.arm.position_upper
    bad = np.nonzero((q[3:] < lo) | (q[3:] > hi))[0]
    if bad.size:
        i = int(bad[0])
        raise InvalidInputError(
            f"q0[{i + 3}]",
            MSG_Q0_LIMITS.format(lo=float(lo[i]), hi=float(hi[i])),
            repr(float(q[i + 3])),
        )
    return q
