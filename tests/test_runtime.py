"""The closed loop in one process: thesis properties, watchdog, bad input, configuration."""

from __future__ import annotations

import numpy as np
import pytest

from mmteleop.devices import DeviceState, ScriptedDevice, thesis_input_fixed_base
from mmteleop.errors import ConfigError
from mmteleop.experiments.cases import case_tables
from mmteleop.runtime.config import run_config_from_dict
from mmteleop.runtime.session import Session, run_session

PLANTS = ["kinematic", "mujoco"]
INPUT_STOP = 12.0  # the thesis inputs are zero from 12 s on (section 7.3)


def _run(case: str, *overrides: str):
    config = run_config_from_dict(case_tables(case), list(overrides))
    session, data = run_session(config)
    return session, data


def _error_norm(data):
    return np.linalg.norm(data["error"], axis=1)


def _window_rms(data, a: float, b: float) -> float:
    t = data["t"]
    m = (t >= a) & (t < b)
    return float(np.sqrt(np.mean(_error_norm(data)[m] ** 2)))


def _overshoot(data) -> float:
    """Largest excursion past the final desired change after the input stops, per axis,
    as a fraction of that axis' range of desired motion."""
    t = data["t"]
    after = t >= INPUT_STOP
    desired, measured = data["desired_change"], data["measured_change"]
    worst = 0.0
    for axis in range(3):
        span = np.ptp(desired[:, axis])
        if span < 1e-6:
            continue
        final = desired[after, axis][-1]
        m = measured[after, axis] - final
        side = np.sign(m[0])  # where it approaches from
        past = np.max(-side * m)  # how far it crosses to the other side
        worst = max(worst, max(0.0, past) / span)
    return worst


@pytest.mark.parametrize("plant", PLANTS)
def test_no_delay_fixed_base_converges_without_overshoot(plant):
    # case 1 of 7.3.1: k3 = 2, no delay, fixed base
    _, data = _run("case1", f"plant.kind={plant}")
    assert np.all(np.isfinite(data["q"]))
    assert _error_norm(data)[-1] < 1e-3
    assert _window_rms(data, 16.0, 18.0) < 1e-3
    assert _overshoot(data) <= 0.05
    assert np.all(data["base_moving"] == 0.0)


# The delay properties are tested at half the thesis' scaling (k1 = 2.5: 0.1-0.18 m of
# end-effector motion), where the fixed-base arm stays clear of its joint limits: at
# k1 = 5 the 1 s delay overshoot drives the elbow into its -1.97 rad limit, where the
# 6-DOF task loses rank and ends 15 mm short (the experiment report shows that run).
@pytest.mark.parametrize("plant", PLANTS)
def test_one_second_delay_with_k3_half_is_stable_and_converges(plant):
    # case 2 of 7.3.1: 1 s constant delay, k3 = 0.5 (k3 T = 0.5 < pi/2)
    _, data = _run("case2", f"plant.kind={plant}", "duration=24", "master.k1=2.5")
    r1, r2, r3 = _window_rms(data, 12, 16), _window_rms(data, 16, 20), _window_rms(data, 20, 24)
    assert r1 > r2 > r3, (r1, r2, r3)
    assert _error_norm(data)[-1] < 5e-3
    # the feedback the master used was 1 s old
    ages = data["bwd_age"][data["t"] > 2.0]
    assert np.allclose(ages, 1.0, atol=1.5e-3)


@pytest.mark.parametrize("plant", PLANTS)
def test_one_second_delay_with_k3_three_does_not_converge(plant):
    # k3 T = 3 > pi/2: the delayed integrator x' = -k3 x(t - T) is unstable. This is
    # the real loop, not a threshold: the error keeps swinging after the input stops.
    _, data = _run("case2", f"plant.kind={plant}", "master.k3=3.0", "duration=24", "master.k1=2.5")
    late = _window_rms(data, 18, 24)
    t = data["t"]
    peak = _error_norm(data)[(t >= 18) & (t < 24)].max()
    # k3 = 0.5 ends below 1 mm here (test above); k3 = 3 still swings by decimetres,
    # bounded only by the velocity and joint limits (a limit cycle, not convergence)
    assert late > 0.1 and peak > 0.3, (late, peak)
    assert np.all(np.isfinite(data["q"]))


def test_force_never_exceeds_the_device_limit():
    session, data = _run("case2", "plant.kind=kinematic", "master.k3=3.0", "duration=10")
    f = np.linalg.norm(data["force"], axis=1)
    assert f.max() <= session.config.master.max_force + 1e-12
    assert f.max() > 0.9 * session.config.master.max_force  # it did saturate


