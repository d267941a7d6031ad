"""The compiled loop (runtime._fused) is the per-tick loop, bit for bit.

``Session.run`` runs compiled when the parts allow it; ``Session(compiled=False)`` steps
the same session tick by tick through the Python objects. Every recorded column, every
channel counter, the messages left in the lines, the watchdog, the controllers' state and
the plant must come out identical, over the thesis cases on both plants and over the
options that change the code path (policies, loss, duplication, rates, frames, methods,
a tripping watchdog), and when a run switches between the two loops halfway.
"""

from __future__ import annotations

import numpy as np
import pytest

from mmteleop.experiments.cases import case_tables
from mmteleop.runtime.config import run_config_from_dict
from mmteleop.runtime.session import Session

VARIANTS = [
    ("case1", ["plant.kind=mujoco"]),
    ("case2", ["plant.kind=mujoco", "duration=6"]),
    ("case3", ["plant.kind=kinematic"]),
    ("case3", ["plant.kind=mujoco", "link.channel.policy=ordered", "duration=5"]),
    ("case5", ["plant.kind=mujoco", "duration=8"]),
    ("case6", ["plant.kind=kinematic", "link.channel.policy=ordered"]),
    (
        "case2",
        [
            "plant.kind=kinematic",
            "link.mode=both",
            "link.channel.loss=0.2",
            "link.channel.duplicate=0.3",
            "link.channel.jitter=0.3",
            "link.channel.policy=ordered",
            "duration=5",
        ],
    ),  # fmt: skip
    (
        "case3",
        ["plant.kind=kinematic", "link.channel.loss=0.3", "link.channel.duplicate=0.5", "duration=5"],
    ),  # fmt: skip
    # a watchdog that trips: silence and staleness reasons in the feedback
    (
        "case2",
        [
            "plant.kind=kinematic",
            "link.mode=both",
            "link.channel.delay=0.05",
            "link.channel.jitter=0.2",
            "link.channel.policy=ordered",
            "link.channel.loss=0.5",
            "watchdog.timeout=0.02",
            "watchdog.max_age=0.12",
            "duration=4",
        ],
    ),  # fmt: skip
    ("case4", ["plant.kind=kinematic", "master.frame=base", "slave.method=thesis", "duration=6"]),
    (
        "case1",
        [
            "plant.kind=kinematic",
            "master.frame=world",
            "rates.master_period=0.002",
            "rates.slave_period=0.005",
            "rates.log_period=0.01",
            "duration=5",
        ],
    ),  # fmt: skip
    ("case1", ["plant.kind=mujoco", "device.clutch_from=1.2345", "duration=4"]),
]


def _config(case: str, overrides: list[str]):  # type: ignore[no-untyped-def]
    return run_config_from_dict(case_tables(case), overrides)


def _same_payload(a: object, b: object) -> bool:
    da, db = vars(a), vars(b)
    if da.keys() != db.keys():
        return False
    return all(
        np.array_equal(x, y, equal_nan=True) if isinstance(x, np.ndarray) else (x == y or x != x and y != y)
        for x, y in ((da[k], db[k]) for k in da)
    )


def _assert_same_session(a: Session, b: Session) -> None:
    ra, rb = a.recorder.arrays(), b.recorder.arrays()
    assert ra.keys() == rb.keys()
    for k in ra:
        assert ra[k].shape == rb[k].shape, k
        assert np.array_equal(ra[k], rb[k], equal_nan=True), k
    assert a.tick == b.tick and a.timings.ticks == b.timings.ticks
    assert a.plant.time == b.plant.time
    sa, sb = a.plant.state(), b.plant.state()
    assert np.array_equal(sa.q, sb.q) and np.array_equal(sa.u, sb.u) and np.array_equal(sa.tau, sb.tau)
    for la, lb in ((a.forward, b.forward), (a.backward, b.backward)):
        assert la.stats == lb.stats
        assert la._seq == lb._seq and la._last_send == lb._last_send
        assert la._last_receive == lb._last_receive
        assert la._uniforms[la._u_next :][:50] == lb._uniforms[lb._u_next :][:50]  # same stream ahead
        ha = [(m.seq, m.t_send) for m in la._history[la._start :]]
        hb = [(m.seq, m.t_send) for m in lb._history[lb._start :]]
        assert ha == hb
        fa = sorted(la._flight, key=lambda f: f[:3])
        fb = sorted(lb._flight, key=lambda f: f[:3])
        assert [f[:3] for f in fa] == [f[:3] for f in fb]
        for xa, xb in zip(fa, fb, strict=True):
            assert (xa[3].seq, xa[3].t_send) == (xb[3].seq, xb[3].t_send)
            assert _same_payload(xa[3].payload, xb[3].payload)
        ca, cb = la._current, lb._current
        assert (ca is None) == (cb is None)
        if ca is not None:
            assert (ca.seq, ca.t_send) == (cb.seq, cb.t_send)  # type: ignore[union-attr]
            assert _same_payload(ca.payload, cb.payload)  # type: ignore[union-attr]
        for ma, mb in zip(la._history[la._start :], lb._history[lb._start :], strict=True):
            assert _same_payload(ma.payload, mb.payload)
    wa, wb = a.watchdog, b.watchdog
    assert (wa.last_seq, wa.last_arrival, wa.reason) == (wb.last_seq, wb.last_arrival, wb.reason)
    assert a._watchdog_hold == b._watchdog_hold and a._slave_sc == b._slave_sc
    assert np.array_equal(a._u_cmd, b._u_cmd) and np.array_equal(a._twist_applied, b._twist_applied)
    assert np.array_equal(a._fwd_age, b._fwd_age, equal_nan=True)
    assert np.array_equal(a._bwd_age, b._bwd_age, equal_nan=True)
    assert a.slave._moving == b.slave._moving and np.array_equal(a.slave._u_prev, b.slave._u_prev)
    assert np.array_equal(a.master._S, b.master._S) and np.array_equal(a.master._I, b.master._I)
    assert (a.master.start is None) == (b.master.start is None)
    if a.master.start is not None:
        assert _same_payload(a.master.start, b.master.start)
    oa, ob = a._master_out, b._master_out
    assert (oa is None) == (ob is None)
    if oa is not None:
        assert _same_payload(oa.command, ob.command)  # type: ignore[union-attr]
        for k, x in vars(oa).items():
            if k != "command":
                y = getattr(ob, k)
                assert np.array_equal(x, y, equal_nan=True) if isinstance(x, np.ndarray) else x == y, k
    assert _same_payload(a._pen, b._pen)
    assert np.array_equal(a.device.last_force, b.device.last_force)  # type: ignore[attr-defined]


