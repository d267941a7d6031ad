"""The predictive display's shadow of the slave (``master.predict_period``).

Oracle: the true end-effector position the recorder logs (``ee_pos``, MuJoCo plant),
time-aligned: the prediction *now* against the truth at the same time, the prediction
*at arrival* against the truth one forward delay later; and the delayed view the master
has without it.
"""

from __future__ import annotations

import numpy as np
import pytest

from mmteleop.control import predictor as PD
from mmteleop.experiments.cases import case_tables
from mmteleop.runtime.config import run_config_from_dict
from mmteleop.runtime.session import Session

PREDICT = ["master.predict_period=0.01"]


def _run(case: str, *extra: str) -> tuple[Session, dict[str, np.ndarray]]:
    s = Session(run_config_from_dict(case_tables(case), [*PREDICT, *extra]))
    return s, s.run().arrays()


def _delayed_view(d: dict[str, np.ndarray]) -> np.ndarray:
    """The ee position the master sees: the truth at t - bwd_age."""
    t = d["t"]
    return np.stack([np.interp(t - d["bwd_age"], t, d["ee_pos"][:, j]) for j in range(3)], axis=1)


@pytest.mark.parametrize("case", ["case2", "case3", "case5", "case6"])
def test_the_prediction_now_is_within_a_tenth_of_the_motion(case: str) -> None:
    s, d = _run(case)
    ee, pred = d["ee_pos"], d["pred_ee_now"]
    assert np.isfinite(pred).all()
    amplitude = np.linalg.norm(ee - ee[0], axis=1).max()
    err = np.linalg.norm(pred - ee, axis=1)
    assert err.max() <= 0.1 * amplitude, (err.max(), amplitude)
    # ... and far closer than what the master sees without it (a 1 s old robot)
    late = d["t"] > 1.5
    seen = np.linalg.norm(_delayed_view(d)[late] - ee[late], axis=1)
    assert err[late].max() < 0.1 * seen.max(), (err.max(), seen.max())
    # the ghost's configuration puts the ee where the prediction does
    q, p_now, _ = s.prediction  # type: ignore[misc]
    np.testing.assert_allclose(s.robot.fk(q, "ee")[:3, 3], p_now, atol=0.02)


def test_at_arrival_is_where_the_robot_is_one_forward_delay_later() -> None:
    """Both paths delayed 0.5 s: the command sent now moves the robot from t + 0.5 s on."""
    _, d = _run("case2", "link.mode=both", "link.channel.delay=0.5")
    t, ee = d["t"], d["ee_pos"]
    fwd = 0.5
    ahead = t < t[-1] - fwd
    truth = np.stack([np.interp(t[ahead] + fwd, t, ee[:, j]) for j in range(3)], axis=1)
    amplitude = np.linalg.norm(ee - ee[0], axis=1).max()
    err_arrival = np.linalg.norm(d["pred_ee_arrival"][ahead] - truth, axis=1)
    err_now = np.linalg.norm(d["pred_ee_now"] - ee, axis=1)
    assert err_arrival.max() <= 0.1 * amplitude, (err_arrival.max(), amplitude)
    assert err_now.max() <= 0.1 * amplitude, (err_now.max(), amplitude)
    # the two differ by the motion in between, which the arrival prediction has
    moving = (t[ahead] > 3.0) & (t[ahead] < 10.0)
    gap = np.linalg.norm(truth[moving] - ee[ahead][moving], axis=1)
    assert err_arrival[moving].max() < 0.2 * gap.max(), (err_arrival[moving].max(), gap.max())


def test_off_by_default_and_one_model_step_per_period() -> None:
    cfg = run_config_from_dict(case_tables("case2"), ["plant.kind=kinematic", "duration=2"])
    s = Session(cfg)
    d = s.run().arrays()
    assert np.isnan(d["pred_ee_now"]).all() and s.prediction is None
    s = Session(run_config_from_dict(case_tables("case2"), ["plant.kind=kinematic", "duration=2",
                                                             "master.predict_period=0.02"]))  # fmt: skip
    s.run()
    pr = s.predictor
    # 2 s at 20 ms: 100 steps after the start entry (the ring holds the last 2 s + ...)
    assert pr.f[PD.F_NEXT] == pytest.approx(2.0, abs=1e-9)
    assert pr.ring_t[pr.i[PD.I_HEAD]] == pytest.approx(2.0, abs=1e-9)
    assert np.all(np.diff(np.sort(pr.ring_t[: pr.i[PD.I_COUNT]])) == pytest.approx(0.02))
