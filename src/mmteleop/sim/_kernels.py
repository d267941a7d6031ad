"""Per-step arithmetic of the plants, compiled by numba (``cache=True``).

One physics step costs a few microseconds of MuJoCo; doing the same small-vector work in
numpy would cost more than the physics (a dozen ufunc calls of ~0.5 us each), so the
reference shaping, the PI law (4.19) and the kinematic integrator live here as scalar
loops. Arrays are passed packed to keep the dispatch cost of a call low.

Packed parameters ``P`` (9, 9), one row each (arm rows use entries 0..6):
``P[0]`` velocity limits of u (9,), ``P[1]`` acceleration limits of u (9,), ``P[2]`` arm
lower limits, ``P[3]`` arm upper limits, ``P[4]`` Kp, ``P[5]`` Ki, ``P[6]`` effort
limits. Scalars ``S`` (6,): dt, joint-limit gain, arm acceleration limited (0/1),
gravity compensation (0/1), lag factor of the kinematic plant, unused.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from mmteleop.sim._mj_native import mj_step1, mj_step2

ROW_ULIM, ROW_ALIM, ROW_LO, ROW_HI, ROW_KP, ROW_KI, ROW_EFFORT = range(7)
S_DT, S_LIMIT_GAIN, S_ARM_ACC, S_GRAVCOMP, S_LAG_ALPHA = range(5)

#: PlantArrays.kind: MuJoCo, the kinematic integrator, or a plant compiled code cannot
#: step (Python measures it into the loop's arrays and steps it).
PLANT_MUJOCO, PLANT_KINEMATIC, PLANT_EXTERNAL = 0, 1, 2
#: Results of plant_step.
STEPPED, DIVERGED = 0, 1


class PlantArrays(NamedTuple):
    """A stock plant's state for compiled code (unused entries are small dummies)."""

    kind: int
    m_addr: int  # MuJoCo: MjModel and MjData addresses
    d_addr: int
    qpos: np.ndarray  # MuJoCo: views of MjData's buffers
    qvel: np.ndarray
    bias: np.ndarray
    ctrl: np.ndarray
    warn: np.ndarray  # MuJoCo's warning counters (a view)
    i_bad: int  # index of BADQACC in them
    bad0: int  # its count at reset
    ref: np.ndarray  # limited reference u* (9,)
    integ: np.ndarray  # PI integrals (7,)
    tau: np.ndarray  # arm torques of the last step (7,)
    P: np.ndarray
    S: np.ndarray
    q: np.ndarray  # kinematic: q (10,), q_dot (10,), realised u (9,)
    q_dot: np.ndarray
    um: np.ndarray
    steps: np.ndarray  # [physics steps since reset]


def kinematic_arrays(ref, P, S, q, q_dot, um, steps) -> PlantArrays:  # type: ignore[no-untyped-def]
    """The :class:`PlantArrays` of a kinematic plant."""
    z = np.zeros(10)
    return PlantArrays(PLANT_KINEMATIC, 0, 0, z, z, z, z, np.zeros(14, dtype=np.int32)[::2], 0, 0,
                       ref, np.zeros(7), np.zeros(7), P, S, q, q_dot, um, steps)  # fmt: skip


@njit(cache=True, inline="always")  # (a call would incref each array it is handed)
def plant_measure(PL, q, u):  # type: ignore[no-untyped-def]
    """The plant's ``q`` (10,) and measured ``u`` (9,) into the given arrays."""
    if PL.kind == PLANT_MUJOCO:
        for i in range(10):
            q[i] = PL.qpos[i]
        measured_u(q, PL.qvel, u)
    else:
        for i in range(10):
            q[i] = PL.q[i]
        for i in range(9):
            u[i] = PL.um[i]