@pytest.mark.parametrize(
    ("case", "overrides"), VARIANTS, ids=[f"{c}-{i}" for i, (c, _) in enumerate(VARIANTS)]
)
def test_compiled_run_equals_tick_by_tick(case: str, overrides: list[str]) -> None:
    config = _config(case, overrides)
    a = Session(config)
    assert a.compiled_unsupported is None
    a.run()
    b = Session(config, compiled=False)
    assert b.compiled_unsupported == "compiled=False"
    b.run()
    _assert_same_session(a, b)
    # the variants exercise what they are meant to
    stats = a.backward.stats
    if "link.channel.loss=0.3" in overrides or "link.channel.loss=0.2" in overrides:
        assert stats.lost > 0 and stats.duplicated > 0
    if "watchdog.timeout=0.02" in overrides:
        held = a.recorder.arrays()["watchdog"]
        assert 0 < held.mean() < 1
        reasons = {f[3].payload.status for f in a.backward._flight}
        assert any(r.startswith("no fresh command for") for r in reasons), reasons


def test_switching_between_the_loops_midway() -> None:
    """Compiled, then tick by tick, then compiled again: the same as tick by tick."""
    config = _config("case6", ["plant.kind=mujoco", "duration=4"])
    a = Session(config)
    a.run(should_stop=lambda: a.tick >= 1500)
    assert a.tick == 2000  # polled every 1000 ticks
    for _ in range(777):
        a.step()
    mid = a.tick
    a.run()
    b = Session(config, compiled=False)
    b.run()
    assert mid == 2777
    _assert_same_session(a, b)


def test_progress_and_stop_are_polled_every_1000_ticks() -> None:
    config = _config("case1", ["plant.kind=kinematic", "duration=3.5"])
    seen: list[tuple[int, int]] = []
    s = Session(config)
    s.run(progress=lambda done, total: seen.append((done, total)))
    assert seen == [(1000, 3500), (2000, 3500), (3000, 3500)]
    assert s.recorder.n == 3500


def test_parts_it_does_not_know_run_tick_by_tick() -> None:
    config = _config("case7_op1", ["plant.kind=kinematic", "duration=0.2"])
    s = Session(config)
    assert "device" in (s.compiled_unsupported or "")
    s.run()
    assert s.tick == 200
    p = Session(_config("case1", ["duration=0.01"]), profile=True)
    assert p.compiled_unsupported == "profiling times each part per tick"


def test_a_diverging_plant_raises_the_same_error_at_the_same_tick(
    tmp_path: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch
) -> None:
    import dataclasses

    from mmteleop.model import load_robot
    from mmteleop.sim import PlantConfig
    from mmteleop.sim.base import PlantDivergedError
    from mmteleop.sim.mujoco_plant import MujocoPlant

    monkeypatch.chdir(tmp_path)  # MuJoCo writes MUJOCO_LOG.TXT into the cwd
    robot = load_robot()
    # unstable drives (as tests/test_sim.py): Kp dt / I far beyond the explicit bound
    robot = dataclasses.replace(robot, arm=dataclasses.replace(robot.arm, effort_limit=np.full(7, 1e12)))
    config = _config("case1", ["plant.kind=mujoco", "duration=2"])
    sessions = []
    for compiled in (True, False):
        plant = MujocoPlant(PlantConfig(kp=(1e5,) * 7, arm_acceleration_limited=False), robot)
        s = Session(config, plant=plant, compiled=compiled)
        with pytest.raises(PlantDivergedError, match="BADQACC") as err:
            s.run()
        sessions.append((s, str(err.value)))
    (a, msg_a), (b, msg_b) = sessions
    assert msg_a == msg_b
    assert 0 < a.tick < 2000
    _assert_same_session(a, b)
