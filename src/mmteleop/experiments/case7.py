"""Task metrics of case 7 (section 7.3.3): reaching the top of the cylinder.

Computed from a run's saved data (the recorder's columns and ``operator.json``, what
the simulated operator reported), so ``mmteleop report`` reproduces them:

- completion time: when the operator saw the end-effector within its stop tolerance of
  the target and let go (the thesis timed its operators the same way: 24, 25, 18 s);
- final distance: end-effector to target at the end of the run [m] (the robot keeps
  moving for a while after the operator's delayed view said "done");
- path length ratio: horizontal end-effector path length until completion over the
  straight horizontal distance from the start to the target (1 is a straight line);
- re-clutches: clutch releases before completion (each one a pen recentring).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

OPERATOR_FILE = "operator.json"
#: Completion times of the thesis' three operators [s] (section 7.3.3).
THESIS_TIMES = {1: 24.0, 2: 25.0, 3: 18.0}


def task_metrics(
    data: Mapping[str, np.ndarray], target: np.ndarray, done_time: float | None
) -> dict[str, Any]:
    """The case-7 metrics of one run (see the module docstring)."""
    t = np.asarray(data["t"])
    p = np.asarray(data["ee_pos"])
    end = t <= (done_time if done_time is not None else t[-1])
    xy = p[end, :2]
    path = float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1)))
    straight = float(np.linalg.norm(np.asarray(target[:2]) - p[0, :2]))
    clutch = np.nan_to_num(np.asarray(data["clutch"]))
    releases = np.nonzero((clutch[:-1] > 0.5) & (clutch[1:] < 0.5))[0] + 1
    if done_time is not None:
        releases = releases[t[releases] < done_time - 1e-9]
    return {
        "completion_time": done_time,
        "final_distance": float(np.linalg.norm(p[-1] - target)),
        "path_length": path,
        "straight_distance": straight,
        "path_ratio": path / straight if straight > 0 else None,
        "reclutches": int(releases.size),
        "base_travel": float(np.sum(np.linalg.norm(np.diff(np.asarray(data["q"])[:, :2], axis=0), axis=1))),
    }


def read_operator(run_dir: str | Path) -> dict[str, Any] | None:
    """What the simulated operator reported (``operator.json``), or None."""
    p = Path(run_dir) / OPERATOR_FILE
    if not p.is_file():
        return None
    return json.loads(p.read_text())


def write_operator(run_dir: str | Path, log: Any, skill_name: str, operator: int) -> None:
    """Save a simulated operator's log next to the run's time series."""
    (Path(run_dir) / OPERATOR_FILE).write_text(
        json.dumps(
            {
                "operator": operator,
                "skill": skill_name,
                "done_time": log.done_time,
                "reclutches_reported": log.reclutches,
                "submovements": log.submovements,
            },
            indent=2,
        )
        + "\n"
    )
