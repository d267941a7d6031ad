"""A device that plays a function of time: the thesis' predefined inputs (section 7.3).

The thesis' cases 1-6 drive the master with "oscillating signals generated independently
of the force feedback": the scripted device ignores the forces it is given (it records
the last one, clipped, for inspection).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from numba import njit
from scipy.spatial.transform import Rotation

from mmteleop._frozen import maker
from mmteleop.devices.state import CLUTCH_BIT, DeviceState, clip_force
from mmteleop.errors import InvalidInputError
from mmteleop.kinematics import omni_pose
from mmteleop.model import OmniParams, load_robot

Displacement = Callable[[float], np.ndarray]

_state = maker(DeviceState)

#: Step [s] of the central difference that gives the scripted velocity.
VELOCITY_STEP = 1e-5


def _piecewise(t: float, a: tuple[float, float, float]) -> np.ndarray:
    """``[ax sin(pi t/5), ay (cos(pi t/6) - 1), az (cos(pi t/6) - 1)]`` in the thesis' pieces."""
    if t < 0.0 or t >= 12.0:
        return np.zeros(3)
    c = np.cos(np.pi * t / 6.0) - 1.0
    x = a[0] * np.sin(np.pi * t / 5.0) if t <= 10.0 else 0.0
    return np.array([x, a[1] * c, a[2] * c])


@njit(cache=True, error_model="numpy", inline="always")
def _piecewise_at(tau, a0, a1, a2):  # type: ignore[no-untyped-def]
    """:func:`_piecewise` at ``tau`` [s] as three floats (no array: nothing to count)."""
    if not 0.0 <= tau < 12.0:
        return 0.0, 0.0, 0.0
    c = math.cos(math.pi * tau / 6.0) - 1.0
    return (a0 * math.sin(math.pi * tau / 5.0) if tau <= 10.0 else 0.0), a1 * c, a2 * c


@njit(cache=True, error_model="numpy", inline="always")
def _placed(p_home, R_home, d, i):  # type: ignore[no-untyped-def]
    """Entry ``i`` of ``p_home + R_home d`` for ``d`` a :func:`_piecewise_at`.

    Written out: a BLAS call per sample cost more than the run's control step.
    """
    return p_home[i] + (R_home[i, 0] * d[0] + R_home[i, 1] * d[1] + R_home[i, 2] * d[2])


@njit(cache=True, error_model="numpy")
def _piecewise_sample(t, h, a0, a1, a2, p_home, R_home, position, velocity):  # type: ignore[no-untyped-def]
    """Write :meth:`ScriptedDevice.read`'s position and velocity of a thesis input.

    ``position = p_home + R_home d(t)`` with ``d`` of :func:`_piecewise`, and ``velocity``
    the central difference ``(p(t + h) - p(t - h)) / 2h``, in one compiled call.
    """
    d0 = _piecewise_at(t, a0, a1, a2)
    dp = _piecewise_at(t + h, a0, a1, a2)
    dm = _piecewise_at(t - h, a0, a1, a2)
    for i in range(3):
        position[i] = _placed(p_home, R_home, d0, i)
        velocity[i] = (_placed(p_home, R_home, dp, i) - _placed(p_home, R_home, dm, i)) / (2.0 * h)


@njit(cache=True, error_model="numpy")
def _piecewise_samples(ts, a0, a1, a2, p_home, R_home, positions):  # type: ignore[no-untyped-def]
    """:func:`_piecewise_sample`'s position (the same bits) at each of ``ts`` into ``positions`` (n, 3)."""
    for k in range(ts.shape[0]):
        d = _piecewise_at(ts[k], a0, a1, a2)
        for i in range(3):
            positions[k, i] = _placed(p_home, R_home, d, i)


@njit(cache=True)
def _clip_into(force, max_force, out):  # type: ignore[no-untyped-def]
    """:func:`~mmteleop.devices.state.clip_force` of a float (3,) array, into ``out``."""
    for i in range(3):
        if not math.isfinite(force[i]):
            out[:] = 0.0
            return
    n = math.sqrt(np.dot(force, force))  # np.dot: the BLAS ddot of np.linalg.norm
    for i in range(3):
        out[i] = force[i] * (max_force / n) if n > max_force else force[i]


