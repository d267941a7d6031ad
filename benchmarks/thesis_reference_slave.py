"""A deliberately literal numpy transcription of the thesis' slave step (6.3.2).

Kept as the baseline of benchmarks/bench_slave.py and as an independent route for the
tests: nothing from mmteleop.kinematics or mmteleop.control.slave is used, only the DH
numbers and limits of the robot model. Every step is done the way the thesis describes:

- T_g^n by multiplying the DH matrices (3.5), J column by column (3.27)/(3.28);
- xi* = R_g^e xi_e* (4.5); a zero twist gives u = 0 (6.3.2);
- P_a (4.8) with alpha = 0 for the base rule (delta_l / delta_h, hysteresis);
- Jbar_e = J M (6.5), base columns zeroed while the base is fixed;
- pseudoinverses by SVD with the tolerance of appendix C.1 (float32 epsilon);
- the gradient of P (4.6) by the forward difference (6.6) with eps = 0.1, over all ten
  generalized coordinates;
- the limit task (4.1)-(4.3) as an explicit 7 x 9 matrix, (4.12) assembled with explicit
  null-space projectors; ``hierarchy="printed"`` is (4.4) as printed,
  ``u = Jl# tl + Nl (Je# xi + Ne w)``; ``hierarchy="strict"`` (method="thesis"'s default)
  solves the end-effector task with the projected Jacobian ``Je Nl`` of (2.26),
  ``u = Jl# tl + (Je Nl)# (xi - Je Jl# tl) + (Nl - (Je Nl)# (Je Nl)) w``;
- the singularity rule for joints 2, 4, 6 and, last, the velocity limits (uniform
  scaling, as mmteleop does, so the two can be compared).
"""

from __future__ import annotations

import numpy as np

from mmteleop.model import load_robot

C1_EPS = float(np.finfo(np.float32).eps)


def pinv_c1(A: np.ndarray) -> np.ndarray:
    """Appendix C.1: V diag(1/s for s > tol) U^T, tol = eps * max(rows, cols) * max(s)."""
    U, s, Vt = np.linalg.svd(A, full_matrices=False)
    tol = C1_EPS * max(A.shape) * (np.abs(s).max() if s.size else 0.0)
    inv = np.where(np.abs(s) > tol, 1.0 / np.where(s == 0, 1.0, s), 0.0)
    return Vt.T @ np.diag(inv) @ U.T


