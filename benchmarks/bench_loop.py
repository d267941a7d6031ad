"""Real-time factor of the whole teleoperation loop, and what each part's kernel costs.

Runs an 18 s thesis case (case 2: 1 s delay, fixed base) at 1 kHz master, slave and
physics rates, on the kinematic and on the MuJoCo plant, two ways through the one
compiled tick (:func:`mmteleop.runtime.tick.run_ticks`):

- ``stretches``: ``Session(config).run()``, what every headless run uses: 1000 ticks a
  call, MuJoCo stepped from compiled code;
- ``tick by tick``: one ``Session.step()`` per tick (the same call for one tick, the
  device read in Python: what a run with a simulated operator or a custom part pays).

``RTF`` is simulated time over wall time; ``RTF cpu`` divides by the process' CPU time
instead: on a machine other jobs share, it shows what the loop itself costs when the
scheduler lends its core away. Then each part's kernel alone in a compiled loop (us per
call), and the live slave's tick (``SlaveProcess.tick`` with the link stubbed: a fresh
command in, the feedback dropped), CPU time. On a shared machine take the best of a
few repeats.

Run: ``.venv/bin/python benchmarks/bench_loop.py [--case case2] [--repeat 3]``
"""

from __future__ import annotations

import argparse
import time
import types

import numpy as np
from numba import njit

from mmteleop.channel import Delivery, Message
from mmteleop.control._master_kernel import master_step
from mmteleop.control.messages import MasterCommand
from mmteleop.control.passivity import N_X
from mmteleop.control.slave._fast import slave_step
from mmteleop.experiments.cases import case_names, case_tables
from mmteleop.kinematics._chain import frame_pose
from mmteleop.runtime.config import run_config_from_dict
from mmteleop.runtime.live_slave import SlaveProcess
from mmteleop.runtime.realtime import live_link_config
from mmteleop.runtime.recorder import LOG_OFFSETS, log_row
from mmteleop.runtime.session import Session
from mmteleop.sim._kernels import plant_step


def _best(config, repeat: int, ticks: bool) -> tuple[float, float, Session]:  # type: ignore[no-untyped-def]
    """Best (wall, cpu) seconds of ``repeat`` runs (stretches, or ``step()`` tick by tick)."""
    best = None
    for _ in range(repeat):
        s = Session(config)
        t0, c0 = time.perf_counter(), time.process_time()
        if ticks:
            while s.tick < s.n_ticks:
                s.step()
        else:
            s.run()
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        if best is None or wall < best[0]:
            best = (wall, cpu, s)
    assert best is not None
    return best


@njit(cache=True)
def _time_slave(n, q, tw, dt, SL, out):  # type: ignore[no-untyped-def]
    for _ in range(n):
        slave_step(q, tw, dt, False, SL, out)


@njit(cache=True)
def _time_master(n, t0, p, R, T, q, M):  # type: ignore[no-untyped-def]
    for k in range(n):  # a clutched step with feedback (flags 36), the pen still
        master_step(t0 + k * 1e-3, p, R, 36, T, q, T, M.P, M.S, M.I, M.res)


@njit(cache=True)
def _time_pose_log(n, q, FK, buf, off):  # type: ignore[no-untyped-def]
    z3, z6, z9, e3 = np.zeros(3), np.zeros(6), np.zeros(9), np.eye(3)
    px = np.zeros(N_X)  # the passivity layer off
    for k in range(n):
        T = frame_pose(q, *FK)
        log_row(buf, k % buf.shape[0], off, 0.0, q, z9, z9, z6, T, True, z6, z3, z3, z3, z3, True,
                False, True, z3, e3, True, False, 0.02, 0, 1.0, 1.0, False, px, px)  # fmt: skip


@njit(cache=True)
def _time_plant(n, PL, u):  # type: ignore[no-untyped-def]
    for _ in range(n):
        plant_step(PL, u, 1)


