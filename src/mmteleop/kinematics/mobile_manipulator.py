"""Kinematics of the mobile manipulator (thesis chapter 3.5): the public entry point.

``q = [x, y, phi, qa1..qa7]`` (3.52), ``u = [v, omega, qa1_dot..qa7_dot]`` (6.3),
``q_dot = M(q) u`` (3.56). Poses are 4x4 homogeneous transforms in the world frame
(z up); Jacobians have rows ``[linear [m/s]; angular [rad/s]]`` in the world frame.

Example:
    >>> from mmteleop.kinematics import MobileManipulator
    >>> mm = MobileManipulator.default()
    >>> T_world_flange = mm.fk(mm.q_home)
"""

from __future__ import annotations

from functools import cached_property

import numpy as np

from mmteleop.errors import InvalidInputError
from mmteleop.kinematics import _chain
from mmteleop.kinematics.manipulability import (
    MEASURES,
    measure_w,
    measure_w2,
    measure_w5,
    singular_values_and_gradient,
)
from mmteleop.model import RobotModel, load_robot

#: Index of the elbow joint qa4 in q (docs/thesis.md, reading 3).
ELBOW_INDEX = 6
#: Index of the base yaw phi in q.
PHI_INDEX = 2
#: Number of arm joints and of base inputs in u.
N_ARM, N_BASE_U = 7, 2

_MEASURE_FNS = {"w": measure_w, "w2": measure_w2, "w5": measure_w5}


def nonholonomic_M(phi: float) -> np.ndarray:
    """``M(q) = blkdiag(S(phi), I_7)`` (3.56) with ``S`` of (3.46); shape (10, 9)."""
    M = np.zeros((10, 9))
    M[0, 0] = np.cos(phi)
    M[1, 0] = np.sin(phi)
    M[2, 1] = 1.0
    M[3:, 2:] = np.eye(7)
    return M


def nonholonomic_dM_dphi(phi: float) -> np.ndarray:
    """``dM/dphi`` (10, 9): only the S block depends on q."""
    dM = np.zeros((10, 9))
    dM[0, 0] = -np.sin(phi)
    dM[1, 0] = np.cos(phi)
    return dM


