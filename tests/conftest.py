"""Shared fixtures: one robot, seeded random configurations inside the limits."""

from __future__ import annotations

import numpy as np
import pytest

from mmteleop.kinematics import MobileManipulator


@pytest.fixture(scope="session")
def mm() -> MobileManipulator:
    return MobileManipulator.default()


def random_configurations(mm: MobileManipulator, n: int, seed: int = 0) -> np.ndarray:
    """n configurations (n, 10): base anywhere in a 10 m square, arm inside its limits."""
    rng = np.random.default_rng(seed)
    lo = mm.q_lower.copy()
    hi = mm.q_upper.copy()
    lo[:3] = (-5.0, -5.0, -np.pi)
    hi[:3] = (5.0, 5.0, np.pi)
    return rng.uniform(lo, hi, size=(n, 10))
