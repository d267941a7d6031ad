"""The slave controller: desired end-effector twist -> control input u (thesis 4.1, 6.3.2).

Example:
    >>> import numpy as np
    >>> from mmteleop.control.slave import SlaveConfig, SlaveController
    >>> ctrl = SlaveController(SlaveConfig())
    >>> q = ctrl.robot.q_home
    >>> cmd = ctrl.step(q, np.array([0.05, 0, 0, 0, 0, 0]), 0.001)
    >>> cmd.u.shape
    (9,)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from mmteleop._frozen import maker
from mmteleop.control.slave import _diag
from mmteleop.control.slave._fast import OK, slave_step
from mmteleop.control.slave._step import METHOD_SMOOTH, METHOD_THESIS, N_WARM
from mmteleop.control.slave.config import SlaveConfig
from mmteleop.errors import InvalidInputError
from mmteleop.kinematics import MobileManipulator, check_vector

MSG_DT = "a finite period > 0 in seconds"


@dataclass(frozen=True)
class SlaveCommand:
    """The result of one control period.

    Attributes:
        u: Control input ``[v [m/s], omega [rad/s], qa1_dot..qa7_dot [rad/s]]`` (9,).
        base_moving: Base state of the rule of 6.3.2 in this period.
        manipulability: Arm manipulability P_a (4.8) at the measured q.
        active_limits: Arm joint indices (0..6) whose joint-limit task is active: in
            the thesis method those with d_i != 0 (4.2); in the smooth method those in
            their limit zone (activation > 0) or saturated at a limit bound.
        diagnostics: See ``mmteleop.control.slave._diag.DIAG_NAMES``.
    """

    u: np.ndarray
    base_moving: bool
    manipulability: float
    active_limits: tuple[int, ...]
    diagnostics: dict[str, float] = field(default_factory=dict)


def _vector(x: object, n: int, name: str, meaning: str) -> np.ndarray:
    """``x`` as a finite float array of shape (n,), or InvalidInputError naming ``name``."""
    # Fast path for the 1 kHz loop: one dot product tells finiteness (a finite vector
    # whose square overflows falls through to the full check, which accepts it).
    if type(x) is np.ndarray and x.dtype == np.float64 and x.shape == (n,):
        if math.isfinite(float(x.dot(x))):
            return x
    return check_vector(x, n, name, meaning)


class SlaveState(NamedTuple):
    """The slave's parameters and state, the argument of :func:`~._fast.slave_step`."""

    R_pe: np.ndarray  # the ee frame in its parent DH frame (3, 3)
    rotate: bool  # whether the ee frame is turned from its parent
    allow_base: bool
    method: int  # METHOD_SMOOTH or METHOD_THESIS
    p: np.ndarray  # SlaveConfig.packed()
    dh: np.ndarray  # DH rows [a, alpha, d, theta]
    jtype: np.ndarray
    qidx: np.ndarray
    target: int  # DH row of the ee frame
    q_lo: np.ndarray  # arm position limits (7,)
    q_hi: np.ndarray
    vmax: np.ndarray  # |u| limits (9,)
    amax: np.ndarray  # |du/dt| limits (9,)
    u: np.ndarray  # work array (9,)
    active: np.ndarray  # active limit tasks (7,)
    diag: np.ndarray  # diagnostics (_diag.DIAG_NAMES)
    u_prev: np.ndarray  # the previous command (9,): the acceleration limits' start
    flags: np.ndarray  # [base moving]
    W: np.ndarray  # (N_WARM, 6, 6) the SVDs' U of the last period, their warm starts


