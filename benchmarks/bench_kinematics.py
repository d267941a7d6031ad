"""Benchmark of the kinematics: median and p99 [us] per call on this machine.

Run: ``.venv/bin/python benchmarks/bench_kinematics.py`` (or ``make bench``).
"""

from __future__ import annotations

import platform

import numpy as np
from _timing import header, row, time_calls

from mmteleop.kinematics import MobileManipulator


def main() -> None:
    mm = MobileManipulator.default()
    rng = np.random.default_rng(0)
    qs = [mm.q_home + rng.normal(scale=0.2, size=10) for _ in range(64)]
    k = iter(range(10**9))

    def q() -> np.ndarray:
        return qs[next(k) % 64]

    cases = {
        "fk (flange)": lambda: mm.fk(q()),
        "frames (all 11)": lambda: mm.frames(q()),
        "jacobian (6x10)": lambda: mm.jacobian(q()),
        "jbar (6x9, base moving)": lambda: mm.jbar(q(), True),
        "hessian (10x6x10)": lambda: mm.hessian(q()),
        "P_a + gradient": lambda: mm.manipulability_and_gradient(q(), "P_a"),
        "P (base moving) + gradient": lambda: mm.manipulability_and_gradient(q(), "P", base_moving=True),
        "w5 (base moving) + gradient": lambda: mm.manipulability_and_gradient(q(), "w5", base_moving=True),
    }
    print(
        f"mmteleop kinematics benchmark on {platform.processor() or platform.machine()}, "
        f"python {platform.python_version()}"
    )
    print(header())
    for name, fn in cases.items():
        print(row(name, time_calls(fn)))


if __name__ == "__main__":
    main()
