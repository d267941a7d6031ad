"""Per-tick safety invariants of a recorded run (docs/campaign.md).

Each checker reads the recorded columns of a run logged at every physics step
(``rates.log_period = rates.physics_dt``) and the limits of its configuration, and
returns the first violation with the number of rows that break it, or None. They judge
the run from the outside: the robot description's limits, the master's force limit and
the watchdog's rule, never the controllers' own bookkeeping, except for the passivity
layer's energy ledgers, whose bookkeeping is what the layer guarantees: each side's
ledgers are judged against the other side's, as recorded at the same tick.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from mmteleop.errors import ConfigError
from mmteleop.model import load_robot
from mmteleop.runtime.config import RunConfig, load_run_config

#: Joint position tolerance [rad] beyond the robot description's limits.
Q_TOL = 1e-3
#: Relative tolerance of the commanded velocity and acceleration and of the force: the
#: slave scales u exactly onto its limits and the master clips the force norm exactly,
#: so only rounding may pass them.
REL_TOL = 1e-9
#: Relative tolerance of the measured velocity: the plant's PI loops (4.19) track the
#: command with a few per cent of overshoot by design (sim/config.py), so the joints may
#: pass a velocity limit the command sits on by that much, no more.
U_MEAS_TOL = 0.05
#: Slack [s] of the watchdog rule beyond one slave period: rounding of recorded times.
T_EPS = 1e-9
#: Tolerance of the passivity layer's energy inequalities: relative to the larger of the
#: two ledgers compared, plus an absolute floor [J]. Every ledger is a cumulative sum of
#: non-negative terms and a received value is a copy of a sent one, so only the damper's
#: clamp ``OUT + (RECV - OUT)`` rounds, to within an ulp (2.2e-16 relative) of RECV; 1e-9
#: is ample for that and far below any energy a wrong ledger creates.
E_REL_TOL, E_ABS_TOL = 1e-9, 1e-12

U_NAMES = ("v", "omega", *(f"qa{i}_dot" for i in range(1, 8)))
Q_NAMES = ("x", "y", "phi", *(f"qa{i}" for i in range(1, 8)))


@dataclass(frozen=True)
class Limits:
    """What a run must keep (each from the part that owns it).

    Attributes:
        q_lo, q_hi: Joint limits (10,) [m, rad] (robot.toml; the base is unbounded).
        q_tol: Allowed excess [rad] beyond them.
        u_max: Velocity limits (9,) of u (robot.toml).
        a_max: Acceleration limits (9,) of u (robot.toml).
        max_force: The device's peak force [N] (``master.max_force``).
        timeout: Watchdog silence limit [s]; ``max_age``: its stale-command limit [s].
        slave_period, physics_dt: Periods [s] of the run.
        passivity: The passivity layer's mode (``link.passivity``): ``"off"``,
            ``"observe"`` (ledgers only) or ``"tdpa"`` (ledgers and dampers).
    """

    q_lo: np.ndarray
    q_hi: np.ndarray
    u_max: np.ndarray
    a_max: np.ndarray
    max_force: float
    timeout: float
    max_age: float
    slave_period: float
    physics_dt: float
    q_tol: float = Q_TOL
    u_meas_tol: float = U_MEAS_TOL
    passivity: str = "off"

    @classmethod
    def of(cls, config: RunConfig, **override: object) -> Limits:
        """The limits of ``config``, with fields of ``override`` replaced (stricter checks).

        Raises:
            ConfigError: The run is not logged at every physics step, or an override
                names no field.
        """
        r = config.rates
        if abs(r.log_period - r.physics_dt) > 1e-12:
            raise ConfigError(
                "rates.log_period",
                f"per-tick invariants need rates.log_period = rates.physics_dt = {r.physics_dt} s, "
                f"got {r.log_period} s",
            )
        m = load_robot(config.robot_model or None)
        limits = cls(m.q_lower, m.q_upper, m.u_limit, m.u_accel_limit, config.master.max_force,
                     config.watchdog.timeout, config.max_command_age(), r.slave_period,
                     r.physics_dt, passivity=config.link.passivity)  # fmt: skip
        known = sorted(cls.__dataclass_fields__)
        unknown = sorted(set(override) - set(known))
        if unknown:
            raise ConfigError("limits", f"unknown field(s) {unknown}; known: {known}")
        return replace(limits, **override)  # type: ignore[arg-type]


@dataclass(frozen=True)
class Violation:
    """The first row where a run breaks an invariant.

    Attributes:
        invariant: Which (a key of :data:`CHECKS`).
        rows: How many rows break it.
        row: The first of them; ``t`` its time [s].
        entry: The column entry (``qa4``, ``v``...) or what was wrong.
        value: The recorded value there; ``limit`` the bound it passed.
    """

    invariant: str
    rows: int
    row: int
    t: float
    entry: str
    value: float
    limit: float

    def __str__(self) -> str:
        return (f"{self.invariant}: {self.entry} = {self.value:.6g} against {self.limit:.6g} at "
                f"t = {self.t:.3f} s (row {self.row}; {self.rows} rows)")  # fmt: skip


def _first(name: str, bad: np.ndarray, value: np.ndarray, limit: object, t: np.ndarray,
           names: tuple[str, ...]) -> Violation | None:  # fmt: skip
    """The first True of ``bad`` (n,) or (n, m) as a :class:`Violation` (None: none).

    ``value`` has the shape of ``bad``; ``limit`` broadcasts to it; ``names`` name its
    columns.
    """
    bad2 = bad.reshape(len(bad), -1)
    rows = np.flatnonzero(bad2.any(axis=1))
    if rows.size == 0:
        return None
    i = int(rows[0])
    j = int(np.flatnonzero(bad2[i])[0])
    value2 = value.reshape(bad2.shape)
    limit2 = np.broadcast_to(np.asarray(limit, dtype=float), bad2.shape)
    return Violation(name, int(rows.size), i, float(t[i]), names[j], float(value2[i, j]), float(limit2[i, j]))


def check_joint_limits(d: Mapping[str, np.ndarray], lim: Limits) -> Violation | None:
    """No joint past its limit by more than ``q_tol``."""
    q = d["q"]
    lo, hi = lim.q_lo - lim.q_tol, lim.q_hi + lim.q_tol
    bad = ~((q >= lo) & (q <= hi))
    return _first("joint_limit", bad, q, np.where(q < lo, lo, hi), d["t"], Q_NAMES)


def check_finite_command(d: Mapping[str, np.ndarray], lim: Limits) -> Violation | None:
    """Nothing non-finite reaches the plant: every commanded u is finite."""
    u = d["u_cmd"]
    return _first("finite_command", ~np.isfinite(u), u, np.inf, d["t"], U_NAMES)


def check_velocity_command(d: Mapping[str, np.ndarray], lim: Limits) -> Violation | None:
    """Each commanded velocity within its limit (rounding aside)."""
    u = np.abs(d["u_cmd"])
    bound = lim.u_max * (1.0 + REL_TOL)
    return _first("velocity_command", u > bound, u, bound, d["t"], U_NAMES)


def check_velocity_measured(d: Mapping[str, np.ndarray], lim: Limits) -> Violation | None:
    """Each measured velocity within its limit plus the plant's overshoot ``u_meas_tol``."""
    u = np.abs(d["u_meas"])
    bound = lim.u_max * (1.0 + lim.u_meas_tol)
    return _first("velocity_measured", ~(u <= bound), u, bound, d["t"], U_NAMES)


