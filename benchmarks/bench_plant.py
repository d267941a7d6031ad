"""Cost of a physics step of both plants: ``python benchmarks/bench_plant.py``.

Prints, per 1 ms physics step, the median and 99th percentile wall time of
``plant.step(u, n)`` for n = 1 (a 1 kHz slave) and n = 10 (a 100 Hz slave),
the same for a bare ``mj_step`` loop on the same model (the physics alone), the Python
overhead (difference of medians) and the real-time factor. ``--inertia`` prints the
home-pose joint inertias that size the default PI gains (config.HOME_INERTIA).
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np

from mmteleop.model import load_robot
from mmteleop.sim import KinematicPlant, MujocoPlant, PlantConfig, build_mj_model


def time_calls(fn, calls: int, steps_per_call: int) -> np.ndarray:
    """Wall time per physics step [us] of each of ``calls`` calls of ``fn``."""
    out = np.empty(calls)
    clock = time.perf_counter_ns
    for i in range(calls):
        t0 = clock()
        fn()
        out[i] = (clock() - t0) / steps_per_call / 1e3
    return out


def row(name: str, us: np.ndarray, dt: float) -> str:
    med, p99 = np.median(us), np.percentile(us, 99)
    return f"{name:<34} median {med:7.3f} us  p99 {p99:7.3f} us  real-time x{dt * 1e6 / med:8.0f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--calls", type=int, default=20000)
    ap.add_argument("--inertia", action="store_true")
    args = ap.parse_args()
    robot = load_robot()
    cfg = PlantConfig()
    if args.inertia:
        m = build_mj_model(cfg, robot)
        d = mujoco.MjData(m)
        d.qpos[:] = robot.q_home
        mujoco.mj_forward(m, d)
        M = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, M)
        print("home-pose arm inertias [kg m^2]:", np.round(np.diag(M)[3:], 4).tolist())
        return

    u = np.array([0.3, 0.2, 0.1, -0.1, 0.1, 0.1, -0.1, 0.1, 0.1])
    mjp = MujocoPlant(cfg, robot)
    kin = KinematicPlant(PlantConfig(kind="kinematic"), robot)
    rows = []
    for n in (1, 10):
        calls = max(args.calls // n, 200)
        mjp.reset(robot.q_home)
        mjp.step(u, 100)  # warm (numba compile, caches)
        # Interleaved on the plant's own model and data, so the bare physics sees the
        # same states (the controls stay as the plant last wrote them).
        m, d = mjp.mj_model, mjp.mj_data
        bare, plant = np.empty(calls), np.empty(calls)
        for i in range(calls):
            plant[i] = time_calls(lambda n=n: mjp.step(u, n), 1, n)[0]
            bare[i] = time_calls(lambda m=m, d=d, n=n: mujoco.mj_step(m, d, n), 1, n)[0]
        rows.append(row(f"mj_step alone, n={n}", bare, cfg.dt))
        rows.append(row(f"MujocoPlant.step, n={n}", plant, cfg.dt))
        rows.append(f"{'':<34} Python overhead {np.median(plant) - np.median(bare):6.3f} us per step")
    for n in (1, 10, 1000):
        kin.reset(robot.q_home)
        kin.step(u, 10)
        calls = max(args.calls // n, 200)
        rows.append(
            row(
                f"KinematicPlant.step, n={n}",
                time_calls(lambda n=n: kin.step(u, n), calls, n),
                cfg.dt,
            )
        )
    print(f"physics step dt = {cfg.dt * 1e3:g} ms; {args.calls} steps per row")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