def thesis_input_fixed_base(t: float) -> np.ndarray:
    """Desired change ``p~*_e`` (3,) [m] of cases 1-3 (section 7.3.1).

    ``[40 sin(pi t/5), 35 (cos(pi t/6) - 1), 10 (1 - cos(pi t/6))]`` mm for
    ``0 <= t <= 10``, the same without x for ``10 < t < 12``, zero from 12 s on (and
    before 0). The thesis gives millimetres of joystick motion (HDAPI units,
    docs/thesis.md, reading 9); here they are metres, and ``k1 = 5`` m/m makes the
    end-effector move 0.2 m, 0.35 m and 0.1 m.
    """
    return _piecewise(float(t), (0.040, 0.035, -0.010))


def thesis_input_moving_base(t: float) -> np.ndarray:
    """Desired change ``p~*_e`` (3,) [m] of cases 4-6 (section 7.3.2).

    ``[75 sin(pi t/5), 75 (1 - cos(pi t/6)), 15 (cos(pi t/6) - 1)]`` mm in the same
    pieces as :func:`thesis_input_fixed_base`, here in metres.
    """
    return _piecewise(float(t), (0.075, -0.075, 0.015))


# The amplitudes of the two thesis inputs: ScriptedDevice plays these in closed form.
_PIECEWISE_AMPLITUDES = {
    thesis_input_fixed_base: (0.040, 0.035, -0.010),
    thesis_input_moving_base: (0.075, -0.075, 0.015),
}


def _vector(value: object, what: str, t: float) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        arr = np.empty(0)
    if arr.shape != (3,):
        raise InvalidInputError(what, "a callable returning an array of shape (3,)", f"{value!r} at t={t!r}")
    return arr


