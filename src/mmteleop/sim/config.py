"""Configuration of the simulated robot (the plant): :class:`PlantConfig`.

Every number of the robot itself (limits, masses) comes from the robot description
(``robot.toml``); this file holds only what the simulation adds: the physics step, the
low-level PI velocity controllers the thesis assumes (4.19), and the numerics of the
base servo and the kinematic plant.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from mmteleop.configtools import require

#: Closed-loop bandwidth the default PI gains are sized for [rad/s] (25 Hz): well above
#: the 0.5-2 Hz of the teleoperation loop (so the arm looks like the velocity source the
#: slave controller assumes) and well below the 1 kHz physics rate (Kp dt / I = 0.16 per
#: step, far inside the explicit stability bound 2).
DEFAULT_BANDWIDTH = 2.0 * np.pi * 25.0

#: Effective inertia of each arm joint at the home pose [kg m^2]: the diagonal of
#: MuJoCo's joint-space mass matrix of the generated model (links + armature), printed by
#: ``benchmarks/bench_plant.py --inertia``. Only used to size the defaults below.
HOME_INERTIA = (2.20, 2.70, 0.684, 0.685, 0.0629, 0.0693, 0.0209)


def _default_kp() -> tuple[float, ...]:
    # Kp_i = I_i * omega_c: the proportional loop alone is a first-order lag 1/omega_c.
    return tuple(round(i * DEFAULT_BANDWIDTH, 1) for i in HOME_INERTIA)


def _default_ki() -> tuple[float, ...]:
    # Ki_i = Kp_i * omega_c / 8: the PI zero sits an octave below the loop's poles
    # (I s^2 + Kp s + Ki: poles at 0.15 and 0.85 omega_c), so the integral removes the
    # steady error (friction, model error) within ~50 ms with only a few % overshoot.
    return tuple(round(k * DEFAULT_BANDWIDTH / 8.0, 0) for k in _default_kp())


@dataclass(frozen=True)
class PlantConfig:
    """Options of the simulated robot.

    Attributes:
        kind: ``"mujoco"`` (rigid-body physics with the PI joint controllers) or
            ``"kinematic"`` (``q_dot = M(q) u`` integrated directly, for fast sweeps).
        dt: Physics step [s].
        kp: Proportional gain of (4.19) per arm joint [N m s/rad]; sized as
            ``I_home * 2 pi 25 Hz`` (see :data:`HOME_INERTIA`). The law is explicit in
            time: keep ``kp * dt / I`` well below 2 for every joint inertia ``I``.
        ki: Integral gain of (4.19) per arm joint [N m/rad]; ``Kp * omega_c / 8``.
        gravity_compensation: Add MuJoCo's bias forces (gravity, Coriolis and centrifugal,
            ``qfrc_bias``) of the arm joints to the PI torque.
        arm_acceleration_limited: Rate-limit the arm's reference velocity at the arm
            acceleration limits of the robot description (the vendor's 0.8 rad/s^2); when
            false the PI sees the commanded velocity as a step.
        joint_limit_gain: Gain of the joint-limit velocity damper [1/s]: the reference
            rate of an arm joint towards its nearer limit is capped at ``gain * distance``,
            so joints slow down exponentially and stop at the limit. ``gain * dt < 1``.
        base_servo_gain: Gain of the stiff velocity servos on the base's x and y slides
            [N s/m]. MuJoCo integrates them implicitly; ``dt * gain`` is 1000 times the
            base mass, so the base follows the unicycle command to 0.1 % per step and the
            arm's reaction (~100 N) moves it sideways by ~1e-6 m/s.
        base_yaw_servo_gain: The same for the yaw hinge [N m s/rad].
        kinematic_lag: Time constant [s] of a first-order lag between the limited
            command and the motion in the kinematic plant; 0 is the ideal integrator.
            ``1 / omega_c`` (about 0.006 s) mimics the PI loop of the MuJoCo plant.
    """

    kind: Literal["mujoco", "kinematic"] = "mujoco"
    dt: float = 0.001
    kp: tuple[float, float, float, float, float, float, float] = _default_kp()  # type: ignore[assignment]
    ki: tuple[float, float, float, float, float, float, float] = _default_ki()  # type: ignore[assignment]
    gravity_compensation: bool = True
    arm_acceleration_limited: bool = True
    joint_limit_gain: float = 20.0
    base_servo_gain: float = 1.0e8
    base_yaw_servo_gain: float = 2.0e7
    kinematic_lag: float = 0.0

    def validate(self) -> None:
        """Refuse values the plant cannot run with.

        Raises:
            ConfigError: A non-positive step or gain, a negative lag, or a joint-limit
                gain that would overshoot within one step.
        """
        require(self.dt > 0.0, "dt", f"must be positive [s], got {self.dt!r}")
        require(self.dt <= 0.01, "dt", f"must be at most 0.01 s for the PI loops, got {self.dt!r}")
        for name in ("kp", "ki"):
            gains = getattr(self, name)
            require(len(gains) == 7, name, f"expected 7 gains (one per arm joint), got {len(gains)}")
            for i, g in enumerate(gains):
                require(g >= 0.0, f"{name}[{i}]", f"must be >= 0, got {g!r}")
        for i, g in enumerate(self.kp):
            require(g > 0.0, f"kp[{i}]", f"must be positive [N m s/rad], got {g!r}")
        require(
            self.joint_limit_gain > 0.0 and self.joint_limit_gain * self.dt < 1.0,
            "joint_limit_gain",
            f"must be positive and below 1/dt = {1.0 / self.dt!r} [1/s], got {self.joint_limit_gain!r}",
        )
        require(
            self.base_servo_gain > 0.0,
            "base_servo_gain",
            f"must be positive [N s/m], got {self.base_servo_gain!r}",
        )
        require(
            self.base_yaw_servo_gain > 0.0,
            "base_yaw_servo_gain",
            f"must be positive [N m s/rad], got {self.base_yaw_servo_gain!r}",
        )
        require(
            self.kinematic_lag >= 0.0,
            "kinematic_lag",
            f"must be >= 0 [s] (0 = ideal integrator), got {self.kinematic_lag!r}",
        )

    def __post_init__(self) -> None:
        self.validate()
