"""The table of docs/delay.md, "Delay-scheduled gains": cases 2, 3, 5, 6 and a lossy channel.

Each row is one 30 s MuJoCo run of a thesis case (``mmteleop run CASE --set
master.gain_schedule=delay``) judged by ``compute_metrics``: lag, RMSE, force ripple and
the stability verdict, with the case's fixed gains beside it (``--fixed``). The channel
row is case 2 with ``link.channel.delay = 1``, ``jitter = 0.5``, ``loss = 0.2`` on both
paths (``link.mode = "both"``) and on the feedback path only (the thesis' placement).

Run: ``./py benchmarks/delay_schedule_table.py [--plant mujoco] [--fixed]``
"""

from __future__ import annotations

import argparse

from mmteleop.experiments.cases import case_tables
from mmteleop.experiments.metrics import compute_metrics
from mmteleop.runtime.config import run_config_from_dict
from mmteleop.runtime.session import Session

CHANNEL = ["link.channel.delay=1", "link.channel.jitter=0.5", "link.channel.loss=0.2"]
ROWS = {
    "case2": ("case2", []),
    "case3": ("case3", []),
    "case5": ("case5", []),
    "case6": ("case6", []),
    "1 s + U(0, 0.5) s, 20 % loss, both ways": ("case2", [*CHANNEL, "link.mode=both"]),
    "1 s + U(0, 0.5) s, 20 % loss, feedback path": ("case2", CHANNEL),
}


def row(case: str, extra: list[str], plant: str, schedule: str) -> dict[str, object]:
    """One run's figures."""
    cfg = run_config_from_dict(case_tables(case), [*extra, f"plant.kind={plant}",
                                                    f"master.gain_schedule={schedule}"])  # fmt: skip
    s = Session(cfg)
    m = compute_metrics(s.run().arrays())
    st = m["stability"]
    return {"lag": m["lag"]["combined"], "rmse": m["rmse"]["norm"],
            "ripple": m["force_ripple"]["combined"], "verdict": st.get("label", st.get("stable")),
            "k3": float(s.master.state.P[2])}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plant", default="mujoco", choices=["mujoco", "kinematic"])
    ap.add_argument("--fixed", action="store_true", help="also the case's fixed gains")
    a = ap.parse_args()
    print("| run | gains | lag [s] | RMSE [m] | force ripple | verdict | k3 at the end |")
    print("|---|---|---|---|---|---|---|")
    for name, (case, extra) in ROWS.items():
        for schedule in ("delay", "off") if a.fixed else ("delay",):
            r = row(case, extra, a.plant, schedule)
            gains = "scheduled" if schedule == "delay" else "fixed"
            print(f"| {name} | {gains} | {r['lag']:.2f} | {r['rmse']:.4f} | {r['ripple']:.3g} "
                  f"| {r['verdict']} | {r['k3']:.3f} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