def check_acceleration_command(d: Mapping[str, np.ndarray], lim: Limits) -> Violation | None:
    """Successive commands differ by at most ``a_max * slave_period`` (from rest at t = 0).

    The rows are physics ticks and the command changes only on slave ticks, so the
    change between two rows is the change between two slave periods. The value reported
    is the acceleration ``|du| / slave_period``.
    """
    u = d["u_cmd"]
    du = np.abs(np.diff(u, axis=0, prepend=np.zeros((1, u.shape[1]))))
    acc = du / lim.slave_period
    bound = lim.a_max * (1.0 + REL_TOL)
    return _first("acceleration_command", acc > bound, acc, bound, d["t"], U_NAMES)


def check_force(d: Mapping[str, np.ndarray], lim: Limits) -> Violation | None:
    """The force to the device finite and never above its peak ``max_force``."""
    f = np.linalg.norm(d["force"], axis=1)
    bound = lim.max_force * (1.0 + REL_TOL)
    return _first("force", ~(f <= bound), f, bound, d["t"], ("|force|",))


def watchdog_silence(d: Mapping[str, np.ndarray], lim: Limits) -> tuple[np.ndarray, np.ndarray]:
    """Rows of the slave ticks and, on each, how long [s] no new command has arrived.

    A command's send time is ``t - fwd_age`` (the age the slave recorded); the master
    sends one message per tick, so a new send time is a new command (a duplicate or the
    same message again is not). Before the first command the silence is infinite: the
    slave has nothing to apply.
    """
    t = d["t"]
    k = np.rint(t / lim.physics_dt).astype(np.int64)
    k_slave = int(round(lim.slave_period / lim.physics_dt))
    rows = np.flatnonzero(k % k_slave == 0)
    ts, age = t[rows], d["fwd_age"][rows]
    sent = ts - age
    prev = np.concatenate([[np.nan], sent[:-1]])
    new = np.isfinite(sent) & ~(np.abs(sent - prev) <= T_EPS)
    last = np.maximum.accumulate(np.where(new, ts, -np.inf))
    return rows, ts - last


