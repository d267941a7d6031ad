"""Runs per second of a sweep: batched (threads in one process) next to one by one in processes.

Plans a sweep of N runs of a case (k3 evenly over 0.3-3, the case's delay; kinematic
plant unless --plant) and runs it through ``mmteleop.experiments.sweep.run_sweep`` into
a fresh temporary folder once per layout:

- ``processes``: one run per task on a pool of one process per CPU, one thread each
  (what a sweep did before batching);
- ``batched``: one process, one session thread per CPU (``run_rows`` of
  experiments/batch.py).

For each it prints ``runs/s`` (the sweep's wall time, pool start and first imports
included: what a user waits for), the median ``wall_time`` of a run, and the CPU
seconds per run (this process and its workers, from ``getrusage``: the figure that
does not depend on what else the machine runs). The load average is printed with it.

``--map`` runs instead the 30 x 30 map of the case over ``master.k3=0.1:3`` x
``link.channel.delay=0.2:2`` (900 runs) batched, prints the same figures and, with
``--out``, keeps the table and draws the map there (docs/img/map_case2.png is one).

Run: ``./py benchmarks/bench_sweep.py [--runs 16] [--case case2] [--duration 30]
[--plant kinematic]`` or ``./py benchmarks/bench_sweep.py --map [--duration 18] [--out DIR]``
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from mmteleop.experiments.sweep import SweepSpec, plan, run_sweep
from mmteleop.experiments.sweep_table import read_journal

MAP_GRID = ("master.k3=0.1:3:30", "link.channel.delay=0.2:2:30")


def _cpu() -> float:
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def measure(name: str, spec: SweepSpec, out: Path, workers: int) -> None:
    """Run ``spec`` into ``out`` and print its figures."""
    runs = plan(spec)
    load = os.getloadavg()[0]
    t0, c0 = time.perf_counter(), _cpu()
    run_sweep(spec, runs, out, workers)
    wall, cpu = time.perf_counter() - t0, _cpu() - c0
    per_run = np.median([r["wall_time"] for r in read_journal(out)])
    print(f"  {name:<34} {len(runs) / wall:6.2f} runs/s  {wall:7.1f} s wall  {per_run:6.2f} s/run median"
          f"  {cpu / len(runs):6.3f} CPU s/run  (load {load:.1f} -> {os.getloadavg()[0]:.1f})")  # fmt: skip


def main() -> None:
    """Parse the options, run the layouts once each and print their figures."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=16)
    ap.add_argument("--case", default="case2")
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--plant", default="kinematic")
    ap.add_argument("--map", action="store_true", help="the 30 x 30 k3 x delay map instead")
    ap.add_argument("--out", type=Path, default=None, help="with --map: keep the table and map here")
    a = ap.parse_args()
    cpus = os.cpu_count() or 1
    sets = (f"duration={a.duration}",)
    print(f"{a.case}, {a.duration:g} s runs, {a.plant} plant, {cpus} CPUs")
    if a.map:
        spec = SweepSpec(a.case, MAP_GRID, sets, a.plant)
        with tempfile.TemporaryDirectory() as tmp:
            out = a.out or Path(tmp)
            measure(f"30 x 30 map, 1 process x {cpus} threads", spec, out, 1)
            if a.out is not None:
                from mmteleop.cli.sweep_cmd import print_map

                print_map(out, "master.k3", "link.channel.delay", "lag.combined")
        return
    spec = SweepSpec(a.case, (f"master.k3=0.3:3:{a.runs}",), sets, a.plant)
    for name, workers in ((f"processes: {cpus} x 1 thread", cpus), (f"batched: 1 x {cpus} threads", 1)):
        with tempfile.TemporaryDirectory() as tmp:
            measure(name, spec, Path(tmp), workers)


if __name__ == "__main__":
    main()
