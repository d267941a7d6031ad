"""The time series of a run: preallocated columns, written once per log period.

Every signal of the loop is a named column of fixed width; :meth:`Recorder.save` writes
them as one ``timeseries.npz``, which is what metrics, figures and the MCAP log are
computed from (DESIGN.md, "Data": logs first, figures from logs).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: Column name -> width. Frames and units follow docs/conventions.md.
COLUMNS: dict[str, int] = {
    "t": 1,  # [s]
    "q": 10,  # measured configuration
    "u_cmd": 9,  # slave command u* [m/s, rad/s, rad/s]
    "u_meas": 9,  # measured u
    "twist_master": 6,  # twist the master sent, ee frame
    "twist_slave": 6,  # twist the slave applied (after watchdog), ee frame
    "force": 3,  # force to the device [N], joystick frame
    "desired_change": 3,  # k1 p~*_e [m], ee frame (4.13)
    "measured_change": 3,  # p~_e from the delayed feedback [m], ee frame
    "error": 3,  # desired - measured [m]
    "ee_pos": 3,  # true ee position, world [m]
    "ee_quat": 4,  # true ee orientation, world (w, x, y, z)
    "pen_pos": 3,  # pen position, joystick frame [m]
    "pen_quat": 4,  # pen orientation, joystick frame (w, x, y, z)
    "clutch": 1,  # 1 while held
    "base_moving": 1,  # slave base mode
    "manipulability": 1,  # P_a (4.8)
    "fwd_age": 1,  # age [s] of the command the slave used (nan: none)
    "bwd_age": 1,  # age [s] of the feedback the master used (nan: none)
    "watchdog": 1,  # 1 while the slave holds still for a stale/absent command
    "master_hold": 1,  # 1 while the master holds (bad device input)
    "active_limits": 1,  # number of active joint-limit tasks
}


#: Column name -> first index in a row of :attr:`Recorder.buffer`.
OFFSETS: dict[str, int] = {}
_o = 0
for _k, _w in COLUMNS.items():
    OFFSETS[_k] = _o
    _o += _w
#: Width of one row (all columns side by side).
ROW_WIDTH = _o
del _o, _k, _w


class Recorder:
    """Fixed-size column store for one run.

    All columns live side by side in one preallocated ``(n_rows, ROW_WIDTH)`` array
    (:attr:`buffer`), so the loop can write a whole row in one compiled call;
    :attr:`data` holds the named column views of it.

    Args:
        n_rows: Number of rows to preallocate (log samples).
    """

    def __init__(self, n_rows: int) -> None:
        self.n = 0
        self.capacity = n_rows
        self._set_buffer(np.full((n_rows, ROW_WIDTH), np.nan))

    def _set_buffer(self, buf: np.ndarray) -> None:
        self.buffer = buf
        self.data = {k: buf[:, OFFSETS[k] : OFFSETS[k] + w] for k, w in COLUMNS.items()}

    def row(self) -> int:
        """Index of the next row (grows the store if full); call :meth:`commit` after."""
        if self.n >= self.capacity:
            self.reserve(1)
        return self.n

    def reserve(self, n_more: int) -> None:
        """Make room for ``n_more`` rows after the :attr:`n` written.

        A full store grows by at least its size (amortised doubling).
        """
        short = self.n + n_more - self.capacity
        if short > 0:
            more = np.full((max(short, self.capacity, 1), ROW_WIDTH), np.nan)
            self._set_buffer(np.concatenate([self.buffer, more]))
            self.capacity = self.buffer.shape[0]

    def commit(self) -> None:
        """Finish the row returned by :meth:`row`."""
        self.n += 1

    def arrays(self) -> dict[str, np.ndarray]:
        """The recorded columns, trimmed to the rows written (1-wide columns flattened)."""
        # copies: the columns stay valid (and contiguous) whatever the run does next
        n = self.n
        return {k: (v[:n, 0] if v.shape[1] == 1 else v[:n]).copy() for k, v in self.data.items()}

    def save(self, path: str | Path) -> Path:
        """Write ``timeseries.npz`` (compressed) to ``path`` (a file or a folder)."""
        p = Path(path)
        if p.is_dir() or p.suffix == "":
            p.mkdir(parents=True, exist_ok=True)
            p = p / "timeseries.npz"
        np.savez_compressed(p, **self.arrays())  # type: ignore[arg-type]
        return p


def load_timeseries(path: str | Path) -> dict[str, np.ndarray]:
    """Read a ``timeseries.npz`` (file or run folder) back into columns."""
    p = Path(path)
    if p.is_dir():
        p = p / "timeseries.npz"
    with np.load(p) as z:
        return {k: z[k] for k in z.files}
