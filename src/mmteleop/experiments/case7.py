"""Task metrics of case 7 (section 7.3.3): reaching the top of the cylinder.

Computed from a run's saved data (the recorder's columns and ``operator.json``, what
the simulated operator reported), so ``mmteleop report`` reproduces them. docs/case7.md
has the rule and the measured figures.

- completion: the operator's own "done" (the thesis timed its operators the same way:
  24, 25, 18 s), counted only if the **true** end-effector (the recorder's ``ee_pos``,
  not the operator's delayed view) was within the stop tolerance
  (:data:`~mmteleop.devices.operator.STOP_TOLERANCE`, 0.03 m) of the target then and
  stayed within it to the end of the run. Otherwise the run is "not completed",
  ``completion_time`` is None and ``status`` says why;
- final distance: end-effector to target at the end of the run [m];
- path length ratio: horizontal end-effector path length until completion over the
  straight horizontal distance from the start to where the end-effector was then (1 is
  a straight line, never less: the end point, not the target, which a completion may
  stop short of by up to the stop tolerance);
- re-clutches: clutch releases before the operator's done (each a pen re-reference).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mmteleop.devices.operator import STOP_TOLERANCE

OPERATOR_FILE = "operator.json"
#: Completion times of the thesis' three operators [s] (section 7.3.3).
THESIS_TIMES = {1: 24.0, 2: 25.0, 3: 18.0}
#: Re-references (re-clutches) the thesis reports: four for operator 1, one for operator 3.
THESIS_RECLUTCHES = {1: 4, 3: 1}


def completion(
    t: np.ndarray, ee_pos: np.ndarray, target: np.ndarray, done_time: float | None, tolerance: float
) -> dict[str, Any]:
    """Whether the operator's "done" at ``done_time`` [s] is a true completion.

    Args:
        t: Sample times (n,) [s].
        ee_pos: True end-effector positions (n, 3) [m], world frame (the recorder's).
        target: The goal (3,) [m], world frame.
        done_time: When the operator declared done, or None.
        tolerance: Stop tolerance [m].

    Returns:
        ``completed``, ``status``, ``distance_at_completion`` (at the first sample at or
        after ``done_time``) and ``max_distance_after_completion`` (from then to the
        end) [m]; the distances are None without a done.
    """
    d = np.linalg.norm(np.asarray(ee_pos, dtype=float) - np.asarray(target, dtype=float), axis=1)
    out: dict[str, Any] = {
        "completed": False,
        "distance_at_completion": None,
        "max_distance_after_completion": None,
        "stop_tolerance": float(tolerance),
    }
    if done_time is None:
        out["status"] = "not completed: the operator never declared done"
        return out
    i = int(np.searchsorted(t, done_time - 1e-9))
    if i >= len(t) or not np.all(np.isfinite(d[i:])):
        out["status"] = "not completed: no finite end-effector pose recorded after the operator's done"
        return out
    at, after = float(d[i]), float(np.max(d[i:]))
    out["distance_at_completion"], out["max_distance_after_completion"] = at, after
    if at > tolerance:
        out["status"] = (
            f"not completed: the end-effector was {at:.3f} m from the target at the operator's "
            f"done (tolerance {tolerance:.3f} m)"
        )
    elif after > tolerance:
        out["status"] = (
            f"not completed: the end-effector left the tolerance after the operator's done "
            f"(up to {after:.3f} m, tolerance {tolerance:.3f} m)"
        )
    else:
        out["completed"] = True
        out["status"] = "completed"
    return out


def task_metrics(
    data: Mapping[str, np.ndarray],
    target: np.ndarray,
    done_time: float | None,
    tolerance: float = STOP_TOLERANCE,
) -> dict[str, Any]:
    """The case-7 metrics of one run (see the module docstring).

    Args:
        data: The recorder's columns (``t``, ``ee_pos``, ``clutch``, ``q``).
        target: The goal above the cylinder (3,) [m], world frame.
        done_time: The operator's reported done [s] (``operator.json``), or None.
        tolerance: Stop tolerance [m].

    Returns:
        ``completion_time`` (the operator's done if completed, else None),
        ``operator_done_time``, the fields of :func:`completion`, ``final_distance``,
        ``path_length``, ``straight_distance``, ``path_ratio``, ``reclutches`` and
        ``base_travel``.
    """
    t = np.asarray(data["t"], dtype=float).reshape(-1)
    p = np.asarray(data["ee_pos"], dtype=float)
    target = np.asarray(target, dtype=float)
    done = completion(t, p, target, done_time, tolerance)
    end = t <= (done_time if done_time is not None else t[-1])
    xy = p[end, :2]
    path = float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1)))
    straight = float(np.linalg.norm(xy[-1] - xy[0])) if len(xy) else 0.0
    clutch = np.nan_to_num(np.asarray(data["clutch"], dtype=float).reshape(-1))
    releases = np.nonzero((clutch[:-1] > 0.5) & (clutch[1:] < 0.5))[0] + 1
    if done_time is not None:
        releases = releases[t[releases] < done_time - 1e-9]
    return {
        "completion_time": done_time if done["completed"] else None,
        "operator_done_time": done_time,
        **done,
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
    """Save a simulated operator's log next to the run's time series.

    Fields: ``operator``, ``skill``, ``done_time`` [s] (the operator's own done, None if
    never), ``reclutches_reported``, ``submovements``, ``strokes`` (clutch presses),
    ``stop_tolerance`` [m] and ``events`` (``[t, what]`` pairs).
    """
    (Path(run_dir) / OPERATOR_FILE).write_text(
        json.dumps(
            {
                "operator": operator,
                "skill": skill_name,
                "done_time": log.done_time,
                "reclutches_reported": log.reclutches,
                "submovements": log.submovements,
                "strokes": getattr(log, "strokes", None),
                "stop_tolerance": getattr(log, "stop_tolerance", STOP_TOLERANCE),
                "events": [[float(t), str(what)] for t, what in getattr(log, "events", [])],
            },
            indent=2,
        )
        + "\n"
    )
