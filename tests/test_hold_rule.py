"""The one hold rule, headless: a watchdog hold stops the robot within its acceleration limits.

The rule (control/slave/limits.py ``hold_brake``, the same in the live slave, whose twin
is ``tests/test_live.py::test_killed_master_stops_the_robot_...``): while the watchdog
holds, each commanded velocity component moves towards zero by at most its acceleration
limit times the slave period per tick, reaches zero and stays there (no coasting, no
joint-limit recovery); fresh commands start again from the current u under the same
limits. Judged on the recorded ``u_cmd``, ``watchdog`` and ``q`` of a real run against
the robot description's limits.
"""

from __future__ import annotations

import numpy as np
import pytest

from mmteleop.experiments.cases import case_tables
from mmteleop.runtime.config import run_config_from_dict
from mmteleop.runtime.session import Session

T_SILENT = 1.0  # [s] the master goes silent mid-motion


def _silenced(resume_after: float | None = None, *extra: str):  # type: ignore[no-untyped-def]
    config = run_config_from_dict(case_tables("case1"), ["plant.kind=kinematic", "duration=2.5", *extra])
    s = Session(config)
    s.run(should_stop=lambda: s.tick >= T_SILENT * 1000)
    # the forward line now delivers nothing new: the watchdog trips after its timeout
    s.forward.set_delay(100.0)
    if resume_after is not None:
        while s.tick < (T_SILENT + config.watchdog.timeout + resume_after) * 1000:
            s.step()
        s.forward.set_delay(0.0)  # fresh commands again
    s.run()
    return s, s.recorder.arrays()


@pytest.mark.parametrize("limit_acceleration", [True, False])
def test_a_silent_master_brings_the_robot_to_rest_within_its_acceleration_limits(
    limit_acceleration: bool,
) -> None:
    # whatever slave.limit_acceleration says for commands: the hold brakes within the limits
    s, d = _silenced(None, f"slave.limit_acceleration={str(limit_acceleration).lower()}")
    u, held = d["u_cmd"], d["watchdog"] == 1.0
    i0 = int(np.argmax(held))
    assert d["t"][i0] > T_SILENT and np.all(held[i0:])  # tripped by the silence, then held
    u0 = u[i0 - 1]
    assert np.abs(u0).max() > 1e-2  # it was moving when the hold began
    step = s.slave.acceleration_limits * s.config.rates.slave_period
    du = np.abs(np.diff(u[i0 - 1 :], axis=0))
    assert np.all(du <= step + 1e-12)  # never faster than the drives can brake
    # ... and no slower: the time-optimal stop, every component at zero after
    # ceil(|u0_i| / step_i) ticks, and it stays there
    n_stop = int(np.ceil(np.max(np.abs(u0) / step)))
    assert np.all(u[i0 + n_stop - 1 :] == 0.0)
    assert np.all(np.abs(u[i0 : i0 + n_stop - 1]).max(axis=1) > 0.0)
    # every component only ever shrinks towards zero, never changes sign (no recovery)
    mag = np.abs(u[i0 - 1 :])
    assert np.all(np.diff(mag, axis=0) <= 1e-15)
    assert np.all(u[i0 - 1 :] * u0 >= 0.0)
    # the robot is still: no coasting once the plant has followed
    np.testing.assert_array_equal(d["q"][-200:], np.broadcast_to(d["q"][-1], (200, 10)))


def test_fresh_commands_resume_from_the_current_u_under_the_acceleration_limits() -> None:
    s, d = _silenced(resume_after=0.02)  # 20 ms into the stop: still braking
    u, held = d["u_cmd"], d["watchdog"] == 1.0
    i0 = int(np.argmax(held))
    i1 = i0 + int(np.argmax(~held[i0:]))  # the first tick with a fresh command
    assert i1 > i0 and np.all(held[i0:i1]) and not held[i1:].any()
    assert np.abs(u[i1 - 1]).max() > 1e-3  # resumed while still moving
    step = s.slave.acceleration_limits * s.config.rates.slave_period
    assert np.all(np.abs(np.diff(u[i0 - 1 :], axis=0)) <= step + 1e-12)
    assert np.abs(u[-1]).max() > 1e-3  # driving again
