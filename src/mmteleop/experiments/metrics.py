"""Metrics of one run, computed from its recorded time series (docs/metrics.md).

Every function here is pure: arrays in (the columns of
:data:`mmteleop.runtime.recorder.COLUMNS`, time in seconds, positions in metres, force in
newtons), numbers out. :func:`compute_metrics` gathers them into one JSON-ready dict,
which :mod:`mmteleop.experiments.report_data` writes as ``metrics.json``.

The quantities follow the properties the thesis tests in section 7.2: output
synchronization (RMSE, lag), stability (overshoot, settling, the verdict), smooth
transition (jumps across base-mode switches), informative feedback (force ripple, the
"high frequency, low amplitude variance" of cases 3 and 6) and high manipulability
(P_a (4.8) against the thresholds delta_l / delta_h of section 6.3.2).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import fft as sp_fft
from scipy import signal

from mmteleop.configtools import require
from mmteleop.errors import InvalidInputError
from mmteleop.experiments.verdict import (
    LoopModel,
    Verdict,
    agreement,
    linear_prediction,
    stability_verdict,
)

__all__ = ["LoopModel", "MetricsConfig", "Verdict", "compute_metrics", "stability_verdict"]

AXES = ("x", "y", "z")

#: Thesis thresholds of the base-motion rule (section 6.3.2); used when the run's
#: configuration has no ``[slave] delta_l`` / ``delta_h``.
THESIS_DELTA_L = 0.036
THESIS_DELTA_H = 0.042


@dataclass(frozen=True)
class MetricsConfig:
    """Options of the metrics; defaults documented in docs/metrics.md.

    Attributes:
        input_stop: Time [s] the predefined input stops changing (12 s for the thesis
            inputs of section 7.3).
        delta_l: P_a threshold below which the base is released (6.3.2).
        delta_h: P_a threshold above which the base is fixed again (6.3.2).
        ripple_cutoff: Corner [Hz] of the high-pass filter of the force-ripple index.
        max_lag: Largest lag [s] searched by the cross-correlation.
        settle_fraction: Settling band as a fraction of the largest error after the
            input stop.
        settle_abs: Smallest settling band [m]; also the error below which a run counts
            as at rest.
        ss_window: Length [s] of the final window of the steady-state error.
        switch_window: Window [s] on each side of a base-mode switch for the jumps.
        envelope_window: The verdict needs at least twice this [s] of data after the
            input stops.
        growth_tol: Rate [1/s] of the error's motion amplitude over the rest tail above
            which it is said to grow (below minus it, to decay).
        converged_fraction: Motion amplitude in the last third of the rest tail, as a
            fraction of the largest third's, below which a run has converged.
        blowup_factor: Error larger than this many times the largest desired change
            (or 1 cm, whichever is larger) counts as divergence.
    """

    input_stop: float = 12.0
    delta_l: float = THESIS_DELTA_L
    delta_h: float = THESIS_DELTA_H
    ripple_cutoff: float = 2.0
    max_lag: float = 5.0
    settle_fraction: float = 0.02
    settle_abs: float = 0.001
    ss_window: float = 1.0
    switch_window: float = 0.05
    envelope_window: float = 1.0
    growth_tol: float = 0.05
    converged_fraction: float = 0.1
    blowup_factor: float = 10.0

    def validate(self) -> None:
        """Refuse negative times and thresholds out of order."""
        require(self.input_stop >= 0, "input_stop", f"must be >= 0 s, got {self.input_stop}")
        require(self.delta_l > 0, "delta_l", f"must be > 0, got {self.delta_l}")
        require(
            self.delta_h > self.delta_l,
            "delta_h",
            f"must exceed delta_l = {self.delta_l}, got {self.delta_h}",
        )
        for name in (
            "ripple_cutoff",
            "max_lag",
            "settle_abs",
            "ss_window",
            "switch_window",
            "envelope_window",
        ):
            v = getattr(self, name)
            require(v > 0, name, f"must be > 0, got {v}")
        require(
            0 < self.settle_fraction < 1,
            "settle_fraction",
            f"must be in (0, 1), got {self.settle_fraction}",
        )
        require(
            0 < self.converged_fraction < 1,
            "converged_fraction",
            f"must be in (0, 1), got {self.converged_fraction}",
        )
        require(self.blowup_factor > 1, "blowup_factor", f"must be > 1, got {self.blowup_factor}")


# --- input checks and resampling -------------------------------------------------------


def _as_time(t: np.ndarray) -> np.ndarray:
    t = np.asarray(t, dtype=float).reshape(-1)
    if t.size < 2 or not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise InvalidInputError("t", "at least 2 finite, strictly increasing times [s]", f"{t.size} samples")
    return t


def _as_columns(x: np.ndarray, n: int, name: str, width: int | None = None) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2 or a.shape[0] != n or (width is not None and a.shape[1] != width):
        want = f"shape ({n}, {width})" if width else f"{n} rows"
        raise InvalidInputError(name, want, f"shape {np.shape(x)}")
    return a


def sample_period(t: np.ndarray) -> float:
    """Median sample period [s] of ``t``."""
    return float(np.median(np.diff(_as_time(t))))


def _durations(t: np.ndarray) -> np.ndarray:
    """Time [s] each sample stands for: the step to the next one (the last: none).

    So a condition true throughout sums to exactly ``t[-1] - t[0]``.
    """
    return np.append(np.diff(t), 0.0)


def _uniform(t: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Rows with all columns finite, on a uniform grid (linear interpolation over gaps).

    FFT-based metrics (lag, ripple) need a uniform, gap-free signal; NaN rows (before the
    first feedback, say) are dropped and the rest interpolated onto the median period.
    """
    ok = np.all(np.isfinite(x), axis=1)
    if ok.sum() < 2:
        return t[:0], x[:0], float("nan")
    tt, xx = t[ok], x[ok]
    dt = float(np.median(np.diff(tt)))
    if np.allclose(np.diff(tt), dt, rtol=1e-3, atol=0):
        return tt, xx, dt
    grid = np.arange(tt[0], tt[-1] + 0.5 * dt, dt)
    return grid, np.column_stack([np.interp(grid, tt, xx[:, j]) for j in range(x.shape[1])]), dt


