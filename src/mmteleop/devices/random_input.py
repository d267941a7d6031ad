"""A seeded random operator for fault campaigns (docs/campaign.md).

Everything the pen does is drawn ahead from one seed as a :class:`RandomScript`: a random
walk of the pen position and rotation with bursts of fast motion, clutch releases and
chatter at up to 50 Hz, and stretches where the device reports non-finite positions or
rotations. :func:`random_device` plays it on a :class:`~mmteleop.devices.ScriptedDevice`
(vectorized), so the compiled loop runs it; the same seed and duration give the same pen.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mmteleop.devices.scripted import ScriptedDevice
from mmteleop.model import load_robot

#: Knot spacing [s] of the walks: 100 Hz, faster than a hand (<10 Hz), slow enough that
#: a script of minutes stays small. The pen moves linearly between knots.
KNOT_DT = 0.01
#: Pen speed scale [m/s] and rotation rate scale [rad/s] of the walks (a brisk hand).
SPEED, TURN_RATE = 0.08, 0.6
#: Correlation time [s] of the walks' velocity (an Ornstein-Uhlenbeck process).
TAU = 0.3
#: Largest rotation change [rad] per axis: the Omni's gimbal covers about +-1 rad.
MAX_TURN = 1.0
#: Events per second: bursts of fast motion, clutch releases, chatter, non-finite
#: stretches; each a Poisson process, so a few-second session sees some of each often.
BURST_RATE, RELEASE_RATE, CHATTER_RATE, BAD_RATE = 0.5, 0.3, 0.3, 0.25
#: Clutch chatter: on/off cycles of 5-50 Hz; no two flips closer than half the fastest.
CHATTER_HZ = (5.0, 50.0)
MIN_FLIP = 0.5 / CHATTER_HZ[1] - 1e-9
#: What a non-finite stretch reports (drawn per stretch).
BAD_VALUES = (np.nan, np.inf, -np.inf)


@dataclass(frozen=True)
class RandomScript:
    """A drawn pen script: piecewise-linear walks plus clutch and fault timelines.

    Attributes:
        t: Knot times (m,) [s], from 0 in steps of :data:`KNOT_DT`.
        d: Pen displacement at the knots (m, 3) [m], home pen frame, inside the Omni's
            workspace box centred on the home pose.
        r: Pen rotation change at the knots (m, 3) [rad], a rotation vector.
        toggles: Sorted times [s] at which the clutch flips, from held at t = 0.
        bad: Non-finite stretches (k, 4): start [s], end [s], what (0 position,
            1 rotation, 2 both) and the value reported (nan, inf or -inf).
    """

    t: np.ndarray
    d: np.ndarray
    r: np.ndarray
    toggles: np.ndarray
    bad: np.ndarray

    def _play(self, times: object, y: np.ndarray, what: int) -> np.ndarray:
        ts = np.asarray(times, dtype=float)
        out = np.stack([np.interp(ts, self.t, y[:, i]) for i in range(3)], axis=-1)
        for start, end, kind, value in self.bad:
            if kind in (what, 2):
                out[(ts >= start) & (ts < end)] = value
        return out

    def displacement(self, times: object) -> np.ndarray:
        """Pen displacement (3,) or (n, 3) [m] at a time or times [s]."""
        return self._play(times, self.d, 0)

    def rotation_change(self, times: object) -> np.ndarray:
        """Pen rotation vector (3,) or (n, 3) [rad] at a time or times [s]."""
        return self._play(times, self.r, 1)

    def clutch(self, times: object) -> np.ndarray:
        """Whether the clutch is held (bool, () or (n,)) at a time or times [s]."""
        flips = np.searchsorted(self.toggles, np.asarray(times, dtype=float), side="right")
        return flips % 2 == 0


def _events(rng: np.random.Generator, rate: float, duration: float) -> np.ndarray:
    """Start times [s] of a Poisson process of ``rate`` [1/s] on ``[0, duration)``."""
    return np.sort(rng.uniform(0.0, duration, rng.poisson(rate * duration)))


def _walk(rng: np.random.Generator, n: int, scale: float, burst: np.ndarray, lim: np.ndarray) -> np.ndarray:
    """An OU-velocity random walk (n, 3) from 0, ``scale`` times ``burst`` (n,), within ``lim``."""
    a = np.exp(-KNOT_DT / TAU)
    noise = rng.normal(0.0, scale * np.sqrt(1.0 - a * a), (n, 3)) * burst[:, None]
    v = np.empty((n, 3))
    v[0] = 0.0
    for k in range(1, n):  # (n is a few hundred: no need to compile)
        v[k] = a * v[k - 1] + noise[k]
    x = np.vstack([np.zeros(3), np.cumsum(v[1:] * KNOT_DT, axis=0)])
    return np.clip(x, -lim, lim)


def draw_script(seed: int, duration: float) -> RandomScript:
    """Draw the script of ``duration`` [s] (held still after it) from ``seed``."""
    rng = np.random.default_rng([0x5EED, int(seed)])  # a stream apart from the channels'
    n = int(np.ceil(duration / KNOT_DT)) + 2
    t = np.arange(n) * KNOT_DT
    burst = np.ones(n)
    for start in _events(rng, BURST_RATE, duration):
        burst[(t >= start) & (t < start + rng.uniform(0.05, 0.3))] = rng.uniform(5.0, 20.0)
    half_box = 0.5 * np.asarray(load_robot().omni.workspace, dtype=float)
    d = _walk(rng, n, SPEED, burst, half_box)
    r = _walk(rng, n, TURN_RATE, burst, np.full(3, MAX_TURN))
    toggles: list[float] = []
    for start in _events(rng, RELEASE_RATE, duration):
        toggles += [start, start + rng.uniform(0.05, 0.5)]
    for start in _events(rng, CHATTER_RATE, duration):
        half = 0.5 / rng.uniform(*CHATTER_HZ)
        toggles += list(start + half * np.arange(2 * rng.integers(1, 10)))
    kept: list[float] = []
    for x in sorted(toggles):  # where releases and chatter overlap, flips closer than a
        if kept and x - kept[-1] < MIN_FLIP:  # 50 Hz half cycle cancel in pairs
            kept.pop()
        else:
            kept.append(x)
    bad = [
        (s, s + rng.uniform(0.005, 0.3), rng.integers(3), BAD_VALUES[rng.integers(3)])
        for s in _events(rng, BAD_RATE, duration)
    ]
    return RandomScript(t, d, r, np.asarray(kept, dtype=float), np.array(bad).reshape(-1, 4))


def random_device(seed: int, duration: float) -> ScriptedDevice:
    """A :class:`~mmteleop.devices.ScriptedDevice` playing :func:`draw_script`'s script."""
    s = draw_script(seed, duration)
    clutch: Callable[[float], bool] = s.clutch  # type: ignore[assignment]  # (vectorized)
    return ScriptedDevice(s.displacement, clutch=clutch, rotation_change=s.rotation_change, vectorized=True)