def test_force_is_proportional_to_the_error_while_the_pen_is_still():
    session, data = _run("case2", "plant.kind=kinematic", "duration=16")
    m = session.config.master
    still = (data["t"] > INPUT_STOP + 0.1) & (data["t"] < 15.0)
    f = np.linalg.norm(data["force"][still], axis=1)
    e = np.linalg.norm(data["error"][still], axis=1)
    unsaturated = f < m.max_force - 1e-9
    assert unsaturated.sum() > 100
    # (4.17)-(4.18) with zero pen velocity: |F| = Km |eps_m|, eps_m = error / k1
    np.testing.assert_allclose(f[unsaturated], m.Km * e[unsaturated] / m.k1, rtol=1e-6, atol=1e-9)
    # ... and as a vector, sign included: "error" is robot minus k1 pen in ee axes, so
    # F = -Km eps_m = Km G^T error / k1 with G^T = R_pen (frame "ee"): the pen is pulled
    # towards the robot (rebuilt from the recorded poses alone in test_oracle_loop.py)
    from scipy.spatial.transform import Rotation

    R_pen = Rotation.from_quat(np.roll(data["pen_quat"][still][unsaturated], -1, axis=1)).as_matrix()
    expected = m.Km / m.k1 * np.einsum("nij,nj->ni", R_pen, data["error"][still][unsaturated])
    np.testing.assert_allclose(data["force"][still][unsaturated], expected, rtol=1e-6, atol=1e-9)


def test_watchdog_stops_the_slave_when_commands_stop():
    config = run_config_from_dict(case_tables("case1"), ["plant.kind=kinematic", "duration=3"])
    s = Session(config)
    while s.tick < 1000:
        s.step()
    assert np.abs(s.recorder.arrays()["u_cmd"][-1]).max() > 1e-3  # moving at t = 1 s
    # The master goes silent: the forward line delivers nothing new from now on.
    s.forward.set_delay(100.0)
    s.run()
    d = s.recorder.arrays()
    late = d["t"] > 1.0 + config.watchdog.timeout + 0.002
    assert np.all(d["watchdog"][late] == 1.0)
    assert np.all(d["u_cmd"][-100:] == 0.0)  # stopped (under the hold rule: tests/test_hold_rule.py)


class _GlitchyDevice:
    """A scripted device that reports NaN, then a jump, in given windows."""

    def __init__(self):
        self.inner = ScriptedDevice(thesis_input_fixed_base, clutch=lambda t: True)
        self.max_force = self.inner.max_force

    def read(self, t):
        s = self.inner.read(t)
        if 2.0 <= t < 2.5:
            return DeviceState(t=t, position=np.full(3, np.nan), rotation=s.rotation, buttons=s.buttons)
        if 3.0 <= t < 3.5:
            return DeviceState(t=t, position=s.position + [0.5, 0, 0], rotation=s.rotation, buttons=s.buttons)
        return s

    def write_force(self, t, force):
        assert np.all(np.isfinite(force))
        self.inner.write_force(t, force)

    def close(self):
        pass


def test_bad_device_input_holds_the_robot_and_never_reaches_the_plant():
    config = run_config_from_dict(case_tables("case1"), ["plant.kind=mujoco", "duration=4.5"])
    session, data = run_session(config, device=_GlitchyDevice())
    assert np.all(np.isfinite(data["q"])) and np.all(np.isfinite(data["u_cmd"]))
    t = data["t"]
    # NaN position: held (zero twist, zero force) for the whole window
    m = (t >= 2.0) & (t < 2.5)
    assert np.all(data["master_hold"][m] == 1.0)
    assert np.all(data["twist_master"][m] == 0.0)
    assert np.all(data["force"][m] == 0.0)
    assert np.all(data["master_hold"][(t > 1.0) & (t < 2.0)] == 0.0)
    # A 0.5 m jump (3x the workspace) is held where it happens, both ways, and the
    # session restarts from the new pen position: the robot is never told to jump.
    for edge in (3.0, 3.5):
        i = int(np.searchsorted(t, edge))
        assert data["master_hold"][i] == 1.0
    err = np.linalg.norm(data["error"], axis=1)
    assert err[(t >= 3.0) & (t < 4.5)].max() < 0.1
    assert np.abs(data["twist_master"][(t >= 3.0) & (t < 4.5)]).max() < 0.3


def test_rates_must_be_whole_multiples_of_the_physics_step():
    with pytest.raises(ConfigError) as e:
        run_config_from_dict({"rates": {"master_period": 0.0015}})
    assert str(e.value) == (
        "configuration 'rates.master_period': must be a whole multiple of "
        "rates.physics_dt = 0.001 s, got 0.0015 s"
    )


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("master.k9=1", "configuration 'master.k9': unknown key"),
        ("master.k3=fast", "configuration 'master.k3': expected a finite number, got 'fast'"),
        ("link.channel.delay=-1.0", "configuration 'link.channel.delay'"),
        ("duration=0", "configuration 'duration': must be positive, got 0.0 s"),
        ("link.mode=sideways", "configuration 'link.mode': expected one of"),
    ],
)
def test_malformed_configuration_is_named(override, message):
    with pytest.raises(ConfigError) as e:
        run_config_from_dict(case_tables("case1"), [override])
    assert str(e.value).startswith(message)


def test_thesis_policy_is_the_default_and_ordered_is_selectable():
    config = run_config_from_dict(case_tables("case3"), ["link.channel.policy=ordered"])
    assert config.link.backward().policy == "ordered"
    assert run_config_from_dict(case_tables("case3")).link.backward().policy == "thesis"


def test_same_seed_same_run():
    over = ["plant.kind=kinematic", "duration=3"]
    _, a = _run("case3", *over)
    _, b = _run("case3", *over)
    np.testing.assert_array_equal(a["q"], b["q"])
    _, c = _run("case3", *over, "link.channel.seed=7")
    assert not np.array_equal(a["bwd_age"], c["bwd_age"])