def _f(x: float | np.floating[Any] | None) -> float | None:
    """Return a JSON-safe float: None for NaN/inf/None."""
    if x is None:
        return None
    v = float(x)
    return v if math.isfinite(v) else None


# --- tracking ---------------------------------------------------------------------------


def rmse(desired: np.ndarray, measured: np.ndarray) -> np.ndarray:
    """Per-axis RMS of ``desired - measured`` over rows where both are finite.

    Args:
        desired: (n, 3) desired change k1 p~*_e [m], ee frame (4.13).
        measured: (n, 3) measured change p~_e [m], ee frame.

    Returns:
        (3,) RMSE [m]; NaN if no row is finite.
    """
    d = np.asarray(desired, dtype=float)
    m = _as_columns(measured, d.shape[0], "measured", d.shape[1] if d.ndim == 2 else None)
    d = _as_columns(d, d.shape[0], "desired")
    ok = np.all(np.isfinite(d), axis=1) & np.all(np.isfinite(m), axis=1)
    if not ok.any():
        return np.full(d.shape[1], np.nan)
    return np.sqrt(np.mean((d[ok] - m[ok]) ** 2, axis=0))


def lag(
    t: np.ndarray, desired: np.ndarray, measured: np.ndarray, max_lag: float = 5.0
) -> tuple[np.ndarray, float]:
    """Delay [s] of ``measured`` behind ``desired``: the peak of their cross-correlation.

    ``r_j(tau) = sum_t d_j(t) m_j(t + tau)`` over |tau| <= max_lag, refined by a parabola
    through the peak and its neighbours. The signals are *changes* from t0 (zero at the
    start), so they are not mean-removed. The combined lag maximises ``sum_j r_j``.

    Args:
        t: (n,) time [s].
        desired: (n, k) desired signal.
        measured: (n, k) measured signal.
        max_lag: Largest |tau| searched [s].

    Returns:
        Per-axis lag (k,) [s] (NaN for an axis whose desired signal is identically zero)
        and the combined lag [s]. Positive: measured behind desired.
    """
    t = _as_time(t)
    d = _as_columns(desired, t.size, "desired")
    m = _as_columns(measured, t.size, "measured", d.shape[1])
    tt, both, dt = _uniform(t, np.hstack([d, m]))
    k = d.shape[1]
    if tt.size < 3:
        return np.full(k, np.nan), float("nan")
    d, m = both[:, :k], both[:, k:]
    n = tt.size
    most = min(int(round(max_lag / dt)), n - 1)  # [samples]
    lags = np.arange(-most, most + 1)
    # r_j(tau) for every axis at once: one transform per signal, zero-padded to a fast
    # length >= 2n - 1 so the circular correlation is the linear one; only |tau| <=
    # max_lag is read back (what scipy.signal.correlate gives, for a third of the work)
    nfft = sp_fft.next_fast_len(2 * n - 1, real=True)
    c = sp_fft.irfft(sp_fft.rfft(m, nfft, axis=0) * np.conj(sp_fft.rfft(d, nfft, axis=0)), nfft, axis=0)
    r_all = c[lags % nfft]
    out = np.full(k, np.nan)
    total = np.zeros(lags.size)
    for j in range(k):
        r = r_all[:, j]
        total += r
        if np.max(np.abs(d[:, j])) > 1e-9:
            out[j] = _peak(r, lags) * dt
    return out, _peak(total, lags) * dt if np.any(total != 0) else float("nan")


