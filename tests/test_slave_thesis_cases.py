"""method="thesis" in thesis cases 4-6 (moving base) against what section 7.3.2 reports.

The thesis gives no numbers for its overshoots, only words: "some small overshoots"
(case 4, Fig. 7.4), "some overshoot" (case 5, Fig. 7.6), "only small overshoots" (case 6,
Fig. 7.8), a smooth transition between fixed and moving base, and a manipulability kept
above the threshold once the base has moved (Figs. 7.5, 7.7, 7.9). docs/slave.md
("method="thesis" in cases 4-6") reads "small" as a peak overshoot of at most 10 % of
the range of the desired motion on each axis, and measures both readings of the limit
hierarchy against it.
"""

from __future__ import annotations

import numpy as np
import pytest

from mmteleop.experiments.suite import Job, run_job

PLANT = "plant.kind=kinematic"
THESIS = "slave.method=thesis"
SMALL = 0.10  # peak overshoot / range of the desired motion, per axis (docs/slave.md)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("thesis_cases")
    jobs = [Job(c, c, (PLANT, THESIS)) for c in ("case4", "case5", "case6")]
    jobs.append(Job("case5_printed", "case5", (PLANT, THESIS, "slave.thesis_hierarchy=printed")))
    return {j.name: (run_job(j, out), out / j.name) for j in jobs}


def _relative_overshoot(metrics: dict, folder) -> dict[str, float]:
    """Peak overshoot per axis divided by the range of the desired change on that axis."""
    d = np.load(folder / "timeseries.npz")["desired_change"]
    d = d[np.all(np.isfinite(d), axis=1)]
    span = d.max(axis=0) - d.min(axis=0)
    return {a: metrics["peak_overshoot"][a] / span[i] for i, a in enumerate("xyz")}


@pytest.mark.parametrize("case", ["case4", "case5", "case6"])
def test_thesis_method_moving_base_cases_have_small_overshoots(runs, case):
    m, folder = runs[case]
    assert m["stability"]["stable"], m["stability"]
    rel = _relative_overshoot(m, folder)
    assert max(rel.values()) <= SMALL, rel
    assert m["base_switches"]["count"] >= 1  # the base did move, and stopped again
    assert m["base_switches"]["max_velocity_jump"] < 0.05  # smooth transition [m/s]
    assert m["manipulability"]["final"] >= m["manipulability"]["delta_l"]  # Figs. 7.5-7.9


def test_printed_hierarchy_overshoots_far_more_than_the_thesis_reports(runs):
    """(4.4) as printed: an active limit is not made up for by the other joints."""
    strict, printed = runs["case5"], runs["case5_printed"]
    rel_printed = _relative_overshoot(*printed)
    assert rel_printed["z"] > 1.0  # more than the whole desired z motion
    assert max(rel_printed.values()) > 10 * max(_relative_overshoot(*strict).values())


def test_strict_hierarchy_makes_up_for_an_active_limit_and_printed_does_not():
    """(2.26): the other joints take over the twist a joint in its limit task cannot give."""
    from mmteleop.control.slave import SlaveConfig, SlaveController

    rng = np.random.default_rng(31)
    base = dict(method="thesis", ee_frame="flange", limit_acceleration=False)
    cfg_strict, cfg_printed = SlaveConfig(**base), SlaveConfig(**base, thesis_hierarchy="printed")
    checked = 0
    for _ in range(20):
        # fresh controllers: the same base state, so the same unconstrained solution u0
        strict, printed = SlaveController(cfg_strict), SlaveController(cfg_printed)
        q_hi = strict.robot.q_upper
        q = strict.robot.q_home.copy()
        q[3:] += rng.uniform(-0.2, 0.2, 7)
        q[9] = q_hi[9] - 0.05  # the flange roll inside its limit zone
        tw = np.r_[rng.normal(size=3) * 0.05, 0.0, 0.0, 0.3]  # rolls it further in
        a, b = strict.step(q, tw, 0.001), printed.step(q, tw, 0.001)
        assert a.active_limits == b.active_limits  # (4.2) tests the same u0
        if a.active_limits != (6,):
            continue  # the other joints' share of the twist rolls the flange back out
        assert a.u[8] == b.u[8] == strict.config.delta  # driven out at delta (4.3)
        assert a.diagnostics["velocity_scale"] == 1.0
        assert a.diagnostics["residual"] < 1e-9  # six joints left span the twist
        assert b.diagnostics["residual"] > 0.1  # (4.4) as printed misses it
        checked += 1
    assert checked >= 10
