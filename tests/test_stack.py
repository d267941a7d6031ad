"""Stack work arrays (mmteleop._stack): the array numpy would give, without a heap owner."""

from __future__ import annotations

import numba
import numpy as np
import pytest
from numba import njit

from mmteleop._stack import stack_array


@njit(cache=False)
def _ops_stack(x):  # type: ignore[no-untyped-def]
    A = stack_array((6, 9), np.float64)
    b = stack_array(9, np.bool_)
    k = stack_array(4, np.int64)
    for i in range(6):
        for j in range(9):
            A[i, j] = x[i] * (j + 1) - x[j % 6]
    b[:] = False
    for j in range(9):
        b[j] = A[0, j] > 0.0
    k[:] = 7
    acc = 0.0
    for it in range(50):  # one buffer per call, rewritten each pass
        w = stack_array(9, np.float64)
        for j in range(9):
            w[j] = A[it % 6, j] * it
        acc += w.sum()
    return A.copy(), A.T @ x, A[:, 2:].sum(), b.sum(), k.sum(), acc


@njit(cache=False)
def _ops_heap(x):  # type: ignore[no-untyped-def]
    A = np.empty((6, 9))
    b = np.empty(9, dtype=np.bool_)
    k = np.empty(4, dtype=np.int64)
    for i in range(6):
        for j in range(9):
            A[i, j] = x[i] * (j + 1) - x[j % 6]
    b[:] = False
    for j in range(9):
        b[j] = A[0, j] > 0.0
    k[:] = 7
    acc = 0.0
    for it in range(50):
        w = np.empty(9)
        for j in range(9):
            w[j] = A[it % 6, j] * it
        acc += w.sum()
    return A.copy(), A.T @ x, A[:, 2:].sum(), b.sum(), k.sum(), acc


@pytest.mark.parametrize("seed", range(5))
def test_stack_arrays_compute_what_heap_arrays_do(seed: int) -> None:
    x = np.random.default_rng(seed).normal(size=6)
    got, want = _ops_stack(x), _ops_heap(x)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(g, w)


def test_stack_array_has_the_type_of_np_empty() -> None:
    @njit(cache=False)
    def kinds():  # type: ignore[no-untyped-def]
        return stack_array((6, 9), np.float64).copy(), stack_array(3, np.int64).copy()

    a, k = kinds()
    assert a.shape == (6, 9) and a.flags.c_contiguous and a.dtype == np.float64
    assert k.shape == (3,) and k.dtype == np.int64
    assert numba.typeof(a) == numba.typeof(np.empty((6, 9)))


def test_a_shape_not_known_when_compiling_is_refused() -> None:
    @njit(cache=False)
    def dynamic(n):  # type: ignore[no-untyped-def]
        return stack_array(n, np.float64).sum()

    with pytest.raises(numba.core.errors.TypingError, match="shape must be positive integer literals"):
        dynamic(4)
