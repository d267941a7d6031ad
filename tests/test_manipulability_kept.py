"""The default slave method keeps the arm manipulable on the movable-base cases (#11).

Whole runs on the MuJoCo plant (the default), judged on the logged arm manipulability
P_a (4.8) against the run's own delta_l: P_a never below delta_l / 2 and at most 3 s
below delta_l in total, on cases 4-7 and on case 7 with the cylinder moved to places the
defaults were not tuned on (sideways, behind, diagonal; 1.5-2.8 m from the base).
Keeping P_a is what base motion is for (thesis 6.3.2, 7.3.2); docs/slave.md, section
``method="smooth"``, has the design and the measured figures.
"""

from __future__ import annotations

import numpy as np
import pytest

from mmteleop.experiments.cases import case_tables
from mmteleop.runtime.config import run_config_from_dict
from mmteleop.runtime.session import Session

#: (label, case, overrides). Placements are [x, y, r] of the cylinder in the world frame
#: (base at the origin, facing +x): distance 1.5-2.8 m, in four other directions.
RUNS = [
    ("case4", "case4", ()),
    ("case5", "case5", ()),
    ("case6", "case6", ()),
    ("case7_op1", "case7_op1", ()),
    ("case7_op2", "case7_op2", ()),
    ("case7_op3", "case7_op3", ()),
    ("left_1.6m_op1", "case7_op1", ("scene.cylinder=[0.0,1.6,0.1]",)),
    ("right_2.0m_op2", "case7_op2", ("scene.cylinder=[0.3,-2.0,0.1]",)),
    ("behind_left_2.5m_op3", "case7_op3", ("scene.cylinder=[-1.8,1.7,0.1]",)),
    ("ahead_right_2.8m_op1", "case7_op1", ("scene.cylinder=[2.35,-1.5,0.1]",)),
]


def _run(case: str, overrides: tuple[str, ...]) -> tuple[dict[str, np.ndarray], float]:
    config = run_config_from_dict(case_tables(case), list(overrides))
    assert config.plant.kind == "mujoco"
    assert config.slave.method == "smooth" and config.slave.allow_base_motion
    data = Session(config).run().arrays()
    return data, float(config.slave.delta_l)


@pytest.mark.parametrize(("label", "case", "overrides"), RUNS, ids=[r[0] for r in RUNS])
def test_manipulability_kept_with_the_default_method(label: str, case: str, overrides: tuple[str, ...]) -> None:
    data, delta_l = _run(case, overrides)
    t, pa, moving = data["t"], data["manipulability"], data["base_moving"]
    dt = float(np.median(np.diff(t)))
    ok = np.isfinite(pa)
    assert ok.mean() > 0.99
    assert np.nanmax(moving) == 1.0, "the base never moved: the run does not test the rule"
    assert np.nanmin(pa) >= 0.5 * delta_l, f"{label}: min P_a = {np.nanmin(pa) / delta_l:.3f} delta_l"
    below = float(np.sum(pa[ok] < delta_l) * dt)
    assert below <= 3.0, f"{label}: {below:.2f} s below delta_l"
