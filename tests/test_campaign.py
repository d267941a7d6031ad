"""Fault campaigns: the invariant checkers on planted violations, a CI-size campaign, and
the replay of a failing session's saved configuration (docs/campaign.md); the energy
invariants on a closed loop whose passivity layer credits what it receives twice."""

from __future__ import annotations

import json
from dataclasses import asdict, replace

import numpy as np
import pytest

from mmteleop.cli import main
from mmteleop.control import passivity as PV
from mmteleop.devices import ScriptedDevice
from mmteleop.devices.random_input import MIN_FLIP, draw_script, random_device
from mmteleop.errors import ConfigError
from mmteleop.experiments.campaign import FAST_K3, draw_config, run_campaign
from mmteleop.experiments.cases import case_tables
from mmteleop.experiments.invariants import (
    CHECKS,
    E_REL_TOL,
    Limits,
    check_energy_ledger,
    check_folder,
    check_link_energy,
    check_run,
)
from mmteleop.model import load_robot
from mmteleop.runtime import tick as TK
from mmteleop.runtime.config import run_config_from_dict
from mmteleop.runtime.session import Session, make_device

DT, SP, TIMEOUT, DELAY = 0.001, 0.002, 0.1, 0.05
SILENCE = (1.0, 1.4)  # [s]: no command arrives
LAST = SILENCE[0] - SP  # [s]: the last arrival before the silence


def _limits() -> Limits:
    config = run_config_from_dict({
        "rates": {"slave_period": SP, "log_period": DT},
        "link": {"mode": "both", "channel": {"delay": DELAY}},
        "watchdog": {"timeout": TIMEOUT},
    })  # fmt: skip
    return Limits.of(config)


def _clean_run(lim: Limits, n: int = 2000) -> dict[str, np.ndarray]:
    """Recorded columns of a run that keeps every invariant, built from closed forms.

    Joints swing inside their limits with accelerations below a quarter of theirs; the
    force stays under the peak; commands arrive every slave tick ``DELAY`` old except in
    :data:`SILENCE`, where the watchdog holds exactly as its rule says.
    """
    t = np.arange(n) * DT
    w = 2.0  # [rad/s]: u = A sin(w t) has acceleration A w <= a_max / 4
    amp = 0.25 * lim.a_max / w
    u = amp * np.sin(w * t)[:, None] * np.ones(9)
    u = np.repeat(u[::2], 2, axis=0)[:n]  # held between slave ticks
    q = np.zeros((n, 10))
    q[:, 3:] = 0.5 * np.sin(0.7 * t)[:, None]
    force = 3.0 * np.column_stack([np.cos(t), np.sin(t), np.zeros(n)])
    k = np.arange(n)
    slave = k % 2 == 0
    quiet = (t >= SILENCE[0]) & (t < SILENCE[1])
    sent = np.where(quiet, LAST - DELAY, t - DELAY)
    age = t - sent
    last = np.maximum.accumulate(np.where(slave & ~quiet, t, -np.inf))
    hold = ((t - last > lim.timeout) | (age > lim.max_age)).astype(float)
    for arr in (age, hold):  # non-slave rows repeat the last slave tick's values
        arr[~slave] = arr[k[~slave] - 1]
    return {"t": t, "q": q, "u_cmd": u, "u_meas": u.copy(), "force": force, "fwd_age": age, "watchdog": hold}


def test_the_clean_synthetic_run_keeps_every_invariant_and_the_watchdog_rule_binds():
    lim = _limits()
    d = _clean_run(lim)
    assert check_run(d, lim) == []
    # the silence is long enough for the rule to bind: rows held only because of it
    assert d["watchdog"].sum() > 0.2 / DT


LIM = _limits()
CLEAN = _clean_run(LIM)


def _set(column, row, col, value):  # type: ignore[no-untyped-def]
    def plant(d):  # type: ignore[no-untyped-def]
        d[column][row, col] = value

    return plant


def _step_u(row, col, times):  # type: ignore[no-untyped-def]
    """From ``row`` on, shift u_cmd so that its change at ``row`` is ``times`` the limit."""

    def plant(d):  # type: ignore[no-untyped-def]
        u = d["u_cmd"]
        u[row:, col] += times * LIM.a_max[col] * SP - (u[row, col] - u[row - 1, col])

    return plant


def _unhold(row):  # type: ignore[no-untyped-def]
    def plant(d):  # type: ignore[no-untyped-def]
        d["watchdog"][row] = 0.0

    return plant


