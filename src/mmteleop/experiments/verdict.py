"""Stability verdict of a run: what the error signal shows, beside the linear prediction.

docs/metrics.md, "Stability verdict", states the rules and the calibration set. Two
independent routes:

- **Signal** (:func:`stability_verdict`): after the input stops, does the error come to
  rest, decay, grow, or keep oscillating (a limit cycle once the slave's limits
  saturate)? The rest tail is split into thirds; the motion amplitude of each third
  (half the peak-to-peak, per axis, as a norm) says whether the error still moves at the
  end and at what rate it grows or decays; zero crossings give the oscillation period.
- **Theory** (:func:`linear_prediction`): the master's position loop (4.13) through a
  round-trip delay T is, linearised on one axis, the delayed integrator
  ``x' = -k3 x(t - T)`` (docs/master.md), stable iff ``k3 T < pi/2``. Its dominant root
  ``s T = W_0(-k3 T)`` (Lambert W) gives the predicted decay or growth rate and period;
  the open loop ``L(s) = k3 exp(-s T) / s`` gives the gain margin ``pi / (2 k3 T)`` and
  the phase margin ``pi/2 - k3 T``.

The verdict carries both and says when they disagree (the full robot's saturations and
lag put its boundary below pi/2: docs/metrics.md has the measured figures).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.special import lambertw

from mmteleop.errors import ConfigError, InvalidInputError

if TYPE_CHECKING:
    from mmteleop.experiments.metrics import MetricsConfig


#: Largest measured change [m] that still counts as none at all: the feedback never showed motion.
NO_MOTION = 1e-9


@dataclass(frozen=True)
class Verdict:
    """Stability verdict of a run (docs/metrics.md, "Stability verdict").

    Attributes:
        stable: True, False, or None when the data cannot tell.
        label: ``"stable, converging"``, ``"stable, at rest"``, ``"marginal"``,
            ``"unstable"``, ``"no response"`` or ``"undetermined"``.
        reason: One sentence with the numbers behind the label (growth rate, or the
            oscillation's period and amplitude).
        mode: What the signal shows: ``"at rest"``, ``"converging"``, ``"diverged"``,
            ``"growing"``, ``"limit cycle"`` (a sustained oscillation), ``"drift"``,
            ``"no response"`` or ``"undetermined"``.
        period: Oscillation period [s] seen after the input stops (None: no oscillation).
        rate: Growth (> 0) or decay (< 0) rate [1/s] of the motion amplitude over the
            rest tail (None where not measured).
        amplitude: Motion amplitude [m] over the last third of the rest tail.
    """

    stable: bool | None
    label: str
    reason: str
    mode: str = "undetermined"
    period: float | None = None
    rate: float | None = None
    amplitude: float | None = None


@dataclass(frozen=True)
class LoopModel:
    """What the linear prediction needs of a run's loop (from its configuration).

    Attributes:
        k3: Position gain [1/s] of the master law (4.13).
        k4: Orientation gain [1/s] of (4.14) (its own delayed integrator).
        round_trip: Mean round-trip delay T [s] around the loop (forward + feedback).
        round_trip_max: Largest round-trip delay [s] (with the whole jitter).
    """

    k3: float
    k4: float
    round_trip: float
    round_trip_max: float

    def validate(self) -> None:
        """Refuse negative gains or delays, or a max below the mean."""
        for name in ("k3", "k4", "round_trip"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise InvalidInputError(name, "a finite number >= 0", repr(v))
        if not (math.isfinite(self.round_trip_max) and self.round_trip_max >= self.round_trip):
            raise InvalidInputError(
                "round_trip_max", f"a number >= round_trip = {self.round_trip}", repr(self.round_trip_max)
            )


def loop_from_config(cfg: Mapping[str, Any]) -> LoopModel | None:
    """The :class:`LoopModel` of a run's ``config.toml`` tables (None without ``[master] k3``).

    The round trip: each delayed direction adds its channel's ``delay + jitter / 2``
    (the mean of the thesis look-up's ``U(delay, delay + jitter)``) to the mean and
    ``delay + jitter`` to the max. ``[link] mode = "feedback"`` (thesis) delays the
    feedback only, ``"both"`` both directions (docs/master.md, "Delay lines").
    """
    from mmteleop.experiments.run_setup import run_setup, table

    if "k3" not in table(cfg, "master"):
        return None
    st = run_setup(cfg)
    try:
        delay, jitter = float(st["delay"]), float(st["jitter"])
        k3, k4 = float(st["k3"]), float(st["k4"])
    except (TypeError, ValueError) as exc:
        msg = f"k3, k4, link.channel.delay and jitter must be numbers: {exc}"
        raise ConfigError("master.k3", msg) from None
    n = 2 if st["delay_mode"] == "both" else 1
    model = LoopModel(
        k3=k3, k4=k4, round_trip=n * (delay + 0.5 * jitter), round_trip_max=n * (delay + jitter)
    )
    model.validate()
    return model


def dominant_root(k: float, T: float) -> complex:
    """Rightmost root [1/s] of ``s + k exp(-s T) = 0`` (x' = -k x(t - T)).

    ``s T exp(s T) = -k T``, so ``s = W_0(-k T) / T`` with the principal branch of the
    Lambert W function; without delay ``s = -k``.
    """
    if T <= 0:
        return complex(-k, 0.0)
    kT = k * T
    if abs(kT - 1 / math.e) < 1e-12:  # the branch point: a double real root
        return complex(-1.0 / T, 0.0)
    return complex(lambertw(-kT, 0)) / T


def linear_prediction(loop: LoopModel) -> dict[str, Any]:
    """The delayed-integrator prediction for the position loop (and the orientation loop).

    For ``L(s) = k3 exp(-s T) / s``: gain crossover at ``w = k3``, phase margin
    ``90 deg - k3 T`` (in degrees), phase crossover at ``w = pi / (2 T)``, gain margin
    ``pi / (2 k3 T)``; delay margin ``pi / (2 k3) - T``.

    Returns:
        JSON-ready dict: ``k3T`` (mean T), ``k3T_max``, ``margin_pi_2`` (``pi/2 - k3 T``),
        ``predicted`` (``"stable"`` / ``"unstable"``, from the mean T; ``"borderline"``
        when the mean and the max delays fall either side), ``rate`` and ``period`` of
        the dominant root, ``gain_margin`` (factor; None without delay or gain),
        ``phase_margin_deg``, ``delay_margin`` [s], ``k4T`` and ``k4_predicted``.
    """
    k3, T = loop.k3, loop.round_trip
    kT, kT_max = k3 * T, k3 * loop.round_trip_max
    half_pi = math.pi / 2
    predicted = "stable" if kT < half_pi else "unstable"
    if (kT < half_pi) != (kT_max < half_pi):
        predicted = "borderline"
    s = dominant_root(k3, T)
    period = 2 * math.pi / s.imag if abs(s.imag) > 1e-12 else None
    return {
        "model": "x' = -k3 x(t - T)",
        "k3": k3,
        "round_trip": T,
        "round_trip_max": loop.round_trip_max,
        "k3T": kT,
        "k3T_max": kT_max,
        "margin_pi_2": half_pi - kT,
        "predicted": predicted,
        "rate": s.real,
        "period": period,
        "gain_margin": half_pi / kT if kT > 0 else None,
        "phase_margin_deg": math.degrees(half_pi - kT),
        "delay_margin": half_pi / k3 - T if k3 > 0 else None,
        "k4T": loop.k4 * T,
        "k4_predicted": "stable" if loop.k4 * T < half_pi else "unstable",
    }


# --- the signal -------------------------------------------------------------------------


def _motion(e: np.ndarray) -> float:
    """Half the peak-to-peak of each column, as a norm [m]: how far the error still moves."""
    return float(np.linalg.norm(np.ptp(e, axis=0))) / 2 if e.shape[0] else 0.0


#: Width [s] of the moving average before the crossings are counted: oscillations much
#: faster than 1 / SMOOTH_S are ripple (docs/metrics.md, force ripple above 2 Hz).
SMOOTH_S = 0.25


def _crossings(t: np.ndarray, x: np.ndarray) -> list[float]:
    """Times where ``x - mean(x)`` changes sign, with a hysteresis of 10 % of its half range.

    The hysteresis keeps noise near the mean from counting as crossings.
    """
    x = x - np.mean(x)
    h = 0.1 * np.ptp(x) / 2
    if h <= 0:
        return []
    # the samples outside the band, and where their side differs from the previous one's
    far = np.nonzero(np.abs(x) > h)[0]
    side = x[far] > 0
    return [float(v) for v in t[far[1:][side[1:] != side[:-1]]]]


def oscillation_period(t: np.ndarray, e: np.ndarray, min_half_periods: int = 2) -> tuple[float | None, int]:
    """Period [s] of the error's oscillation and how many half periods were seen.

    Each axis that moves at least a quarter as far as the one that moves most is
    looked at; the intervals between its mean crossings (:func:`_crossings`) are
    pooled over those axes, and the period is twice their median. A saturated delayed
    loop in 3-D swings irregularly, so the period is a typical value, not a constant.
    Fewer than ``min_half_periods`` intervals: (None, count), no oscillation seen.
    """
    if e.shape[0] < 3:
        return None, 0
    # A moving average over SMOOTH_S first: the thesis look-up's jitter ripple (section
    # 7.3.1, case 3) crosses the mean many times a second and is not the loop's swing.
    n = max(1, int(round(SMOOTH_S / float(np.median(np.diff(t))))))
    if n > 1 and e.shape[0] > 2 * n:
        kernel = np.ones(n) / n
        e = np.column_stack([np.convolve(e[:, j], kernel, mode="valid") for j in range(e.shape[1])])
        t = t[n // 2 : n // 2 + e.shape[0]]
    ranges = np.ptp(e, axis=0)
    intervals: list[float] = []
    for j in np.nonzero(ranges >= 0.25 * ranges.max())[0]:
        intervals += list(np.diff(_crossings(t, e[:, j])))
    if len(intervals) < min_half_periods:
        return None, len(intervals)
    return 2 * float(np.median(intervals)), len(intervals)


def stability_verdict(
    t: np.ndarray,
    error: np.ndarray,
    desired: np.ndarray,
    t_stop: float,
    config: MetricsConfig,
    watched: dict[str, np.ndarray] | None = None,
) -> Verdict:
    """Is the run stable? The rules of docs/metrics.md, "Stability verdict".

    In order: (1) a watched signal turning non-finite after it was finite, or the error
    exceeding ``blowup_factor`` times the largest desired change: unstable (diverged).
    (1b) A measured change that never leaves zero while the desired change goes beyond
    ``settle_abs``: no response (nothing to judge: the feedback of a moving robot never
    reached the master). (2) Less than ``2 envelope_window`` of data after the input stops: undetermined.
    (3) Error norm never above ``settle_abs`` after the stop: stable, at rest. (4) The
    rest tail in thirds, motion amplitudes ``a1, a2, a3``: ``a3 <= max(converged_fraction
    max(a_i), settle_abs / 2)``: stable (converging, or at rest with an offset when the
    final RMS stays above ``converged_fraction`` of the peak). (5) Growth rate
    ``lambda = ln(a3 / a1) / (2 L / 3)``: ``lambda > growth_tol``: unstable (growing).
    (6) ``a3 < a2 < a1``, ``a3 < a1 / 4`` and ``lambda < -growth_tol``: stable,
    converging (slowly).
    (7) An oscillation (at least 2 half periods): unstable, limit cycle. (8) Otherwise
    marginal (a drift that neither settles nor oscillates), stable = false.

    Args:
        t: (n,) time [s].
        error: (n, 3) desired - measured change [m].
        desired: (n, 3) desired change [m] (sets the divergence scale).
        t_stop: Time the input stops [s].
        config: Thresholds (:class:`~mmteleop.experiments.metrics.MetricsConfig`).
        watched: Further signals (name -> array) that must stay finite once finite.

    Returns:
        The verdict with its reason.
    """
    from mmteleop.experiments.metrics import _as_columns, _as_time

    t = _as_time(t)
    e = _as_columns(error, t.size, "error")
    d = _as_columns(desired, t.size, "desired")
    for name, arr in {"error": e, **(watched or {})}.items():
        a = _as_columns(arr, t.size, name)
        fin = np.all(np.isfinite(a), axis=1)
        if fin.any():
            first = int(np.argmax(fin))
            bad = np.nonzero(~fin[first:])[0]
            if bad.size:
                return Verdict(
                    False,
                    "unstable",
                    f"{name} became non-finite at t = {t[first + bad[0]]:.3f} s",
                    mode="diverged",
                )
    mag = np.linalg.norm(e, axis=1)
    reach = float(np.nanmax(np.linalg.norm(d, axis=1))) if np.isfinite(d).any() else 0.0
    scale = max(reach, 0.01)
    limit = config.blowup_factor * scale
    over = np.nonzero(mag > limit)[0]
    if over.size:
        return Verdict(
            False,
            "unstable",
            f"error norm {mag[over[0]]:.3g} m exceeded {config.blowup_factor:g} x the largest "
            f"desired change ({limit:.3g} m) at t = {t[over[0]]:.3f} s",
            mode="diverged",
        )
    measured = np.abs(d - e)
    moved = float(np.nanmax(measured)) if np.isfinite(measured).any() else 0.0
    if moved <= NO_MOTION and reach > config.settle_abs:
        return Verdict(
            None,
            "no response",
            f"the measured change stays {moved:.2g} m over the whole run while the desired change "
            f"reaches {reach:.3g} m: no feedback of a moving robot reached the master",
            mode="no response",
        )
    tail_len = t[-1] - t_stop
    if tail_len < 2 * config.envelope_window:
        return Verdict(
            None,
            "undetermined",
            f"only {max(tail_len, 0.0):.2f} s of data after the input stops at "
            f"{t_stop:g} s; need {2 * config.envelope_window:g} s",
        )
    sel = (t >= t_stop) & np.all(np.isfinite(e), axis=1)
    ts, es, ms = t[sel], e[sel], mag[sel]
    if ts.size < 6:
        return Verdict(None, "undetermined", "fewer than six finite samples after the input stops")
    a_peak = float(ms.max())
    if a_peak <= config.settle_abs:
        return Verdict(
            True,
            "stable, at rest",
            f"error stays below {config.settle_abs:g} m after the input stops (peak {a_peak:.3g} m)",
            mode="at rest",
            amplitude=_motion(es),
        )
    edges = t_stop + tail_len * np.array([0, 1 / 3, 2 / 3, 1 + 1e-12])
    thirds = [(ts >= edges[i]) & (ts < edges[i + 1]) for i in range(3)]
    amp = [_motion(es[s]) for s in thirds]
    a1, a3 = amp[0], amp[2]
    span = 2 * tail_len / 3
    floor = 0.05 * config.settle_abs  # keeps log() finite for an error that stopped dead
    rate = float(math.log(max(a3, floor) / max(a1, floor)) / span)
    period, half_periods = oscillation_period(ts, es)
    per = f", period {period:.2g} s" if period else ""
    final = ts >= ts[-1] - config.ss_window
    final_rms = float(np.sqrt(np.mean(ms[final] ** 2)))
    if a3 <= max(config.converged_fraction * max(amp), 0.5 * config.settle_abs):
        if final_rms < config.converged_fraction * a_peak or a3 >= 0.5 * config.settle_abs:
            return Verdict(
                True,
                "stable, converging",
                f"error motion decays from {max(amp):.3g} m to {a3:.3g} m over the {tail_len:.3g} s "
                f"after the input stops (rate {rate:.3g} 1/s{per}); final RMS {final_rms:.3g} m",
                mode="converging",
                period=period,
                rate=rate,
                amplitude=a3,
            )
        return Verdict(
            True,
            "stable, at rest",
            f"error comes to rest at {final_rms:.3g} m (motion over the last third {a3:.2g} m)",
            mode="at rest",
            period=period,
            rate=rate,
            amplitude=a3,
        )
    if rate > config.growth_tol:
        return Verdict(
            False,
            "unstable",
            f"error envelope grows at {rate:.3g} 1/s (doubling in {math.log(2) / rate:.2g} s"
            f"{per}) after the input stops: motion {a1:.3g} m -> {a3:.3g} m",
            mode="growing",
            period=period,
            rate=rate,
            amplitude=a3,
        )
    # A slow decay must be steady (each third below the one before) and large (a factor
    # 4 over the tail): a saturated limit cycle's thirds can differ by 2 by chance.
    if a3 < 0.25 * a1 and a3 < amp[1] < a1 and rate < -config.growth_tol:
        return Verdict(
            True,
            "stable, converging",
            f"error motion decays slowly at {rate:.3g} 1/s (time constant {-1 / rate:.2g} s"
            f"{per}) but has not settled: {a3:.3g} m in the last third, "
            f"{100 * a3 / max(amp):.0f} % of the largest",
            mode="converging",
            period=period,
            rate=rate,
            amplitude=a3,
        )
    if period is not None:
        return Verdict(
            False,
            "unstable",
            f"sustained oscillation (limit cycle): period {period:.2g} s, amplitude "
            f"{a3:.3g} m in the last third of the {tail_len:.3g} s after the input stops "
            f"({half_periods} half periods seen; amplitude rate {rate:.3g} 1/s)",
            mode="limit cycle",
            period=period,
            rate=rate,
            amplitude=a3,
        )
    return Verdict(
        False,
        "marginal",
        f"error neither settles nor oscillates: motion {a1:.3g} m -> {a3:.3g} m over the "
        f"{tail_len:.3g} s after the input stops (rate {rate:.3g} 1/s), a drift",
        mode="drift",
        rate=rate,
        amplitude=a3,
    )


def agreement(verdict: Verdict, prediction: Mapping[str, Any]) -> tuple[bool | None, str]:
    """Whether the signal's verdict and the linear prediction agree, and a sentence.

    None when either cannot tell (undetermined verdict, borderline prediction).
    """
    pred = prediction["predicted"]
    head = f"linear model: k3 T = {prediction['k3T']:.3g} vs pi/2 = {math.pi / 2:.3g}, predicted {pred}"
    if verdict.stable is None or pred == "borderline":
        return None, head
    agrees = verdict.stable == (pred == "stable")
    if agrees:
        return True, head + " (agrees)"
    why = (
        "the slave's limits and lag put the full robot's boundary below pi/2"
        if pred == "stable"
        else "the slave's saturations or filtering did not let it show"
    )
    return False, head + f"; the signal disagrees ({why})"
