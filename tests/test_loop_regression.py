"""The optimised loop reproduces the recorded time series of the original implementation.

``tests/data/ref_case{2,3}_kinematic_3s.npz`` were written by the loop as it stood before
the performance work (commit 95aafc0: the unoptimised loop with pre-rolled feedback), with
``mmteleop run caseN --set duration=3 --set plant.kind=kinematic --set rates.log_period=0.01``.
Case 2 has a constant 1 s feedback delay; case 3 adds 0.5 s of jitter, so it also pins the
seeded random stream of the delay line. The compiled kernels may round differently from
the numpy expressions they replace (summation order of 3x3 products), hence a tolerance
of 1e-9 rather than bit equality: far below anything physical (a nanometre, a nanoradian).

A change detector, not an oracle: the data were recorded from the code itself, so they
pin any change, right or wrong, and say nothing about whether the loop is correct. What
the loop must do is judged elsewhere on independent grounds (docs/testing.md: the
delayed-integrator verdict calibration, the watchdog, force, joint-limit and base-rule
oracles on recorded runs). When a deliberate change of behaviour breaks this test,
re-record the data with the command above and say so in the commit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mmteleop.experiments.cases import case_tables
from mmteleop.runtime.config import run_config_from_dict
from mmteleop.runtime.recorder import load_timeseries
from mmteleop.runtime.session import Session

DATA = Path(__file__).parent / "data"


@pytest.mark.parametrize("case", ["case2", "case3"])
def test_loop_matches_reference_time_series(case: str) -> None:
    ref = load_timeseries(DATA / f"ref_{case}_kinematic_3s.npz")
    overrides = ["duration=3", "plant.kind=kinematic", "rates.log_period=0.01"]
    s = Session(run_config_from_dict(case_tables(case), overrides))
    got = s.run().arrays()
    assert set(ref) <= set(got)
    for name in ("pred_ee_now", "pred_ee_arrival"):  # newer columns: the predictor is off
        assert np.isnan(got[name]).all(), name
    for name, want in ref.items():
        assert got[name].shape == want.shape, name
        np.testing.assert_allclose(got[name], want, rtol=0.0, atol=1e-9, equal_nan=True, err_msg=name)
    # the reference really moves: a motion of centimetres, forces, ages of about 1 s
    assert np.ptp(ref["ee_pos"][:, 0]) > 0.05
    assert np.nanmax(np.abs(ref["force"])) > 0.01
    assert np.nanmax(ref["bwd_age"]) > 0.9