def check_vector(value: object, n: int, argument: str, meaning: str) -> np.ndarray:
    """Return ``value`` as a finite float array of shape (n,), or raise.

    Raises:
        InvalidInputError: Wrong shape, not numeric, or a non-finite entry; the message
            names ``argument`` and the expected form.
    """
    expected = f"a finite array of shape ({n},) {meaning}"
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidInputError(argument, expected, f"{value!r}") from None
    if arr.shape != (n,):
        raise InvalidInputError(argument, expected, f"shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.nonzero(~np.isfinite(arr))[0][0])
        raise InvalidInputError(argument, expected, f"{float(arr[bad])!r} at index {bad}")
    return arr


class MobileManipulator:
    """Forward kinematics, Jacobians and manipulability of a DH mobile manipulator.

    Stateless: every method is a pure function of ``q``. Build one with
    :meth:`default` (the packaged Seekur Jr + LWA3) or from any :class:`RobotModel`.

    Attributes:
        model: The robot description.
        frame_names: Names of the frames returned by :meth:`frames`, one per DH row.
    """

    #: Frames that :meth:`fk` and :meth:`jacobian` accept by name (besides DH row names).
    FLANGE = "flange"
    ARM_6 = "arm_6"
    EE = "ee"

    def __init__(self, model: RobotModel) -> None:
        self.model = model
        rows = model.dh
        self._a = np.array([r.a for r in rows])
        self._alpha = np.array([r.alpha for r in rows])
        self._d = np.array([r.d for r in rows])
        self._theta = np.array([r.theta for r in rows])
        self._jtype = np.array(
            [{"fixed": 0, "prismatic": 1, "revolute": 2}[r.type] for r in rows], dtype=np.int64
        )
        qidx, j = [], 0
        for r in rows:
            if r.type == "fixed":
                qidx.append(-1)
            else:
                qidx.append(j)
                j += 1
        self._qidx = np.array(qidx, dtype=np.int64)
        self.nq = j
        self.frame_names = tuple(r.name for r in rows)
        # Row index of each named frame: the flange is the last DH frame; arm_6 the frame
        # of arm joint 6 (the thesis' reference frame, section 6.2.2).
        self._frame_row = {self.FLANGE: len(rows) - 1}
        self._frame_row.update({r.name: i for i, r in enumerate(rows)})
        # ee: a fixed rotation of a DH frame (robot.toml [ee]); same origin, so its
        # geometric Jacobian in the world frame is its parent's.
        self._frame_row[self.EE] = self._frame_row[model.ee.parent]
        self.R_parent_ee = model.ee.R_parent_ee

    @classmethod
    def default(cls) -> MobileManipulator:
        """The packaged Seekur Jr + Schunk LWA3."""
        return cls(load_robot())

    # ------------------------------------------------------------------ properties

    @cached_property
    def q_home(self) -> np.ndarray:
        """Home configuration (10,)."""
        return self.model.q_home.copy()

    @property
    def q_lower(self) -> np.ndarray:
        """Lower joint bounds (10,) (-inf for the base)."""
        return self.model.q_lower

    @property
    def q_upper(self) -> np.ndarray:
        """Upper joint bounds (10,) (+inf for the base)."""
        return self.model.q_upper

    def frame_row(self, frame: str) -> int:
        """DH row index of a named frame.

        Raises:
            InvalidInputError: Unknown frame name (the message lists the valid ones).
        """
        try:
            return self._frame_row[frame]
        except KeyError:
            raise InvalidInputError("frame", f"one of {sorted(self._frame_row)}", repr(frame)) from None

    def check_q(self, q: object) -> np.ndarray:
        """Validate a configuration: finite, shape (10,). Returns it as float array."""
        return check_vector(q, self.nq, "q", "[x, y, phi, qa1..qa7] in [m, m, rad, rad...]")

    # ------------------------------------------------------------------ kinematics

    def frames(self, q: object) -> np.ndarray:
        """World poses ``T_g^i`` of every DH frame (3.5), shape (R, 4, 4).

        Index i matches :attr:`frame_names`; the last is the flange (3.43).
        """
        qv = self.check_q(q)
        return _chain.chain_frames(qv, self._a, self._alpha, self._d, self._theta, self._jtype, self._qidx)

    def fk(self, q: object, frame: str = FLANGE) -> np.ndarray:
        """World pose (4, 4) of ``frame`` (default the flange, ``T_g^n`` of (3.43)).

        ``"ee"`` is the shared end-effector frame: its parent DH frame turned by the
        fixed rotation of robot.toml ``[ee]``.
        """
        return _chain.frame_pose(self.check_q(q), *self.pose_args(frame))

    def pose_args(self, frame: str) -> tuple:  # type: ignore[type-arg]
        """The arguments after ``q`` of :func:`~mmteleop.kinematics._chain.frame_pose` for ``frame``.

        Compiled code (the loop's slave tick and log) calls the kernel with them.
        """
        rotate = frame == self.EE
        R_pe = np.ascontiguousarray(self.R_parent_ee if rotate else np.eye(3), dtype=float)
        return (self._a, self._alpha, self._d, self._theta, self._jtype, self._qidx,
                self.frame_row(frame), R_pe, rotate)  # fmt: skip

    def jacobian(self, q: object, frame: str = FLANGE) -> np.ndarray:
        """Geometric Jacobian (6, 10) of ``frame`` in the world frame, (3.27)/(3.28).

        Rows ``[v; omega]``; columns follow ``q``. ``"ee"`` shares the flange's origin,
        so its world-frame Jacobian is the flange's.
        """
        F = self.frames(q)
        return _chain.chain_jacobian(F, self._jtype, self._qidx, self.nq, self.frame_row(frame))

    def hessian(self, q: object, frame: str = FLANGE) -> np.ndarray:
        """Kinematic Hessian ``H[k] = dJ/dq_k``, shape (10, 6, 10)."""
        F = self.frames(q)
        return _chain.chain_hessian(F, self._jtype, self._qidx, self.nq, self.frame_row(frame))

    def M(self, q: object) -> np.ndarray:
        """Return the configuration kinematic model (10, 9) of (3.56), q_dot = M u."""
        return nonholonomic_M(float(self.check_q(q)[PHI_INDEX]))

    def jbar(self, q: object, base_moving: bool, frame: str = FLANGE) -> np.ndarray:
        """``Jbar = J M`` (6, 9) of (3.57): end-effector twist from ``u``.

        With ``base_moving=False`` the base columns 0 and 1 are zero (6.5): the fixed
        base imposes ``v = omega = 0``.
        """
        qv = self.check_q(q)
        Jb = self.jacobian(qv, frame) @ nonholonomic_M(qv[PHI_INDEX])
        if not base_moving:
            Jb[:, :N_BASE_U] = 0.0
        return Jb

    # -------------------------------------------------------------- manipulability

    def manipulability(
        self,
        q: object,
        measure: str = "P_a",
        *,
        base_moving: bool = False,
        c_alpha: float = 0.5,
        frame: str = FLANGE,
    ) -> float:
        """A manipulability measure at ``q``.

        Args:
            q: Configuration (10,).
            measure: ``"w"`` (2.30), ``"w2"`` (ratio), ``"w5"`` (2.31) of ``Jbar``
                with the base moving or of the arm Jacobian ``J_a`` (6, 7) with it
                fixed; ``"P_ba"`` (4.7), ``"P_a"`` (4.8), ``"P"`` (4.6).
            base_moving: Selects the Jacobian of w/w2/w5 and alpha of P (4.9).
            c_alpha: ``alpha`` of (4.9) while the base moves.
            frame: End-effector frame.
        """
        return self._measure(q, measure, base_moving, c_alpha, frame)[0]

    def manipulability_gradient(
        self,
        q: object,
        measure: str = "P_a",
        *,
        base_moving: bool = False,
        c_alpha: float = 0.5,
        frame: str = FLANGE,
    ) -> np.ndarray:
        """Exact gradient (10,) of :meth:`manipulability` with respect to ``q``."""
        return self._measure(q, measure, base_moving, c_alpha, frame)[1]

    def manipulability_and_gradient(
        self,
        q: object,
        measure: str = "P_a",
        *,
        base_moving: bool = False,
        c_alpha: float = 0.5,
        frame: str = FLANGE,
    ) -> tuple[float, np.ndarray]:
        """Both :meth:`manipulability` and its gradient, sharing one SVD."""
        return self._measure(q, measure, base_moving, c_alpha, frame)

    def _measure(
        self, q: object, measure: str, base_moving: bool, c_alpha: float, frame: str
    ) -> tuple[float, np.ndarray]:
        if measure not in MEASURES:
            raise InvalidInputError("measure", f"one of {list(MEASURES)}", repr(measure))
        qv = self.check_q(q)
        row = self.frame_row(frame)
        F = _chain.chain_frames(qv, self._a, self._alpha, self._d, self._theta, self._jtype, self._qidx)
        J = _chain.chain_jacobian(F, self._jtype, self._qidx, self.nq, row)
        H = _chain.chain_hessian(F, self._jtype, self._qidx, self.nq, row)

        def arm_svd() -> tuple[np.ndarray, np.ndarray]:
            return singular_values_and_gradient(
                np.ascontiguousarray(J[:, 3:]), np.ascontiguousarray(H[:, :, 3:])
            )

        def mobile_svd() -> tuple[np.ndarray, np.ndarray]:
            phi = qv[PHI_INDEX]
            M = nonholonomic_M(phi)
            Jb = J @ M
            dJb = H @ M  # (10, 6, 9)
            dJb[PHI_INDEX] += J @ nonholonomic_dM_dphi(phi)
            return singular_values_and_gradient(Jb, dJb)

        if measure in _MEASURE_FNS:
            s, ds = mobile_svd() if base_moving else arm_svd()
            val, grad = _MEASURE_FNS[measure](s, ds)
            return float(val), grad

        def p_a() -> tuple[float, np.ndarray]:
            s, ds = arm_svd()
            w, gw = measure_w(s, ds)
            qe = qv[ELBOW_INDEX]
            scale = abs(qe) / (2.0 * np.pi)
            grad = scale * gw
            grad[ELBOW_INDEX] += np.sign(qe) / (2.0 * np.pi) * w
            return scale * w, grad

        def p_ba() -> tuple[float, np.ndarray]:
            s, ds = mobile_svd()
            val, grad = measure_w5(s, ds)
            return float(val), grad

        if measure == "P_a":
            return p_a()
        if measure == "P_ba":
            return p_ba()
        alpha = c_alpha if base_moving else 0.0
        pa, ga = p_a()
        if alpha == 0.0:
            return pa, ga
        pb, gb = p_ba()
        return alpha * pb + (1.0 - alpha) * pa, alpha * gb + (1.0 - alpha) * ga
