"""A writer's calls run on a thread of their own, where no signal handler can interrupt them.

Python runs signal handlers in the main thread only, between any two bytecodes. A handler
that raises (Ctrl-C's ``KeyboardInterrupt``, a SIGTERM handler's ``SystemExit``) while the
main thread is inside ``mcap``'s ``add_message`` leaves half a record in the open chunk, and
the finished file then fails to read at that record (seen once in 40 runs of
``tests/test_mcap_log.py::test_interrupted_writer_leaves_a_finished_file``). Run on this
thread, every record is written whole: the caller may be interrupted while it waits, the
write is not. The thread finishes the file itself when told to, or when the main thread
has ended without telling it (the interpreter waits for it, since it is not a daemon).
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from typing import Any


class _Job:
    __slots__ = ("args", "done", "error", "fn", "result")

    def __init__(self, fn: Callable[..., Any], args: tuple[Any, ...]) -> None:
        self.fn, self.args = fn, args
        self.done = threading.Event()
        self.error: BaseException | None = None
        self.result: Any = None


def _serve(jobs: queue.SimpleQueue[_Job | None], finish: Callable[[], None]) -> None:
    main = threading.main_thread()
    while True:
        try:
            job = jobs.get(timeout=0.25)
        except queue.Empty:
            if main.is_alive():
                continue
            job = None  # the main thread ended without closing: finish the file anyway
        if job is None:
            finish()
            return
        try:
            job.result = job.fn(*job.args)
        except BaseException as e:  # handed back to the caller, who raises it
            job.error = e
        finally:
            job.done.set()


class OffThread:
    """Runs calls one at a time on its own thread; ``finish`` is its last call.

    Args:
        name: The thread's name.
        finish: Called once on the thread when closed, or when the main thread has ended
            unclosed. It must hold no reference to the object that owns this one, so that
            the owner can still be garbage collected (and close this in its finalizer).
    """

    def __init__(self, name: str, finish: Callable[[], None]) -> None:
        self._jobs: queue.SimpleQueue[_Job | None] = queue.SimpleQueue()
        self._thread = threading.Thread(target=_serve, args=(self._jobs, finish), name=name)
        self._thread.start()
        self._closed = False

    def call(self, fn: Callable[..., Any], *args: Any) -> Any:
        """``fn(*args)`` on the thread; returns its result or raises its exception."""
        job = _Job(fn, args)
        self._jobs.put(job)
        job.done.wait()  # a signal may interrupt this wait; the job still runs to its end
        if job.error is not None:
            raise job.error
        return job.result

    def close(self) -> None:
        """Run ``finish`` after the calls already given, and wait for it (idempotent)."""
        if not self._closed:
            self._closed = True
            self._jobs.put(None)
        if self._thread is not threading.current_thread():
            self._thread.join()
