"""Batched runs (experiments/batch.py): threads step sessions at once, rows as if one by one."""

from __future__ import annotations

import threading

import pytest

from mmteleop.experiments import batch
from mmteleop.experiments.sweep import SweepSpec, execute, plan
from mmteleop.runtime import tick as TK
from mmteleop.runtime.session import Session
from mmteleop.sim import _mj_native


def _configs(grid: str, duration: float = 4.0, plant: str = "kinematic") -> list:
    spec = SweepSpec("case2", (grid, "link.channel.delay=0.8"), (f"duration={duration}",), plant)
    return [r.config for r in plan(spec)]


def _no_wall(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "wall_time"} for r in rows]


def test_rows_stepped_in_threads_are_the_rows_of_one_run_after_another():
    configs = _configs("master.k3=0.4,1.2,2.5,3.5")
    got: list[tuple[int, dict]] = []
    threaded = batch.run_rows(configs, threads=3, on_row=lambda i, r: got.append((i, r)))
    alone = batch.run_rows(configs, threads=1)
    assert _no_wall(threaded) == _no_wall(alone)
    assert sorted(i for i, _ in got) == [0, 1, 2, 3] and all(threaded[i] is r for i, r in got)
    assert [r["stability.linear.k3T"] for r in alone] == pytest.approx([0.32, 0.96, 2.0, 2.8], abs=1e-12)


def test_a_local_pool_of_processes_gives_the_same_rows():
    configs = _configs("master.k3=0.5,2.0,3.0", duration=3.0)
    rows: dict[int, dict] = {}
    execute(configs, rows.__setitem__, workers=2)
    assert _no_wall([rows[i] for i in range(3)]) == _no_wall(batch.run_rows(configs, threads=1))


def _count_stretches(monkeypatch) -> dict[str, int]:
    """Count compiled calls of the loop, and those begun while another was running."""
    n = {"inside": 0, "starts": 0, "overlapped": 0}
    lock, compiled = threading.Lock(), TK.compiled_entry

    def counting(kernel, *args):
        entry = compiled(kernel, *args)

        def call(*a):
            with lock:
                n["starts"] += 1
                n["overlapped"] += n["inside"] > 0
                n["inside"] += 1
            try:
                return entry(*a)
            finally:
                with lock:
                    n["inside"] -= 1

        return call

    monkeypatch.setattr(TK, "compiled_entry", counting)
    return n


def test_the_compiled_loop_lets_other_threads_run():
    """run_ticks lets go of the GIL: this thread sees a session's tick count in mid-stretch.

    Holding the GIL, Python here could run only between two compiled stretches of 1000
    ticks, so it would only ever see whole thousands.
    """
    session = Session(_configs("master.k3=0.5", duration=20.0)[0])
    worker = threading.Thread(target=session.run)
    worker.start()
    mid = 0
    while worker.is_alive():
        mid += int(session.loop.si[TK.SI_TICK]) % 1000 != 0
    worker.join()
    assert session.tick == session.n_ticks
    assert mid > 0


def test_an_exception_in_the_caller_stops_the_running_sessions(monkeypatch):
    made: list[Session] = []
    monkeypatch.setattr(batch, "Session", lambda c: made.append(Session(c)) or made[-1])
    configs = _configs("master.k3=0.5", duration=1.0) + _configs("master.k3=1.0,1.5,2.0", duration=30.0)

    def interrupt(i: int, row: dict) -> None:
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        batch.run_rows(configs, threads=2, on_row=interrupt)
    assert made[0].tick == made[0].n_ticks and len(made) < len(configs)
    assert all(s.tick < s.n_ticks for s in made[1:])  # stopped, not run out
    assert not [t for t in threading.enumerate() if t.name.startswith("session")]


@pytest.mark.skipif(not _mj_native.AVAILABLE, reason="MuJoCo's C functions are not registered")
def test_a_session_python_steps_runs_alone_and_gives_its_row(monkeypatch):
    configs = _configs("master.k3=0.5,2.0", duration=2.0, plant="mujoco")
    compiled = batch.run_rows(configs, threads=2)
    monkeypatch.setattr(_mj_native, "AVAILABLE", False)  # the session steps MuJoCo from Python
    assert Session(configs[0]).compiled_unsupported is not None
    n = _count_stretches(monkeypatch)
    python = batch.run_rows(configs, threads=2)
    assert n["starts"] == 2 * 2000 and n["overlapped"] == 0  # tick by tick, one session at a time
    assert _no_wall(python) == _no_wall(compiled)


def test_columns_read_lazily_are_the_arrays_copied() -> None:
    import numpy as np

    from mmteleop.runtime.config import run_config_from_dict

    s = Session(run_config_from_dict({"duration": 0.3}))
    rec = s.run()
    full, lazy = rec.arrays(), rec.columns()
    assert list(lazy) == list(full) and len(lazy) == len(full)  # optional columns left out alike
    for k, a in full.items():
        b = lazy[k]
        np.testing.assert_array_equal(b, a)
        assert b.flags.c_contiguous and not np.shares_memory(b, rec.buffer), k
        assert lazy[k] is b  # copied once
