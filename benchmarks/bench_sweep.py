"""Runs per second of a sweep run one by one in processes: the figure batching is to beat.

Plans a sweep of N runs of a case (k3 evenly over 0.3-3, the case's delay; kinematic
plant unless --plant), runs it through ``mmteleop.experiments.sweep.run_sweep`` (one
``run_rows`` call per run, on a local process pool of --workers, or on --cluster) into a
fresh temporary folder, and prints:

- ``runs/s``: runs over the sweep's wall time (pool start and each worker's first import
  and compiled-code cache load included: what a user waits for);
- ``s/run in a worker``: the median of the rows' ``wall_time`` (one session and its
  metrics, inside a worker), and ``simulated RTF`` (simulated seconds per wall second
  of one run in a worker);
- ``overhead``: the sweep's wall time less the sum of the runs' wall times divided by
  the workers: the pool, the journal and the table.

On a machine other jobs share, take the best of a few repeats.

Run: ``.venv/bin/python benchmarks/bench_sweep.py [--runs 16] [--workers 2] [--case case2]
[--duration 30] [--plant kinematic] [--cluster tcp://HOST:8786]``
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from mmteleop.experiments.sweep import SweepSpec, plan, run_sweep
from mmteleop.experiments.sweep_table import read_journal


def main() -> None:
    """Parse the options, run the sweep once and print its figures."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=16)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--case", default="case2")
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--plant", default="kinematic")
    ap.add_argument("--cluster", default=None)
    a = ap.parse_args()
    spec = SweepSpec(a.case, (f"master.k3=0.3:3:{a.runs}",), (f"duration={a.duration}",), a.plant)
    runs = plan(spec)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        run_sweep(spec, runs, Path(tmp), a.workers, a.cluster)
        wall = time.perf_counter() - t0
        per_run = np.array([r["wall_time"] for r in read_journal(Path(tmp))])
    where = a.cluster or f"{a.workers} local processes"
    print(f"sweep of {len(runs)} runs of {a.case} ({a.duration:g} s, {a.plant}) on {where}")
    print(f"  {len(runs) / wall:8.3f} runs/s   ({wall:.1f} s wall for the sweep)")
    med, lo, hi = np.median(per_run), per_run.min(), per_run.max()
    print(f"  {med:8.3f} s/run in a worker (median; min {lo:.3f}, max {hi:.3f})")
    print(f"  {a.duration / med:8.1f} simulated RTF of one run in a worker")
    overhead = wall - per_run.sum() / min(a.workers, len(runs))
    print(f"  {overhead:8.2f} s overhead (pool, start-up, journal, table)")


if __name__ == "__main__":
    main()
