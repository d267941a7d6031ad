"""MuJoCo plant: rigid-body physics of the Seekur Jr + LWA3 with its low-level drives.

The model is the generated MJCF (:func:`mmteleop.model.mjcf.mjcf_string`) with two
changes made here through ``mujoco.MjSpec``: the three base actuators become velocity
servos (``kv`` from :class:`PlantConfig`, no force or control range) instead of force
motors, and the arm joints' range constraints (the mechanical stops) move
:data:`ARM_STOP_MARGIN` behind the drive's limits, which the drive holds itself.

Each physics step is ``mj_step1`` (positions, velocities, bias forces), the controls of
:func:`~mmteleop.sim._kernels.mujoco_control`, then ``mj_step2`` (actuation, constraints,
implicit-fast integration):

- Arm: the PI velocity controller (4.19) per joint with bias (gravity, Coriolis)
  compensation from ``qfrc_bias``, saturated at the effort limits, with anti-windup.
- Base: a unicycle. The x, y slides and the yaw hinge are servoed towards
  ``(v cos phi_m, v sin phi_m, omega)`` with ``v, omega`` clipped at the velocity limits
  and rate-limited at the acceleration limits of the robot description. The servos are
  stiff (``dt kv`` is ~1000 times the base's inertia) and MuJoCo integrates them
  implicitly, so the base follows the command within 0.1 % of each step's change and the
  arm's reaction cannot push it sideways: the nonholonomic constraint (3.47) holds to
  ~1e-6 m/s. Stiff servos rather than writing ``qvel`` directly keep the dynamics
  coupled: the arm feels the base's acceleration.
"""

from __future__ import annotations

import mujoco
import numpy as np

from mmteleop.model import RobotModel, load_robot
from mmteleop.model.mjcf import mjcf_string
from mmteleop.sim import _kernels, _mj_native
from mmteleop.sim.base import (
    PlantDivergedError,
    PlantState,
    check_n,
    check_q0,
    check_u_cmd,
    new_state,
)
from mmteleop.sim.config import PlantConfig

_Z10, _Z9 = np.zeros(10), np.zeros(9)

#: Joint (and actuator) names of the base in the generated MJCF.
BASE_JOINTS = ("base_x", "base_y", "base_yaw")
#: How far [rad] beyond each arm joint's limit (robot.toml) MuJoCo's joint-range
#: constraint sits: a mechanical stop behind the drive's limit. The drive keeps the joint
#: at its limit (the reference damper of ``_kernels.shape_reference`` and the PI) to
#: within 0.3 mrad even with the base swinging at its acceleration limit
#: (tests/test_plant_stop.py); the stop only catches a drive that has failed by 10 times
#: the campaign's position tolerance (1e-3 rad, docs/campaign.md). Not at the limit itself:
#: MuJoCo sizes constraint forces against the plain mass matrix, before the implicit
#: update that tames the stiff base servos, so a stop touched while the base accelerates
#: (explicit servo forces of ~1e5 N, coupled into the arm through M) receives a spurious
#: impulse, 2.2 rad/s in one step in campaign 20261217 session 4024 (docs/campaign.md).
ARM_STOP_MARGIN = 0.01


def build_mj_model(config: PlantConfig, robot_model: RobotModel | None = None) -> mujoco.MjModel:
    """Build the MuJoCo model of the plant: the generated MJCF, base velocity-servoed, arm stops set back.

    Args:
        config: Plant options (``dt``, base servo gains).
        robot_model: Robot description (the packaged one by default).

    Returns:
        The compiled model; ``qpos`` and ``qvel`` follow ``q`` (10,) of the conventions;
        arm joint ranges widened by :data:`ARM_STOP_MARGIN` on each side.
    """
    spec = mujoco.MjSpec.from_string(mjcf_string(robot_model, timestep=config.dt))
    for name, kv in zip(
        BASE_JOINTS,
        (config.base_servo_gain, config.base_servo_gain, config.base_yaw_servo_gain),
        strict=True,
    ):
        act = spec.actuator(name)
        act.set_to_velocity(kv=kv)
        # No clamping: a clamped force would also drop the servo's implicit damping.
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_FALSE
    arm = (robot_model or load_robot()).arm
    for name, lo, hi in zip(arm.joints, arm.position_lower, arm.position_upper, strict=True):
        spec.joint(name).range = [lo - ARM_STOP_MARGIN, hi + ARM_STOP_MARGIN]
    model = spec.compile()
    names = [model.joint(i).name for i in range(model.njnt)]
    if model.nq != 10 or model.nv != 10 or names[:3] != list(BASE_JOINTS):
        raise RuntimeError(f"unexpected MJCF layout: joints {names}")  # generator changed
    return model