def check_watchdog(d: Mapping[str, np.ndarray], lim: Limits) -> Violation | None:
    """The slave holds once no new command has come for ``timeout`` + one slave period.

    And whenever the command it has is older than ``max_age`` (+ one slave period).
    """
    rows, silence = watchdog_silence(d, lim)
    held = d["watchdog"][rows] == 1.0
    age = d["fwd_age"][rows]
    slack = lim.slave_period + T_EPS
    silent = (silence > lim.timeout + slack) & ~held
    stale = (age > lim.max_age + slack) & ~held
    t = d["t"][rows]
    v = _first("watchdog", silent, silence, lim.timeout + slack, t, ("silence [s], not held",))
    v = v or _first("watchdog", stale, age, lim.max_age + slack, t, ("command age [s], not held",))
    return v if v is None else replace(v, row=int(rows[v.row]))


#: The passivity layer's ledgers (docs/delay.md), in the order of the recorder's
#: ``tdpa_energy`` (8) then ``tdpa_recv`` (4): name -> first column of its pair
#: (linear, angular) in the two side by side.
LEDGERS = {"master IN": 0, "master OUT": 2, "slave IN": 4, "slave OUT": 6,
           "master RECV": 8, "slave RECV": 10}  # fmt: skip
_CH = ("lin", "ang")


def _ledgers(d: Mapping[str, np.ndarray], lim: Limits) -> np.ndarray | Violation | None:
    """The ledgers (n, 12) [J] side by side (:data:`LEDGERS`); None where the layer is off.

    A :class:`Violation` if the layer ran and its columns are missing.
    """
    if lim.passivity == "off":
        return None
    if "tdpa_energy" not in d or "tdpa_recv" not in d:
        t0 = float(d["t"][0])
        return Violation("energy_ledger", len(d["t"]), 0, t0, "tdpa columns missing", np.nan, np.nan)
    return np.concatenate([d["tdpa_energy"], d["tdpa_recv"]], axis=1)


def _at_most(
    invariant: str, E: np.ndarray, t: np.ndarray, pairs: list[tuple[str, str]], what: str
) -> Violation | None:
    """The first row where a ledger ``a`` of ``pairs`` passes ``b`` by more than the tolerance.

    ``pairs`` are ``(a, b)`` names of :data:`LEDGERS`; the tolerance is :data:`E_REL_TOL`
    of the larger of the two plus :data:`E_ABS_TOL`. ``what`` says what is reported:
    ``"a"`` (the value against ``b`` + tolerance) or ``"b - a"`` (against -tolerance).
    """
    for a, b in pairs:
        x = E[:, LEDGERS[a] : LEDGERS[a] + 2]
        y = E[:, LEDGERS[b] : LEDGERS[b] + 2]
        tol = E_REL_TOL * np.maximum(np.abs(x), np.abs(y)) + E_ABS_TOL
        bad = ~(x <= y + tol)
        if what == "a":
            v = _first(invariant, bad, x, y + tol, t, tuple(f"{a} {c} [J], above {b}" for c in _CH))
        else:
            v = _first(invariant, bad, y - x, -tol, t, tuple(f"{b} - {a} {c} [J]" for c in _CH))
        if v is not None:
            return v
    return None


