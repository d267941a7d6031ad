"""Arrays without an owner (mmteleop._unowned): stack work arrays and borrowed views."""

from __future__ import annotations

import sys
from typing import NamedTuple

import numba
import numpy as np
import pytest
from numba import njit

from mmteleop._unowned import borrowed, stack_array


@njit(cache=False)
def _ops(x, on_stack):  # type: ignore[no-untyped-def]
    if on_stack:
        A = stack_array((6, 9), np.float64)
        b = stack_array(9, np.bool_)
        k = stack_array(4, np.int64)
    else:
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
    for it in range(50):  # a stack buffer: one per call, rewritten each pass
        w = stack_array(9, np.float64) if on_stack else np.empty(9)
        for j in range(9):
            w[j] = A[it % 6, j] * it
        acc += w.sum()
    return A.copy(), A.T @ x, A[:, 2:].sum(), b.sum(), k.sum(), acc


@pytest.mark.parametrize("seed", range(5))
def test_stack_arrays_compute_what_heap_arrays_do(seed: int) -> None:
    x = np.random.default_rng(seed).normal(size=6)
    got, want = _ops(x, True), _ops(x, False)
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


class _State(NamedTuple):
    a: np.ndarray
    b: np.ndarray
    n: int
    inner: tuple  # type: ignore[type-arg]


@njit(cache=False, inline="always")
def _touch(S, k):  # type: ignore[no-untyped-def]
    S.a[k % S.a.shape[0]] += S.b[k % S.b.shape[0]] * S.inner[0][0] + S.n + len(S.inner[1])


@njit(cache=False)
def _steps(S, n, borrow):  # type: ignore[no-untyped-def]
    if borrow:
        S = borrowed(S)
    for k in range(n):
        _touch(S, k)
    return S.a.sum()


def _state(seed: int) -> _State:
    rng = np.random.default_rng(seed)
    return _State(rng.normal(size=5), rng.normal(size=3), 2, (rng.normal(size=2), "".join(["na", "me"])))


@pytest.mark.parametrize("seed", range(3))
def test_borrowed_views_write_the_callers_arrays(seed: int) -> None:
    own, lent = _state(seed), _state(seed)
    assert _steps(own, 1000, False) == _steps(lent, 1000, True)
    np.testing.assert_array_equal(own.a, lent.a)


def test_borrowing_leaves_every_reference_count_as_it_was() -> None:
    S = _state(7)
    _steps(S, 10, True)
    before = [sys.getrefcount(x) for x in (S.a, S.b, S.inner, S.inner[0], S.inner[1])]
    for _ in range(2000):
        _steps(S, 10, True)
    after = [sys.getrefcount(x) for x in (S.a, S.b, S.inner, S.inner[0], S.inner[1])]
    assert before == after
    assert np.isfinite(S.a).all() and S.inner[1] == "name"


@njit(cache=False)
def _names(n):  # type: ignore[no-untyped-def]
    s = "ab" * 3  # made here: owned by a reference count, unlike a string from Python
    total = 0
    for _ in range(n):
        t = borrowed((np.zeros(2), s))
        total += len(t[1])
    return total, s


def test_a_counted_member_that_is_no_array_stays_counted() -> None:
    assert _names(1000) == (6000, "ababab")
