"""Test helpers shared across modules: finite-difference Jacobians, NaN-rejecting compares,
waiting on a live process, the page's 3D canvas."""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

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


def wait_file(path: Path, proc: subprocess.Popen[str], timeout: float = 180.0) -> None:
    """Wait until ``proc`` has created ``path`` (a state, not a timing: a cold numba cache
    under load takes over a minute); fail at once if the process exits first."""
    deadline = time.monotonic() + timeout
    while not path.exists():
        if proc.poll() is not None:
            raise AssertionError(f"exited {proc.returncode}: {proc.communicate()[1]}")
        assert time.monotonic() < deadline, f"{path.name} not ready within {timeout} s"
        time.sleep(0.02)


#: The page's 3D canvas (the largest one), read without Playwright's actionability waits.
LARGEST_CANVAS_JS = """() => { let best = null;
    for (const c of document.querySelectorAll('canvas')) {
      const r = c.getBoundingClientRect();
      if (!best || r.width * r.height > best.width * best.height)
        best = {x: r.x, y: r.y, width: r.width, height: r.height}; }
    return best; }"""


def largest_canvas(page: Any) -> dict[str, float]:
    """``{x, y, width, height}`` of the largest canvas on a Playwright ``page``."""
    return page.evaluate(LARGEST_CANVAS_JS)  # type: ignore[no-any-return]
