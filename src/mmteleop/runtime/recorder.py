"""The time series of a run: preallocated columns, written once per log period.

Every signal of the loop is a named column of fixed width; :meth:`Recorder.save` writes
them as one ``timeseries.npz``, which is what metrics, figures and the MCAP log are
computed from (DESIGN.md, "Data": logs first, figures from logs). The loop writes a row
with :func:`log_row`, the one logging rule (``quat_into`` is
:func:`mmteleop.model.layout.quat_wxyz`: Shepperd's method, normalised).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from pathlib import Path

import numpy as np
from numba import njit

from mmteleop.control import passivity as PV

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
    "pred_ee_now": 3,  # predicted true ee position now, world [m] (control/predictor.py)
    "pred_ee_arrival": 3,  # predicted ee position when the current command arrives
    # passivity layer (docs/delay.md), per channel (linear, angular) [J]: master IN, OUT,
    # slave IN, OUT; then the power [W] its dampers dissipate at the master, the slave;
    # then what each side has received of the other's IN (RECV [J]): master's, slave's
    "tdpa_energy": 8,
    "tdpa_power": 2,
    "tdpa_recv": 4,
    # the measured change of (4.13) on the TRUE ee pose (no feedback delay), ee frame [m]
    # (runtime/tick.py _log_true_change; docs/metrics.md lag_true)
    "true_change": 3,
}
#: Columns of a part a run may leave out (all NaN: not in :meth:`Recorder.arrays`).
OPTIONAL = ("tdpa_energy", "tdpa_power", "tdpa_recv", "true_change")


#: Column name -> first index in a row of :attr:`Recorder.buffer`.
OFFSETS: dict[str, int] = {}
_o = 0
for _k, _w in COLUMNS.items():
    OFFSETS[_k] = _o
    _o += _w
#: Width of one row (all columns side by side).
ROW_WIDTH = _o
del _o, _k, _w


# error_model="numpy": like the numpy original, a garbage rotation gives nan, not an error
@njit(cache=True, error_model="numpy")
def quat_into(m, out, o):  # type: ignore[no-untyped-def]
    """Write the unit quaternion (w, x, y, z) of the rotation ``m[:3, :3]`` to ``out[o:o+4]``."""
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x, y, z = (
            0.25 * s,
            (m[2, 1] - m[1, 2]) / s,
            (m[0, 2] - m[2, 0]) / s,
            (m[1, 0] - m[0, 1]) / s,
        )
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        w, x, y, z = (
            (m[2, 1] - m[1, 2]) / s,
            0.25 * s,
            (m[0, 1] + m[1, 0]) / s,
            (m[0, 2] + m[2, 0]) / s,
        )
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        w, x, y, z = (
            (m[0, 2] - m[2, 0]) / s,
            (m[0, 1] + m[1, 0]) / s,
            0.25 * s,
            (m[1, 2] + m[2, 1]) / s,
        )
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        w, x, y, z = (
            (m[1, 0] - m[0, 1]) / s,
            (m[0, 2] + m[2, 0]) / s,
            (m[1, 2] + m[2, 1]) / s,
            0.25 * s,
        )
    n = math.sqrt(w * w + x * x + y * y + z * z)
    out[o] = w / n
    out[o + 1] = x / n
    out[o + 2] = y / n
    out[o + 3] = z / n


# Order of the offsets array ``off`` given to log_row (column names of the recorder).
LOG_ORDER = (
    "t", "q", "u_cmd", "u_meas", "twist_master", "twist_slave", "force", "desired_change",
    "measured_change", "error", "ee_pos", "ee_quat", "pen_pos", "pen_quat", "clutch",
    "base_moving", "manipulability", "fwd_age", "bwd_age", "watchdog", "master_hold",
    "active_limits", "tdpa_energy", "tdpa_power", "tdpa_recv",
)  # fmt: skip


@njit(cache=True, error_model="numpy", inline="always")
def _put(r, o, x, n):  # type: ignore[no-untyped-def]
    for k in range(n):
        r[o + k] = x[k]


@njit(cache=True, error_model="numpy", inline="always")
def log_row(  # type: ignore[no-untyped-def]
    buf, i, off, t, q, u_cmd, u_meas, tw_slave, T_ee,
    has_master, tw_m, force, desired, measured, error, clutch, master_hold,
    has_pen, pen_p, pen_R,
    has_cmd, base_moving, manipulability, active_limits,
    fwd_age, bwd_age, watchdog, px_m, px_s,
):  # fmt: skip
    """Fill row ``i`` of the recorder's ``buf``.

    ``off[k]`` is the first index of column ``LOG_ORDER[k]``. The columns of a part that
    has not run yet keep their NaN.
    """
    r = buf[i]
    r[off[0]] = t
    _put(r, off[1], q, 10)
    _put(r, off[2], u_cmd, 9)
    _put(r, off[3], u_meas, 9)
    _put(r, off[5], tw_slave, 6)
    if has_master:
        _put(r, off[4], tw_m, 6)
        _put(r, off[6], force, 3)
        _put(r, off[7], desired, 3)
        _put(r, off[8], measured, 3)
        _put(r, off[9], error, 3)
        r[off[14]] = 1.0 if clutch else 0.0
        r[off[20]] = 1.0 if master_hold else 0.0
    if has_pen:
        _put(r, off[12], pen_p, 3)
        quat_into(pen_R, r, off[13])
    for k in range(3):
        r[off[10] + k] = T_ee[k, 3]
    quat_into(T_ee, r, off[11])
    if has_cmd:
        r[off[15]] = 1.0 if base_moving else 0.0
        r[off[16]] = manipulability
        r[off[21]] = active_limits
    r[off[17]] = fwd_age
    r[off[18]] = bwd_age
    r[off[19]] = 1.0 if watchdog else 0.0
    if px_m[PV.X_MODE] != PV.OFF:
        for k, X in enumerate((px_m, px_s)):
            _put(r, off[22] + 4 * k, X[PV.X_IN : PV.X_OUT + 2], 4)
            r[off[23] + k] = X[PV.X_PDISS]
            _put(r, off[24] + 2 * k, X[PV.X_RECV : PV.X_RECV + 2], 2)


#: The offsets array of :func:`log_row`.
LOG_OFFSETS = np.array([OFFSETS[k] for k in LOG_ORDER], dtype=np.int64)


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
        return dict(self.columns())

    def columns(self) -> Mapping[str, np.ndarray]:
        """:meth:`arrays` copied lazily: each column is copied when first read.

        For a caller that reads a few columns and drops the run (a sweep's metrics read
        11 of 28); the columns are copies, like :meth:`arrays`', once read. The recorder
        must not be written to while it is in use.
        """
        n = self.n
        views = {k: (v[:n, 0] if v.shape[1] == 1 else v[:n]) for k, v in self.data.items()}
        for k in OPTIONAL:
            if np.isnan(views[k]).all():
                del views[k]
        return _CopyOnRead(views)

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


class _CopyOnRead(Mapping[str, np.ndarray]):
    """Read-only columns, each a contiguous copy of its view made at its first read."""

    def __init__(self, views: dict[str, np.ndarray]) -> None:
        self._views = views
        self._copies: dict[str, np.ndarray] = {}

    def __getitem__(self, key: str) -> np.ndarray:
        a = self._copies.get(key)
        if a is None:
            a = self._copies[key] = self._views[key].copy()
        return a

    def __iter__(self) -> Iterator[str]:
        return iter(self._views)

    def __len__(self) -> int:
        return len(self._views)