def compiled_split(n: int = 5000) -> dict[str, float]:
    """Each part's kernel alone, in a compiled loop: us per call (CPU)."""
    config = run_config_from_dict(case_tables("case2"), ["plant.kind=mujoco", "duration=4"])
    s = Session(config)
    s.run()  # a state in the middle of a case: moving, with feedback, clutched
    q = s.plant.state().q
    tw = np.array([0.05, -0.02, 0.01, 0.0, 0.0, 0.0])
    out = np.empty(9)
    T = s.robot.fk(q, config.slave.ee_frame)
    buf = np.zeros((64, s.recorder.buffer.shape[1]))
    pose = s.robot.pose_args(config.slave.ee_frame)
    u = s.loop.u_cmd.copy()
    runs = {
        "slave": lambda k: _time_slave(k, q, tw, 1e-3, s.slave.state, out),
        "master": lambda k: _time_master(k, 4.0, s.loop.pen_p, s.loop.pen_R, T, q, s.master.state),
        "pose+log": lambda k: _time_pose_log(k, q, pose, buf, LOG_OFFSETS),
        "physics": lambda k: _time_plant(k, s.plant.arrays, u),  # type: ignore[attr-defined]
    }
    result = {}
    for name, f in runs.items():
        f(10)
        result[name] = min(_cpu(f, n) for _ in range(3)) / n * 1e6
    return result


def live_slave_tick(plant: str, n: int = 4000, repeat: int = 5) -> float:
    """``SlaveProcess.tick`` [us, CPU] with the Zenoh link stubbed (fresh command in, feedback dropped)."""
    config = run_config_from_dict(case_tables("case1"), [f"plant.kind={plant}"])
    proc = SlaveProcess(config, live_link_config(config, "slave"))
    cmd = MasterCommand(twist_ee=np.array([0.02, 0.01, 0.0, 0.0, 0.0, 0.0]), clutch=True)
    msgs = iter([Delivery(Message(k, k * 1e-3, cmd), 0.0) for k in range(n * repeat)])
    proc.link = types.SimpleNamespace(  # type: ignore[assignment]
        lock=types.SimpleNamespace(grants=0), receive=lambda t: next(msgs), send=lambda t, p: None
    )
    best = np.inf
    for r in range(repeat):
        c0 = time.process_time()
        for k in range(r * n, (r + 1) * n):
            proc.tick(k, k * 1e-3)
        best = min(best, (time.process_time() - c0) / n)
    assert proc.applied_ticks == n * repeat
    return best * 1e6


def _cpu(f, n: int) -> float:  # type: ignore[no-untyped-def]
    c0 = time.process_time()
    f(n)
    return time.process_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="case2", choices=case_names())
    ap.add_argument("--repeat", type=int, default=3, help="runs per plant and way; the best is shown")
    args = ap.parse_args()
    # load every numba kernel before timing, on both plants and both ways
    for plant in ("kinematic", "mujoco"):
        warm = run_config_from_dict(case_tables(args.case), ["duration=1.5", f"plant.kind={plant}"])
        _best(warm, 1, False), _best(warm, 1, True)
    print(f"loop benchmark: {args.case}, 1 kHz master/slave/physics, best of {args.repeat}")
    print(
        f"{'plant':<10s} {'sim [s]':>8s} | {'stretches: wall [s]':>19s} {'RTF':>6s} {'RTF cpu':>8s} "
        f"{'us/tick':>8s} | {'tick by tick: wall [s]':>22s} {'RTF':>6s} {'us/tick':>8s} {'cpu us/tick':>12s}"
    )
    for plant in ("kinematic", "mujoco"):
        config = run_config_from_dict(case_tables(args.case), [f"plant.kind={plant}"])
        dur = config.duration
        wall, cpu, s = _best(config, args.repeat, False)
        assert s.compiled_unsupported is None
        n = s.n_ticks
        wall_t, cpu_t, _ = _best(config, args.repeat, True)
        print(
            f"{plant:<10s} {dur:8.1f} | {wall:19.3f} {dur / wall:6.1f} {dur / cpu:8.1f} "
            f"{wall / n * 1e6:8.2f} | {wall_t:22.3f} {dur / wall_t:6.1f} {wall_t / n * 1e6:8.2f} "
            f"{cpu_t / n * 1e6:12.2f}"
        )
    parts = compiled_split()
    print("\neach part's kernel alone (MuJoCo), in a compiled loop, us per call (cpu):")
    print("  " + "  ".join(f"{k} {v:.2f}" for k, v in parts.items()) + f"  (sum {sum(parts.values()):.2f})")
    print("\nlive slave tick (SlaveProcess.tick, link stubbed), us per tick (cpu):")
    print("  " + "  ".join(f"{p} {live_slave_tick(p):.2f}" for p in ("kinematic", "mujoco")))


if __name__ == "__main__":
    main()