class SlaveController:
    """Hierarchical inverse differential kinematics of the mobile manipulator.

    Holds only the base state of the hysteresis rule and the previous command (for the
    acceleration limits), in :attr:`state`; :meth:`step` is otherwise a pure function
    of its arguments.

    Args:
        config: Options; :class:`SlaveConfig` defaults if omitted.
        robot: Kinematics; ``MobileManipulator.default()`` if None.
    """

    def __init__(self, config: SlaveConfig | None = None, robot: MobileManipulator | None = None):
        self.config = config if config is not None else SlaveConfig()
        self.config.validate()
        self.robot = robot if robot is not None else MobileManipulator.default()
        m, c = self.robot.model, self.config
        # "ee" is a fixed rotation of its parent DH frame: the twist is re-expressed in
        # the parent before (4.5); same origin, so nothing else changes.
        pose = self.robot.pose_args(c.ee_frame)
        self.state = SlaveState(
            R_pe=pose[7],
            rotate=pose[8],
            allow_base=c.allow_base_motion,
            method=METHOD_THESIS if c.method == "thesis" else METHOD_SMOOTH,
            p=c.packed(),
            dh=np.array([[r.a, r.alpha, r.d, r.theta] for r in m.dh]),
            jtype=pose[4],
            qidx=pose[5],
            target=pose[6],
            q_lo=np.ascontiguousarray(m.arm.position_lower, dtype=float),
            q_hi=np.ascontiguousarray(m.arm.position_upper, dtype=float),
            vmax=np.concatenate(
                [[m.base.velocity_limit, m.base.angular_velocity_limit], m.arm.velocity_limit]
            ).astype(float),  # fmt: skip
            amax=np.concatenate(
                [[m.base.acceleration_limit, m.base.angular_acceleration_limit], m.arm.acceleration_limit]
            ).astype(float),  # fmt: skip
            u=np.zeros(9),
            active=np.zeros(7, dtype=np.int64),
            diag=np.zeros(_diag.N_DIAG),
            u_prev=np.zeros(9),
            flags=np.zeros(1, dtype=np.int64),
            W=np.tile(np.eye(6), (N_WARM, 1, 1)),
        )
        self.reset()

    @property
    def velocity_limits(self) -> np.ndarray:
        """Limits of |u| (9,) [m/s, rad/s, rad/s...]."""
        return self.state.vmax.copy()

    @property
    def acceleration_limits(self) -> np.ndarray:
        """Limits of |du/dt| (9,) [m/s^2, rad/s^2...]."""
        return self.state.amax.copy()

    @property
    def base_moving(self) -> bool:
        """Base state after the last step."""
        return bool(self.state.flags[0])

    def reset(self, base_moving: bool = False) -> None:
        """Forget the previous command (the robot is at rest) and set the base state."""
        self.state.flags[0] = bool(base_moving) and self.config.allow_base_motion
        self.state.u_prev[:] = 0.0
        self.state.W[:] = np.eye(6)  # a reset controller steps as a new one, bit for bit

    def step(self, q: np.ndarray, twist_ee: np.ndarray, dt: float) -> SlaveCommand:
        """One control period.

        Args:
            q: Measured configuration ``[x, y, phi, qa1..qa7]`` (10,) [m, m, rad, rad...].
            twist_ee: Desired end-effector twist ``[v; omega]`` (6,) [m/s, rad/s] in the
                ``ee_frame`` (conventions.md); rotated to the world frame by (4.5).
            dt: Control period [s] (acceleration limits and the position guard).

        Returns:
            The command for this period.

        Raises:
            InvalidInputError: q or twist_ee not finite of the right shape, or a bad dt;
                raised before anything is computed or any state changes.
        """
        if (
            type(dt) is float
            and dt > 0.0
            and math.isfinite(dt)
            and type(q) is np.ndarray
            and q.dtype == np.float64
            and q.shape == (10,)
            and type(twist_ee) is np.ndarray
            and twist_ee.dtype == np.float64
            and twist_ee.shape == (6,)
        ):
            qv, tw = q, twist_ee
        else:
            qv, tw, dt = self._checked_slow(q, twist_ee, dt)
        out = np.empty(9)
        code, pa, mask = slave_step(qv, tw, dt, False, self.state, out)
        if code != OK:
            self._checked_slow(q, twist_ee, dt)  # raises the message of the bad entry
            raise RuntimeError("unreachable: a non-finite input passed the checks")
        return _command(
            out,
            self.base_moving,
            pa,
            ACTIVE[mask],
            dict(zip(_diag.DIAG_NAMES, self.state.diag.tolist(), strict=True)),
        )

    @staticmethod
    def _checked_slow(q: object, twist_ee: object, dt: object) -> tuple[np.ndarray, np.ndarray, float]:
        """Check the inputs one by one (q, twist_ee, dt); raise on the first bad one."""
        qv = _vector(q, 10, "q", "[x, y, phi, qa1..qa7] in [m, m, rad, rad...]")
        tw = _vector(twist_ee, 6, "twist_ee", "[vx, vy, vz, wx, wy, wz] in [m/s, rad/s]")
        if type(dt) is not float:
            try:
                dt = float(dt)  # type: ignore[arg-type]
            except (TypeError, ValueError):
                raise InvalidInputError("dt", MSG_DT, repr(dt)) from None
        if not (math.isfinite(dt) and dt > 0.0):
            raise InvalidInputError("dt", MSG_DT, repr(dt))
        return np.ascontiguousarray(qv), np.ascontiguousarray(tw), dt


#: Active-limit bit mask (bit i: arm joint i) -> SlaveCommand.active_limits.
ACTIVE = tuple(tuple(i for i in range(7) if m >> i & 1) for m in range(128))
_command = maker(SlaveCommand)
