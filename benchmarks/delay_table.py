"""The table of docs/delay.md: every remedy for the delayed loop, on the thesis' cases and a hard channel.

Each cell is one 30 s run (MuJoCo by default) of a thesis case, ``mmteleop run CASE
--set ...`` with the overrides of :data:`CONFIGS`, judged by ``compute_metrics``: the
lag of the master's delayed view (``lag``, docs/metrics.md), the lag of the robot itself
(``lag_true``), the RMSE of the view, the force ripple and the stability verdict.
Setups: cases 2, 3, 5, 6 on their own channels, and case 2 on the hard channel (1 s +
U(0, 0.5) s delay, 20 % loss) on both paths (``link.mode = "both"``) and on the feedback
path only (the thesis' placement).

Run: ``./py benchmarks/delay_table.py [--plant mujoco] [--only SETUP,...] [--configs NAME,...]``
"""

from __future__ import annotations

import argparse
import time

from mmteleop.experiments.cases import case_tables
from mmteleop.experiments.metrics import compute_metrics
from mmteleop.runtime.config import run_config_from_dict
from mmteleop.runtime.session import Session

HARD = ["link.channel.delay=1", "link.channel.jitter=0.5", "link.channel.loss=0.2"]
#: Id -> (row name, case, overrides).
SETUPS: dict[str, tuple[str, str, list[str]]] = {
    "case2": ("case 2", "case2", []),
    "case3": ("case 3", "case3", []),
    "case5": ("case 5", "case5", []),
    "case6": ("case 6", "case6", []),
    "hard": ("hard, both paths", "case2", [*HARD, "link.mode=both"]),
    "hard_fb": ("hard, feedback path", "case2", HARD),
}
FAST = ["master.k3=2", "master.k4=3"]
TDPA = ["link.passivity=tdpa"]
SCHEDULE = ["master.gain_schedule=delay"]
ORDERED = ["link.channel.policy=ordered"]
PREDICTED = ["master.predict_period=0.001", "master.loop_pose=predicted"]
FF = ["master.feedforward=1"]
#: Id -> (row name, overrides); the case's own gains (k3 = 0.5, k4 = 0.75) unless set.
CONFIGS: dict[str, tuple[str, list[str]]] = {
    "thesis": ("thesis gains", []),
    "ordered": ("thesis gains, ordered policy", ORDERED),
    "tdpa": ("fast gains + TDPA", [*FAST, *TDPA]),
    "schedule": ("delay-scheduled", SCHEDULE),
    "schedule_tdpa": ("scheduled + TDPA", [*SCHEDULE, *TDPA]),
    "ff": ("thesis gains + feedforward", FF),
    "pred": ("predicted loop, fast gains", [*PREDICTED, *FAST]),
    "pred_ff": ("predicted loop, fast gains + feedforward", [*PREDICTED, *FAST, *FF]),
    "pred_ff_ordered": (
        "predicted loop, fast gains + feedforward, ordered policy",
        [*PREDICTED, *FAST, *FF, *ORDERED],
    ),
    "pred_ff_slow_ordered": (
        "predicted loop, thesis gains + feedforward, ordered policy",
        [*PREDICTED, *FF, *ORDERED],
    ),
}


def row(case: str, extra: list[str], plant: str) -> dict[str, object]:
    """One run's figures."""
    s = Session(run_config_from_dict(case_tables(case), [*extra, f"plant.kind={plant}"]))
    m = compute_metrics(s.run().arrays())
    st = m["stability"]
    return {"lag": m["lag"]["combined"], "lag_true": m["lag_true"]["combined"],
            "rmse": m["rmse"]["norm"], "ripple": m["force_ripple"]["combined"],
            "verdict": st.get("label", st.get("stable"))}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plant", default="mujoco", choices=["mujoco", "kinematic"])
    ap.add_argument("--only", default="", help=f"comma-separated setups of {list(SETUPS)} (default: all)")
    ap.add_argument("--configs", default="", help=f"comma-separated configurations of {list(CONFIGS)}")
    a = ap.parse_args()
    setups = [s for s in SETUPS if not a.only or s in a.only.split(",")]
    configs = [c for c in CONFIGS if not a.configs or c in a.configs.split(",")]
    print("| setup | configuration | lag, view [s] | lag, true [s] | RMSE [m] | force ripple [N] | verdict |")
    print("|---|---|---:|---:|---:|---:|---|")
    t0, c0 = time.perf_counter(), time.process_time()
    for sid in setups:
        name, case, extra = SETUPS[sid]
        for cid in configs:
            cname, over = CONFIGS[cid]
            r = row(case, [*extra, *over], a.plant)
            print(f"| {name} | {cname} | {r['lag']:.2f} | {r['lag_true']:.2f} | {r['rmse']:.3f} "
                  f"| {r['ripple']:.3f} | {r['verdict']} |", flush=True)  # fmt: skip
    print(f"\n{len(setups) * len(configs)} runs: {time.perf_counter() - t0:.0f} s wall, "
          f"{time.process_time() - c0:.0f} s CPU")  # fmt: skip


if __name__ == "__main__":
    main()
