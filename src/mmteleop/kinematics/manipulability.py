"""Manipulability measures of thesis section 2.2 and 4.1.2, with exact gradients.

Each measure is a function of the singular values of a Jacobian; its gradient with
respect to ``q`` follows from the derivative of a singular value,
``d sigma_i / d q_k = u_i^T (dJ/dq_k) v_i``, with ``dJ/dq_k`` from the kinematic
Hessian. This replaces the thesis' forward difference with ``eps = 0.1`` (6.6), which is
biased by O(eps) and costs one SVD per coordinate.

Measures (all of a (6, n) Jacobian with singular values ``s_1 >= ... >= s_m``):

- ``w``  = ``s_1 s_2 ... s_m`` (2.30), Yoshikawa; 0 is singular.
- ``w2`` = ``s_m / s_1``, ratio of the ellipsoid radii; 0 worst, 1 best.
- ``w5`` = ``sqrt(1 - s_m^2 / s_1^2)`` (2.31), Bayle et al.; 0 best, 1 worst.

The thesis builds its posture criterion from them: ``P_b+a = w5(Jbar)`` (4.7) of the
moving-base ``Jbar = J M``, ``P_a = |qa4| / (2 pi) w(J_a)`` (4.8) of the arm alone
(docs/thesis.md, reading 3: qa4 is the elbow), and ``P = alpha P_b+a + (1 - alpha) P_a``
(4.6) with ``alpha = c_alpha`` while the base moves, 0 while it is fixed (4.9).

Note that (4.10) *ascends* P, and w5 is 0 at best: with the base moving the literal
thesis criterion favours eccentric ellipsoids. We keep it literal here; the slave
controller documents its choice.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from mmteleop.kinematics._svd import svd


@njit(cache=True)
def singular_values_and_gradient(Jm, dJm):  # type: ignore[no-untyped-def]
    """Singular values (m,) of ``Jm`` (m, n) and their gradients (nq, m).

    Args:
        Jm: The Jacobian, m <= n.
        dJm: ``dJm[k] = dJm/dq_k``, shape (nq, m, n).
    """
    U, s, Vt = svd(Jm)
    nq = dJm.shape[0]
    m = s.shape[0]
    ds = np.zeros((nq, m))
    for k in range(nq):
        Dk = dJm[k]
        for i in range(m):
            acc = 0.0
            for r in range(Jm.shape[0]):
                ur = U[r, i]
                if ur == 0.0:
                    continue
                t = 0.0
                for c in range(Jm.shape[1]):
                    t += Dk[r, c] * Vt[i, c]
                acc += ur * t
            ds[k, i] = acc
    return s, ds


@njit(cache=True)
def measure_w(s, ds):  # type: ignore[no-untyped-def]
    """Yoshikawa ``w`` (2.30) and its gradient, by the product rule (exact at s_i = 0)."""
    m = s.shape[0]
    w = 1.0
    for i in range(m):
        w *= s[i]
    g = np.zeros(ds.shape[0])
    for i in range(m):
        others = 1.0
        for l in range(m):  # noqa: E741
            if l != i:
                others *= s[l]
        g += ds[:, i] * others
    return w, g


@njit(cache=True)
def measure_w2(s, ds):  # type: ignore[no-untyped-def]
    """Ratio ``w2 = s_m / s_1`` and its gradient."""
    m = s.shape[0]
    s1 = s[0]
    sm = s[m - 1]
    if s1 <= 0.0:
        return 0.0, np.zeros(ds.shape[0])
    w2 = sm / s1
    g = (ds[:, m - 1] * s1 - sm * ds[:, 0]) / (s1 * s1)
    return w2, g


@njit(cache=True)
def measure_w5(s, ds):  # type: ignore[no-untyped-def]
    """Eccentricity ``w5 = sqrt(1 - (s_m / s_1)^2)`` (2.31) and its gradient."""
    w2, g2 = measure_w2(s, ds)
    v = 1.0 - w2 * w2
    if v <= 0.0:
        return 0.0, np.zeros(ds.shape[0])
    w5 = np.sqrt(v)
    return w5, -w2 * g2 / w5


MEASURES = ("w", "w2", "w5", "P_ba", "P_a", "P")