class MujocoPlant:
    """The robot in MuJoCo with its PI joint drives and unicycle base (module doc).

    Args:
        config: Plant options; ``config.kind`` is not looked at.
        robot_model: Robot description (the packaged Seekur Jr + LWA3 by default).

    Attributes:
        dt: Physics step [s].
        mj_model: The MuJoCo model (read it, e.g. for a viewer; do not edit).
        mj_data: The MuJoCo data (read only: writing it bypasses the drives).
    """

    def __init__(self, config: PlantConfig | None = None, robot_model: RobotModel | None = None):
        self.config = config or PlantConfig()
        self.robot = robot_model or load_robot()
        self.dt = self.config.dt
        self.mj_model = build_mj_model(self.config, self.robot)
        self.mj_data = mujoco.MjData(self.mj_model)
        r, c = self.robot, self.config
        self._P = _kernels.plant_params(r, c)
        self._S = _kernels.pack_scalars(
            c.dt, c.joint_limit_gain, c.arm_acceleration_limited, c.gravity_compensation, 0.0
        )
        self._ref = np.zeros(9)  # limited reference u* [m/s, rad/s, rad/s...]
        self._integ = np.zeros(7)  # integral of (qa_dot - u*) [rad]
        self._tau = np.zeros(7)  # arm torques of the last step [N m]
        self._steps = np.zeros(1, dtype=np.int64)
        self.reset(r.q_home)

    # ------------------------------------------------------------------ interface

    def reset(self, q0: np.ndarray) -> None:
        """Put the robot at ``q0`` (10,) at rest; ``t = 0``; PI integrals cleared.

        Raises:
            InvalidInputError: ``q0`` has the wrong shape, a non-finite entry, or an arm
                joint outside its position limits.
        """
        q = check_q0(q0, self.robot)
        d = self.mj_data
        mujoco.mj_resetData(self.mj_model, d)
        d.qpos[:] = q
        mujoco.mj_forward(self.mj_model, d)
        self._ref[:] = 0.0
        self._integ[:] = 0.0
        self._tau[:] = 0.0
        self._steps[0] = 0
        # MuJoCo's counter of unstable accelerations (it resets the data itself when that
        # happens; we turn it into an error), and views of MjData's own buffers (they stay
        # put; each attribute access would build a new numpy view).
        i_bad = int(mujoco.mjtWarning.mjWARN_BADQACC)
        #: The plant's state for compiled code (``sim._kernels.plant_step``).
        self.arrays = _kernels.PlantArrays(
            _kernels.PLANT_MUJOCO, self.mj_model._address, d._address, d.qpos, d.qvel, d.qfrc_bias, d.ctrl,
            d.warning.number, i_bad, int(d.warning.number[i_bad]), self._ref, self._integ, self._tau,
            self._P, self._S, _Z10, _Z10, _Z9, self._steps,
        )  # fmt: skip

    def step(self, u_cmd: np.ndarray, n: int = 1) -> None:
        """Hold ``u_cmd = [v, omega, qa_dot]`` (9,) for ``n`` physics steps.

        Entries beyond the velocity limits are saturated at them.

        Raises:
            InvalidInputError: ``u_cmd`` has the wrong shape or a non-finite entry, or
                ``n`` is not a positive integer; nothing is stepped.
            PlantDivergedError: MuJoCo reported an unstable acceleration (it then resets
                its data; every later ``step`` raises again until :meth:`reset`).
        """
        u = check_u_cmd(u_cmd)
        n = check_n(n)
        if _mj_native.AVAILABLE:
            diverged = _kernels.plant_step(self.arrays, u, n) == _kernels.DIVERGED
        else:  # the same steps through the Python bindings
            diverged = False
            a = self.arrays
            for _ in range(n):
                mujoco.mj_step1(self.mj_model, self.mj_data)
                _kernels.mujoco_control(u, a.ref, a.integ, a.tau, a.P, a.S, a.qpos, a.qvel, a.bias, a.ctrl)
                mujoco.mj_step2(self.mj_model, self.mj_data)
                self._steps[0] += 1
                if a.warn[a.i_bad] != a.bad0:
                    diverged = True
                    break
        if diverged:
            raise PlantDivergedError(self.time, "MuJoCo reported a bad acceleration (BADQACC)")

    @property
    def time(self) -> float:
        """Simulated time [s] since the last reset (counted in steps, no drift)."""
        return int(self._steps[0]) * self.dt

    def state(self) -> PlantState:
        """Return the current state (copies); ``u[0]`` is the base velocity on the heading."""
        q, u = np.empty(10), np.empty(9)
        _kernels.plant_measure(self.arrays, q, u)
        return new_state(self.time, q, u, self.arrays.qvel.copy(), self._tau.copy())

    # ------------------------------------------------------------------ extras

    def site_pose(self, name: str = "flange") -> np.ndarray:
        """World pose (4, 4) of a named site (a DH frame: ``"flange"``, ``"arm_6"`` ...).

        Forward kinematics is rerun on the current ``qpos`` (after ``mj_step2`` MuJoCo's
        frame poses are those of the start of the last step).

        Raises:
            KeyError: No site of that name.
        """
        mujoco.mj_kinematics(self.mj_model, self.mj_data)
        site = self.mj_data.site(name)
        T = np.eye(4)
        T[:3, :3] = site.xmat.reshape(3, 3)
        T[:3, 3] = site.xpos
        return T
