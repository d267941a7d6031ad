"""Real-time factor of the whole teleoperation loop, and where the time goes.

Runs an 18 s thesis case (case 2: 1 s delay, fixed base) at 1 kHz master, slave and
physics rates, on the kinematic and on the MuJoCo plant, and prints the real-time factor
and the cost split per part (device, master, channel, slave, physics, logging) in
microseconds per 1 ms tick. ``other`` is what no part's timer covers: the plant's state
snapshot, the loop's bookkeeping and the timers themselves; ``total`` is the wall time
per tick of that timed run (the parts and ``other`` add up to it). ``wall``, ``RTF`` and
``plain`` are of the loop without timers (``Session(config)``; the split comes from
``Session(config, profile=True)``, whose timers cost a few microseconds a tick).
``RTF cpu`` divides by the process' CPU time instead of the wall time: on a machine other
jobs share, it shows what the loop itself costs when the scheduler lends its core away.
The target is ``RTF >= 30`` with MuJoCo, about 33 us per tick for everything. On a shared
machine take the best of a few repeats.

Run: ``.venv/bin/python benchmarks/bench_loop.py [--case case2] [--repeat 2]``
"""

from __future__ import annotations

import argparse
import time

from mmteleop.experiments.cases import case_names, case_tables
from mmteleop.runtime.config import run_config_from_dict
from mmteleop.runtime.session import Session

PARTS = ("device", "master", "channel", "slave", "physics", "logging")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="case2", choices=case_names())
    ap.add_argument("--repeat", type=int, default=2, help="runs per plant; the best is shown")
    args = ap.parse_args()
    # compile (or load) every numba kernel before timing, on both plants
    for plant in ("kinematic", "mujoco"):
        Session(run_config_from_dict(case_tables(args.case), ["duration=0.05", f"plant.kind={plant}"])).run()
    print(f"loop benchmark: {args.case}, 1 kHz master/slave/physics")
    head = f"{'plant':<10s} {'sim [s]':>8s} {'wall [s]':>9s} {'RTF':>7s} {'RTF cpu':>8s}  " + " ".join(
        f"{p:>8s}" for p in (*PARTS, "other", "total", "plain")
    )
    print(head + "   [us per tick]")
    for plant in ("kinematic", "mujoco"):
        config = run_config_from_dict(case_tables(args.case), [f"plant.kind={plant}"])
        best = None
        for _ in range(args.repeat):  # the plain loop (no timers): the RTF
            s = Session(config)
            t0, c0 = time.perf_counter(), time.process_time()
            s.run()
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            if best is None or wall < best[0]:
                best = (wall, cpu)
        assert best is not None
        wall, cpu = best
        split_best = None
        for _ in range(args.repeat):  # the timed loop: the split (timers cost a little)
            s = Session(config, profile=True)
            t0 = time.perf_counter()
            s.run()
            w = time.perf_counter() - t0
            if split_best is None or w < split_best[0]:
                split_best = (w, s.timings)
        assert split_best is not None
        w_prof, tm = split_best
        per_tick = [getattr(tm, p) / tm.ticks * 1e6 for p in PARTS]
        total = w_prof / tm.ticks * 1e6
        split = " ".join(f"{v:8.2f}" for v in (*per_tick, total - sum(per_tick), total))
        plain = wall / tm.ticks * 1e6
        dur = config.duration
        print(f"{plant:<10s} {dur:8.1f} {wall:9.2f} {dur / wall:7.1f} {dur / cpu:8.1f}  {split} {plain:8.2f}")


if __name__ == "__main__":
    main()
