"""The MCAP writer of a run's rows, over the topics of :data:`~.schemas.TOPICS`.

One row of the run's time series (:data:`mmteleop.runtime.recorder.COLUMNS`) becomes one
message on each topic whose columns it has, stamped with the run time (``header.stamp``
and the MCAP log time are both ``t`` plus an optional offset).

The first message of every topic is also encoded by mcap-ros2-support's encoder from the
schema text and must match byte for byte, so a CDR layout can never drift from its schema
unnoticed.

An interrupted run keeps a readable file: :class:`McapLogger` is a context manager, writes
on a thread no signal handler runs on (:mod:`.offthread`), and closes itself when the main
thread ends, so an exception (Ctrl-C's ``KeyboardInterrupt``, a SIGTERM handler's
``SystemExit``) leaves a finished file. A file cut off by a hard kill
keeps its completed chunks; :func:`mmteleop.runtime.mcap.recover` finishes it.
"""

from __future__ import annotations

import weakref
from collections.abc import Mapping, Sequence
from functools import partial
from pathlib import Path
from typing import IO, Any

import numpy as np
from mcap.writer import CompressionType
from mcap.writer import Writer as _McapWriter

from mmteleop.errors import InvalidInputError, MMTeleopError
from mmteleop.runtime.mcap.offthread import OffThread
from mmteleop.runtime.mcap.schemas import TOPICS, Topic


class McapLogError(MMTeleopError, ValueError):
    """A row cannot be logged, or a CDR layout disagrees with its schema."""


def stamp_of(t: float, offset_ns: int = 0) -> tuple[int, int]:
    """``(sec, nanosec)`` of run time ``t`` [s] plus ``offset_ns`` (builtin_interfaces/Time)."""
    ns = int(round(t * 1e9)) + offset_ns
    return ns // 1_000_000_000, ns % 1_000_000_000


def _default_joint_names() -> tuple[str, ...]:
    from mmteleop.model import load_robot

    return load_robot().joint_names


def _finish(writer: _McapWriter, stream: IO[bytes]) -> None:
    try:
        writer.finish()
    finally:
        stream.close()


def _close(thread: OffThread, state: dict[str, bool]) -> None:
    state["closed"] = True
    thread.close()


