"""Full-robot runs for the stability verdict's calibration (docs/metrics.md, "Stability verdict").

    ./py benchmarks/verdict_calibration.py CASE PLANT DELAY K3[,K3...] [DURATION]

Runs CASE with ``plant.kind=PLANT``, ``link.channel.delay=DELAY`` and each k3 (k4 = 1.5 k3,
the thesis' ratio), then prints the verdict, the oscillation period and whether the
linear prediction agrees. The same as ``mmteleop run CASE --set ...`` + ``mmteleop report``.
"""

from __future__ import annotations

import sys
import tomllib

from mmteleop.experiments.cases import case_tables
from mmteleop.experiments.metrics import MetricsConfig, compute_metrics
from mmteleop.experiments.verdict import loop_from_config
from mmteleop.runtime.config import dump_run_config, run_config_from_dict
from mmteleop.runtime.session import run_session


def one(case: str, plant: str, delay: float, k3: float, duration: float | None = None) -> dict:
    """The ``stability`` entry of one run."""
    tables = case_tables(case)
    if duration:
        tables["duration"] = duration
    over = [f"plant.kind={plant}", f"master.k3={k3}", f"master.k4={1.5 * k3}", f"link.channel.delay={delay}"]
    cfg = run_config_from_dict(tables, over)
    _, data = run_session(cfg)
    loop = loop_from_config(tomllib.loads(dump_run_config(cfg)))
    return compute_metrics(data, MetricsConfig(), loop)["stability"]


if __name__ == "__main__":
    case, plant, delay = sys.argv[1], sys.argv[2], float(sys.argv[3])
    dur = float(sys.argv[5]) if len(sys.argv) > 5 else None
    for k3 in (float(x) for x in sys.argv[4].split(",")):
        s = one(case, plant, delay, k3, dur)
        print(
            f"{case} {plant} delay={delay} k3={k3}: {s['label']} ({s['mode']}, period {s['period']}), "
            f"agrees={s['agrees']} | {s['reason']}",
            flush=True,
        )
