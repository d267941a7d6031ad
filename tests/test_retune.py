"""Live changes through one method each: ``MasterController.set_gains`` and ``Session.retune``.

A change takes effect at the next tick, in the compiled loop's own parameter arrays
(nothing is packed at construction and left stale): a larger k3 from t = 0 is exactly the
run configured with it, from t0 > 0 the same run up to t0 and a faster convergence
(4.13) after; a delay change shows in the recorded message ages.
"""

from __future__ import annotations

import numpy as np
import pytest

from mmteleop.control.master import MasterController
from mmteleop.devices import DeviceState
from mmteleop.errors import InvalidInputError
from mmteleop.experiments.cases import case_tables
from mmteleop.runtime.config import run_config_from_dict
from mmteleop.runtime.session import Session

BASE = ["plant.kind=kinematic", "duration=4", "master.k1=2.5"]


def _session(case: str, *extra: str) -> Session:
    return Session(run_config_from_dict(case_tables(case), [*BASE, *extra]))


def _retuned(case: str, t0: float, **change: float) -> dict[str, np.ndarray]:
    s = _session(case)
    while s.tick < t0 * 1000:
        s.step()
    s.retune(**change)  # type: ignore[arg-type]
    return s.run().arrays()


def test_k3_from_the_start_is_the_run_configured_with_it() -> None:
    got = _retuned("case2", 0.0, k3=1.0)
    want = _session("case2", "master.k3=1.0").run().arrays()
    for name in want:
        np.testing.assert_array_equal(got[name], want[name], err_msg=name)


def test_a_larger_k3_from_t0_converges_faster_afterwards() -> None:
    base = _session("case1").run().arrays()  # k3 = 2, no delay
    t0 = 1.5
    got = _retuned("case1", t0, k3=6.0)
    t = base["t"]
    before = t < t0
    for name in ("q", "u_cmd", "error"):
        np.testing.assert_array_equal(got[name][before], base[name][before], err_msg=name)
    # (4.13): three times the gain on the same error from t0 on ...
    i = int(np.searchsorted(t, t0))
    np.testing.assert_allclose(got["twist_master"][i, :3], -6.0 * got["error"][i], rtol=1e-12)
    np.testing.assert_allclose(base["twist_master"][i, :3], -2.0 * base["error"][i], rtol=1e-12)
    # ... so the end-effector follows the moving pen closer: a first-order lag's error
    # on a smooth input falls like 1 / k3
    late = t > t0 + 1.0
    err_base = np.linalg.norm(base["error"][late], axis=1).mean()
    err_got = np.linalg.norm(got["error"][late], axis=1).mean()
    assert err_got < 0.5 * err_base, (err_got, err_base)


def test_a_delay_change_shows_in_the_recorded_ages() -> None:
    s = _session("case2", "link.mode=both")  # 1 s both ways
    while s.tick < 2000:
        s.step()
    s.retune(delay=0.4)
    d = s.run().arrays()
    t = d["t"]
    before, after = (t > 1.5) & (t < 2.0), t > 2.5
    np.testing.assert_allclose(d["bwd_age"][before], 1.0, atol=1e-9)
    np.testing.assert_allclose(d["fwd_age"][before], 1.0, atol=1e-9)
    np.testing.assert_allclose(d["bwd_age"][after], 0.4, atol=1e-9)
    np.testing.assert_allclose(d["fwd_age"][after], 0.4, atol=1e-9)
    assert s.watchdog.max_age == pytest.approx(0.4 + s.config.watchdog.timeout)  # derived: it follows
    assert np.all(d["watchdog"][after] == 0.0)


def test_a_frame_change_ends_the_clutch_session_and_bad_values_are_named() -> None:
    m = MasterController()
    pen = DeviceState(t=0.0, position=np.zeros(3), rotation=np.eye(3), buttons=1)

    class _Fb:
        class message:  # noqa: N801
            class payload:  # noqa: N801
                T_world_ee = np.eye(4)
                q = np.zeros(10)

        age = 0.0

    assert m.step(0.0, pen, _Fb).status == "ok" and m.start is not None  # type: ignore[arg-type]
    m.set_gains(k3=4.0)
    assert m.start is not None and m.config.k3 == 4.0  # gains keep the session
    m.set_gains(frame="world")
    assert m.start is None and m.config.frame == "world"
    out = m.step(0.001, pen, _Fb)  # type: ignore[arg-type]
    assert out.status == "ok" and out.t0 == 0.001  # a new session from the next step
    with pytest.raises(InvalidInputError, match="'k4'"):
        m.set_gains(k4=-1.0)
    with pytest.raises(InvalidInputError, match="'frame'"):
        m.set_gains(frame="pen")
    s = _session("case1", "duration=0.01")
    with pytest.raises(InvalidInputError, match="'delay'"):
        s.retune(k3=3.0, delay=float("nan"))
    assert s.master.config.k3 == 2.0  # checked before anything changed
