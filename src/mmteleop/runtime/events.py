"""The operator console of a live process: one line per event, and the same in an MCAP log.

A link reports what happens to it (:data:`~mmteleop.channel.zenoh.config.Events`: a
master connected, refused and why, lost, drops by reason); the slave's tick adds the
watchdog's hold and release (:meth:`Console.watchdog`). Each becomes one line on stderr
and, with a path, one ``rcl_interfaces/msg/Log`` message on ``/rosout`` of an MCAP file
(:class:`~mmteleop.runtime.mcap.schemas.Events`), stamped on the process's clock.
"""

from __future__ import annotations

import sys
import threading
from collections.abc import Callable
from functools import partial
from typing import IO, Any

from mmteleop.runtime.mcap.offthread import OffThread
from mmteleop.runtime.mcap.schemas import Events

WARN, INFO = 30, 20
#: Kinds logged as warnings (the rest as information).
WARNINGS = frozenset({"refused", "lost", "dropped", "hold", "notice", "page"})


def _finish(writer: Any, file: IO[bytes]) -> None:
    try:
        writer.finish()
    finally:
        file.close()


class Console:
    """Prints events as ``<role> [<t> s] <kind>: <text>``, counts them, logs them to MCAP.

    Args:
        role: ``"slave"`` or ``"master"``.
        clock: The process's clock [s] (the stamps).
        mcap_path: Also write the events there (empty: no file).
        stream: Where the lines go.

    Callable as ``console(kind, text)`` from any thread.
    """

    def __init__(
        self, role: str, clock: Callable[[], float], mcap_path: str = "", stream: IO[str] | None = None
    ) -> None:
        self.role, self._clock, self._stream = role, clock, stream or sys.stderr
        self.counts: dict[str, int] = {}
        self._lock = threading.Lock()
        self._applying = False
        self._writer = None
        if mcap_path:
            from mcap_ros2.writer import Writer

            file = open(mcap_path, "wb")  # noqa: SIM115 (closed by _finish)
            self._writer = Writer(file)
            self._schema = self._writer.register_msgdef(Events.schema, Events.msgdef)
            # written off the main thread, so a signal never tears a record (mcap/offthread.py)
            self._thread = OffThread(f"events {mcap_path}", partial(_finish, self._writer, file))

    def __call__(self, kind: str, text: str) -> None:
        """One event: ``kind`` (a word) and its line of ``text``."""
        t = self._clock()
        with self._lock:
            self.counts[kind] = self.counts.get(kind, 0) + 1
            print(f"{self.role} [{t:9.3f} s] {kind}: {text}", file=self._stream, flush=True)
            if self._writer is not None:
                ns = max(int(t * 1e9), 0)
                level = WARN if kind in WARNINGS else INFO
                stamp = {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}
                msg = {"stamp": stamp, "level": level, "name": self.role, "msg": text, "function": kind}
                msg = {**msg, "file": "", "line": 0}
                self._thread.call(self._writer.write_message, Events.name, self._schema, msg, ns, ns)

    def watchdog(self, applying: bool, reason: str) -> None:
        """The slave's tick: whether it applies commands, else why it holds (one event per change)."""
        if applying != self._applying:
            self._applying = applying
            self(
                "release" if applying else "hold",
                "commands applied" if applying else f"watchdog holds: {reason}",
            )

    def close(self) -> None:
        """Finish the MCAP file (idempotent)."""
        with self._lock:
            if self._writer is not None:
                self._thread.close()
                self._writer = None