def _peak(r: np.ndarray, lags: np.ndarray) -> float:
    """Lag (in samples, fractional) of the maximum of ``r``, by parabolic refinement."""
    i = int(np.argmax(r))
    if 0 < i < r.size - 1:
        a, b, c = r[i - 1], r[i], r[i + 1]
        den = a - 2 * b + c
        if den < 0:
            return float(lags[i]) + 0.5 * (a - c) / den
    return float(lags[i])


def steady_state_error(t: np.ndarray, error: np.ndarray, window: float) -> np.ndarray:
    """Mean error over the last ``window`` seconds of the run, per axis [m]."""
    t = _as_time(t)
    e = _as_columns(error, t.size, "error")
    sel = (t >= t[-1] - window) & np.all(np.isfinite(e), axis=1)
    if not sel.any():
        return np.full(e.shape[1], np.nan)
    return e[sel].mean(axis=0)


def overshoot_after_stop(
    t: np.ndarray, desired: np.ndarray, measured: np.ndarray, t_stop: float, tol: float
) -> tuple[np.ndarray, np.ndarray]:
    """How far the measured change runs past its final target after the input stops.

    Per axis, with the target ``d_f = d(t_end)`` and the approach ``s = d_f - m(t_stop)``:
    ``overshoot = max(0, max_{t >= t_stop} sign(s) (m(t) - d_f))``. When ``|s| <= tol``
    the target was already reached and any excursion ``max |m - d_f|`` counts.

    Returns:
        Overshoot (3,) [m] and relative overshoot ``overshoot / |s|`` (NaN where
        ``|s| <= tol``).
    """
    t = _as_time(t)
    d = _as_columns(desired, t.size, "desired")
    m = _as_columns(measured, t.size, "measured", d.shape[1])
    sel = (t >= t_stop) & np.all(np.isfinite(m), axis=1) & np.all(np.isfinite(d), axis=1)
    k = d.shape[1]
    if sel.sum() < 2:
        return np.full(k, np.nan), np.full(k, np.nan)
    d_f = d[sel][-1]
    m_s = m[sel]
    s = d_f - m_s[0]
    os = np.empty(k)
    rel = np.full(k, np.nan)
    for j in range(k):
        if abs(s[j]) > tol:
            os[j] = max(0.0, float(np.max(np.sign(s[j]) * (m_s[:, j] - d_f[j]))))
            rel[j] = os[j] / abs(s[j])
        else:
            os[j] = float(np.max(np.abs(m_s[:, j] - d_f[j])))
    return os, rel


def peak_overshoot(desired: np.ndarray, measured: np.ndarray) -> np.ndarray:
    """How far the measured change exceeds the range of the desired one, per axis [m].

    ``max(0, max m - max d, min d - min m)`` over the run: the thesis' "overshoot" seen
    in Figs. 7.4-7.8, where the end-effector swings past the desired extremes.
    """
    d = _as_columns(desired, np.shape(desired)[0], "desired")
    m = _as_columns(measured, d.shape[0], "measured", d.shape[1])
    above = np.nanmax(m, axis=0) - np.nanmax(d, axis=0)
    below = np.nanmin(d, axis=0) - np.nanmin(m, axis=0)
    return np.maximum(0.0, np.maximum(above, below))


