"""The one loop: ``step()`` tick by tick, ``run()`` in stretches and the Python path agree.

There is one tick (:func:`mmteleop.runtime.tick.run_ticks`); ``Session.step`` is that
call for one tick (reading the device through ``read``), ``Session.run`` for stretches
of up to 1000 ticks (the scripted device's ``samples`` for the stretch), and parts that
compiled code cannot run (a device other than the scripted one, a custom plant) are
served by Python around single compiled ticks. These tests hold the three to bit
equality: a check of the stretch bookkeeping and of the Python path, not of what the
loop computes (that is judged against stored references and closed forms in
test_loop_regression.py, test_runtime.py and the oracle tests).
"""

from __future__ import annotations

import numpy as np
import pytest

from mmteleop.experiments.cases import case_tables
from mmteleop.runtime.config import run_config_from_dict
from mmteleop.runtime.session import Session
from mmteleop.sim import KinematicPlant

VARIANTS = [
    ("case2", ["plant.kind=mujoco", "duration=2.5"]),
    (
        "case2",
        [
            "plant.kind=kinematic",
            "link.mode=both",
            "link.channel.loss=0.2",
            "link.channel.duplicate=0.3",
            "link.channel.jitter=0.3",
            "link.channel.policy=ordered",
            "duration=2.5",
        ],
    ),  # fmt: skip
    # a watchdog that trips: silence and staleness holds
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
            "duration=2.5",
        ],
    ),  # fmt: skip
    (
        "case1",
        [
            "plant.kind=kinematic",
            "master.frame=base",
            "rates.master_period=0.002",
            "rates.slave_period=0.005",
            "rates.log_period=0.01",
            "device.clutch_from=0.4321",
            "duration=2.5",
        ],
    ),  # fmt: skip
]


def _config(case: str, overrides: list[str]):  # type: ignore[no-untyped-def]
    return run_config_from_dict(case_tables(case), overrides)


def _assert_same_session(a: Session, b: Session) -> None:
    ra, rb = a.recorder.arrays(), b.recorder.arrays()
    assert ra.keys() == rb.keys()
    for k in ra:
        assert np.array_equal(ra[k], rb[k], equal_nan=True), k
    assert a.tick == b.tick and a.plant.time == b.plant.time
    sa, sb = a.plant.state(), b.plant.state()
    assert np.array_equal(sa.q, sb.q) and np.array_equal(sa.u, sb.u)
    for la, lb in ((a.forward, b.forward), (a.backward, b.backward)):
        assert la.stats == lb.stats and len(la) == len(lb)
        da, db = la.in_use(a.tick * 1e-3), lb.in_use(b.tick * 1e-3)
        assert (da is None) == (db is None)
        if da is not None:
            assert (da.message.seq, da.message.t_send, da.age) == (db.message.seq, db.message.t_send, db.age)
    wa, wb = a.watchdog, b.watchdog
    assert (wa.last_seq, wa.last_arrival, wa.reason) == (wb.last_seq, wb.last_arrival, wb.reason)
    assert np.array_equal(a.slave.state.u_prev, b.slave.state.u_prev)
    assert a.slave.base_moving == b.slave.base_moving
    for x, y in zip(a.master.state, b.master.state, strict=True):
        assert np.array_equal(x, y, equal_nan=True)
    oa, ob = a.master_output, b.master_output
    assert oa is not None and ob is not None and oa.status == ob.status
    assert np.array_equal(oa.force, ob.force) and np.array_equal(oa.command.twist_ee, ob.command.twist_ee)
    assert np.array_equal(a.device.last_force, b.device.last_force)  # type: ignore[attr-defined]


