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

import numpy as np

from mmteleop._frozen import maker
from mmteleop.control.slave import _diag
from mmteleop.control.slave._fast import OK, checked_step
from mmteleop.control.slave._step import METHOD_SMOOTH, METHOD_THESIS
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


class SlaveController:
    """Hierarchical inverse differential kinematics of the mobile manipulator.

    Holds only the base state of the hysteresis rule and the previous command (for the
    acceleration limits); :meth:`step` is otherwise a pure function of its arguments.

    Args:
        config: Options; :class:`SlaveConfig` defaults if omitted.
        robot: Kinematics; ``MobileManipulator.default()`` if None.
    """

    def __init__(self, config: SlaveConfig | None = None, robot: MobileManipulator | None = None):
        self.config = config if config is not None else SlaveConfig()
        self.config.validate()
        self.robot = robot if robot is not None else MobileManipulator.default()
        m = self.robot.model
        self._p = self.config.packed()
        self._method = METHOD_THESIS if self.config.method == "thesis" else METHOD_SMOOTH
        self._dh = np.array([[r.a, r.alpha, r.d, r.theta] for r in m.dh])
        self._jtype = self.robot._jtype
        self._qidx = self.robot._qidx
        self._target = self.robot.frame_row(self.config.ee_frame)
        # "ee" is a fixed rotation of its parent DH frame: the twist is re-expressed in
        # the parent before (4.5); same origin, so nothing else changes.
        self._R_parent_ee = (
            np.ascontiguousarray(self.robot.R_parent_ee) if self.config.ee_frame == "ee" else None
        )
        self._rotate = self._R_parent_ee is not None
        self._R_pe = self._R_parent_ee if self._rotate else np.eye(3)
        self._q_lo = np.ascontiguousarray(m.arm.position_lower, dtype=float)
        self._q_hi = np.ascontiguousarray(m.arm.position_upper, dtype=float)
        self._vmax = np.concatenate(
            [[m.base.velocity_limit, m.base.angular_velocity_limit], m.arm.velocity_limit]
        ).astype(float)
        self._amax = np.concatenate(
            [
                [m.base.acceleration_limit, m.base.angular_acceleration_limit],
                m.arm.acceleration_limit,
            ]
        ).astype(float)
        self._u = np.zeros(9)
        self._active = np.zeros(7, dtype=np.int64)
        self._diag = np.zeros(_diag.N_DIAG)
        self.reset()

    @property
    def velocity_limits(self) -> np.ndarray:
        """Limits of |u| (9,) [m/s, rad/s, rad/s...]."""
        return self._vmax.copy()

    @property
    def acceleration_limits(self) -> np.ndarray:
        """Limits of |du/dt| (9,) [m/s^2, rad/s^2...]."""
        return self._amax.copy()

    @property
    def base_moving(self) -> bool:
        """Base state after the last step."""
        return self._moving

    def reset(self, base_moving: bool = False) -> None:
        """Forget the previous command (the robot is at rest) and set the base state."""
        self._moving = bool(base_moving) and self.config.allow_base_motion
        self._u_prev = np.zeros(9)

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
        out, moving, pa, mask = self._step_raw(q, twist_ee, dt)
        return _command(
            out,
            moving,
            pa,
            _ACTIVE[mask],
            dict(zip(_diag.DIAG_NAMES, self._diag.tolist(), strict=True)),
        )

    def _step_raw(
        self, q: np.ndarray, twist_ee: np.ndarray, dt: float
    ) -> tuple[np.ndarray, bool, float, int]:
        """:meth:`step` without building its :class:`SlaveCommand` (the loop's fast path).

        Returns ``(u, base_moving, manipulability, active-limit bit mask)``; ``u`` is a new
        array (it becomes the previous command, so the caller must not write into it).
        Same checks, state changes and errors as :meth:`step`.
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
        code, moving, pa, mask = checked_step(
            qv, tw, dt, self._R_pe, self._rotate, self.config.allow_base_motion, self._u_prev,
            self._moving, self._method, self._p, self._dh, self._jtype, self._qidx,
            self._target, self._q_lo, self._q_hi, self._vmax, self._amax, self._u,
            self._active, self._diag, out,
        )  # fmt: skip
        if code != OK:
            self._checked_slow(q, twist_ee, dt)  # raises the message of the bad entry
            raise RuntimeError("unreachable: a non-finite input passed the checks")
        self._moving = moving
        self._u_prev = out
        return out, moving, pa, mask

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
_ACTIVE = tuple(tuple(i for i in range(7) if m >> i & 1) for m in range(128))
_command = maker(SlaveCommand)

#: Active-limit bit mask -> how many arm joints it names (len of SlaveCommand.active_limits).
_N_ACTIVE = tuple(len(a) for a in _ACTIVE)
