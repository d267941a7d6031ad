"""Batched runs: many sessions in one process, stepped by threads (docs/sweeps.md "Speed").

The compiled loop (:func:`mmteleop.runtime.tick.run_ticks`) lets go of the GIL, so
sessions in different threads run their stretches on different cores at once (each owns
its arrays; MuJoCo's ``mj_step`` is safe on separate ``mjData``). A session with a part
Python steps every tick (``Session.compiled_unsupported``) would hold the GIL
throughout, so it runs alone, after the others.
"""

from __future__ import annotations

import os
import threading
import time
import tomllib
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from typing import Any

from mmteleop.runtime.config import RunConfig, dump_run_config
from mmteleop.runtime.session import Session

Row = dict[str, Any]


def scalar_columns(metrics: dict[str, Any], prefix: str = "") -> Row:
    """The scalar entries of a nested metrics dict, as ``a.b.c`` columns (lists left out)."""
    out: Row = {}
    for k, v in metrics.items():
        if isinstance(v, dict):
            out |= scalar_columns(v, f"{prefix}{k}.")
        elif v is None or isinstance(v, bool | int | float | str):
            out[f"{prefix}{k}"] = v
    return out


def _finish(session: Session, stop: threading.Event, t0: float) -> Row | None:
    """Run ``session`` to its end and compute its row (None: stopped first)."""
    from mmteleop.experiments.metrics import compute_metrics
    from mmteleop.experiments.report_data import metrics_config
    from mmteleop.experiments.verdict import loop_from_config

    data = session.run(should_stop=stop.is_set).columns()  # only what the metrics read is copied
    if session.tick < session.n_ticks:
        return None
    cfg = tomllib.loads(dump_run_config(session.config))  # what metrics.json is computed from
    metrics = compute_metrics(data, metrics_config(cfg), loop_from_config(cfg))
    return {**scalar_columns(metrics), "wall_time": time.perf_counter() - t0}


def run_rows(
    configs: Sequence[RunConfig],
    threads: int | None = None,
    on_row: Callable[[int, Row], None] | None = None,
) -> list[Row]:
    """Run each configuration headless, ``threads`` sessions at a time; one row per run, in order.

    A row holds the scalar entries of what ``mmteleop run`` writes to ``metrics.json``
    (the same functions on the same data) and ``wall_time`` [s] of the run and its
    metrics. ``threads`` defaults to the CPUs (1: one run at a time); ``on_row(index,
    row)`` is called in the calling thread as each run ends. On any exception there
    (Ctrl-C, SIGTERM's ``SystemExit``) the running sessions stop within 1000 ticks and
    nothing more starts before it propagates; rows given to ``on_row`` stand.
    """
    n = max(1, min(threads or os.cpu_count() or 1, len(configs)))
    rows: list[Row | None] = [None] * len(configs)
    stop = threading.Event()
    alone: list[tuple[int, Session, float]] = []  # (index, session, seconds to build it)

    def start(i: int) -> tuple[int, Row | None]:
        t0 = time.perf_counter()
        s = Session(configs[i])
        if s.compiled_unsupported is not None and n > 1:
            alone.append((i, s, time.perf_counter() - t0))
            return i, None
        return i, _finish(s, stop, t0)

    def done(i: int, row: Row | None) -> None:
        if row is not None:
            rows[i] = row
            if on_row is not None:
                on_row(i, row)

    pool = ThreadPoolExecutor(n, thread_name_prefix="session")
    try:
        for fut in as_completed([pool.submit(start, i) for i in range(len(configs))]):
            done(*fut.result())
        for i, s, built in alone:
            done(i, _finish(s, stop, time.perf_counter() - built))
    except BaseException:
        stop.set()
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    return rows  # type: ignore[return-value]  # every entry is set once nothing was raised
