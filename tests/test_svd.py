"""The slave's Jacobi SVD (kinematics/_svd.py) on the matrices that made it slow or wrong.

The independent route is LAPACK (``np.linalg.svd``). The smooth method decomposes its
task Jacobian again each time it saturates a joint, with that joint's column zeroed
(smooth.py): with the base fixed, two or more saturated joints leave fewer columns than
rows, so the matrix is rank deficient, and the rows of the null directions hold only
rounding noise.
"""

import numpy as np

from mmteleop.control.slave import _geometry as G
from mmteleop.kinematics import MobileManipulator
from mmteleop.kinematics._svd import svd, svd_from

MM = MobileManipulator.default()
DH = np.array([[r.a, r.alpha, r.d, r.theta] for r in MM.model.dh])


def _arm_jacobian(rng: np.random.Generator) -> np.ndarray:
    q = MM.q_home.copy()
    q[3:] = rng.uniform(MM.q_lower[3:], MM.q_upper[3:])
    J, R = np.empty((6, 10)), np.empty((3, 3))
    G.ee_jacobian(q, DH, MM._jtype, MM._qidx, MM.frame_row("ee"), J, R, np.empty(3))
    return J[:, 3:]


def _saturated_jacobians(rng: np.random.Generator, n_mat: int = 600) -> list[np.ndarray]:
    """6 x 9 (base columns zero, some arm columns zero or at the weight floor) and 6 x 7:
    every third the robot's own arm Jacobian, the others random."""
    out = []
    for i in range(n_mat):
        n = (7, 9)[i % 2]
        A = rng.standard_normal((6, n)) * rng.uniform(1e-3, 3.0)
        if i % 3 == 0:
            A[:, n - 7 :] = _arm_jacobian(rng)
        if n == 9:
            A[:, :2] = 0.0  # the base fixed
        zeroed = rng.choice(np.arange(n - 7, n), rng.integers(0, 6), replace=False)
        A[:, zeroed] = 0.0  # saturated joints
        A[:, rng.integers(n - 7, n)] *= 0.02  # a joint at the weight floor
        out.append(A)
    return out


def test_rank_deficient_matrices_match_lapack_and_their_null_values_are_zero() -> None:
    for A in _saturated_jacobians(np.random.default_rng(3)):
        U, s, Vt = svd(A)
        ref = np.linalg.svd(A, compute_uv=False)
        scale = ref[0]
        np.testing.assert_allclose(s, ref, rtol=0, atol=1e-13 * scale)
        rank = np.linalg.matrix_rank(A)
        # a null direction left half rotated would keep a singular value of its noise
        assert np.all(s[rank:] <= 1e-13 * scale), (rank, s)
        np.testing.assert_allclose(U @ np.diag(s) @ Vt, A, rtol=0, atol=1e-13 * scale)
        np.testing.assert_allclose(U.T @ U, np.eye(6), atol=1e-13)
        keep = s > 1e-9 * scale
        np.testing.assert_allclose(Vt[keep] @ Vt[keep].T, np.eye(int(keep.sum())), atol=1e-9)


def test_pseudoinverse_of_a_rank_deficient_matrix_matches_numpy() -> None:
    # what the slave does with the decomposition: the minimum-norm solution
    rng = np.random.default_rng(4)
    for A in _saturated_jacobians(rng, 200):
        U, s, Vt = svd(A)
        x = rng.standard_normal(6)
        keep = s > 1e-7 * s[0]
        mine = Vt[keep].T @ ((U[:, keep].T @ x) / s[keep])
        ref = np.linalg.pinv(A, rcond=1e-7) @ x
        np.testing.assert_allclose(mine, ref, rtol=0, atol=1e-9 * max(1.0, np.abs(ref).max()))


def _orthogonal(rng: np.random.Generator) -> np.ndarray:
    Q, _ = np.linalg.qr(rng.standard_normal((6, 6)))
    return Q


def test_warm_started_svd_is_the_decomposition_whatever_the_start() -> None:
    rng = np.random.default_rng(6)
    for A in _saturated_jacobians(rng, 300):
        ref = np.linalg.svd(A, compute_uv=False)
        scale = ref[0]
        near = np.linalg.svd(A + 1e-3 * rng.standard_normal(A.shape) * (A != 0))[0]
        for W in (_orthogonal(rng), near):  # any start, and last period's U
            U, s, Vt = svd_from(A, W)
            np.testing.assert_allclose(s, ref, rtol=0, atol=1e-13 * scale)
            np.testing.assert_allclose(U @ np.diag(s) @ Vt, A, rtol=0, atol=1e-13 * scale)
            np.testing.assert_allclose(U.T @ U, np.eye(6), atol=1e-13)


def test_warm_start_from_the_identity_is_the_cold_svd_bit_for_bit() -> None:
    for A in _saturated_jacobians(np.random.default_rng(7), 100):
        for x, y in zip(svd_from(A, np.eye(6)), svd(A), strict=True):
            assert np.array_equal(x, y)


def test_slave_with_warm_starts_steps_as_a_cold_one_to_rounding() -> None:
    # a trajectory that drives joints into their limits (saturation rounds), stepped by
    # one controller (warm starts from its last period) and by one reset every period
    from mmteleop.control.slave import SlaveConfig, SlaveController

    rng = np.random.default_rng(8)
    warm, cold = SlaveController(SlaveConfig()), SlaveController(SlaveConfig())
    q = MM.q_home.copy()
    tw = np.array([0.4, -0.3, 0.2, 0.3, 0.5, -0.4])
    worst, saturated = 0.0, 0
    for k in range(1500):
        if k % 100 == 0:
            tw = rng.uniform(-0.5, 0.5, 6)
        u_prev, moving = warm.state.u_prev.copy(), warm.base_moving
        a = warm.step(q, tw, 1e-3)
        cold.reset(base_moving=moving)
        cold.state.u_prev[:] = u_prev
        b = cold.step(q, tw, 1e-3)
        worst = max(worst, float(np.abs(a.u - b.u).max()))
        saturated += a.diagnostics["saturated"] > 0
        q[3:] += 1e-3 * a.u[2:]
    assert saturated > 100  # the saturation rounds ran (their warm slots were used)
    assert worst < 1e-12