HI6 = float(LIM.q_hi[6])
# id: (plant, invariant caught (None: nothing), row, entry, value, others allowed to see it)
PLANTED = {
    "joint": (_set("q", 500, 6, HI6 + 2e-3), "joint_limit", 500, "qa4", HI6 + 2e-3, ()),
    "joint_within_tol": (_set("q", 500, 6, HI6 + 0.5e-3), None, 0, "", 0.0, ()),
    "nan_command": (_set("u_cmd", 700, 3, np.nan), "finite_command", 700, "qa2_dot", np.nan, ()),
    "inf_command": (
        _set("u_cmd", 700, 3, -np.inf),
        "finite_command",
        700,
        "qa2_dot",
        -np.inf,
        ("velocity_command", "acceleration_command"),
    ),  # fmt: skip
    "measured_speed": (_set("u_meas", 900, 4, 2.0 * 1.06), "velocity_measured", 900, "qa3_dot", 2.12, ()),
    "measured_speed_within_tol": (_set("u_meas", 900, 4, 2.0 * 1.04), None, 0, "", 0.0, ()),
    "acceleration": (_step_u(1200, 5, 1.01), "acceleration_command", 1200, "qa4_dot", 1.01 * 0.8, ()),
    "acceleration_within": (_step_u(1200, 5, 0.99), None, 0, "", 0.0, ()),
    "force": (_set("force", 300, slice(None), [3.31, 0.0, 0.0]), "force", 300, "|force|", 3.31, ()),
    "nan_force": (_set("force", 300, 1, np.nan), "force", 300, "|force|", np.nan, ()),
    "watchdog": (_unhold(1102), "watchdog", 1102, "silence [s], not held", 1.102 - LAST, ()),
    # silence 0.102 s: past the timeout, not past it plus one slave period
    "watchdog_within_a_period": (_unhold(1100), None, 0, "", 0.0, ()),
}


@pytest.mark.parametrize("case", PLANTED)
def test_each_checker_catches_its_planted_violation_and_only_it(case):
    plant, invariant, row, entry, value, others = PLANTED[case]
    d = {k: v.copy() for k, v in CLEAN.items()}
    plant(d)
    found = check_run(d, LIM)
    if invariant is None:
        assert found == []
        return
    assert {v.invariant for v in found} == {invariant, *others}
    v = next(v for v in found if v.invariant == invariant)
    assert (v.rows, v.row, v.t, v.entry) == (1, row, pytest.approx(row * DT), entry)
    assert v.value == pytest.approx(value, rel=1e-9, nan_ok=True)


def test_a_velocity_command_past_its_limit_reached_within_the_acceleration_limit():
    lim = LIM
    d = {k: v.copy() for k, v in CLEAN.items()}
    ramp = np.minimum(np.arange(len(d["t"])) * DT * 0.9, 1.25)  # base v to 1.25 m/s at 0.9 m/s^2
    d["u_cmd"][:, 0] = np.repeat(ramp[::2], 2)[: len(ramp)]
    d["u_meas"][:, 0] = d["u_cmd"][:, 0]
    found = check_run(d, lim)
    assert [v.invariant for v in found] == ["velocity_command"]
    first = int(np.argmax(d["u_cmd"][:, 0] > 1.2 * (1 + 1e-9)))
    assert (found[0].row, found[0].entry) == (first, "v")


def test_the_stale_command_rule():
    d = {k: v.copy() for k, v in CLEAN.items()}
    d["fwd_age"][600] = LIM.max_age + 0.01  # one slave tick with an old command, not held
    (v,) = check_run(d, LIM)
    assert (v.invariant, v.row, v.entry, v.value) == (
        "watchdog",
        600,
        "command age [s], not held",
        LIM.max_age + 0.01,
    )


def test_limits_need_a_per_tick_log_and_known_fields():
    with pytest.raises(ConfigError, match="log_period"):
        Limits.of(run_config_from_dict({"rates": {"log_period": 0.01}}))
    with pytest.raises(ConfigError, match="max_forse"):
        Limits.of(run_config_from_dict({}), max_forse=1.0)


# The passivity layer's ledgers [J] of a clean synthetic run, closed forms: each side's IN
# grows linearly, each RECV is the other side's IN one LAG old, each OUT sits on its
# RECV (the damper's clamp binding throughout, the tightest a correct layer gets).
LAG = 0.05  # [s]
RATE = {"master IN": (0.01, 0.004), "slave IN": (0.02, 0.003)}  # [W], (linear, angular)
LIM_TDPA = replace(LIM, passivity="tdpa")


