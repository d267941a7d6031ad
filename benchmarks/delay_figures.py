"""The figures of docs/delay.md: the delay-step run and the predictive display.

- ``OUT/delay_step.png``: case 1's fast gains (k3 = 2, k4 = 3) while the feedback
  path's delay steps 0 -> 1.5 s (t = 4 s) -> 0.2 s (t = 26 s), 40 s, with
  ``master.gain_schedule = "delay"`` and without (:func:`~mmteleop.viz.figures.delay_step_figure`);
  the verdict and lag of each over the first 26 s are printed.
- ``OUT/prediction_CASE.png`` for cases 2, 3, 5, 6 with ``master.predict_period = 0.01``
  (:func:`~mmteleop.viz.figures.prediction_figure`); the largest prediction error and
  the motion's amplitude are printed.

Run: ``./py benchmarks/delay_figures.py OUT [--plant mujoco]``
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mmteleop.experiments.cases import case_tables
from mmteleop.experiments.metrics import compute_metrics
from mmteleop.runtime.config import run_config_from_dict
from mmteleop.runtime.session import Session
from mmteleop.viz import figures as fg

STEP_RUN = ["duration=40", "link.delay_steps=[[4, 1.5], [26, 0.2]]"]


def _run(case: str, sets: list[str]) -> dict[str, np.ndarray]:
    return Session(run_config_from_dict(case_tables(case), sets)).run().arrays()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--plant", default="mujoco", choices=["mujoco", "kinematic"])
    a = ap.parse_args()
    plant = f"plant.kind={a.plant}"
    runs = {}
    for schedule, label in (("delay", "scheduled gains"), ("off", "fixed k3 = 2, k4 = 3")):
        d = _run("case1", [*STEP_RUN, plant, f"master.gain_schedule={schedule}"])
        runs[label] = d
        m = compute_metrics({k: v[d["t"] < 26.0] for k, v in d.items()})
        print(f"delay step, {label}: {m['stability']['label']}, lag {m['lag']['combined']:.2f} s "
              f"(first 26 s); |error| at the end {np.linalg.norm(d['error'][-1]):.2e} m")  # fmt: skip
    print("wrote", fg.save(fg.delay_step_figure(runs, "case 1 gains"), a.out / "delay_step.png"))
    for case in ("case2", "case3", "case5", "case6"):
        d = _run(case, ["master.predict_period=0.01", plant])
        ee = d["ee_pos"]
        amp = np.linalg.norm(ee - ee[0], axis=1).max()
        err = np.linalg.norm(d["pred_ee_now"] - ee, axis=1)
        print(f"{case}: prediction error max {1000 * err.max():.2f} mm, RMS "
              f"{1000 * np.sqrt(np.mean(err**2)):.2f} mm, motion amplitude {amp:.3f} m "
              f"({100 * err.max() / amp:.2f} %)")  # fmt: skip
        print("wrote", fg.save(fg.prediction_figure(d, case), a.out / f"prediction_{case}.png"))


if __name__ == "__main__":
    main()