@njit(cache=True, inline="always")  # (a call would incref each array it is handed)
def plant_step(PL, u_cmd, n):  # type: ignore[no-untyped-def]
    """Hold ``u_cmd`` (9,) for ``n`` physics steps; :data:`DIVERGED` if MuJoCo reported BADQACC.

    MuJoCo: ``mj_step1``, the drives of :func:`mujoco_control`, ``mj_step2`` (through
    :mod:`mmteleop.sim._mj_native`). The step count includes a diverging step.
    """
    if PL.kind == PLANT_KINEMATIC:
        kinematic_steps(u_cmd, PL.ref, PL.um, PL.q, PL.q_dot, PL.P, PL.S, n)
        PL.steps[0] += n
        return STEPPED
    for _ in range(n):
        mj_step1(PL.m_addr, PL.d_addr)
        mujoco_control(u_cmd, PL.ref, PL.integ, PL.tau, PL.P, PL.S, PL.qpos, PL.qvel, PL.bias, PL.ctrl)
        mj_step2(PL.m_addr, PL.d_addr)
        PL.steps[0] += 1
        if PL.warn[PL.i_bad] != PL.bad0:
            return DIVERGED
    return STEPPED


@njit(cache=True)
def all_finite(u: np.ndarray) -> bool:
    """Return whether every entry of ``u`` is finite (no NaN, no inf); ~0.2 us a call."""
    for x in u:
        if not math.isfinite(x):
            return False
    return True


@njit(cache=True)
def measured_u(q: np.ndarray, q_dot: np.ndarray, u: np.ndarray) -> None:
    """``u = [v, omega, qa_dot]`` (9,) from ``q_dot`` (10,): ``v`` along the heading ``q[2]``."""
    c, s = np.cos(q[2]), np.sin(q[2])
    u[0] = q_dot[0] * c + q_dot[1] * s
    for i in range(8):
        u[1 + i] = q_dot[2 + i]


@njit(cache=True)
def shape_reference(u_cmd: np.ndarray, ref: np.ndarray, qa: np.ndarray, P: np.ndarray,
                    S: np.ndarray) -> None:  # fmt: skip
    """Advance the limited reference ``ref`` (9,) one step towards ``u_cmd`` (9,).

    Per entry: clip at the velocity limit; rate-limit at the acceleration limit (always
    for the base, for the arm if ``S[S_ARM_ACC]``); for an arm joint at ``qa`` [rad], cap
    the rate towards a limit at ``gain * distance`` (a velocity damper: the joint slows
    exponentially and stops at the limit; beyond it the cap drives it back).
    """
    dt = S[S_DT]
    gain = S[S_LIMIT_GAIN]
    arm_acc = S[S_ARM_ACC] != 0.0
    for j in range(9):
        lim = P[ROW_ULIM, j]
        target = min(max(u_cmd[j], -lim), lim)
        if j < 2 or arm_acc:
            dv = P[ROW_ALIM, j] * dt
            r = ref[j] + min(max(target - ref[j], -dv), dv)
        else:
            r = target
        if j >= 2:
            i = j - 2
            up = gain * (P[ROW_HI, i] - qa[i])
            down = gain * (P[ROW_LO, i] - qa[i])
            r = min(max(r, down), up)
        ref[j] = r


@njit(cache=True)
def mujoco_control(u_cmd: np.ndarray, ref: np.ndarray, integ: np.ndarray, tau: np.ndarray,
                   P: np.ndarray, S: np.ndarray, qpos: np.ndarray, qvel: np.ndarray,
                   bias: np.ndarray, ctrl: np.ndarray) -> None:  # fmt: skip
    """Write the controls of one MuJoCo step into ``ctrl`` (10,).

    Base: velocity-servo set points ``(v cos phi_m, v sin phi_m, omega)`` of the x, y
    slides and the yaw hinge, with ``phi_m = phi + omega dt / 2`` the mid-step heading,
    so the step's displacement follows the unicycle (3.46) and keeps (3.47).

    Arm: the PI law (4.19) per joint on ``e = qa_dot - u*``,
    ``tau = g - Kp e - Ki integral(e)``, plus the bias forces ``g`` (``qfrc_bias``:
    gravity, Coriolis) if enabled, saturated at the effort limits. Anti-windup by
    conditional integration: while the torque is saturated the integral is frozen
    whenever integrating would drive it further into saturation.
    """
    dt = S[S_DT]
    shape_reference(u_cmd, ref, qpos[3:], P, S)
    v = ref[0]
    w = ref[1]
    phi_m = qpos[2] + 0.5 * w * dt
    ctrl[0] = v * math.cos(phi_m)
    ctrl[1] = v * math.sin(phi_m)
    ctrl[2] = w
    gravcomp = S[S_GRAVCOMP] != 0.0
    for i in range(7):
        kp = P[ROW_KP, i]
        ki = P[ROW_KI, i]
        lim = P[ROW_EFFORT, i]
        e = qvel[3 + i] - ref[2 + i]
        g = bias[3 + i] if gravcomp else 0.0
        acc = integ[i] + e * dt
        t = g - kp * e - ki * acc
        # -ki e is the change the integral adds; freeze it if that pushes outward.
        if (t > lim and -ki * e > 0.0) or (t < -lim and -ki * e < 0.0):
            acc = integ[i]
            t = g - kp * e - ki * acc
        integ[i] = acc
        t = min(max(t, -lim), lim)
        tau[i] = t
        ctrl[3 + i] = t