def _ledgers(n: int = 2000) -> dict[str, np.ndarray]:
    t = np.arange(n) * DT
    IN_m, IN_s = (np.outer(t, RATE[k]) for k in ("master IN", "slave IN"))
    RECV_m, RECV_s = (np.outer(np.maximum(t - LAG, 0.0), RATE[k]) for k in ("slave IN", "master IN"))
    return {
        "t": t,
        "tdpa_energy": np.concatenate([IN_m, RECV_m, IN_s, RECV_s], axis=1),
        "tdpa_recv": np.concatenate([RECV_m, RECV_s], axis=1),
    }


def _energy_checks(d, lim):  # type: ignore[no-untyped-def]
    return [v for v in (check_link_energy(d, lim), check_energy_ledger(d, lim)) if v is not None]


def test_the_clean_ledgers_keep_the_energy_invariants_in_every_mode():
    d = _ledgers()
    assert _energy_checks(d, LIM_TDPA) == []
    assert _energy_checks({"t": d["t"]}, LIM) == []  # the layer off: nothing to check
    # observe: the ledgers only watch, so an OUT past its RECV (the energy the link
    # would create) is what the mode shows, not a fault
    d["tdpa_energy"][:, 2:4] *= 3.0
    assert _energy_checks(d, replace(LIM, passivity="observe")) == []
    assert [v.invariant for v in _energy_checks(d, LIM_TDPA)] == ["link_energy", "energy_ledger"]
    (missing,) = _energy_checks({"t": d["t"]}, LIM_TDPA)
    assert (missing.invariant, missing.entry) == ("energy_ledger", "tdpa columns missing")


def _shift(column, row, col, by):  # type: ignore[no-untyped-def]
    """From ``row`` on, add ``by`` (a number, or a function of the clean column) to an entry."""

    def plant(d):  # type: ignore[no-untyped-def]
        x = d[column][row:, col]
        x += by(x) if callable(by) else by

    return plant


def _recv_twice(d):  # type: ignore[no-untyped-def]
    # master RECV from row 500 on: what arrived credited twice, and the clamped OUT with it
    for column, col in (("tdpa_recv", 0), ("tdpa_energy", 2)):
        d[column][500:, col] *= 2.0


def _dip(d):  # type: ignore[no-untyped-def]
    d["tdpa_recv"][800, 3] = np.nextafter(d["tdpa_recv"][799, 3], -np.inf)  # one ulp below the last


_CLEAN_E = _ledgers()
_TOL_AT_1200 = E_REL_TOL * _CLEAN_E["tdpa_recv"][1200, 0]
# id: (plant, [(invariant, row, rows, entry)] expected)
PLANTED_ENERGY = {
    "recv_credited_twice": (_recv_twice, [
        ("link_energy", 500, 1500, "slave IN - master OUT lin [J]"),
        ("energy_ledger", 500, 1500, "master RECV lin [J], above slave IN"),
    ]),
    "out_above_recv": (_shift("tdpa_energy", 1200, 2, lambda x: 3.0 * E_REL_TOL * x), [
        ("energy_ledger", 1200, 800, "master OUT lin [J], above master RECV"),
    ]),
    "out_above_recv_within_tol": (_shift("tdpa_energy", 1200, 2, 0.5 * _TOL_AT_1200), []),
    "recv_dips_by_an_ulp": (_dip, [("energy_ledger", 800, 1, "slave RECV ang [J], decreased")]),
    "slave_out_above_master_in": (_shift("tdpa_energy", 1500, 6, lambda x: 2.0 * x), [
        ("link_energy", 1500, 500, "master IN - slave OUT lin [J]"),
        ("energy_ledger", 1500, 500, "slave OUT lin [J], above slave RECV"),
    ]),
}  # fmt: skip


@pytest.mark.parametrize("case", PLANTED_ENERGY)
def test_each_energy_rule_catches_its_planted_ledger_fault(case):
    plant, expected = PLANTED_ENERGY[case]
    d = {k: v.copy() for k, v in _CLEAN_E.items()}
    plant(d)
    found = _energy_checks(d, LIM_TDPA)
    assert [(v.invariant, v.row, v.rows, v.entry) for v in found] == expected


def _case2_fast(duration: float) -> object:
    """Case 2 with the fast gains k3 = 2, k4 = 3 and the layer, logged every tick."""
    over = ["master.k3=2", "master.k4=3", "link.passivity=tdpa", "plant.kind=kinematic",
            f"duration={duration}", "rates.log_period=0.001"]  # fmt: skip
    return run_config_from_dict(case_tables("case2"), over)