@pytest.mark.parametrize(
    ("case", "overrides"), VARIANTS, ids=[f"{c}-{i}" for i, (c, _) in enumerate(VARIANTS)]
)
def test_step_tick_by_tick_equals_run_in_stretches(case: str, overrides: list[str]) -> None:
    config = _config(case, overrides)
    a = Session(config)
    assert a.compiled_unsupported is None
    a.run()
    b = Session(config)
    while b.tick < b.n_ticks:
        b.step()
    _assert_same_session(a, b)
    # the variants exercise what they are meant to
    if "link.channel.loss=0.2" in overrides:
        assert a.backward.stats.lost > 0 and a.backward.stats.duplicated > 0
    if "watchdog.timeout=0.02" in overrides:
        held = a.recorder.arrays()["watchdog"]
        assert 0 < held.mean() < 1


def test_switching_between_step_and_run_midway() -> None:
    config = _config("case6", ["plant.kind=mujoco", "duration=3"])
    a = Session(config)
    a.run(should_stop=lambda: a.tick >= 1500)
    assert a.tick == 2000  # polled every 1000 ticks
    for _ in range(321):
        a.step()
    a.run()
    b = Session(config)
    b.run()
    _assert_same_session(a, b)


def test_progress_and_stop_are_polled_every_1000_ticks() -> None:
    config = _config("case1", ["plant.kind=kinematic", "duration=3.5"])
    seen: list[tuple[int, int]] = []
    s = Session(config)
    s.run(progress=lambda done, total: seen.append((done, total)))
    assert seen == [(1000, 3500), (2000, 3500), (3000, 3500)]
    assert s.recorder.n == 3500


class _Device:
    """Not a ScriptedDevice: the Python path reads it every master tick."""

    def __init__(self, inner):  # type: ignore[no-untyped-def]
        self.inner, self.max_force = inner, inner.max_force
        self.forces = 0

    def read(self, t):  # type: ignore[no-untyped-def]
        return self.inner.read(t)

    def write_force(self, t, force):  # type: ignore[no-untyped-def]
        self.forces += 1
        self.inner.write_force(t, force)

    @property
    def last_force(self):  # type: ignore[no-untyped-def]
        return self.inner.last_force


class _Plant:
    """Not a stock plant: Python measures and steps it around each compiled tick."""

    def __init__(self, inner: KinematicPlant) -> None:
        self.inner, self.dt = inner, inner.dt
        self.steps = 0

    def reset(self, q0):  # type: ignore[no-untyped-def]
        self.inner.reset(q0)

    def step(self, u_cmd, n=1):  # type: ignore[no-untyped-def]
        self.steps += n
        self.inner.step(u_cmd, n)

    @property
    def time(self) -> float:
        return self.inner.time

    def state(self):  # type: ignore[no-untyped-def]
        return self.inner.state()


def test_parts_compiled_code_cannot_run_go_through_python_around_the_same_tick() -> None:
    config = _config("case3", ["plant.kind=kinematic", "link.channel.policy=ordered", "duration=2.5"])
    a = Session(config)
    a.run()
    device = _Device(a.device.__class__(a.device._displacement))  # type: ignore[attr-defined]
    plant = _Plant(KinematicPlant(config.plant))
    b = Session(config, device=device, plant=plant)  # type: ignore[arg-type]
    assert "device _Device" in (b.compiled_unsupported or "")
    b.run()
    _assert_same_session(a, b)
    assert device.forces == plant.steps == b.n_ticks  # 1 kHz master, one force per master tick
    c = Session(config, plant=_Plant(KinematicPlant(config.plant)))  # type: ignore[arg-type]
    assert "plant _Plant" in (c.compiled_unsupported or "")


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
    out = []
    for stretches in (True, False):
        plant = MujocoPlant(PlantConfig(kp=(1e5,) * 7, arm_acceleration_limited=False), robot)
        s = Session(config, plant=plant)
        with pytest.raises(PlantDivergedError, match="BADQACC") as err:
            if stretches:
                s.run()
            while s.tick < s.n_ticks:
                s.step()
        out.append((s.tick, s.recorder.n, s.plant.time, str(err.value)))
    assert out[0] == out[1]
    assert 0 < out[0][0] < 2000
