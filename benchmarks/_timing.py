"""Timing helper shared by the benchmark scripts: median and p99 of many single calls."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np


def time_calls(fn: Callable[[], object], n: int = 5000, warmup: int = 200) -> np.ndarray:
    """Wall time [us] of ``n`` single calls of ``fn`` after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    out = np.empty(n)
    clock = time.perf_counter_ns
    for i in range(n):
        t0 = clock()
        fn()
        out[i] = (clock() - t0) / 1000.0
    return out


def row(name: str, samples_us: np.ndarray, width: int = 34) -> str:
    """One table row: name, median and p99 [us]."""
    return f"{name:<{width}s} {np.median(samples_us):9.2f} {np.percentile(samples_us, 99):9.2f}"


def header(width: int = 34) -> str:
    """Table header matching :func:`row`."""
    return f"{'operation':<{width}s} {'median':>9s} {'p99':>9s}   [us per call]"