class ThesisReference:
    """Literal slave step. Parameters as SlaveConfig's thesis defaults unless given."""

    def __init__(
        self,
        *,
        delta_l: float,
        delta_h: float,
        c_alpha: float,
        kappa1: float,
        kappa2: float,
        epsilon: float,
        delta: float,
        singular_pa: float,
        singular_angle: float,
        singular_speed: float,
        grad_eps: float = 0.1,
        hierarchy: str = "strict",
    ) -> None:
        m = load_robot()
        self.rows = [(r.a, r.alpha, r.d, r.theta, r.type) for r in m.dh]
        self.lo, self.hi = m.arm.position_lower, m.arm.position_upper
        self.vmax = np.r_[m.base.velocity_limit, m.base.angular_velocity_limit,
                          m.arm.velocity_limit]  # fmt: skip
        self.delta_l, self.delta_h, self.c_alpha = delta_l, delta_h, c_alpha
        self.kappa1, self.kappa2, self.epsilon, self.delta = kappa1, kappa2, epsilon, delta
        self.singular_pa, self.singular_angle = singular_pa, singular_angle
        self.singular_speed, self.grad_eps = singular_speed, grad_eps
        if hierarchy not in ("strict", "printed"):
            raise ValueError(f"hierarchy: expected 'strict' or 'printed', got {hierarchy!r}")
        self.hierarchy = hierarchy
        self.moving = False

    # ---------------------------------------------------------------- kinematics
    def frames(self, q: np.ndarray) -> list[np.ndarray]:
        T = np.eye(4)
        out = []
        j = 0
        for a, alpha, d, theta, kind in self.rows:
            if kind == "prismatic":
                d = d + q[j]
            elif kind == "revolute":
                theta = theta + q[j]
            if kind != "fixed":
                j += 1
            ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
            A = np.array([[ct, -st * ca, st * sa, a * ct],
                          [st, ct * ca, -ct * sa, a * st],
                          [0.0, sa, ca, d],
                          [0.0, 0.0, 0.0, 1.0]])  # fmt: skip
            T = T @ A
            out.append(T)
        return out

    def jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        F = self.frames(q)
        p = F[-1][:3, 3]
        J = np.zeros((6, 10))
        j = 0
        for r, (_, _, _, _, kind) in enumerate(self.rows):
            if kind == "fixed":
                continue
            prev = F[r - 1] if r > 0 else np.eye(4)
            z, o = prev[:3, 2], prev[:3, 3]
            if kind == "prismatic":
                J[:3, j] = z  # (3.27)
            else:
                J[:3, j] = np.cross(z, p - o)  # (3.28)
                J[3:, j] = z
            j += 1
        return J, F[-1][:3, :3]

    @staticmethod
    def M(phi: float) -> np.ndarray:
        M = np.zeros((10, 9))
        M[0, 0], M[1, 0], M[2, 1] = np.cos(phi), np.sin(phi), 1.0
        M[3:, 2:] = np.eye(7)
        return M

    # ---------------------------------------------------------- manipulability
    def P_a(self, q: np.ndarray) -> float:
        J, _ = self.jacobian(q)
        s = np.linalg.svd(J[:, 3:], compute_uv=False)
        return abs(q[6]) / (2 * np.pi) * float(np.prod(s))  # (4.8)

    def P(self, q: np.ndarray, moving: bool) -> float:
        alpha = self.c_alpha if moving else 0.0  # (4.9)
        pa = self.P_a(q)
        if alpha == 0.0:
            return pa
        J, _ = self.jacobian(q)
        s = np.linalg.svd(J @ self.M(q[2]), compute_uv=False)
        pba = np.sqrt(max(0.0, 1.0 - s[-1] ** 2 / s[0] ** 2))  # (4.7)
        return alpha * pba + (1 - alpha) * pa  # (4.6)

    def grad_P(self, q: np.ndarray, moving: bool) -> np.ndarray:
        p0 = self.P(q, moving)
        g = np.zeros(10)
        for i in range(10):  # (6.6)
            qe = q.copy()
            qe[i] += self.grad_eps
            g[i] = (self.P(qe, moving) - p0) / self.grad_eps
        return g

    # --------------------------------------------------------------------- step
    def step(self, q: np.ndarray, twist_ee: np.ndarray) -> np.ndarray:
        """u (9,) for the measured q and the twist in the end-effector frame."""
        if not np.any(twist_ee):
            return np.zeros(9)
        J, R = self.jacobian(q)
        xi = np.r_[R @ twist_ee[:3], R @ twist_ee[3:]]  # (4.5)
        pa = self.P_a(q)
        if not self.moving and pa < self.delta_l:
            self.moving = True
        elif self.moving and pa > self.delta_h:
            self.moving = False
        M = self.M(q[2])
        Je = J @ M  # (6.5)
        if not self.moving:
            Je[:, :2] = 0.0
        w1 = self.kappa1 * (self.grad_P(q, self.moving) @ M)  # (4.10)
        w2 = -self.kappa2 * np.array([0, 0, 0, 0, q[5], 0, q[7], 0, 0])  # (4.11)
        Je_p = pinv_c1(Je)
        Ne = np.eye(9) - Je_p @ Je
        u0 = Je_p @ xi + Ne @ (w1 + w2)
        Jl = np.zeros((7, 9))  # (4.1)
        for i in range(7):
            qi, ui = q[3 + i], u0[2 + i]
            if qi > self.hi[i] - self.epsilon and ui > 0:  # (4.2)
                Jl[i, 2 + i] = 1.0
            elif qi < self.lo[i] + self.epsilon and ui < 0:
                Jl[i, 2 + i] = -1.0
        tl = np.full(7, self.delta)  # (4.3)
        Jl_p = pinv_c1(Jl)
        Nl = np.eye(9) - Jl_p @ Jl
        if self.hierarchy == "printed" or not Jl.any():
            u = Jl_p @ tl + Nl @ u0  # (4.12) as printed
        else:  # (2.26): the end-effector task below the limit task, Jacobian Je Nl
            JeNl = Je @ Nl
            JeNl_p = pinv_c1(JeNl)
            u = Jl_p @ tl + JeNl_p @ (xi - Je @ Jl_p @ tl) + (Nl - JeNl_p @ JeNl) @ (w1 + w2)
        if pa < self.singular_pa:  # 6.3.2: joints 2, 4, 6 forced away from zero
            for i in (1, 3, 5):
                if abs(q[3 + i]) < self.singular_angle:
                    u[2 + i] = -self.singular_speed
        s = np.max(np.abs(u) / self.vmax)
        return u / s if s > 1.0 else u
