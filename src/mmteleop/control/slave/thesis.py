"""The literal hierarchy of the thesis, (4.12) / (6.4), compiled.

``u* = Jl# tl + Nl (Je# xi* + Ne (w1 + w2))``:

- joint-limit task (4.1)-(4.3): ``d_i`` switches on when joint i is within ``epsilon``
  of a limit and the lower-priority solution ``u0 = Je# xi* + Ne w`` moves it towards
  that limit (docs/thesis.md, reading 2); the task asks ``d_i u_i = delta < 0``. The rows of
  Jl are signed unit rows, so ``Jl# = Jl^T`` and ``Nl`` zeroes the active entries: this
  is the SVD pseudoinverse of (4.1) in closed form.
- end-effector task: ``Je = Jbar`` (6.5) (base columns zero while fixed), pseudoinverse
  by SVD with the rank tolerance of appendix C.1, no damping.
- null space: w1 (4.10) ascends the literal P (4.6) with P_b+a = w5 (4.7) (0 best,
  1 worst: kept as printed) and exact gradients; w2 (4.11) drives qa3 and qa5 to zero.
- singularity rule of 6.3.2: when P_a is below ``thesis_singular_pa``, joints 2, 4 and
  6 within ``thesis_singular_angle`` of zero get the fixed rate ``-thesis_singular_speed``.

(4.4) as printed is not the strict hierarchy the thesis describes in 2.1.2: ``Nl``
only zeroes the active entries of ``Je# xi*``, so the other joints do not make up for
the active ones and the end-effector misses its twist while a limit is active (by far
more than the joint's own share: the active joint is driven out at ``delta``). With
``thesis_hierarchy="strict"`` (the default) the end-effector task is solved with the
projected Jacobian ``Je Nl`` of (2.26) instead; ``"printed"`` keeps (4.4) literally.
Both give the same u while no limit is active. docs/slave.md has cases 4-6 for both.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from mmteleop.control.slave import _diag as D
from mmteleop.control.slave import config as C
from mmteleop.control.slave._geometry import N_ARM, sv_gradient, w5_and_gradient
from mmteleop.control.slave._linalg import solve_with_null, svd

_PITCH_JOINTS = (1, 3, 5)  # arm joints 2, 4, 6 (zero-based)


@njit(cache=True, error_model="numpy")
def thesis_solve(q, xi, J, Jb, moving, Ua, sa, Vta, gPa, p, q_lo, q_hi, colq_bar, u, active, diag):  # type: ignore[no-untyped-def]  # noqa: E501
    """Desired u (9,) of (4.12) into ``u``; active limit mask (7,); returns P (4.6)."""
    n = 9
    if moving:
        U, s, Vt = svd(Jb)
        c = p[C.P_C_ALPHA]
        ds = sv_gradient(J, U, s, Vt, colq_bar)
        pba, gba = w5_and_gradient(s, ds)
        gP = c * gba + (1.0 - c) * gPa
        P = c * pba + (1.0 - c) * diag[D.D_P]
    else:
        # The fixed-base Jbar is [0 0 Ja]: same U, s; Vt gets two zero columns.
        U, s = Ua, sa
        Vt = np.zeros((6, n))
        Vt[:, 2:] = Vta
        gP = gPa
        P = diag[D.D_P]
    w = np.zeros(n)
    k1 = p[C.P_KAPPA1]
    for k in range(N_ARM):
        w[2 + k] = k1 * gP[k]  # (4.10): dP/dq M; base entries vanish (invariance)
    k2 = p[C.P_KAPPA2]
    w[4] -= k2 * q[5]  # (4.11): qa3
    w[6] -= k2 * q[7]  # qa5
    rank = solve_with_null(U, s, Vt, xi, w, 0.0, p[C.P_RANK_EPS], u)
    diag[D.D_RANK] = rank
    diag[D.D_SIGMA_MIN] = s[s.shape[0] - 1]
    diag[D.D_DAMPING] = 0.0
    eps = p[C.P_EPSILON]
    delta = p[C.P_DELTA]
    n_active = 0
    for k in range(N_ARM):
        qk = q[3 + k]
        uk = u[2 + k]
        d = 0
        if qk > q_hi[k] - eps and uk > 0.0:  # (4.2)
            d = 1
        elif qk < q_lo[k] + eps and uk < 0.0:
            d = -1
        active[k] = d
        if d != 0:
            n_active += 1
    if n_active > 0 and p[C.P_THESIS_STRICT] > 0.0:
        _solve_below_limits(xi, Jb, w, active, delta, p[C.P_RANK_EPS], u, diag)
    for k in range(N_ARM):
        d = active[k]
        if d != 0:
            u[2 + k] = d * delta  # Jl# tl on the active rows, Nl zeroes the rest there (4.3)
            active[k] = 1
    if diag[D.D_P] < p[C.P_SING_PA]:
        for k in _PITCH_JOINTS:
            if abs(q[3 + k]) < p[C.P_SING_ANGLE]:
                u[2 + k] = -p[C.P_SING_SPEED]
    return P


@njit(cache=True, error_model="numpy")
def _solve_below_limits(xi, Jb, w, d, delta, rank_eps, u, diag):  # type: ignore[no-untyped-def]
    """End-effector and posture tasks in the null space of the active limit task (2.26).

    With ``Nl`` the projector that zeroes the active entries (``d_i != 0``), fills ``u``
    with ``(Je Nl)# (xi - Je Jl# tl) + (I - (Je Nl)# Je Nl) Nl w``: the other joints make up
    for the active joints' rates ``d_i delta``, and the posture term moves only the free
    joints. The active entries come out zero; the caller sets them to ``d_i delta``.
    """
    Jp = Jb.copy()
    xr = xi.copy()
    z = w.copy()
    for k in range(N_ARM):
        if d[k] != 0:
            c = 2 + k
            for r in range(6):
                xr[r] -= Jb[r, c] * d[k] * delta  # Je Jl# tl
                Jp[r, c] = 0.0  # Je Nl
            z[c] = 0.0  # Nl w
    U, s, Vt = svd(Jp)
    rank = solve_with_null(U, s, Vt, xr, z, 0.0, rank_eps, u)
    diag[D.D_RANK] = rank
    diag[D.D_SIGMA_MIN] = s[min(rank, s.shape[0]) - 1] if rank > 0 else 0.0
    for k in range(N_ARM):
        if d[k] != 0:
            u[2 + k] = 0.0  # exact zero (the projector leaves rounding there)
