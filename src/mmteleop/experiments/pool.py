"""Run jobs in worker processes so that Ctrl-C loses nothing finished and leaves nothing running.

The one runner ``experiments`` uses, and the one a ``sweep`` or ``campaign`` should use:

    from mmteleop.experiments.pool import Interrupted, run_pool

    try:
        run_pool(run_job, jobs, workers, on_result=lambda job, result: ...)
    except KeyboardInterrupt as e:
        ...  # report what on_result received, then
        raise Interrupted(f"stopped after {k} of {n} runs; report: {path}", getattr(e, "code", 130))

Workers ignore SIGINT (a terminal's Ctrl-C reaches the whole process group), so only
the parent decides: on Ctrl-C, SIGTERM (through :func:`interrupt_on_sigterm`) or an
error, it terminates the workers and waits for them before it re-raises. A job half
done in a killed worker leaves only its temporary folder, which the caller removes
(:func:`mmteleop.experiments.run_folder.remove_partial`). ``mmteleop``'s ``main``
turns an :class:`Interrupted` into its one line and exit status (130 or 143).
"""

from __future__ import annotations

import multiprocessing
import signal
from collections.abc import Callable, Iterable
from typing import Any, TypeVar

from mmteleop.errors import ConfigError

J = TypeVar("J")
R = TypeVar("R")


class Interrupted(KeyboardInterrupt):
    """Ctrl-C or SIGTERM, with the one line to tell and the exit status (130 or 143)."""

    def __init__(self, message: str = "interrupted", code: int = 130) -> None:
        super().__init__(message)
        self.message, self.code = message, code


def _on_sigterm(*_: Any) -> None:
    raise Interrupted("terminated (SIGTERM)", 143)


def interrupt_on_sigterm() -> None:
    """Make SIGTERM raise :class:`Interrupted` (exit 143), as Ctrl-C raises KeyboardInterrupt."""
    signal.signal(signal.SIGTERM, _on_sigterm)


def check_workers(workers: int | None) -> None:
    """Refuse a process count that is not a whole number >= 1 (None: the default)."""
    if workers is not None and not (type(workers) is int and workers >= 1):
        raise ConfigError("--workers", f"expected a whole number of processes >= 1, got {workers!r}")


def _worker_init() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _call(fn_job: tuple[Callable[[Any], Any], Any]) -> tuple[Any, Any]:
    fn, job = fn_job
    return job, fn(job)


def run_pool(
    fn: Callable[[J], R],
    jobs: Iterable[J],
    workers: int,
    on_result: Callable[[J, R], None],
) -> None:
    """Call ``fn(job)`` for every job, ``workers`` at a time, and ``on_result`` as each finishes.

    ``fn`` and the jobs must pickle (a module-level function, plain data). With one
    worker the jobs run in this process, in order. On any exception, Ctrl-C included,
    the workers are terminated and joined before it propagates; results delivered to
    ``on_result`` before then stand.

    Raises:
        ConfigError: ``workers`` is not a whole number >= 1.
    """
    check_workers(workers)
    jobs = list(jobs)
    if workers == 1:
        for job in jobs:
            on_result(job, fn(job))
        return
    pool = multiprocessing.Pool(workers, initializer=_worker_init)
    try:
        for job, result in pool.imap_unordered(_call, [(fn, j) for j in jobs]):
            on_result(job, result)
        pool.close()
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()