class _Sink:
    """The open file and what is written to it.

    Used only from the logger's writer thread after the set-up; holds no reference to
    the logger, so the logger can be garbage collected while its thread runs.
    """

    def __init__(self, path: Path, names: tuple[str, ...], chunk_size: int, counts: dict[str, int]) -> None:
        self.joint_names = names
        self.counts = counts
        self.stream: IO[bytes] = open(path, "wb")  # noqa: SIM115 (closed by _finish)
        self.writer = _McapWriter(self.stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        # The library name predates the package split; kept so the files stay byte-identical.
        self.writer.start(profile="ros2", library="mmteleop mcap_log")
        self.schema_ids: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        for tp in TOPICS:  # an optional topic: at its first message
            if not tp.optional:
                self.register(tp)
        self.packers = {tp.name: tp.packer(names) for tp in TOPICS}
        self.checked: set[str] = set()

    def register(self, tp: Topic) -> None:
        if tp.schema not in self.schema_ids:  # a schema shared by several topics is stored once
            self.schema_ids[tp.schema] = self.writer.register_schema(tp.schema, "ros2msg", tp.msgdef.encode())
        self.channels[tp.name] = self.writer.register_channel(tp.name, "cdr", self.schema_ids[tp.schema])
        self.counts.setdefault(tp.name, 0)

    def check(self, tp: Topic, stamp: tuple[int, int], row: list[Any], data: bytes) -> None:
        """Compare the first message of a topic with mcap-ros2-support's encoding."""
        from mcap_ros2._dynamic import serialize_dynamic

        enc = serialize_dynamic(tp.schema, tp.msgdef)[tp.schema]
        header = {"stamp": {"sec": stamp[0], "nanosec": stamp[1]}, "frame_id": tp.frame_id}
        if bytes(enc({"header": header, **tp.fields(row, self.joint_names)})) != data:
            raise McapLogError(f"CDR layout of {tp.schema} on {tp.name} disagrees with its schema")
        self.checked.add(tp.name)

    def write_rows(
        self, t: np.ndarray, values: Mapping[Topic, np.ndarray], rows: Sequence[int], offset_ns: int
    ) -> None:
        for i in rows:
            stamp = stamp_of(float(t[i]), offset_ns)
            log_time = stamp[0] * 1_000_000_000 + stamp[1]
            for tp, arr in values.items():
                row = tp.pack_values(arr[i])
                data = self.packers[tp.name].pack([stamp[0], stamp[1], *row])
                if tp.name not in self.checked:
                    if tp.name not in self.channels:
                        self.register(tp)
                    self.check(tp, stamp, row, data)
                seq = self.counts[tp.name]
                self.writer.add_message(self.channels[tp.name], log_time, data, log_time, seq)
                self.counts[tp.name] = seq + 1


class McapLogger:
    """Streaming MCAP writer of a run's rows; usable row by row from a running loop.

    Args:
        path: File to write (``.mcap``); its folder is created.
        joint_names: Names of ``q`` (10); the packaged model's when None.
        period: Minimum time [s] between logged rows (None: every row given).
        stamp_offset_ns: Added to every stamp (e.g. the wall-clock start of the run);
            0 leaves stamps at run time.
        chunk_size: MCAP chunk size [bytes]: smaller loses less on a hard kill.
        metadata: Key-value strings stored as MCAP metadata ``"mmteleop"`` (run name,
            configuration text).

    Use as a context manager, or call :meth:`close`; a logger not closed is closed when
    it is garbage collected or the main thread ends. The file is written on a thread of
    the logger's own (:mod:`.offthread`), so a signal can interrupt a call but never tear
    a record.
    """

    def __init__(
        self,
        path: str | Path,
        joint_names: Sequence[str] | None = None,
        period: float | None = None,
        stamp_offset_ns: int = 0,
        chunk_size: int = 256 * 1024,
        metadata: Mapping[str, str] | None = None,
    ) -> None:
        names = tuple(joint_names) if joint_names is not None else _default_joint_names()
        if len(names) != 10:
            raise InvalidInputError("joint_names", "10 names in the order of q", f"{len(names)}")
        if period is not None and not period > 0:
            raise InvalidInputError("period", "a positive time [s] or None", repr(period))
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.joint_names = names
        self.period = period
        self.offset_ns = int(stamp_offset_ns)
        self.counts: dict[str, int] = {tp.name: 0 for tp in TOPICS if not tp.optional}
        self._last_t = -np.inf
        sink = _Sink(self.path, names, chunk_size, self.counts)
        if metadata:
            sink.writer.add_metadata("mmteleop", {str(k): str(v) for k, v in metadata.items()})
        self._sink = sink
        self._thread = OffThread(f"mcap {self.path.name}", partial(_finish, sink.writer, sink.stream))
        self._state = {"closed": False}
        self._finalizer = weakref.finalize(self, _close, self._thread, self._state)

    @property
    def closed(self) -> bool:
        """True once the file is finished (summary and footer written)."""
        return self._state["closed"]

    def __enter__(self) -> McapLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Write the summary and footer and close the file; safe to call twice."""
        self._finalizer()

    def write_row(self, row: Mapping[str, Any]) -> None:
        """Log one row: ``t`` [s] and any recorder columns.

        A topic is written when all its columns are present.

        Raises:
            McapLogError: The logger is closed.
            InvalidInputError: ``t`` is missing or a column has the wrong width.
        """
        if "t" not in row:
            raise InvalidInputError(
                "row", "a mapping with 't' [s] and recorder columns", f"keys {sorted(row)}"
            )
        self.write_timeseries({k: np.asarray(v, dtype=float).reshape(1, -1) for k, v in row.items()})

    def write_timeseries(self, data: Mapping[str, np.ndarray]) -> None:
        """Log every row of a saved time series (``recorder.load_timeseries``).

        Raises:
            McapLogError: The logger is closed.
            InvalidInputError: ``t`` is missing or a column has a different length or width.
        """
        if self.closed:
            raise McapLogError(f"McapLogger for '{self.path}' is closed")
        if "t" not in data:
            raise InvalidInputError("data", "a column 't'", f"columns {sorted(data)}")
        t = np.asarray(data["t"], dtype=float).reshape(-1)
        cols = {}
        for k, v in data.items():
            a = np.asarray(v, dtype=float)
            a = a.reshape(a.shape[0], -1) if a.ndim else a.reshape(1, 1)
            if a.shape[0] != t.size:
                raise InvalidInputError(k, f"{t.size} rows like 't'", f"{a.shape[0]} rows")
            cols[k] = a
        values = _topic_values(cols)
        rows = []
        for i in range(t.size):
            if self.period is None or t[i] >= self._last_t + self.period - 1e-9:
                rows.append(i)
                self._last_t = float(t[i])
        self._thread.call(self._sink.write_rows, t, values, rows, self.offset_ns)


def _topic_values(cols: Mapping[str, np.ndarray]) -> dict[Topic, np.ndarray]:
    """The values of every topic whose columns are all given, in :data:`TOPICS` order."""
    from mmteleop.runtime.recorder import COLUMNS

    for k, a in cols.items():
        if k in COLUMNS and a.shape[1] != COLUMNS[k]:
            raise InvalidInputError(k, f"{COLUMNS[k]} values per row", f"{a.shape[1]}")
    return {tp: tp.values(cols) for tp in TOPICS if all(c in cols for c in tp.columns)}


def write_mcap(path: str | Path, data: Mapping[str, np.ndarray], **kwargs: Any) -> dict[str, int]:
    """Write a whole saved time series as one MCAP file.

    Args:
        path: Output file.
        data: Recorder columns.
        **kwargs: Passed to :class:`McapLogger` (``period``, ``joint_names``, ...).

    Returns:
        Messages written per topic.
    """
    with McapLogger(path, **kwargs) as log:
        log.write_timeseries(data)
    return dict(log.counts)
