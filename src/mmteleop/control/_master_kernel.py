"""The compiled master step: checks, clutch state, running velocity, (4.13)-(4.18).

:meth:`mmteleop.control.master.MasterController.step` calls :func:`master_step` once per
device sample after converting its inputs to float arrays; this kernel does everything
else in one call (about 1 us instead of about 50 us of numpy on 3-vectors). It writes the
same numbers as the numpy expressions documented in :mod:`mmteleop.control.master`, up
to the rounding of 3x3 products (summed here in index order).

State it keeps between calls (owned by the controller, reset by it):

- ``st_f`` (float): ``[t0, p_pen(3), R_pen(9), p_ee(3), R_ee(9)]`` of the clutch start
  (thesis 4.2.1), then the last position (3), then the loop's start pose
  ``[p_ee(3), R_ee(9)]`` (the pose (4.13)-(4.14) act on at ``t0``: the delivered one, or
  the predictor's with :data:`F_LOOP_POSE`), then the velocity history: times
  ``(W + 1)`` and positions ``(W + 1, 3)`` in a ring.

The loop pose (``master.loop_pose``). Without :data:`F_LOOP_POSE` (4.13)-(4.14) act on
the delivered pose ``T``, as the thesis has it. With it they act on ``Tl``, the
predictor's pose of the robot when this command arrives (a Smith predictor: the round
trip leaves the loop); the measured change, the force (4.17)-(4.18) and the frame map
``G`` keep the delivered view. ``P_FF`` adds the velocity feedforward
``P_FF k1 G p_dot`` to (4.13) (``p_dot`` the running pen velocity of the damping): an
input to the loop, not part of it.
- ``st_i`` (int): ``[start valid, last position valid, history length, ring head]``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Result codes of master_step (the controller maps them to its status strings).
OK, RELEASED, BAD_POSITION, BAD_ROTATION, JUMP, NO_FEEDBACK, BAD_POSE, BAD_Q, BAD_RESULT = range(9)

# Input flags: a shape the caller already found wrong (the kernel then reports it at the
# point where the Python checks would have).
F_POSITION_SHAPE, F_ROTATION_SHAPE, F_HAS_FEEDBACK, F_POSE_SHAPE, F_Q_SHAPE, F_CLUTCH = (
    1,
    2,
    4,
    8,
    16,
    32,
)
#: Input flag: (4.13)-(4.14) act on the loop pose ``Tl`` (module docstring).
F_LOOP_POSE = 64

FRAME_EE, FRAME_WORLD, FRAME_BASE = 0, 1, 2

# Parameter vector P (frame: FRAME_*, window: samples; both whole numbers; P_FF: the
# velocity feedforward's gain; P_LOOP: 1 where the loop should act on the predictor's pose,
# which the caller passes with F_LOOP_POSE once the predictor runs).
(P_K1, P_K2, P_K3, P_K4, P_KM, P_BM, P_MAX_FORCE, P_MAX_JUMP, P_ROT_TOL, P_FRAME, P_WINDOW,
 P_SESSION, P_FF, P_LOOP, N_P) = range(15)  # fmt: skip

# Layout of st_f.
S_T0, S_PPEN, S_RPEN, S_PEE, S_REE, S_LAST = 0, 1, 4, 13, 16, 25
S_LPEE, S_LREE = 28, 31
S_HIST = 40

# Layout of the output res: twist (6), force, desired, measured, error, rotation error,
# epsilon_m, velocity (3 each), saturated, jump.
O_TWIST, O_FORCE, O_DESIRED, O_MEASURED, O_ERROR, O_ROTERR, O_EPS, O_VEL = (
    0,
    6,
    9,
    12,
    15,
    18,
    21,
    24,
)
O_SAT, O_JUMP, N_O = 27, 28, 29


def state_size(window: int) -> int:
    """Length of ``st_f`` for a velocity window of ``window`` differences."""
    return S_HIST + 4 * (window + 1)


@njit(cache=True)
def rotvec_into(R, out, o):  # type: ignore[no-untyped-def]
    """Rotation vector of the 3x3 ``R`` into ``out[o:o+3]`` (Shepperd, as ``rotation_vector``)."""
    r00, r01, r02 = R[0, 0], R[0, 1], R[0, 2]
    r10, r11, r12 = R[1, 0], R[1, 1], R[1, 2]
    r20, r21, r22 = R[2, 0], R[2, 1], R[2, 2]
    tr = r00 + r11 + r22
    big = max(max(tr, r00), max(r11, r22))
    if big == tr:
        w = 0.5 * math.sqrt(max(1.0 + tr, 0.0))
        f = 0.25 / w
        x, y, z = (r21 - r12) * f, (r02 - r20) * f, (r10 - r01) * f
    elif big == r00:
        x = 0.5 * math.sqrt(max(1.0 + r00 - r11 - r22, 0.0))
        f = 0.25 / x
        w, y, z = (r21 - r12) * f, (r01 + r10) * f, (r02 + r20) * f
    elif big == r11:
        y = 0.5 * math.sqrt(max(1.0 - r00 + r11 - r22, 0.0))
        f = 0.25 / y
        w, x, z = (r02 - r20) * f, (r01 + r10) * f, (r12 + r21) * f
    else:
        z = 0.5 * math.sqrt(max(1.0 - r00 - r11 + r22, 0.0))
        f = 0.25 / z
        w, x, y = (r10 - r01) * f, (r02 + r20) * f, (r12 + r21) * f
    if w < 0.0:
        w, x, y, z = -w, -x, -y, -z
    n = math.sqrt(x * x + y * y + z * z)
    scale = 2.0 * math.atan2(n, w) / n if n > 1e-12 else 2.0 / w
    out[o] = x * scale
    out[o + 1] = y * scale
    out[o + 2] = z * scale


@njit(cache=True)
def _is_rotation(R, tol):  # type: ignore[no-untyped-def]
    """Finite, ``max |R^T R - Id| < tol`` and ``det R > 0`` (as the Python check)."""
    for i in range(3):
        for j in range(3):
            if not math.isfinite(R[i, j]):
                return False
    worst = 0.0
    for i in range(3):
        for j in range(3):
            s = R[0, i] * R[0, j] + R[1, i] * R[1, j] + R[2, i] * R[2, j]
            e = abs(s - (1.0 if i == j else 0.0))
            if e > worst:
                worst = e
    if worst >= tol:
        return False
    det = (
        R[0, 0] * (R[1, 1] * R[2, 2] - R[1, 2] * R[2, 1])
        - R[0, 1] * (R[1, 0] * R[2, 2] - R[1, 2] * R[2, 0])
        + R[0, 2] * (R[1, 0] * R[2, 1] - R[1, 1] * R[2, 0])
    )
    return det > 0.0


@njit(cache=True)
def _velocity_reset(st_i):  # type: ignore[no-untyped-def]
    st_i[2] = 0
    st_i[3] = 0


@njit(cache=True)
def _velocity_update(t, p, st_f, st_i, window, out, o):  # type: ignore[no-untyped-def]
    """Add a sample to the running average (the rules of ``RunningVelocity``)."""
    cap = window + 1
    tb = S_HIST  # times
    pb = S_HIST + cap  # positions, 3 per slot
    n, head = st_i[2], st_i[3]  # head: slot of the oldest sample
    if n > 0 and t <= st_f[tb + (head + n - 1) % cap]:
        n -= 1  # a repeated time stamp replaces the sample
    if n == cap:
        head = (head + 1) % cap
        n -= 1
    k = (head + n) % cap
    st_f[tb + k] = t
    st_f[pb + 3 * k] = p[0]
    st_f[pb + 3 * k + 1] = p[1]
    st_f[pb + 3 * k + 2] = p[2]
    n += 1
    st_i[2], st_i[3] = n, head
    t0 = st_f[tb + head]
    if n < 2 or t <= t0:
        out[o] = 0.0
        out[o + 1] = 0.0
        out[o + 2] = 0.0
        return
    dt = t - t0
    for i in range(3):
        out[o + i] = (st_f[pb + 3 * k + i] - st_f[pb + 3 * head + i]) / dt


@njit(cache=True)
def master_step(t, p, R, flags, T, phi_q, Tl, P, st_f, st_i, res):  # type: ignore[no-untyped-def]
    """One master step (see :meth:`MasterController.step`); returns a result code.

    On any code but :data:`OK` the outputs before the velocity are zero (a hold commands
    zero twist and zero force) and the clutch session has ended.

    Args:
        t: Time [s], finite (the caller checks).
        p: Pen position (3,) [m], joystick frame (unused if flagged a bad shape).
        R: Pen rotation (3, 3) (unused if flagged a bad shape).
        flags: ``F_*`` bits.
        T: Delivered ``T_world_ee`` (4, 4) (unused without feedback or if flagged).
        phi_q: Delivered ``q`` (10,) for ``frame == FRAME_BASE`` (unused otherwise).
        Tl: The loop pose ``T_world_ee`` (4, 4), read only with ``F_LOOP_POSE``.
        P: Parameters (``P_*``).
        st_f: Float state (module docstring).
        st_i: Int state (module docstring).
        res: Output (``O_*``), all written.
    """
    frame = int(P[P_FRAME])
    window = int(P[P_WINDOW])
    for i in range(N_O):
        res[i] = 0.0
    # --- device sample (positions first, as the Python checks)
    if flags & F_POSITION_SHAPE or not (math.isfinite(p[0]) and math.isfinite(p[1]) and math.isfinite(p[2])):
        _velocity_reset(st_i)
        st_i[0] = 0
        return BAD_POSITION
    if flags & F_ROTATION_SHAPE or not _is_rotation(R, P[P_ROT_TOL]):
        _velocity_reset(st_i)
        st_i[0] = 0
        return BAD_ROTATION
    if st_i[1]:
        d0 = p[0] - st_f[S_LAST]
        d1 = p[1] - st_f[S_LAST + 1]
        d2 = p[2] - st_f[S_LAST + 2]
        jump = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        if jump > P[P_MAX_JUMP]:
            st_f[S_LAST], st_f[S_LAST + 1], st_f[S_LAST + 2] = p[0], p[1], p[2]
            _velocity_reset(st_i)
            st_i[0] = 0
            res[O_JUMP] = jump
            return JUMP
    st_f[S_LAST], st_f[S_LAST + 1], st_f[S_LAST + 2] = p[0], p[1], p[2]
    st_i[1] = 1
    _velocity_update(t, p, st_f, st_i, window, res, O_VEL)
    if not flags & F_CLUTCH:
        st_i[0] = 0
        return RELEASED
    if not flags & F_HAS_FEEDBACK:
        st_i[0] = 0
        return NO_FEEDBACK
    # --- delivered pose (4.13): finite rigid transform
    ok = not (flags & F_POSE_SHAPE)
    if ok:
        for i in range(4):
            for j in range(4):
                if not math.isfinite(T[i, j]):
                    ok = False
        ok = ok and _is_rotation(T[:3, :3], P[P_ROT_TOL])
    if ok and flags & F_LOOP_POSE:
        for i in range(4):
            for j in range(4):
                if not math.isfinite(Tl[i, j]):
                    ok = False
        ok = ok and _is_rotation(Tl[:3, :3], P[P_ROT_TOL])
    if not ok:
        st_i[0] = 0
        return BAD_POSE
    phi = 0.0
    if frame == FRAME_BASE:
        if flags & F_Q_SHAPE:
            st_i[0] = 0
            return BAD_Q
        for i in range(10):
            if not math.isfinite(phi_q[i]):
                st_i[0] = 0
                return BAD_Q
        phi = phi_q[2]
    # --- clutch start (4.2.1)
    if not st_i[0]:
        st_f[S_T0] = t
        for i in range(3):
            st_f[S_PPEN + i] = p[i]
            st_f[S_PEE + i] = T[i, 3]
            for j in range(3):
                st_f[S_RPEN + 3 * i + j] = R[i, j]
                st_f[S_REE + 3 * i + j] = T[i, j]
        L0 = Tl if flags & F_LOOP_POSE else T
        for i in range(3):
            st_f[S_LPEE + i] = L0[i, 3]
            for j in range(3):
                st_f[S_LREE + 3 * i + j] = L0[i, j]
        st_i[0] = 1
    Rp0 = st_f[S_RPEN : S_RPEN + 9].reshape((3, 3))
    Re0 = st_f[S_REE : S_REE + 9].reshape((3, 3))
    # rotation changes: pen R_pen(t0)^T R_pen, ee R_we(t0)^T R_we (local frames, 4.14)
    Mr = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            Mr[i, j] = Rp0[0, i] * R[0, j] + Rp0[1, i] * R[1, j] + Rp0[2, i] * R[2, j]
    rv_pen = np.empty(3)
    rotvec_into(Mr, rv_pen, 0)
    for i in range(3):
        for j in range(3):
            Mr[i, j] = Re0[0, i] * T[0, j] + Re0[1, i] * T[1, j] + Re0[2, i] * T[2, j]
    theta_meas = np.empty(3)
    rotvec_into(Mr, theta_meas, 0)
    # G: pen displacement (joystick frame) -> ee frame; (4.15) for "ee"
    G = np.empty((3, 3))
    theta_star = np.empty(3)
    if frame == FRAME_EE:
        for i in range(3):
            for j in range(3):
                G[i, j] = R[j, i]
            theta_star[i] = rv_pen[i]
    else:
        # M = A (world) or Rz(phi) A (base); A = JOYSTICK_TO_ROBOT
        A = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        if frame == FRAME_BASE:
            c, s = np.cos(phi), np.sin(phi)
            Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            M = np.empty((3, 3))
            for i in range(3):
                for j in range(3):
                    M[i, j] = Rz[i, 0] * A[0, j] + Rz[i, 1] * A[1, j] + Rz[i, 2] * A[2, j]
        else:
            M = A
        for i in range(3):
            for j in range(3):
                G[i, j] = T[0, i] * M[0, j] + T[1, i] * M[1, j] + T[2, i] * M[2, j]
        w = np.empty(3)  # the pen's rotation change in the joystick frame
        for i in range(3):
            w[i] = Rp0[i, 0] * rv_pen[0] + Rp0[i, 1] * rv_pen[1] + Rp0[i, 2] * rv_pen[2]
        for i in range(3):
            theta_star[i] = G[i, 0] * w[0] + G[i, 1] * w[1] + G[i, 2] * w[2]
    d_joy = np.empty(3)
    d_ee = np.empty(3)
    for i in range(3):
        d_joy[i] = p[i] - st_f[S_PPEN + i]
        d_ee[i] = T[i, 3] - st_f[S_PEE + i]
    k1, k2, k3, k4 = P[P_K1], P[P_K2], P[P_K3], P[P_K4]
    p_star = np.empty(3)
    p_meas = np.empty(3)
    for i in range(3):
        p_star[i] = G[i, 0] * d_joy[0] + G[i, 1] * d_joy[1] + G[i, 2] * d_joy[2]
        p_meas[i] = T[0, i] * d_ee[0] + T[1, i] * d_ee[1] + T[2, i] * d_ee[2]
    # the pose (4.13)-(4.14) act on: the delivered one, or the predictor's at arrival
    p_loop, theta_loop = p_meas, theta_meas
    if flags & F_LOOP_POSE:
        Le0 = st_f[S_LREE : S_LREE + 9].reshape((3, 3))
        for i in range(3):
            for j in range(3):
                Mr[i, j] = Le0[0, i] * Tl[0, j] + Le0[1, i] * Tl[1, j] + Le0[2, i] * Tl[2, j]
        theta_loop = np.empty(3)
        rotvec_into(Mr, theta_loop, 0)
        d_l = np.empty(3)
        for i in range(3):
            d_l[i] = Tl[i, 3] - st_f[S_LPEE + i]
        p_loop = np.empty(3)
        for i in range(3):
            p_loop[i] = Tl[0, i] * d_l[0] + Tl[1, i] * d_l[1] + Tl[2, i] * d_l[2]
    diff = np.empty(3)
    for i in range(3):
        err = p_loop[i] - k1 * p_star[i]
        rerr = theta_loop[i] - k2 * theta_star[i]
        res[O_ERROR + i] = err
        res[O_ROTERR + i] = rerr
        res[O_TWIST + i] = -k3 * err  # (4.13)
        res[O_TWIST + 3 + i] = -k4 * rerr  # (4.14)
        res[O_DESIRED + i] = k1 * p_star[i]
        res[O_MEASURED + i] = p_meas[i]
        diff[i] = p_star[i] - p_meas[i] / k1
    ff = P[P_FF]
    if ff != 0.0:  # velocity feedforward: k1 G p_dot, the desired change's rate (pen turns aside)
        for i in range(3):
            v = G[i, 0] * res[O_VEL] + G[i, 1] * res[O_VEL + 1] + G[i, 2] * res[O_VEL + 2]
            res[O_TWIST + i] += ff * k1 * v
    # (4.18) epsilon_m = G^T (p~* - p~/k1), joystick frame; (4.17) force, norm saturated
    Km, Bm, fmax = P[P_KM], P[P_BM], P[P_MAX_FORCE]
    nn = 0.0
    for i in range(3):
        e = G[0, i] * diff[0] + G[1, i] * diff[1] + G[2, i] * diff[2]
        res[O_EPS + i] = e
        F = -Km * e - Bm * res[O_VEL + i]
        res[O_FORCE + i] = F
        nn += F * F
    n = math.sqrt(nn)
    if n > fmax:
        for i in range(3):
            res[O_FORCE + i] = res[O_FORCE + i] * (fmax / n)
        res[O_SAT] = 1.0
    for i in range(9):
        if not math.isfinite(res[i]):
            st_i[0] = 0  # a hold ends the clutch session
            for j in range(O_VEL):
                res[j] = 0.0
            return BAD_RESULT
    return OK