def settling_time(
    t: np.ndarray,
    error: np.ndarray,
    t_stop: float,
    fraction: float,
    abs_tol: float,
    hold: float = 0.0,
) -> float:
    """Time [s] after ``t_stop`` from which ``|error|`` stays inside its band.

    The band is ``max(fraction * max_{t >= t_stop} |e|, abs_tol)``. For a first-order
    decay ``e = A exp(-(t - t_stop)/tau)`` and ``fraction * A > abs_tol`` this is
    ``tau ln(1 / fraction)``, between samples refined by linear interpolation.

    Args:
        t: (n,) time [s].
        error: (n,) or (n, k) error; for k > 1 its Euclidean norm is used.
        t_stop: Start of the settling interval [s].
        fraction: Band as a fraction of the peak error after ``t_stop``.
        abs_tol: Smallest band [m].
        hold: The error must stay inside the band for at least this long [s] before
            the end of the run (an oscillation that happens to cross zero at the last
            sample has not settled).

    Returns:
        Settling time [s] since ``t_stop``; NaN if the error does not stay inside the
        band for ``hold`` seconds at the end (not settled) or there are no finite
        samples after ``t_stop``.
    """
    t = _as_time(t)
    e = _as_columns(error, t.size, "error")
    mag = np.linalg.norm(e, axis=1)
    sel = (t >= t_stop) & np.isfinite(mag)
    if sel.sum() < 2:
        return float("nan")
    ts, ms = t[sel], mag[sel]
    band = max(fraction * float(ms.max()), abs_tol)
    outside = np.nonzero(ms > band)[0]
    if outside.size == 0:
        return 0.0
    i = int(outside[-1])
    if i == ms.size - 1 or ts[-1] - ts[i + 1] < hold:
        return float("nan")
    # Crossing between samples i (outside) and i + 1 (inside).
    frac = (ms[i] - band) / (ms[i] - ms[i + 1])
    return float(ts[i] + frac * (ts[i + 1] - ts[i]) - t_stop)


# --- force ------------------------------------------------------------------------------


def ripple_index(t: np.ndarray, force: np.ndarray, cutoff: float = 2.0) -> tuple[np.ndarray, float]:
    """RMS of the force above ``cutoff`` Hz, per axis and combined [N].

    The force is high-passed by a 4th-order Butterworth filter run forward and backward
    (zero phase, ``scipy.signal.sosfiltfilt``); the index is the RMS of what remains.
    A sinusoidal ripple of amplitude A well above the cutoff gives A / sqrt(2).

    Returns:
        Per-axis index (k,) [N] and the combined ``sqrt(sum_j rms_j^2)`` [N]; NaN when
        the sampling rate is below 2.5 x cutoff or fewer than 30 samples are finite.
    """
    t = _as_time(t)
    f = _as_columns(force, t.size, "force")
    tt, ff, dt = _uniform(t, f)
    k = f.shape[1]
    if tt.size < 30 or 1.0 / dt < 2.5 * cutoff:
        return np.full(k, np.nan), float("nan")
    sos = signal.butter(4, cutoff, btype="highpass", fs=1.0 / dt, output="sos")
    hp = signal.sosfiltfilt(sos, ff, axis=0)
    per = np.sqrt(np.mean(hp**2, axis=0))
    return per, float(np.sqrt(np.sum(per**2)))


# --- base mode and manipulability -------------------------------------------------------