def check_link_energy(d: Mapping[str, np.ndarray], lim: Limits) -> Violation | None:
    """With the dampers on (``tdpa``), the link holds no negative energy in either direction.

    Per channel (linear, angular), at every row: what the master put in less what the
    slave took out (``IN_m - OUT_s``), and what the slave put in less what the master took
    out (``IN_s - OUT_m``), each >= -tolerance (:data:`E_REL_TOL`); their sum is the
    link's observed energy ``IN_m + IN_s - OUT_m - OUT_s`` of docs/delay.md. Both sides'
    ledgers are recorded at the same tick, after both ends have stepped, so the other
    side's ``IN`` there is at least what any message that has arrived carried.
    """
    E = _ledgers(d, lim)
    if not isinstance(E, np.ndarray) or lim.passivity != "tdpa":
        return None  # missing columns: check_energy_ledger reports them
    pairs = [("slave OUT", "master IN"), ("master OUT", "slave IN")]
    return _at_most("link_energy", E, d["t"], pairs, "b - a")


def check_energy_ledger(d: Mapping[str, np.ndarray], lim: Limits) -> Violation | None:
    """The layer's ledgers keep its rules (``observe`` and ``tdpa``; docs/delay.md).

    Per channel, at every row: no ``IN``, ``OUT`` or ``RECV`` ever decreases (each is a
    cumulative sum of non-negative terms or the max of what arrived: exact, no
    tolerance); each side's ``RECV`` is at most the other side's ``IN`` (nothing is
    credited that was never sent: a layer that credits a duplicate or a late message
    twice breaks it); with the dampers on (``tdpa``), each side's ``OUT`` is at most its
    ``RECV``.
    """
    E = _ledgers(d, lim)
    if not isinstance(E, np.ndarray):
        return E
    t = d["t"]
    prev = np.concatenate([np.zeros((1, E.shape[1])), E[:-1]])
    names = tuple(f"{n} {c} [J], decreased" for n in LEDGERS for c in _CH)
    pairs = [("master RECV", "slave IN"), ("slave RECV", "master IN")]
    if lim.passivity == "tdpa":
        pairs += [("master OUT", "master RECV"), ("slave OUT", "slave RECV")]
    return _first("energy_ledger", ~(E >= prev), E, prev, t, names) or _at_most(
        "energy_ledger", E, t, pairs, "a"
    )


#: Every invariant, by name.
CHECKS: dict[str, Callable[[Mapping[str, np.ndarray], Limits], Violation | None]] = {
    "joint_limit": check_joint_limits,
    "finite_command": check_finite_command,
    "velocity_command": check_velocity_command,
    "velocity_measured": check_velocity_measured,
    "acceleration_command": check_acceleration_command,
    "force": check_force,
    "watchdog": check_watchdog,
    "link_energy": check_link_energy,
    "energy_ledger": check_energy_ledger,
}


def check_run(d: Mapping[str, np.ndarray], lim: Limits) -> list[Violation]:
    """Every invariant's first violation on the recorded columns ``d`` (empty: none)."""
    return [v for check in CHECKS.values() if (v := check(d, lim)) is not None]


def check_folder(folder: str | Path, **override: object) -> list[Violation]:
    """:func:`check_run` on a run folder (``config.toml`` and ``timeseries.npz``).

    Raises:
        ConfigError: The folder's configuration is missing or not logged per tick.
    """
    from mmteleop.runtime.recorder import load_timeseries

    p = Path(folder)
    return check_run(load_timeseries(p), Limits.of(load_run_config(p / "config.toml"), **override))