@njit(cache=True)
def kinematic_steps(u_cmd: np.ndarray, ref: np.ndarray, um: np.ndarray, q: np.ndarray,
                    q_dot: np.ndarray, P: np.ndarray, S: np.ndarray, n: int) -> None:  # fmt: skip
    """``n`` steps of ``q += M(q) u dt`` (3.56) under the same limits as the MuJoCo plant.

    ``um`` (9,) is the realised u: ``ref`` passed through the first-order lag
    ``um += alpha (ref - um)`` with ``alpha = 1 - exp(-dt / tau)`` (1 for no lag). The
    base moves along the mid-step heading (exact to second order for the unicycle). An
    arm joint that the lag carries past a limit is stopped at it.
    """
    dt = S[S_DT]
    alpha = S[S_LAG_ALPHA]
    for _ in range(n):
        shape_reference(u_cmd, ref, q[3:], P, S)
        for j in range(9):
            um[j] += alpha * (ref[j] - um[j])
        v = um[0]
        w = um[1]
        phi_m = q[2] + 0.5 * w * dt
        q_dot[0] = v * math.cos(phi_m)
        q_dot[1] = v * math.sin(phi_m)
        q_dot[2] = w
        for i in range(7):
            q_dot[3 + i] = um[2 + i]
        for k in range(10):
            q[k] += dt * q_dot[k]
        for i in range(7):
            lo = P[ROW_LO, i]
            hi = P[ROW_HI, i]
            if q[3 + i] > hi:
                q[3 + i] = hi
                if um[2 + i] > 0.0:
                    um[2 + i] = 0.0
            elif q[3 + i] < lo:
                q[3 + i] = lo
                if um[2 + i] < 0.0:
                    um[2 + i] = 0.0


def pack_params(u_lim: np.ndarray, a_lim: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                kp: np.ndarray, ki: np.ndarray, effort: np.ndarray) -> np.ndarray:  # fmt: skip
    """Pack the parameter matrix ``P`` (9, 9) of the kernels (see the module doc)."""
    P = np.zeros((9, 9))
    P[ROW_ULIM] = u_lim
    P[ROW_ALIM] = a_lim
    for row, vals in ((ROW_LO, lo), (ROW_HI, hi), (ROW_KP, kp), (ROW_KI, ki), (ROW_EFFORT, effort)):
        P[row, :7] = vals
    return P


def plant_params(robot, config) -> np.ndarray:  # type: ignore[no-untyped-def]
    """``P`` of a plant: the robot's limits and the configured PI gains (one source for both)."""
    return pack_params(
        robot.u_limit,
        robot.u_accel_limit,
        robot.arm.position_lower,
        robot.arm.position_upper,
        np.asarray(config.kp, dtype=float),
        np.asarray(config.ki, dtype=float),
        robot.arm.effort_limit,
    )


def pack_scalars(dt: float, limit_gain: float, arm_acc: bool, gravcomp: bool, lag: float) -> np.ndarray:
    """Pack the scalars ``S`` (6,) of the kernels."""
    alpha = 1.0 if lag == 0.0 else -math.expm1(-dt / lag)
    return np.array([dt, limit_gain, float(arm_acc), float(gravcomp), alpha, 0.0])
