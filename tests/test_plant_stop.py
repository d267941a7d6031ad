"""An arm joint resting against its limit while the base accelerates (issue #14).

Session 4024 of ``mmteleop campaign --seed 20261217`` broke ``velocity_measured``: qa4 sat
at its -1.97 rad limit with a zero command, passed it by 5 urad, and MuJoCo's joint-range
constraint threw it to +2.22 rad/s in one step. MuJoCo sizes constraint forces against
the plain mass matrix, before the implicit update that tames the stiff base servos, so
the servos' explicit ~1e5 N (coupled into the arm through M) met the stop as if real
(docs/campaign.md, 'The one failure of the 10,000-session campaign'). The stop now sits
``ARM_STOP_MARGIN`` behind the drive's limit, which the drive holds on its own.
Both tests fail on the old plant (stop at the limit): 2.14 and 2.22 rad/s.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mmteleop.experiments.invariants import Q_TOL, Limits, check_run
from mmteleop.model import load_robot
from mmteleop.runtime.config import load_run_config
from mmteleop.runtime.session import run_session
from mmteleop.sim import MujocoPlant
from mmteleop.sim.mujoco_plant import ARM_STOP_MARGIN

ROBOT = load_robot()
LO = ROBOT.arm.position_lower
DATA = Path(__file__).parent / "data"


def test_mujoco_stop_sits_behind_the_drive_limit_by_the_margin() -> None:
    m = MujocoPlant().mj_model
    for i, name in enumerate(ROBOT.arm.joints):
        j = m.joint(name)
        assert m.jnt_limited[j.id] == 1, name  # a stop is still there ...
        np.testing.assert_allclose(  # ... behind the drive's limit, beyond the invariant's tolerance
            j.range, [LO[i] - ARM_STOP_MARGIN, ROBOT.arm.position_upper[i] + ARM_STOP_MARGIN], atol=1e-12
        )
    assert ARM_STOP_MARGIN > Q_TOL


def test_joint_at_its_limit_stays_still_while_the_base_accelerates() -> None:
    """qa4 starts on its lower limit, arm command zero, base swinging v at up to 1 m/s^2."""
    p = MujocoPlant()
    q0 = ROBOT.q_home.copy()
    q0[6] = LO[3]
    p.reset(q0)
    u = np.zeros(9)
    arm_speed, base_speed, qa4_min = 0.0, 0.0, np.inf
    for k in range(3000):
        u[0] = 0.6 * np.sin(2.0 * np.pi * k / 1000.0)  # rate-limited at 1 m/s^2 by the plant
        p.step(u)
        s = p.state()
        arm_speed = max(arm_speed, float(np.abs(s.u[2:]).max()))
        base_speed = max(base_speed, abs(float(s.u[0])))
        qa4_min = min(qa4_min, float(s.q[6]))
    # the base really moved and qa4 stayed on its limit (the drive holds it there) ...
    assert base_speed > 0.3
    assert LO[3] - Q_TOL < qa4_min < LO[3] + 1e-5
    # ... with no kick: the drive's own tracking error only (old plant: 2.14 rad/s)
    assert arm_speed < 0.1


def test_campaign_session_4024_keeps_every_invariant() -> None:
    config = load_run_config(DATA / "campaign_20261217_04024.toml")
    _, d = run_session(config)
    lim = Limits.of(config)
    assert check_run(d, lim) == []
    qa4, qa4_dot = d["q"][:, 6], d["u_meas"][:, 5]
    # the session still drives qa4 onto its limit (what broke it), within the tolerance
    assert LO[3] - Q_TOL < qa4.min() < LO[3] + 1e-5
    near = qa4 < LO[3] + 1e-4
    assert near.sum() > 10
    # and at the stop the measured speed stays far below the limit (old plant: 2.22 rad/s)
    assert np.abs(qa4_dot[near]).max() < 0.1 * ROBOT.u_limit[5]