def switch_jumps(
    t: np.ndarray,
    base_moving: np.ndarray,
    ee_pos: np.ndarray,
    force: np.ndarray,
    window: float,
) -> list[dict[str, Any]]:
    """Jumps of end-effector velocity and force across each base-mode switch.

    At a switch at ``t_k`` (first sample of the new mode) the mean velocities over the
    windows before and after are ``v_- = (p(t_k) - p(t_k - w)) / w`` and
    ``v_+ = (p(t_k + w) - p(t_k)) / w`` (p interpolated linearly); the jump is
    ``|v_+ - v_-|``. The force jump is ``|mean F over [t_k, t_k + w) - mean F over
    [t_k - w, t_k)|``. Switches closer than ``w`` to either end are skipped.

    Args:
        t: (n,) time [s].
        base_moving: (n,) base mode, 1 while the base moves.
        ee_pos: (n, 3) end-effector position [m], world frame.
        force: (n, 3) force to the device [N], joystick frame.
        window: Window length w [s].

    Returns:
        One dict per switch: ``t`` [s], ``to`` ("moving"/"fixed"), ``velocity_jump``
        [m/s], ``force_jump`` [N].
    """
    t = _as_time(t)
    b = np.asarray(base_moving, dtype=float).reshape(-1)
    p = _as_columns(ee_pos, t.size, "ee_pos", 3)
    f = _as_columns(force, t.size, "force")
    if b.size != t.size:
        raise InvalidInputError("base_moving", f"{t.size} samples", f"{b.size}")
    ok = np.isfinite(b)
    mode = np.where(ok, b > 0.5, False)
    idx = np.nonzero(ok[1:] & ok[:-1] & (mode[1:] != mode[:-1]))[0] + 1
    pok = np.all(np.isfinite(p), axis=1)
    out: list[dict[str, Any]] = []
    for i in idx:
        tk = t[i]
        if tk - window < t[0] or tk + window > t[-1]:
            continue

        def pos(tq: float) -> np.ndarray:
            return np.array([np.interp(tq, t[pok], p[pok, j]) for j in range(3)])

        v_minus = (pos(tk) - pos(tk - window)) / window
        v_plus = (pos(tk + window) - pos(tk)) / window
        before = (t >= tk - window) & (t < tk)
        after = (t >= tk) & (t < tk + window)
        df = np.nanmean(f[after], axis=0) - np.nanmean(f[before], axis=0)
        out.append(
            {
                "t": float(tk),
                "to": "moving" if mode[i] else "fixed",
                "velocity_jump": _f(np.linalg.norm(v_plus - v_minus)),
                "force_jump": _f(np.linalg.norm(df)),
            }
        )
    return out


def time_where(t: np.ndarray, condition: np.ndarray) -> float:
    """Total time [s] where ``condition`` holds (each sample counts until the next)."""
    t = _as_time(t)
    c = np.asarray(condition, dtype=bool).reshape(-1)
    return float(np.sum(_durations(t)[c]))


def manipulability_stats(t: np.ndarray, p_a: np.ndarray, delta_l: float, delta_h: float) -> dict[str, Any]:
    """Minimum of P_a (4.8), when it occurs, and the time spent below each threshold."""
    t = _as_time(t)
    p = np.asarray(p_a, dtype=float).reshape(-1)
    ok = np.isfinite(p)
    if not ok.any():
        return {
            "min": None,
            "t_min": None,
            "final": None,
            "time_below_delta_l": None,
            "time_below_delta_h": None,
        }
    i = int(np.nanargmin(np.where(ok, p, np.inf)))
    return {
        "min": _f(p[i]),
        "t_min": _f(t[i]),
        "final": _f(p[ok][-1]),
        "time_below_delta_l": time_where(t, ok & (p < delta_l)),
        "time_below_delta_h": time_where(t, ok & (p < delta_h)),
    }


# --- everything together ----------------------------------------------------------------


def _axes(v: np.ndarray) -> dict[str, float | None]:
    return {a: _f(x) for a, x in zip(AXES, v, strict=True)}