def _run_crediting_twice(config, bug: bool) -> dict[str, np.ndarray]:  # type: ignore[no-untyped-def]
    """Step a session tick by tick; with ``bug``, the master's layer sums what it receives.

    After each master tick the feedback in use is credited once more to the master's
    RECV, as a layer would that adds every message it looks up (a duplicate, or a late
    message used again, counted each time) instead of keeping the max.
    """
    s = Session(config)
    km = config.rates.ticks(config.rates.master_period)
    X_m = s.passivity[0]
    while s.tick < s.n_ticks:
        s.step()
        if bug and (s.tick - 1) % km == 0:
            in_use = s.backward.state[-1]  # the line's current row
            X_m[PV.X_RECV : PV.X_RECV + 2] += in_use[TK.BW_ENERGY : TK.BW_ENERGY + 2]
    return s.recorder.arrays()


def test_a_layer_that_credits_what_it_receives_twice_breaks_the_energy_invariants():
    config = _case2_fast(6.0)
    lim = Limits.of(config)
    right = _run_crediting_twice(config, bug=False)
    assert check_run(right, lim) == []
    assert right["tdpa_power"][:, 0].sum() > 0  # the master's damper had work to do
    wrong = _run_crediting_twice(config, bug=True)
    found = {v.invariant: v for v in check_run(wrong, lim)}
    assert set(found) == {"link_energy", "energy_ledger"}, found
    assert found["energy_ledger"].entry.startswith("master RECV")
    assert found["link_energy"].entry.startswith("slave IN - master OUT")
    # the link's own energy of docs/delay.md goes below zero: the energy the bug created
    E = wrong["tdpa_energy"]
    assert (E[:, 0:2] + E[:, 4:6] - E[:, 2:4] - E[:, 6:8]).min() < -1e-3


def test_the_random_operator_is_seeded_and_does_what_it_says():
    s = draw_script(3, 20.0)
    again = draw_script(3, 20.0)
    np.testing.assert_array_equal(s.d, again.d)
    assert not np.array_equal(s.d, draw_script(4, 20.0).d)
    half_box = 0.5 * np.asarray(load_robot().omni.workspace)
    assert np.all(np.abs(s.d) <= half_box) and np.ptp(s.d, axis=0).min() > 0.01
    # clutch chatter: flips no faster than 50 Hz cycles allow, and some that fast
    gaps = np.diff(s.toggles)
    assert gaps.size > 10 and gaps.min() >= MIN_FLIP and np.sum(gaps < 0.05) > 5
    # non-finite stretches report what they say
    assert len(s.bad) > 0
    start, end, what, value = s.bad[0]
    mid = 0.5 * (start + end)
    got = s.displacement(mid) if what in (0, 2) else s.rotation_change(mid)
    assert np.all(np.isnan(got)) if np.isnan(value) else np.all(got == value)


def test_the_random_device_samples_as_it_reads_and_runs_from_a_config():
    seed, duration = 5, 20.0
    dev = random_device(seed, duration)
    ts = np.arange(0, 20000) * 0.001
    p, R, c = dev.samples(ts)
    for i in (0, 17, 950, 2999, 19999):
        st = dev.read(ts[i])
        np.testing.assert_allclose(p[i], st.position, rtol=0, atol=1e-15)
        np.testing.assert_allclose(R[i], st.rotation, rtol=0, atol=1e-15)
        assert c[i] == st.clutch
    # the non-finite samples are exactly those inside the script's stretches
    bad = draw_script(seed, duration).bad
    assert {0, 1} <= set(bad[:, 2]) | ({0, 1} if 2 in bad[:, 2] else set())
    for what, got in ((0, ~np.isfinite(p).all(axis=1)), (1, ~np.isfinite(R).all(axis=(1, 2)))):
        inside = np.zeros(ts.size, dtype=bool)
        for start, end, kind, _ in bad:
            if kind in (what, 2):
                inside |= (ts >= start) & (ts < end)
        np.testing.assert_array_equal(got, inside)
    config = run_config_from_dict({"duration": duration, "device": {"input": "random", "seed": seed}})
    built = make_device(config)
    assert type(built) is ScriptedDevice
    np.testing.assert_array_equal(built.samples(ts)[0], p)


