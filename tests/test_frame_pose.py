"""frame_pose (one running 4x4 up to the frame) against the full chain of chain_frames."""

from __future__ import annotations

import numpy as np

from mmteleop.kinematics import MobileManipulator
from mmteleop.kinematics._chain import chain_frames, frame_pose

MM = MobileManipulator.default()


def test_frame_pose_is_chain_frames_row_bit_for_bit() -> None:
    rng = np.random.default_rng(7)
    n_rows = MM.pose_args("ee")[0].shape[0]
    for row in range(n_rows):
        args = MM.pose_args("ee")
        args = (*args[:6], row, *args[7:])
        for _ in range(50):
            q = rng.uniform(-3.0, 3.0, 10)
            F = chain_frames(q, *args[:6])
            want = F[row].copy()
            want[:3, :3] = F[row, :3, :3] @ args[7]  # the fixed ee rotation, by numpy
            got = frame_pose(q, *args)
            np.testing.assert_array_equal(got[:, 3], F[row, :, 3])  # same operations: same bits
            np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-15)
            unrotated = frame_pose(q, *args[:8], False)
            np.testing.assert_array_equal(unrotated, F[row])
