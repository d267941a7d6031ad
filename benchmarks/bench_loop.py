"""Real-time factor of the whole teleoperation loop, and where the time goes.

Runs an 18 s thesis case (case 2: 1 s delay, fixed base) at 1 kHz master, slave and
physics rates, on the kinematic and on the MuJoCo plant, two ways:

- ``compiled``: ``Session(config).run()``, what every headless run uses: the whole loop
  in compiled stretches of 1000 ticks (``mmteleop.runtime._fused``), MuJoCo stepped from
  compiled code.
- ``tick by tick``: ``Session(config, compiled=False)``: one ``Session.step`` per tick
  through the Python objects (what a run with a simulated operator or a custom part
  uses). The two give the same numbers to the last bit (tests/test_compiled_loop.py).

``RTF`` is simulated time over wall time; ``RTF cpu`` divides by the process' CPU time
instead: on a machine other jobs share, it shows what the loop itself costs when the
scheduler lends its core away. The target is ``RTF >= 30`` with MuJoCo (about 33 us per
tick for everything). The cost split (device, master, channel, slave, physics, logging)
is of the tick-by-tick loop with its timers on (``Session(config, profile=True)``), in
microseconds per 1 ms tick; ``other`` is what no part's timer covers (the plant's state
snapshot, the loop's bookkeeping, the timers). On a shared machine take the best of a
few repeats.

Run: ``.venv/bin/python benchmarks/bench_loop.py [--case case2] [--repeat 3]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from numba import njit

from mmteleop.control._master_kernel import master_step
from mmteleop.control.slave._fast import checked_step
from mmteleop.experiments.cases import case_names, case_tables
from mmteleop.runtime._loop_kernels import ee_pose, log_row
from mmteleop.runtime.config import run_config_from_dict
from mmteleop.runtime.session import Session
from mmteleop.sim._kernels import mujoco_control
from mmteleop.sim._mj_native import mj_step1, mj_step2

PARTS = ("device", "master", "channel", "slave", "physics", "logging")


def _best_run(config, repeat: int, **kwargs) -> tuple[float, float, Session]:  # type: ignore[no-untyped-def]
    """Best (wall, cpu) seconds of ``repeat`` runs of ``Session(config, **kwargs)``."""
    best = None
    for _ in range(repeat):
        s = Session(config, **kwargs)
        t0, c0 = time.perf_counter(), time.process_time()
        s.run()
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        if best is None or wall < best[0]:
            best = (wall, cpu, s)
    assert best is not None
    return best


@njit(cache=True)
def _time_slave(n, q, tw, dt, SL, out):  # type: ignore[no-untyped-def]
    (R_pe, rotate, allow, method, p, dh, jt, qi, tg, lo, hi, vm, am, u, act, diag, u_prev) = SL
    for _ in range(n):
        checked_step(q, tw, dt, R_pe, rotate, allow, u_prev, False, method, p, dh, jt, qi, tg, lo, hi, vm, am,
                     u, act, diag, out)  # fmt: skip


@njit(cache=True)
def _time_master(n, t0, p, R, T, q, frame, P, st_f, st_i, window, res):  # type: ignore[no-untyped-def]
    for k in range(n):  # a clutched step with feedback (flags 36), the pen still
        master_step(t0 + k * 1e-3, p, R, 36, T, q, frame, P, st_f, st_i, window, res)


@njit(cache=True)
def _time_pose_log(n, q, FK, buf, off):  # type: ignore[no-untyped-def]
    z3, z6, z9, e3 = np.zeros(3), np.zeros(6), np.zeros(9), np.eye(3)
    for k in range(n):
        T = ee_pose(q, *FK)
        log_row(buf, k % buf.shape[0], off, 0.0, q, z9, z9, z6, T, True, z6, z3, z3, z3, z3, True,
                False, True, z3, e3, True, False, 0.02, 0, 1.0, 1.0, False)  # fmt: skip


@njit(cache=True)
def _time_mujoco(n, m, d, u, ref, integ, tau, P, S, qpos, qvel, bias, ctrl):  # type: ignore[no-untyped-def]
    for _ in range(n):
        mj_step1(m, d)
        mujoco_control(u, ref, integ, tau, P, S, qpos, qvel, bias, ctrl)
        mj_step2(m, d)


def compiled_split(n: int = 5000) -> dict[str, float]:
    """Each part of a compiled tick alone, in a compiled loop: us per call."""
    config = run_config_from_dict(case_tables("case2"), ["plant.kind=mujoco", "duration=4"])
    s = Session(config)
    s.run()  # a state in the middle of a case: moving, with feedback, clutched
    q = s.plant.state().q
    sl = s.slave
    SL = (sl._R_pe, sl._rotate, False, sl._method, sl._p, sl._dh, sl._jtype, sl._qidx, sl._target,
          sl._q_lo, sl._q_hi, sl._vmax, sl._amax, sl._u, sl._active, sl._diag, sl._u_prev.copy())  # fmt: skip
    tw = np.array([0.05, -0.02, 0.01, 0.0, 0.0, 0.0])
    out = np.empty(9)
    m = s.master
    pen = s._pen
    T = s.ee_pose(q)
    buf = np.zeros((64, s.recorder.buffer.shape[1]))
    plant = s.plant
    qpos, qvel, bias, ctrl = plant._views
    mj_args = (plant.mj_model._address, plant.mj_data._address, np.array(s._u_cmd), plant._ref,
               plant._integ, plant._tau, plant._P, plant._S, qpos, qvel, bias, ctrl)  # fmt: skip
    runs = {
        "slave": lambda k: _time_slave(k, q, tw, 1e-3, SL, out),
        "master": lambda k: _time_master(
            k, 4.0, pen.position, pen.rotation, T, q, m._frame, m._P, m._S, m._I, m._window, np.empty(29)
        ),  # fmt: skip
        "pose+log": lambda k: _time_pose_log(k, q, s._fk_args, buf, s._log_off),
        "physics": lambda k: _time_mujoco(k, *mj_args),
    }
    result = {}
    for name, f in runs.items():
        f(10)
        best = min(_timed(f, n) for _ in range(3))
        result[name] = best / n * 1e6
    return result


def _timed(f, n: int) -> float:  # type: ignore[no-untyped-def]
    t0 = time.perf_counter()
    f(n)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="case2", choices=case_names())
    ap.add_argument("--repeat", type=int, default=3, help="runs per plant and loop; the best is shown")
    args = ap.parse_args()
    # compile (or load) every numba kernel before timing, on both plants and both loops
    for plant in ("kinematic", "mujoco"):
        warm = run_config_from_dict(case_tables(args.case), ["duration=1.5", f"plant.kind={plant}"])
        Session(warm).run()
        Session(warm, compiled=False).run()
    print(f"loop benchmark: {args.case}, 1 kHz master/slave/physics, best of {args.repeat}")
    print(
        f"{'plant':<10s} {'sim [s]':>8s} | {'compiled: wall [s]':>18s} {'RTF':>6s} {'RTF cpu':>8s} "
        f"{'us/tick':>8s} | {'tick by tick: wall [s]':>22s} {'RTF':>6s} {'us/tick':>8s}"
    )
    splits = []
    for plant in ("kinematic", "mujoco"):
        config = run_config_from_dict(case_tables(args.case), [f"plant.kind={plant}"])
        dur = config.duration
        wall, cpu, s = _best_run(config, args.repeat)
        assert s.compiled_unsupported is None
        n = s.timings.ticks
        wall_p, _, _ = _best_run(config, args.repeat, compiled=False)
        print(
            f"{plant:<10s} {dur:8.1f} | {wall:18.3f} {dur / wall:6.1f} {dur / cpu:8.1f} "
            f"{wall / n * 1e6:8.2f} | {wall_p:22.3f} {dur / wall_p:6.1f} {wall_p / n * 1e6:8.2f}"
        )
        w_prof, _, sp = _best_run(config, args.repeat, profile=True)
        tm = sp.timings
        per_tick = [getattr(tm, p) / tm.ticks * 1e6 for p in PARTS]
        total = w_prof / tm.ticks * 1e6
        splits.append((plant, per_tick, total))
    print("\ncost split of the tick-by-tick loop (timers on), us per tick:")
    print(f"{'plant':<10s} " + " ".join(f"{p:>8s}" for p in (*PARTS, "other", "total")))
    for plant, per_tick, total in splits:
        print(f"{plant:<10s} " + " ".join(f"{v:8.2f}" for v in (*per_tick, total - sum(per_tick), total)))
    parts = compiled_split()
    print("\nparts of a compiled tick (MuJoCo), each alone in a compiled loop, us per call:")
    print("  " + "  ".join(f"{k} {v:.2f}" for k, v in parts.items()) + f"  (sum {sum(parts.values()):.2f})")


if __name__ == "__main__":
    main()