def test_draws_cover_the_faults_the_campaign_claims():
    configs = [draw_config(11, i) for i in range(200)]
    ch = [c.link.channel for c in configs]
    assert {c.slave.method for c in configs} == {"smooth", "thesis"}
    assert {c.slave.allow_base_motion for c in configs} == {True, False}
    assert {x.policy for x in ch} == {"ordered", "thesis"}
    assert {c.link.mode for c in configs} == {"both", "feedback"}
    assert {c.plant.kind for c in configs} == {"mujoco", "kinematic"}
    assert max(x.delay for x in ch) > 2.5 and min(x.delay for x in ch) == 0.0
    assert max(x.loss for x in ch) > 0.9 and max(x.duplicate for x in ch) > 0.4
    assert max(x.jitter for x in ch) > 0.4
    assert all(c.rates.log_period == c.rates.physics_dt for c in configs)
    layer = [c.link.passivity for c in configs]
    assert all(45 < layer.count(m) < 90 for m in ("off", "observe", "tdpa"))  # a third each
    fast = [c for c in configs if c.link.passivity == "tdpa" and c.master.k3 >= FAST_K3[0]]
    assert len(fast) > 20 and all(c.master.k4 == 1.5 * c.master.k3 for c in fast)
    assert draw_config(11, 7) == configs[7]


# A CI-size campaign: 250 sessions of 2 s of operator time (plus the forward delay), on
# two processes; about a minute on two loaded cores.
CI_SESSIONS, CI_SEED, CI_DURATION = 250, 2024, 2.0


@pytest.fixture(scope="module")
def ci_campaign():  # type: ignore[no-untyped-def]
    return run_campaign(CI_SESSIONS, CI_SEED, workers=2, duration=CI_DURATION)


@pytest.mark.parametrize("invariant", [*CHECKS, "error"])
def test_the_ci_campaign_breaks_no_invariant(ci_campaign, invariant):
    summary, results = ci_campaign
    assert summary.done == CI_SESSIONS
    broke = [f"{r.name}: {v}" for r in results for v in r.violations if v.invariant == invariant] + [
        f"{r.name}: {r.error}" for r in results if invariant == "error" and r.error
    ]
    assert summary.by_invariant[invariant] == len(broke)
    assert broke == [], f"{len(broke)} sessions; first: {broke[:3]}"


def test_the_ci_campaign_exercised_the_faults(ci_campaign):
    summary, results = ci_campaign
    ex = summary.exercised
    assert ex["watchdog"] > 0.05 and ex["master_hold"] > 0.02 and ex["pen_not_finite"] > 0.005
    assert ex["base_moving"] > 0.02 and 0.3 < ex["clutch"] < 0.95
    assert sum(r.exercised["watchdog"] > 0.3 for r in results) > 10  # long silences too
    assert sum(r.exercised["damping"] > 0.05 for r in results) > 10  # the layer's dampers worked


def test_a_failing_session_is_saved_and_mmteleop_run_replays_it_exactly(tmp_path, capsys):
    # planted: a force limit far below the master's 3.3 N, which the runs reach
    tight = {"max_force": 0.5}
    summary, results = run_campaign(3, 99, out=tmp_path / "c", duration=1.0, limits=tight)
    assert summary.by_invariant["force"] >= 1
    failed = next(r for r in results if any(v.invariant == "force" for v in r.violations))
    saved = tmp_path / "c" / "failures" / f"{failed.name}.toml"
    detail = json.loads(saved.with_suffix(".json").read_text())
    assert main(["run", str(saved), "--out", str(tmp_path / "replay")]) == 0
    again = check_folder(tmp_path / "replay", **tight)
    assert [asdict(v) for v in again] == detail["violations"]
    assert again == list(failed.violations)
    capsys.readouterr()
    plain = check_folder(tmp_path / "replay")  # the command checks the run's own limits
    assert main(["campaign", "--check", str(tmp_path / "replay")]) == (1 if plain else 0)
    assert capsys.readouterr().out.splitlines()[:-1] == [str(v) for v in plain]
    rows = (tmp_path / "c" / "summary.csv").read_text().splitlines()
    assert len(rows) == 1 + 3 and rows[0].startswith("index,name,wall_s")
    assert json.loads((tmp_path / "c" / "summary.json").read_text())["failed"] == summary.failed


def test_the_command_line(tmp_path, capsys):
    out = tmp_path / "cli"
    status = main(["campaign", "--sessions", "2", "--seed", "5", "--duration", "0.5", "--out", str(out)])
    text = capsys.readouterr().out
    assert "campaign seed 5: 2 of 2 sessions" in text
    assert status == (1 if json.loads((out / "summary.json").read_text())["failed"] else 0)
    assert main(["campaign", "--sessions", "0"]) == 2
    assert "--sessions" in capsys.readouterr().err
