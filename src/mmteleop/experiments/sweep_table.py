"""The table of a sweep: one row per run, kept as runs finish, written as Parquet and CSV.

Three files in the sweep folder (docs/sweeps.md, "The table"):

- ``sweep.jsonl``: the journal. Each finished run appends one JSON line, flushed to disk
  before the next is taken, so a crash or Ctrl-C loses no finished run; a line cut off by
  a crash is dropped when the folder is opened again (that run simply runs again).
- ``sweep.parquet`` and ``sweep.csv``: the table, rewritten whole from the journal (each
  through a temporary file and a rename, so a reader never sees half of one) at most
  every :data:`REWRITE_S` seconds while runs come in, and when the sweep ends.

Columns: ``key`` (the run's configuration hash), the swept keys, the scalar metrics in
the order the first run gave them, ``wall_time`` last.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

JOURNAL, PARQUET, CSV = "sweep.jsonl", "sweep.parquet", "sweep.csv"

#: Least time [s] between two rewrites of the table while a sweep runs: rewriting after
#: every run would cost time quadratic in the number of runs.
REWRITE_S = 5.0


def read_journal(out: Path) -> list[dict[str, Any]]:
    """The rows of a sweep folder's journal ([] when there is none).

    A last line without its newline (a crash in the middle of a write) is cut off the
    file, so that the next row starts on a line of its own.
    """
    path = out / JOURNAL
    if not path.exists():
        return []
    raw = path.read_bytes()
    whole = raw[: raw.rfind(b"\n") + 1]
    if len(whole) < len(raw):
        with path.open("r+b") as f:
            f.truncate(len(whole))
    return [json.loads(line) for line in whole.decode().splitlines() if line.strip()]


def columns(rows: list[dict[str, Any]]) -> list[str]:
    """Every column of ``rows``, in the order first seen, ``wall_time`` last."""
    names = list(dict.fromkeys(k for r in rows for k in r))
    return [n for n in names if n != "wall_time"] + (["wall_time"] if "wall_time" in names else [])


def to_arrow(rows: list[dict[str, Any]]) -> Any:
    """``rows`` as a ``pyarrow.Table`` (a missing entry is null; a column of mixed kinds is text)."""
    import pyarrow as pa

    data = {}
    for name in columns(rows):
        values = [r.get(name) for r in rows]
        try:
            data[name] = pa.array(values)
        except (pa.ArrowInvalid, pa.ArrowTypeError):
            data[name] = pa.array([None if v is None else str(v) for v in values])
    return pa.table(data)


class SweepTable:
    """The journal and table of one sweep folder.

    Attributes:
        out: The folder.
        rows: Every row so far (journal order).
        keys: Their configuration hashes.
    """

    def __init__(self, out: Path) -> None:
        self.out = out
        self.rows = read_journal(out)
        self.keys = {r["key"] for r in self.rows}
        self._written = time.monotonic()

    def append(self, rows: list[dict[str, Any]]) -> None:
        """Add finished runs: to the journal at once (on disk on return), to the table soon."""
        with (self.out / JOURNAL).open("a") as f:
            for r in rows:
                f.write(json.dumps(r) + "\n")
            f.flush()
            os.fsync(f.fileno())
        self.rows += rows
        self.keys |= {r["key"] for r in rows}
        if time.monotonic() - self._written >= REWRITE_S:
            self.write()

    def write(self) -> None:
        """Rewrite ``sweep.parquet`` and ``sweep.csv`` from the rows (nothing without rows)."""
        if not self.rows:
            return
        import pyarrow.csv as pcsv
        import pyarrow.parquet as pq

        table = to_arrow(self.rows)
        for name, writer in ((PARQUET, pq.write_table), (CSV, pcsv.write_csv)):
            tmp = self.out / f".{name}.tmp"
            writer(table, tmp)
            os.replace(tmp, self.out / name)
        self._written = time.monotonic()
