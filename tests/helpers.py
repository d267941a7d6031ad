"""Test helpers shared across modules: finite-difference Jacobians, NaN-rejecting compares."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def central_difference(f: Callable[[np.ndarray], np.ndarray], x: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """d f / d x by central differences; result shape f(x).shape + (len(x),)."""
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = h
        cols.append((np.asarray(f(x + e)) - np.asarray(f(x - e))) / (2 * h))
    return np.stack(cols, axis=-1)


def assert_close(actual: np.ndarray, expected: np.ndarray, atol: float, what: str = "") -> None:
    """Like np.testing.assert_allclose(atol=...), but NaN anywhere fails."""
    a = np.asarray(actual, dtype=float)
    b = np.asarray(expected, dtype=float)
    assert np.all(np.isfinite(a)), f"{what}: non-finite values in actual"
    assert np.all(np.isfinite(b)), f"{what}: non-finite values in expected"
    np.testing.assert_allclose(a, b, rtol=0, atol=atol, err_msg=what)


def rotation_angle_between(R1: np.ndarray, R2: np.ndarray) -> float:
    """Angle [rad] of R1^T R2."""
    c = (np.trace(R1.T @ R2) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))
