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

from mmteleop.experiments.cases import case_names, case_tables
from mmteleop.runtime.config import run_config_from_dict
from mmteleop.runtime.session import Session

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


if __name__ == "__main__":
    main()
