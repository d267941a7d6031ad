"""The master controller (thesis 4.2, 6.2.2): clutch, desired twist, force feedback.

One :meth:`MasterController.step` per device sample turns the pen state and the latest
slave feedback the backward channel has delivered into a forward
:class:`~mmteleop.control.messages.MasterCommand` and a force for the device. No I/res and
no clock: time comes in as an argument.

Clutch (4.2.1): pressing the button stores ``t0`` and the start poses of the pen and of
the end-effector (the end-effector pose *as delivered* at ``t0``, i.e.
``p_g(t0 - T(t0))``); releasing commands zero twist and zero force; pressing again sets a
new start.

Desired twist in the ee frame, from the delivered (delayed) pose ``T_world_ee``:

- (4.13) ``v*_e = -k3 (p~_e - k1 p~*_e)`` with the measured change
  ``p~_e = R_we^T (p_ee - p_ee(t0))`` (``R_we`` the delivered rotation) and the desired
  change ``p~*_e = G (p_pen - p_pen(t0))``, where ``G`` maps a pen displacement in the
  joystick frame to the ee frame (see *Frames*).
- (4.14) ``omega*_e = -k4 (theta~_e - k2 theta~*_e)`` with ``theta~_e`` the rotation
  vector of ``R_we(t0)^T R_we`` (local frame, docs/thesis.md, reading 7) and ``theta~*_e`` the
  pen's rotation change mapped like the displacement.

Force (4.17)-(4.18): ``F_m = -Km eps_m - Bm p_dot`` with
``eps_m = G^T (p~*_e - p~_e / k1)`` in the joystick frame and ``p_dot`` the running
average of the pen velocity; the norm is saturated at ``max_force``, keeping the direction.

Frames (``MasterConfig.frame``):

- ``"ee"`` (thesis): ``G = R_pen^T``, (4.15) with ``R_pen = R_joystick_pen`` the current
  pen orientation (docs/thesis.md, reading 6); pen axes map to ee axes, so the operator drives
  the end-effector in its own frame. The rotation change is the pen's local rotation
  vector ``rotvec(R_pen(t0)^T R_pen)``, taken as the ee's.
- ``"world"``: ``G = R_we^T A``; ``"base"``: ``G = R_we^T Rz(phi) A``, with ``phi = q[2]``
  the delivered base yaw. ``A`` (:data:`JOYSTICK_TO_ROBOT`) is the fixed axis mapping
  from the joystick frame (x to the operator's right, y up, z towards the operator) to
  the robot convention (x forward, y left, z up): pushing the pen away from you moves the
  end-effector forward, in the world (``"world"``) or as the base sees it now
  (``"base"``). The pen's rotation change is taken in the joystick frame
  (``R_pen(t0) rotvec(R_pen(t0)^T R_pen)``) and mapped with the same ``A`` (and yaw).
  Thesis section 9.2 suggests these two for operators who watch the robot from outside.
  Either way the twist stays in the ee frame, so the slave has one interface.

Bad input gives a safe hold (zero twist, zero force, the reason in ``status``), never a
NaN downstream: a device sample that is not finite, a rotation that is not a rotation, a
jump between samples larger than the workspace, feedback that is missing or not finite.
A hold also ends the clutch session; the next good sample with the button held starts a
new one, so the end-effector never chases a start pose taken before the fault.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Literal, NamedTuple

import numpy as np

from mmteleop._frozen import maker
from mmteleop.configtools import require
from mmteleop.control import _master_kernel as _K
from mmteleop.control import gain_schedule as _GS
from mmteleop.control.messages import MasterCommand, SlaveFeedback
from mmteleop.control.pen import DeviceState
from mmteleop.errors import InvalidInputError

if TYPE_CHECKING:
    # Layer 4 types, for annotations only: control must not import upwards at run time
    # (DESIGN.md). The master reads them by attribute (duck typing).
    from mmteleop.channel.message import Delivery

Frame = Literal["ee", "base", "world"]

#: Joystick axes (x right, y up, z towards the operator) to robot axes (x forward,
#: y left, z up): robot x = -joystick z, robot y = -joystick x, robot z = joystick y.
JOYSTICK_TO_ROBOT = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])

#: Tolerance on ``|R^T R - I|`` for a pen rotation to count as a rotation.
ROTATION_TOL = 1e-6

STATUS_OK = "ok"
STATUS_RELEASED = "clutch released"
HOLD_POSITION = "hold: device position not finite"
HOLD_ROTATION = "hold: device rotation not a finite rotation matrix"
HOLD_JUMP = "hold: device jumped {jump:.3f} m in one sample (limit {limit:.3f} m)"
HOLD_NO_FEEDBACK = "hold: no feedback from the slave yet"
HOLD_TIME = "hold: time not finite"
HOLD_FEEDBACK_POSE = "hold: feedback pose T_world_ee not a finite rigid transform"
HOLD_FEEDBACK_Q = "hold: feedback configuration q not finite"
HOLD_RESULT = "hold: non-finite result"


@dataclass(frozen=True)
class MasterConfig:
    """Gains and limits of the master controller (thesis 4.2; docs/thesis.md, reading 9).

    Attributes:
        k1: Position scaling [m of end-effector per m of pen]. The thesis' cases read as
            ``k1 = 0.005`` m/mm (docs/thesis.md, reading 9), 5 m/m in SI: its 40-75 mm inputs
            become the 0.2-0.4 m (fixed base) and 0.4-0.75 m (moving base) motions.
        k2: Rotation scaling [rad/rad]. The thesis leaves it open and its cases command no
            rotation; 1 keeps the pen and end-effector rotations equal, which is what an
            operator expects of a wrist.
        k3: Position gain of (4.13) [1/s]: 2 with no delay (case 1), 0.5 for 1 s of delay
            (cases 2, 3, 5, 6). A delayed integrator is stable for ``k3 T < pi/2``.
        k4: Orientation gain of (4.14) [1/s]: 3 (no delay), 0.75 (1 s).
        Km: Stiffness of (4.17) [N/m], on the error in pen units. 100 N/m is a seventh of
            the Omni's usable 700 N/m, so the force loop stays far from the device's own
            limit; 10 mm of error gives about 1 N (near the 0.88 N continuous force) and
            the force saturates from 33 mm on.
        Bm: Damping of (4.17) [N s/m]. 2 N s/m makes ``Km / Bm = 50`` 1/s (a 20 ms time
            constant): it satisfies the thesis' ``lambda2 Bm > Km`` (4.21) for
            ``lambda2 > 50`` and costs the operator only 0.1 N at a brisk 50 mm/s.
        velocity_window: Number of device samples in the running average of the pen
            velocity (10 ms at 1 kHz: smooths encoder quantisation, adds 5 ms of lag).
        frame: How pen motion maps to end-effector motion: ``"ee"`` (thesis), ``"base"``
            or ``"world"`` (see the module docstring).
        max_force: Saturation of the force norm [N]; the Omni's peak force.
        ee_frame: The robot frame the master and slave call ``ee`` (conventions.md); the
            thesis uses ``arm_6`` on the real robot (6.2.2). The master uses whatever pose
            the feedback carries; this names it for the runtime and the log.
        max_jump: Largest pen displacement between two samples [m] taken as real: the
            diagonal of the Omni's 160 x 120 x 70 mm workspace. A larger one is a fault.
        session: Identifier of this master in every command it sends.
        gain_schedule: ``"off"``: k3, k4 as set; ``"delay"``: they follow the measured
            round trip by the rule of :mod:`mmteleop.control.gain_schedule`.
        schedule_margin: ``c`` of that rule: the fraction of the delayed integrator's
            ``pi/2`` the scheduled ``k3 (T + T_s)`` keeps to.
        schedule_slave_lag: ``T_s`` of that rule [s], the slave's own lag.
        schedule_fall: Time constant [s] of the round trip's filter when it shrinks.
        predict_period: Step [s] of the predictive display's model of the slave
            (:mod:`mmteleop.control.predictor`); 0: no prediction.
        feedforward: Gain [1] of the velocity feedforward added to (4.13):
            ``feedforward k1 G p_dot`` with ``p_dot`` the running pen velocity of the
            damping (the desired change's rate while the pen does not turn). An input to
            the loop, not part of it: the loop's stability is unchanged. 0: the thesis.
        loop_pose: What (4.13)-(4.14) act on: ``"delayed"`` (thesis), the pose the
            feedback delivers; ``"predicted"``, the predictor's pose of the robot when the
            command arrives (a Smith predictor: the round trip leaves the loop; needs
            ``predict_period > 0`` and the session's tick, docs/delay.md). The force
            (4.17) and the measured change keep the delivered view either way.
    """

    k1: float = 5.0
    k2: float = 1.0
    k3: float = 2.0
    k4: float = 3.0
    Km: float = 100.0
    Bm: float = 2.0
    velocity_window: int = 10
    frame: Frame = "ee"
    max_force: float = 3.3
    ee_frame: str = "ee"
    max_jump: float = 0.212
    session: int = 0
    gain_schedule: Literal["off", "delay"] = "off"
    schedule_margin: float = 0.6
    schedule_slave_lag: float = 0.5
    schedule_fall: float = 2.0
    predict_period: float = 0.0
    feedforward: float = 0.0
    loop_pose: Literal["delayed", "predicted"] = "delayed"

    def validate(self) -> None:
        """Range checks.

        Raises:
            ConfigError: A non-positive scaling, gain or limit, a negative stiffness or
                damping, a window below one sample, or an unknown frame.
        """
        for name in ("k1", "k2", "k3", "k4", "max_force", "max_jump", "schedule_margin", "schedule_fall"):
            v = getattr(self, name)
            require(v > 0.0, name, f"expected a number > 0, got {v!r}")
        for name in ("Km", "Bm", "schedule_slave_lag", "predict_period"):
            v = getattr(self, name)
            require(v >= 0.0, name, f"expected a number >= 0, got {v!r}")
        ff = self.feedforward
        require(math.isfinite(ff) and ff >= 0.0, "feedforward", f"expected a finite number >= 0, got {ff!r}")
        require(
            self.velocity_window >= 1,
            "velocity_window",
            f"expected at least 1 sample, got {self.velocity_window!r}",
        )
        require(
            self.frame in ("ee", "base", "world"),
            "frame",
            f"expected one of ['ee', 'base', 'world'], got {self.frame!r}",
        )
        require(
            self.gain_schedule in ("off", "delay"),
            "gain_schedule",
            f"expected one of ['off', 'delay'], got {self.gain_schedule!r}",
        )
        require(
            self.loop_pose in ("delayed", "predicted"),
            "loop_pose",
            f"expected one of ['delayed', 'predicted'], got {self.loop_pose!r}",
        )
        require(
            self.loop_pose != "predicted" or self.predict_period > 0.0,
            "loop_pose",
            "'predicted' needs the predictor: set master.predict_period > 0 (e.g. 0.001 s)",
        )


@dataclass(frozen=True)
class MasterOutput:
    """What one master step produces.

    Attributes:
        command: The forward message: twist in the ee frame, ``clutch`` True only while a
            clutch session runs and the step is ``"ok"``.
        force: Force (3,) [N] for the device, in the joystick frame, ``|force| <=
            max_force``.
        desired_change: ``k1 p~*_e`` (3,) [m] in the ee frame.
        measured_change: ``p~_e`` (3,) [m] in the ee frame, from the delivered pose.
        error: ``p~_e - k1 p~*_e`` (3,) [m], the bracket of (4.13).
        rotation_error: ``theta~_e - k2 theta~*_e`` (3,) [rad], the bracket of (4.14).
        epsilon_m: The force error (3,) [m] of (4.18), joystick frame.
        velocity: The running-average pen velocity (3,) [m/s] the damping used.
        saturated: Whether the force was clipped at ``max_force``.
        feedback_age: Age [s] of the feedback used (``inf`` without any).
        t0: Start time [s] of the current clutch session (``None`` outside one).
        status: ``"ok"``, ``"clutch released"`` or ``"hold: <why>"``.
    """

    command: MasterCommand
    force: np.ndarray
    desired_change: np.ndarray
    measured_change: np.ndarray
    error: np.ndarray
    rotation_error: np.ndarray
    epsilon_m: np.ndarray
    velocity: np.ndarray
    saturated: bool
    feedback_age: float
    t0: float | None
    status: str


@dataclass(frozen=True)
class _Start:
    """Poses stored when the clutch is pressed (thesis 4.2.1)."""

    t0: float
    p_pen: np.ndarray  # (3,) [m] joystick frame
    R_pen: np.ndarray  # (3, 3) R_joystick_pen
    p_ee: np.ndarray  # (3,) [m] world, as delivered at t0
    R_ee: np.ndarray  # (3, 3) R_world_ee, as delivered at t0


def rotation_vector(R: np.ndarray) -> np.ndarray:
    """Rotation vector (axis times angle, angle in ``[0, pi]``) [rad] of a rotation (3, 3).

    Through the unit quaternion by Shepperd's method (the largest of ``w, x, y, z`` is
    computed first), which stays accurate at small angles and near ``pi``, where the
    ``arccos``-of-the-trace route loses the axis. About 10 times faster than
    ``scipy.spatial.transform.Rotation.from_matrix(R).as_rotvec()``, which it matches.
    """
    out = np.empty(3)
    _K.rotvec_into(np.ascontiguousarray(R, dtype=float), out, 0)
    return out


_EYE3 = np.eye(3)


class MasterState(NamedTuple):
    """The master's arrays, in the argument order of ``master_step`` (after the inputs)."""

    P: np.ndarray  # parameters (P_*): gains, limits, frame, window, session
    S: np.ndarray  # float state: clutch start, last position, velocity history
    I: np.ndarray  # int state: start valid, last position valid, history length, head  # noqa: E741
    res: np.ndarray  # outputs of the last step (O_*)
    G: np.ndarray  # the gain schedule's parameters and filter (control/gain_schedule.py)


class MasterController:
    """Clutch, desired end-effector twist (4.13)-(4.15) and force feedback (4.17)-(4.18).

    The arithmetic of :meth:`step` is one compiled call
    (:func:`mmteleop.control._master_kernel.master_step`) on :attr:`state`, the same
    call the session's compiled tick makes; this class converts the inputs and turns
    the kernel's result into a :class:`MasterOutput`.

    Args:
        config: Gains and limits; checked here.

    Raises:
        ConfigError: ``config`` fails its range checks.
    """

    def __init__(self, config: MasterConfig | None = None) -> None:
        self.config = config or MasterConfig()
        self.config.validate()
        cfg = self.config
        P = np.zeros(_K.N_P)
        for i, v in ((_K.P_K1, cfg.k1), (_K.P_K2, cfg.k2), (_K.P_K3, cfg.k3), (_K.P_K4, cfg.k4),
                     (_K.P_KM, cfg.Km), (_K.P_BM, cfg.Bm), (_K.P_MAX_FORCE, cfg.max_force),
                     (_K.P_MAX_JUMP, cfg.max_jump), (_K.P_ROT_TOL, ROTATION_TOL),
                     (_K.P_FRAME, _FRAMES[cfg.frame]), (_K.P_WINDOW, cfg.velocity_window),
                     (_K.P_SESSION, cfg.session), (_K.P_FF, cfg.feedforward),
                     (_K.P_LOOP, float(cfg.loop_pose == "predicted"))):  # fmt: skip
            P[i] = v
        window = int(cfg.velocity_window)
        G = _GS.schedule_array(cfg.gain_schedule == "delay", cfg.schedule_margin, cfg.schedule_slave_lag,
                               cfg.schedule_fall)  # fmt: skip
        self.state = MasterState(
            P, np.zeros(_K.state_size(window)), np.zeros(4, dtype=np.int64), np.zeros(_K.N_O), G
        )

    @property
    def start(self) -> _Start | None:
        """The stored start poses of the running clutch session (``None`` outside one)."""
        S = self.state.S
        if not self.state.I[0]:
            return None
        return _Start(
            float(S[_K.S_T0]),  # t at the step that pressed the clutch
            S[_K.S_PPEN : _K.S_PPEN + 3].copy(),
            S[_K.S_RPEN : _K.S_RPEN + 9].reshape(3, 3).copy(),
            S[_K.S_PEE : _K.S_PEE + 3].copy(),
            S[_K.S_REE : _K.S_REE + 9].reshape(3, 3).copy(),
        )

    def reset(self) -> None:
        """Forget the clutch session and the velocity history."""
        self.state.I[:] = 0

    def set_gains(
        self, *, k3: float | None = None, k4: float | None = None, frame: str | None = None
    ) -> None:
        """Change the gains of (4.13)-(4.14) or the frame while running (from the next step).

        Under ``gain_schedule = "delay"`` the schedule sets k3 and k4 again at the next
        feedback.

        A new frame changes the pen-to-ee map, so it ends the clutch session (the next
        step with the button held starts a new one); new gains keep it.

        Raises:
            InvalidInputError: A gain not a finite number > 0, or an unknown frame.
        """
        for name, v in (("k3", k3), ("k4", k4)):
            if v is not None and not (isinstance(v, int | float) and math.isfinite(v) and v > 0.0):
                raise InvalidInputError(name, "a finite gain > 0 [1/s]", repr(v))
        if frame is not None and frame not in _FRAMES:
            raise InvalidInputError("frame", f"one of {list(_FRAMES)}", repr(frame))
        c = self.config
        self.config = replace(c, k3=c.k3 if k3 is None else float(k3), k4=c.k4 if k4 is None else float(k4),
                              frame=c.frame if frame is None else frame)  # type: ignore[arg-type]  # fmt: skip
        P = self.state.P
        P[_K.P_K3], P[_K.P_K4] = self.config.k3, self.config.k4
        if frame is not None and frame != c.frame:
            P[_K.P_FRAME] = _FRAMES[frame]
            self.state.I[0] = 0

    def step(
        self,
        t: float,
        device: DeviceState,
        feedback: Delivery[SlaveFeedback] | None,
        loop_pose: np.ndarray | None = None,
    ) -> MasterOutput:
        """One master step.

        Args:
            t: Time [s] of the step.
            device: The pen sample.
            feedback: What the backward channel delivered at ``t`` (the newest message the
                receiver uses, with its age), or ``None`` before anything arrived. Its
                ``T_world_ee`` is the delayed pose ``p_g(t - T(t))`` of (4.13).
            loop_pose: Under ``loop_pose = "predicted"``, the predictor's ``T_world_ee``
                (4, 4) at arrival (:func:`mmteleop.runtime.tick.master_before_step`):
                (4.13)-(4.14) act on it instead of the delivered pose (used only with
                feedback); ``None``: the delivered pose.

        Returns:
            The command, the force and the terms of (4.13)-(4.18).
        """
        if not math.isfinite(t):
            self.state.I[0] = 0
            return _hold_output(HOLD_TIME, self.config.session)
        # Conversions here, checks in the kernel, in the order of the module docstring.
        # A conversion that raises is re-raised only where the checks reach it (else the
        # earlier hold wins, as when each input was converted just before its check).
        late: tuple[int, BaseException] | None = None
        flags = 0
        p = device.position
        if type(p) is not np.ndarray or p.dtype != np.float64:
            p = np.asarray(p, dtype=float)
        if p.shape != (3,):
            flags |= _K.F_POSITION_SHAPE
            p = _Z3
        try:
            R = device.rotation
            if type(R) is not np.ndarray or R.dtype != np.float64:
                R = np.asarray(R, dtype=float)
        except (TypeError, ValueError) as e:
            late, R = (_K.BAD_ROTATION, e), _NOT_A_SHAPE
        if R.shape != (3, 3):
            flags |= _K.F_ROTATION_SHAPE
            R = _EYE3
        T, q, age = _EYE4, _Z10, float("inf")
        if device.clutch:
            flags |= _K.F_CLUTCH
            if feedback is not None:
                try:
                    fb = feedback.message.payload
                    age = float(feedback.age)
                    T = fb.T_world_ee
                    if type(T) is not np.ndarray or T.dtype != np.float64:
                        T = np.asarray(T, dtype=float)
                    flags |= _K.F_HAS_FEEDBACK
                except (AttributeError, TypeError, ValueError) as e:
                    late, T = late or (_K.NO_FEEDBACK, e), _EYE4
                if T.shape != (4, 4):
                    flags |= _K.F_POSE_SHAPE
                    T = _EYE4
                if self.state.P[_K.P_FRAME] == _K.FRAME_BASE and flags & _K.F_HAS_FEEDBACK:
                    try:
                        q = np.asarray(fb.q, dtype=float)
                    except (AttributeError, TypeError, ValueError) as e:
                        late, q = late or (_K.BAD_Q, e), _NOT_A_SHAPE
                    if q.shape != (10,):
                        flags |= _K.F_Q_SHAPE
                        q = _Z10
        st = self.state
        if st.G[_GS.G_ON] and feedback is not None:
            age_fw = float(getattr(feedback.message.payload, "command_age", math.inf))
            _GS.schedule_gains(float(t), _GS.round_trip(float(feedback.age), age_fw), st.G, st.P)
        Tl = T
        if loop_pose is not None and flags & _K.F_HAS_FEEDBACK:  # master.loop_pose = "predicted"
            flags |= _K.F_LOOP_POSE
            Tl = loop_pose
        code = _K.master_step(float(t), p, R, flags, T, q, Tl, st.P, st.S, st.I, st.res)
        if code != _K.OK and late is not None and code == late[0]:
            raise late[1]
        return self.output(code, age)

    def output(self, code: int, age: float) -> MasterOutput:
        """The :class:`MasterOutput` of the last kernel step (its result ``code``).

        ``age`` is the age [s] of the feedback used (``inf`` without any).
        """
        cfg = self.config
        res = self.state.res.copy()
        if code != _K.OK:
            if code == _K.JUMP:
                return _hold_output(
                    HOLD_JUMP.format(jump=float(res[_K.O_JUMP]), limit=cfg.max_jump), cfg.session
                )
            status, keeps_velocity, keeps_age = _HOLDS[code]
            return _hold_output(
                status,
                cfg.session,
                res[_K.O_VEL : _K.O_VEL + 3] if keeps_velocity else None,
                age if keeps_age else float("inf"),
            )
        return _output(
            _command(res[0:6], True, cfg.session),
            res[6:9],
            res[9:12],
            res[12:15],
            res[15:18],
            res[18:21],
            res[21:24],
            res[24:27],
            bool(res[_K.O_SAT]),
            age,
            float(self.state.S[_K.S_T0]),
            STATUS_OK,
        )


def _hold_output(
    status: str, session: int, velocity: np.ndarray | None = None, age: float = float("inf")
) -> MasterOutput:
    """A still output (zero twist, zero force)."""
    z = np.zeros(3)
    return MasterOutput(
        command=MasterCommand(twist_ee=np.zeros(6), clutch=False, session=session),
        force=z,
        desired_change=z,
        measured_change=z,
        error=z,
        rotation_error=z,
        epsilon_m=z,
        velocity=z if velocity is None else velocity,
        saturated=False,
        feedback_age=age,
        t0=None,
        status=status,
    )


_FRAMES = {"ee": _K.FRAME_EE, "world": _K.FRAME_WORLD, "base": _K.FRAME_BASE}
_output = maker(MasterOutput)
_command = maker(MasterCommand)
_Z3 = np.zeros(3)
_Z10 = np.zeros(10)
_NOT_A_SHAPE = np.zeros(0)  # stands in for an input that did not convert
_EYE4 = np.eye(4)

#: Result code -> (status, output keeps the velocity, output keeps the feedback age).
_HOLDS = {
    _K.RELEASED: (STATUS_RELEASED, True, False),
    _K.BAD_POSITION: (HOLD_POSITION, False, False),
    _K.BAD_ROTATION: (HOLD_ROTATION, False, False),
    _K.NO_FEEDBACK: (HOLD_NO_FEEDBACK, True, False),
    _K.BAD_POSE: (HOLD_FEEDBACK_POSE, True, True),
    _K.BAD_Q: (HOLD_FEEDBACK_Q, True, True),
    _K.BAD_RESULT: (HOLD_RESULT, True, True),
}
