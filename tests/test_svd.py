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
from mmteleop.kinematics._svd import svd

MM = MobileManipulator.default()
DH = np.array([[r.a, r.alpha, r.d, r.theta] for r in MM.model.dh])


def _arm_jacobian(rng: np.random.Generator) -> np.ndarray:
    q = MM.q_home.copy()
    q[3:] = rng.uniform(MM.q_lower[3:], MM.q_upper[3:])
    J, R = np.empty((6, 10)), np.empty((3, 3))
    G.ee_jacobian(q, DH, MM._jtype, MM._qidx, MM.frame_row("ee"), J, R)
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