class ScriptedDevice:
    """Plays ``displacement(t)`` as pen motion, so that (4.15) yields exactly it.

    The pen sits at the pose of ``home_angles`` (3.40, 3.42) and moves by
    ``displacement(t)`` expressed in the home pen frame:
    ``p(t) = p_home + R_home d(t)``. With no rotation change, (4.15) then gives
    ``R_home^T (p(t) - p(t0)) = d(t) - d(t0)``, i.e. ``d(t)`` itself for ``t0 = 0`` and
    the thesis inputs (which start at zero). ``rotation_change(t)`` (a rotation vector
    in the home pen frame) turns the pen: ``R(t) = R_home exp(r(t))``.

    The device ignores forces (the thesis inputs do not react to feedback), clips what it
    is given to ``max_force`` and keeps the last one in :attr:`last_force`.

    Args:
        displacement: ``d(t)`` (3,) [m]; any function of time. It may return non-finite
            values (to test how the master copes); a wrong shape raises.
        clutch: Whether the clutch is held at ``t``; held throughout by default.
        rotation_change: ``r(t)`` (3,) [rad]; none by default.
        home_angles: ``[J1..J6]`` [rad] of the home pose; all zero by default.
        max_force: Force limit [N]; the packaged Omni's peak force by default.
        params: Device constants for (3.40)-(3.42); the packaged Omni by default.
        vectorized: ``displacement``, ``rotation_change`` and ``clutch`` also take an
            array of times (n,) and return (n, 3), (n, 3) and (n,) for it, so that
            :meth:`samples` calls each once, not once per time (what the compiled loop
            needs to play a long script fast).

    Raises:
        InvalidInputError: ``home_angles`` is not a finite (6,) array.
    """

    def __init__(
        self,
        displacement: Displacement,
        clutch: Callable[[float], bool] | None = None,
        rotation_change: Displacement | None = None,
        home_angles: object = None,
        max_force: float | None = None,
        params: OmniParams | None = None,
        vectorized: bool = False,
    ) -> None:
        params = params or load_robot().omni
        angles = np.zeros(6) if home_angles is None else home_angles
        self.p_home, self.R_home = omni_pose(angles, params)
        self.home_angles = np.asarray(angles, dtype=float)
        self.max_force = float(params.max_force if max_force is None else max_force)
        self._displacement = displacement
        self._clutch = clutch
        self._rotation_change = rotation_change
        self._vectorized = bool(vectorized)
        self.last_force = np.zeros(3)
        self.closed = False
        # a thesis input without rotation: the whole sample in one compiled call
        amps = _PIECEWISE_AMPLITUDES.get(displacement)  # type: ignore[call-overload,arg-type]
        self._closed_form = amps if rotation_change is None else None
        self._p_home_c = np.ascontiguousarray(self.p_home, dtype=float)
        self._R_home_c = np.ascontiguousarray(self.R_home, dtype=float)

    def _position(self, t: float) -> np.ndarray:
        with np.errstate(invalid="ignore"):  # an inf displacement is a fault to pass on
            return self.p_home + self.R_home @ _vector(self._displacement(t), "displacement", t)

    def read(self, t: float) -> DeviceState:
        """Return the scripted pen at ``t`` [s] (velocity: central difference of ``d``)."""
        t = float(t)
        held = True if self._clutch is None else bool(self._clutch(t))
        amps = self._closed_form
        position, velocity, rotation = np.empty(3), np.empty(3), self.R_home
        if amps is not None:
            _piecewise_sample(
                t, VELOCITY_STEP, amps[0], amps[1], amps[2], self._p_home_c, self._R_home_c,
                position, velocity,
            )  # fmt: skip
        else:
            position = self._position(t)
            h = VELOCITY_STEP
            velocity = (self._position(t + h) - self._position(t - h)) / (2.0 * h)
            if self._rotation_change is not None:
                r = _vector(self._rotation_change(t), "rotation_change", t)
                rotation = self.R_home @ Rotation.from_rotvec(r).as_matrix()
        return _state(t, position, rotation, CLUTCH_BIT if held else 0, velocity, None)

    def samples(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The pen at many times [s] at once: what :meth:`read` gives at each of them.

        Returns:
            Positions (n, 3) [m] and rotations (n, 3, 3) in the joystick frame, and the
            clutch (n,) as 0/1 (int8).
        """
        ts = np.asarray(times, dtype=float).reshape(-1)
        n = ts.shape[0]
        clutch = np.ones(n, dtype=np.int8)
        batch: Any = self  # vectorized: its callables take the array of times too
        if self._clutch is not None:
            c = batch._clutch(ts) if self._vectorized else [bool(self._clutch(float(t))) for t in ts]
            clutch[:] = np.asarray(c, dtype=bool).reshape(n)
        amps = self._closed_form
        if amps is not None:
            positions = np.empty((n, 3))
            _piecewise_samples(ts, amps[0], amps[1], amps[2], self._p_home_c, self._R_home_c, positions)
            rotations = np.broadcast_to(self.R_home, (n, 3, 3))
            return positions, np.ascontiguousarray(rotations, dtype=float), clutch
        if self._vectorized:  # the same products as read's, to rounding
            d = np.asarray(batch._displacement(ts), dtype=float).reshape(n, 3)
            with np.errstate(invalid="ignore"):
                positions = self.p_home + d @ self.R_home.T
            rotations = np.repeat(self.R_home[None], n, axis=0)
            if self._rotation_change is not None:
                r = np.asarray(batch._rotation_change(ts), dtype=float).reshape(n, 3)
                rotations = self.R_home @ Rotation.from_rotvec(r).as_matrix()
            return positions, rotations, clutch
        positions, rotations = np.empty((n, 3)), np.empty((n, 3, 3))
        for i, t in enumerate(ts):
            st = self.read(float(t))
            positions[i], rotations[i] = st.position, st.rotation
        return positions, rotations, clutch

    def write_force(self, t: float, force: np.ndarray) -> None:
        """Record ``force`` [N], clipped to :attr:`max_force` (it does not move the pen)."""
        if type(force) is np.ndarray and force.dtype == np.float64 and force.shape == (3,):
            f = np.empty(3)
            _clip_into(force, self.max_force, f)
            self.last_force = f
        else:
            self.last_force = clip_force(force, self.max_force)

    def close(self) -> None:
        """Zero the force; the script can still be read."""
        self.last_force = np.zeros(3)
        self.closed = True
