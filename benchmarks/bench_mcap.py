"""Cost of writing a run's MCAP log: ``python benchmarks/bench_mcap.py``.

Writes a full-rate 22 s run (the length of cases 4-6, 1 kHz, every topic) from synthetic
columns a few times and prints the median wall time, messages per second and file size.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from synthetic_run import synthetic_columns  # noqa: E402

from mmteleop.runtime.mcap import write_mcap  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=22.0, help="simulated seconds [s]")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    cols = synthetic_columns(duration=args.duration)
    walls, n, size = [], 0, 0
    with tempfile.TemporaryDirectory() as d:
        for i in range(args.repeats):
            p = Path(d) / f"r{i}.mcap"
            t0 = time.perf_counter()
            counts = write_mcap(p, cols)
            walls.append(time.perf_counter() - t0)
            n, size = sum(counts.values()), p.stat().st_size
    w = float(np.median(walls))
    print(
        f"MCAP write, {args.duration:g} s at 1 kHz: {n} messages in {w:.2f} s (median of {args.repeats}), "
        f"{n / w:,.0f} msg/s, {size / 1e6:.1f} MB"
    )


if __name__ == "__main__":
    main()
