"""The default method: same priorities as (4.12), no chattering, no joint past a limit.

1. Limit task as a smooth activation: ``a_i = smoothstep(1 - d_i / epsilon)`` of the
   distance d_i to the nearer limit (0 outside the zone, 1 at the limit, C1). Column i
   of the end-effector Jacobian is weighted by ``A_i = max(1 - a_i g_i, weight_floor)``,
   where ``g_i`` in [0, 1] ramps smoothly with the rate at which the unweighted solution
   drives joint i towards its limit (0 when it leaves: one-sided, Chan and Dubey 1995);
   the task is solved in the weighted coordinates ``u = A y`` (weighted least norm), so
   a joint hands its share of the end-effector motion to the others continuously as it
   nears a limit. Activation depends on q only, never on the command, so there is no
   in/out switching loop at the zone boundary.
2. Hard limit task: velocity-damper bounds (:func:`limits.smooth_box`). A joint whose
   weighted solution still breaks its bound is saturated at it and the end-effector
   task is re-solved by the remaining joints (saturation in the null space, Flacco, De
   Luca and Khatib 2012); at most 7 rounds.
3. End-effector task by damped least squares, with Nakamura's damping that is zero
   away from singularity and grows as sigma_min falls below ``damping_sigma0``: the
   exact pseudoinverse solution wherever the arm is well conditioned, and bounded rates
   near joints 2, 4, 6 = 0 instead of the thesis' forced rates.
4. Null space: w1 ascends ``P = (1 - alpha) P_a + alpha pa_reference sigma_m/sigma_1
   (Jbar)``: the whole-body term is the inverse condition number (1 best), not the w5
   of (4.7) (0 best), which (4.10) would drive towards eccentric ellipsoids. w2 is
   (4.11); w3 pushes a joint in the limit zone back out at ``kappa_limit a_i``.
5. Base rule on a forecast (:func:`rule_measure`): the rule of 6.3.2 compares the P_a
   at which the arm would stop if it braked now (the acceleration limits take up to a
   second), lowered as a joint enters its limit zone, so the base is released in time.
6. P_a task while the base moves: ``dP_a/dt >= pa_gain (target - P_a)``, second to the
   end-effector task, along the P_a gradient projected into its null space.
7. While the base moves, w1's ascent of P_a fades out between the target and delta_h,
   so the posture terms alone do not fix the base while the command stretches the arm.
docs/slave.md (``method="smooth"``, issue #11) has the reasoning and the figures.

A zero twist never reaches this method: the step brakes (``limits.hold_brake``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from mmteleop._unowned import stack_array
from mmteleop.control.slave import _diag as D
from mmteleop.control.slave import config as C
from mmteleop.control.slave._geometry import N_ARM, ratio_and_gradient, sv_gradient
from mmteleop.control.slave._linalg import damping_squared, solve_with_null, svd_from
from mmteleop.control.slave.limits import smooth_box

_VIOLATION_TOL = 1e-12  # [rad/s]


@njit(cache=True, error_model="numpy")
def activation(d, eps):  # type: ignore[no-untyped-def]
    """``smoothstep(1 - d / eps)``: 0 for d >= eps, 1 for d <= 0, C1 in between."""
    if d >= eps:
        return 0.0
    if d <= 0.0:
        return 1.0
    x = 1.0 - d / eps
    return x * x * (3.0 - 2.0 * x)


@njit(cache=True, error_model="numpy", inline="always")
def braking_forecast(pa, gPa, u_prev, amax, factor):  # type: ignore[no-untyped-def]
    """P_a the arm reaches if it brakes now: ``pa + factor (T / 2) gPa . qa_dot``.

    ``qa_dot`` is the arm part of the previous command ``u_prev`` (9,); the acceleration
    step (:func:`limits.acceleration_step`) moves all entries by one factor, so the arm
    stops in ``T = max_k |qa_k_dot| / amax_k`` with its rates falling linearly and covers
    ``qa_dot T / 2``; the first-order change of P_a over that is ``gPa . qa_dot T / 2``.
    Returns ``pa`` when the forecast is higher (an arm regaining P_a brakes at no cost).
    """
    T = 0.0
    rate = 0.0
    for k in range(N_ARM):
        v = u_prev[2 + k]
        T = max(T, abs(v) / amax[2 + k])
        rate += gPa[k] * v
    return min(pa, pa + factor * 0.5 * T * rate)


@njit(cache=True, error_model="numpy", inline="always")
def rule_measure(pa, gPa, q, u_prev, q_lo, q_hi, amax, p):  # type: ignore[no-untyped-def]
    """What the base rule of the smooth method compares with delta_l / delta_h.

    ``P_rule = P_fc (1 - max_k a_k)``: ``P_fc`` is :func:`braking_forecast` with the
    acceleration limits on (else P_a), and ``a_k`` the limit activation of arm joint k.
    P_a (4.8) rises as the elbow folds, so a folded arm with its elbow at a limit would
    keep the base fixed while it cannot follow the twist; the factor releases the base
    as a joint goes into its limit zone (the penalised manipulability of Tsai 1986).
    """
    pf = pa
    if p[C.P_LIMIT_ACC] > 0.0:
        pf = braking_forecast(pa, gPa, u_prev, amax, p[C.P_ANTICIPATION])
    eps = p[C.P_EPSILON]
    amx = 0.0
    for k in range(N_ARM):
        qk = q[3 + k]
        amx = max(amx, activation(min(q_hi[k] - qk, qk - q_lo[k]), eps))
    return pf * (1.0 - amx)


@njit(cache=True, error_model="numpy")
def smooth_solve(  # type: ignore[no-untyped-def]
    q, xi, J, Jb, moving, Ua, sa, Vta, gPa, p, q_lo, q_hi, vmax, amax, dt, colq_bar, u, active,
    diag, W,
):  # fmt: skip
    """Desired u (9,) of the smooth method into ``u``; active mask (7,); returns P.

    ``W``: the warm starts of the SVDs (:func:`~mmteleop.control.slave._step.control_step`):
    slot 1 the moving base's Jbar, slot 2 + r the task Jacobian of saturation round r.
    """
    n = 9  # (the work arrays below are of these literal sizes: 9 entries of u, 6 task rows)
    eps = p[C.P_EPSILON]
    lo = stack_array(9, np.float64)
    hi = stack_array(9, np.float64)
    smooth_box(q, q_lo, q_hi, vmax, amax, eps, p[C.P_LIMIT_ACC] > 0.0, dt, lo, hi)
    a = stack_array(7, np.float64)
    for k in range(N_ARM):
        qk = q[3 + k]
        a[k] = activation(min(q_hi[k] - qk, qk - q_lo[k]), eps)
        active[k] = 1 if a[k] > 0.0 else 0
    P = diag[D.D_P]
    c = p[C.P_C_ALPHA]
    Ub, sb, Vtb = Ua, sa, Vta
    if moving:
        Ub, sb, Vtb = svd_from(Jb, W[1])
        W[1, :, :] = Ub
        ds = sv_gradient(J, Ub, sb, Vtb, colq_bar)
        r, gr = ratio_and_gradient(sb, ds)
        pref = p[C.P_PA_REF]
        # Above the P_a task's target the ascent of P_a fades out and is gone at delta_h:
        # while the command keeps stretching the arm, P_a settles between the thresholds
        # and the base keeps moving (Fig. 7.5), instead of the posture term fixing the
        # base and the next stretch releasing it again, each switch a transient.
        tgt = p[C.P_PA_TARGET]
        top = p[C.P_DELTA_H]
        fade = 1.0
        if top > tgt:
            fade = min(max((top - diag[D.D_P]) / (top - tgt), 0.0), 1.0)
        gP = c * pref * gr + (1.0 - c) * fade * gPa
        P = c * pref * r + (1.0 - c) * P
    else:
        gP = gPa
    w = stack_array(9, np.float64)
    w[:] = 0.0
    k1 = p[C.P_KAPPA1]
    kl = p[C.P_KAPPA_LIMIT]
    for k in range(N_ARM):
        qk = q[3 + k]
        push = 1.0 if (qk - q_lo[k]) < (q_hi[k] - qk) else -1.0
        w[2 + k] = k1 * gP[k] + kl * a[k] * push
    k2 = p[C.P_KAPPA2]
    w[4] -= k2 * q[5]
    w[6] -= k2 * q[7]
    A = stack_array(9, np.float64)
    A[:] = 1.0
    floor = p[C.P_WEIGHT_FLOOR]
    weighted = False
    if a.max() > 0.0:
        # One-sided weighting (after Chan and Dubey 1995): a joint in the zone is
        # weighted only as far as the unweighted solution drives it *towards* its limit;
        # one leaving the zone keeps its full share, so a joint near a limit never
        # blocks a task that moves it away (a stuck elbow cannot extend the arm). The
        # ramp in the towards-rate keeps the weight continuous in q and in the twist.
        if moving:
            U0, s0, Vt0, off = Ub, sb, Vtb, 0
        else:
            U0, s0, Vt0, off = Ua, sa, Vta, 2
        c0 = stack_array(6, np.float64)
        c0[:] = 0.0
        for i in range(s0.shape[0]):
            if s0[i] > 1e-9:
                acc = 0.0
                for r in range(6):
                    acc += U0[r, i] * xi[r]
                c0[i] = acc / s0[i]
        vs = p[C.P_WEIGHT_RATE]
        for k in range(N_ARM):
            if a[k] <= 0.0:
                continue
            col = 2 + k - off
            u0 = 0.0
            for i in range(s0.shape[0]):
                u0 += Vt0[i, col] * c0[i]
            qk = q[3 + k]
            towards = -u0 if (qk - q_lo[k]) < (q_hi[k] - qk) else u0
            g = activation(vs - towards, vs) if towards > 0.0 else 0.0
            A[2 + k] = max(1.0 - a[k] * g, floor)
            weighted = weighted or A[2 + k] < 1.0
    sat = stack_array(9, np.bool_)
    sat[:] = False
    usat = stack_array(9, np.float64)
    usat[:] = 0.0
    Jw = stack_array((6, 9), np.float64)
    xr = stack_array(6, np.float64)
    z = stack_array(9, np.float64)
    y = stack_array(9, np.float64)
    zero = stack_array(9, np.float64)
    zero[:] = 0.0
    # P_a task (base moving only): a rate of P_a of at least r_pa, second to the
    # end-effector task, along the projection of the gradient into the task's null space
    g = stack_array(9, np.float64)
    g[:] = 0.0
    Jg = stack_array(6, np.float64)
    Ng = stack_array(9, np.float64)
    pa = diag[D.D_P]  # P_a (4.8), set by the caller
    r_pa = p[C.P_PA_GAIN] * (p[C.P_PA_TARGET] - pa) if moving else 0.0
    pa_task = 0.0
    nsat = 0
    lam2 = 0.0
    smin = 0.0
    rank = 0
    for _it in range(N_ARM + 1):
        for r in range(6):
            acc = xi[r]
            for i in range(n):
                if sat[i]:
                    Jw[r, i] = 0.0
                    acc -= Jb[r, i] * usat[i]
                else:
                    Jw[r, i] = Jb[r, i] * A[i]
            xr[r] = acc
        if nsat == 0 and not weighted:
            if moving:
                U, s, Vt = Ub, sb, Vtb
            else:
                U, s = Ua, sa
                Vt = stack_array((6, 9), np.float64)
                Vt[:, :2] = 0.0
                Vt[:, 2:] = Vta
        else:
            U, s, Vt = svd_from(Jw, W[2 + _it])
            W[2 + _it, :, :] = U
        # Null-space preference in u (not in the weighted coordinates): a joint in the
        # limit zone can still leave it at the full rate of w3; the end-effector task is
        # solved for what remains, xr - Jbar z.
        for i in range(n):
            z[i] = 0.0 if sat[i] else w[i]
        for r in range(6):
            acc = 0.0
            for i in range(n):
                acc += Jb[r, i] * z[i]
            xr[r] -= acc
        smin = s[s.shape[0] - 1]
        lam2 = damping_squared(smin, p[C.P_SIGMA0], p[C.P_LAMBDA_MAX])
        rank = solve_with_null(U, s, Vt, xr, zero, lam2, p[C.P_RANK_EPS], y)
        for i in range(n):
            u[i] = usat[i] if sat[i] else A[i] * y[i] + z[i]
        pa_task = 0.0
        if r_pa > 0.0:
            rate = 0.0  # dP_a/dt of this u, saturated joints included
            for k in range(N_ARM):
                g[2 + k] = 0.0 if sat[2 + k] else gPa[k]
                rate += gPa[k] * u[2 + k]
            if rate < r_pa:
                # N g = g - A Jw# (Jbar g): the part of the gradient the task does not see
                for r in range(6):
                    acc = 0.0
                    for i in range(n):
                        acc += Jb[r, i] * g[i]
                    Jg[r] = acc
                solve_with_null(U, s, Vt, Jg, zero, lam2, p[C.P_RANK_EPS], y)
                gNg = 0.0
                big = 0.0
                for i in range(n):
                    Ng[i] = 0.0 if sat[i] else g[i] - A[i] * y[i]
                    gNg += g[i] * Ng[i]
                    if i >= 2:
                        big = max(big, abs(Ng[i]))
                if gNg > 1e-12:
                    beta = (r_pa - rate) / gNg
                    if beta * big > p[C.P_PA_SPEED]:
                        beta = p[C.P_PA_SPEED] / big
                    for i in range(n):
                        u[i] += beta * Ng[i]
                    pa_task = beta * gNg
        worst = -1
        worst_v = _VIOLATION_TOL
        for i in range(n):
            if sat[i]:
                continue
            if i >= 2:
                v = max(u[i] - hi[i], lo[i] - u[i])
                if v > worst_v:
                    worst_v = v
                    worst = i
        if worst < 0:
            break
        sat[worst] = True
        usat[worst] = min(max(u[worst], lo[worst]), hi[worst])
        nsat += 1
    for k in range(N_ARM):
        if sat[2 + k]:
            active[k] = 1
    diag[D.D_SATURATED] = nsat
    diag[D.D_SIGMA_MIN] = smin
    diag[D.D_DAMPING] = np.sqrt(lam2)
    diag[D.D_RANK] = rank
    diag[D.D_PA_TASK] = pa_task
    return P