def compute_metrics(
    data: Mapping[str, np.ndarray], config: MetricsConfig | None = None, loop: LoopModel | None = None
) -> dict[str, Any]:
    """All metrics of a run, as a JSON-ready dict (the content of ``metrics.json``).

    Args:
        data: The recorded columns (:func:`mmteleop.runtime.recorder.load_timeseries`).
        config: Options; defaults when None.
        loop: The run's gains and round-trip delay; with it ``stability.linear`` holds the
            delayed-integrator prediction and ``stability.agrees`` whether the signal's
            verdict agrees (docs/metrics.md, "Stability verdict").

    Returns:
        Nested dict of floats (None where undefined); per-axis values under x, y, z.

    Raises:
        InvalidInputError: A required column is missing or has the wrong shape.
    """
    cfg = config or MetricsConfig()
    for name in ("t", "desired_change", "measured_change"):
        if name not in data:
            raise InvalidInputError("data", f"a column '{name}'", f"columns {sorted(data)}")
    t = _as_time(data["t"])
    n = t.size
    d = _as_columns(data["desired_change"], n, "desired_change", 3)
    m = _as_columns(data["measured_change"], n, "measured_change", 3)
    e = d - m
    nan3 = np.full((n, 3), np.nan)
    force = _as_columns(data.get("force", nan3), n, "force", 3)
    ee_pos = _as_columns(data.get("ee_pos", nan3), n, "ee_pos", 3)
    base = np.asarray(data.get("base_moving", np.full(n, np.nan)), dtype=float).reshape(-1)
    p_a = np.asarray(data.get("manipulability", np.full(n, np.nan)), dtype=float).reshape(-1)

    lag_axes, lag_all = lag(t, d, m, cfg.max_lag)
    lag_true = _lag_true(t, d, data.get("true_change"), cfg.max_lag)
    os_stop, os_rel = overshoot_after_stop(t, d, m, cfg.input_stop, cfg.settle_abs)
    ripple_axes, ripple_all = ripple_index(t, force, cfg.ripple_cutoff)
    hold = 0.5 * cfg.ss_window
    settle_axes = [
        settling_time(t, e[:, j], cfg.input_stop, cfg.settle_fraction, cfg.settle_abs, hold) for j in range(3)
    ]
    jumps = switch_jumps(t, base, ee_pos, force, cfg.switch_window)
    watched: dict[str, np.ndarray] = {k: data[k] for k in ("q", "ee_pos", "force") if k in data}
    verdict = stability_verdict(t, e, d, cfg.input_stop, cfg, watched)
    moving = np.isfinite(base) & (base > 0.5)
    return {
        "duration": float(t[-1] - t[0]),
        "sample_period": sample_period(t),
        "input_stop": cfg.input_stop,
        "rmse": {**_axes(rmse(d, m)), "norm": _f(np.sqrt(np.nanmean(np.sum(e**2, axis=1))))},
        "steady_state_error": {
            **_axes(steady_state_error(t, e, cfg.ss_window)),
            "norm": _f(np.linalg.norm(steady_state_error(t, e, cfg.ss_window))),
        },
        "overshoot_after_stop": _axes(os_stop),
        "overshoot_after_stop_relative": _axes(os_rel),
        "peak_overshoot": _axes(peak_overshoot(d, m)),
        "lag": {**_axes(lag_axes), "combined": _f(lag_all)},
        "lag_true": lag_true,
        "settling_time": {
            **_axes(np.array(settle_axes)),
            "norm": _f(settling_time(t, e, cfg.input_stop, cfg.settle_fraction, cfg.settle_abs, hold)),
        },
        "force_ripple": {
            **_axes(ripple_axes),
            "combined": _f(ripple_all),
            "cutoff_hz": cfg.ripple_cutoff,
        },
        "base_switches": {
            "count": len(jumps),
            "max_velocity_jump": _f(max((j["velocity_jump"] or 0.0 for j in jumps), default=None)),
            "max_force_jump": _f(max((j["force_jump"] or 0.0 for j in jumps), default=None)),
            "switches": jumps,
        },
        "base_moving_time": time_where(t, moving),
        "manipulability": {
            **manipulability_stats(t, p_a, cfg.delta_l, cfg.delta_h),
            "delta_l": cfg.delta_l,
            "delta_h": cfg.delta_h,
        },
        "stability": _stability(verdict, loop, data),
    }


def _lag_true(
    t: np.ndarray, d: np.ndarray, true_change: np.ndarray | None, max_lag: float
) -> dict[str, Any] | None:
    """``lag_true``: the lag of the robot's true change behind the desired one.

    None without the column ``true_change`` (a live run, a run saved before it existed).
    """
    if true_change is None:
        return None
    x = _as_columns(true_change, t.size, "true_change", 3)
    if not np.isfinite(x).any():
        return None
    axes, combined = lag(t, d, x, max_lag)
    return {**_axes(axes), "combined": _f(combined)}


def _stability(verdict: Verdict, loop: LoopModel | None, data: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """The ``stability`` entry: the signal's verdict, and beside it the linear prediction."""
    out: dict[str, Any] = {
        "stable": verdict.stable,
        "label": verdict.label,
        "reason": verdict.reason,
        "mode": verdict.mode,
        "period": _f(verdict.period),
        "rate": _f(verdict.rate),
        "amplitude": _f(verdict.amplitude),
    }
    ages = [np.asarray(data[k], dtype=float).reshape(-1) for k in ("fwd_age", "bwd_age") if k in data]
    if len(ages) == 2:
        both = ages[0] + ages[1]
        # the mean age of what the loop actually used (NaN before the first delivery)
        out["measured_round_trip"] = _f(np.nanmean(both)) if np.isfinite(both).any() else None
    if loop is not None:
        loop.validate()
        pred = linear_prediction(loop)
        agrees, sentence = agreement(verdict, pred)
        pred = {k: (_f(v) if isinstance(v, float) else v) for k, v in pred.items()}
        out["linear"] = pred
        out["agrees"] = agrees
        out["reason"] = f"{verdict.reason}; {sentence}"
    return out
