"""The delayed loop's two inputs of docs/delay.md: velocity feedforward and the predicted loop.

- ``master.feedforward``: (4.13) gains ``feedforward k1 G p_dot``, checked against the
  closed form on the master alone;
- ``master.loop_pose = "predicted"``: (4.13)-(4.14) act on the predictor's pose at
  arrival. On the kinematic plant with the delay on the feedback path only, that pose is
  the robot's true pose now, so the loop's error must equal the true change's (the
  plant's own column) less the desired one;
- the recorder's ``true_change``: with the delay on the feedback path only, the delayed
  view is the true change one backward age late, sample for sample;
- both options off give the rows of today, and on the hard channel (MuJoCo) the best
  configuration is stable, its robot lags at most 1.5 s, and its force ripple stays at
  or below the ordered policy's without the layer.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mmteleop.channel import Delivery, Message
from mmteleop.control.master import MasterConfig, MasterController
from mmteleop.control.messages import SlaveFeedback
from mmteleop.devices import DeviceState
from mmteleop.errors import ConfigError
from mmteleop.experiments.cases import case_tables
from mmteleop.experiments.metrics import compute_metrics
from mmteleop.runtime.config import run_config_from_dict
from mmteleop.runtime.session import Session

HARD = ["link.channel.delay=1", "link.channel.jitter=0.5", "link.channel.loss=0.2"]
#: The best configuration of docs/delay.md's table: the loop on the prediction, fast gains,
#: feedforward, and the receivers' ordered policy (the thesis' look-up applies commands
#: out of order, which no shadow of the slave can follow).
BEST = ["master.k3=2", "master.k4=3", "master.predict_period=0.001", "master.loop_pose=predicted",
        "master.feedforward=1", "link.channel.policy=ordered"]  # fmt: skip


def _run(case: str, *extra: str) -> dict[str, np.ndarray]:
    return Session(run_config_from_dict(case_tables(case), list(extra))).run().arrays()


def _fb(T: np.ndarray) -> Delivery:
    fb = SlaveFeedback(q=np.zeros(10), T_world_ee=T, base_moving=False, manipulability=0.05)
    return Delivery(Message(seq=0, t_send=0.0, payload=fb), age=0.3)


@pytest.mark.parametrize("frame", ["ee", "world"])
def test_feedforward_adds_k1_G_times_the_pen_velocity(frame: str) -> None:
    R_pen = Rotation.from_rotvec([0.3, -0.5, 0.2]).as_matrix()
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.1, 0.4, -0.7]).as_matrix()
    T[:3, 3] = [0.4, 0.1, 0.9]
    v = np.array([0.02, -0.01, 0.015])  # pen velocity [m/s], joystick frame
    outs = {}
    for ff in (0.0, 0.7):
        m = MasterController(MasterConfig(k1=5.0, k3=2.0, feedforward=ff, frame=frame))  # type: ignore[arg-type]
        for k in range(30):  # a constant velocity: the running average is exactly v
            t = 1e-3 * k
            out = m.step(t, DeviceState(t=t, position=v * t, rotation=R_pen, buttons=1), _fb(T))
        outs[ff] = out.command.twist_ee
    A = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # joystick -> robot axes
    G = R_pen.T if frame == "ee" else T[:3, :3].T @ A
    np.testing.assert_allclose(outs[0.7][:3] - outs[0.0][:3], 0.7 * 5.0 * G @ v, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(outs[0.7][3:], outs[0.0][3:])  # (4.14) has none


def test_the_options_are_checked() -> None:
    with pytest.raises(ConfigError, match="loop_pose"):
        MasterConfig(loop_pose="predicted").validate()  # no predictor
    with pytest.raises(ConfigError, match="loop_pose"):
        MasterConfig(loop_pose="ahead").validate()  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="feedforward"):
        MasterConfig(feedforward=-1.0).validate()


def test_both_off_give_todays_rows_with_or_without_the_predictor() -> None:
    base = ["duration=4", "plant.kind=kinematic", "rates.log_period=0.01"]
    ref = _run("case3", *base)
    off = ["master.feedforward=0", "master.loop_pose=delayed", "master.predict_period=0.01"]
    got = _run("case3", *base, *off)
    assert set(ref) == set(got)
    for name, want in ref.items():
        if name not in ("pred_ee_now", "pred_ee_arrival"):
            np.testing.assert_array_equal(got[name], want, err_msg=name)
    assert np.isfinite(got["pred_ee_now"][-1]).all()  # the predictor ran


def test_the_delayed_view_is_the_true_change_one_backward_age_late() -> None:
    d = _run("case2", "plant.kind=kinematic")  # 1 s, feedback path only; 30 s: at rest at both ends
    t, age = d["t"], d["bwd_age"]
    i = np.arange(t.size)[t > 1.5]
    j = i - np.rint(age[i] / 1e-3).astype(int)  # the log tick the delivered pose was sent
    np.testing.assert_allclose(d["measured_change"][i], d["true_change"][j], rtol=0.0, atol=1e-12)
    m = compute_metrics(d)
    assert m["lag"]["combined"] - m["lag_true"]["combined"] == pytest.approx(1.0, abs=0.02)


@pytest.mark.parametrize("mode", ["feedback", "both"])
def test_the_predicted_loop_acts_on_the_robot_as_it_will_be_when_the_command_arrives(mode: str) -> None:
    # kinematic plant, 1 s constant delay: the shadow is the plant, so the pose the loop
    # acts on at t is the true pose one forward delay (0 s or 1 s) later
    d = _run("case2", "duration=10", "plant.kind=kinematic", f"link.mode={mode}", *BEST)
    k = 1000 if mode == "both" else 0
    i = np.arange(d["t"].size)[(d["t"] > 1.5) & (d["t"] < 9.0)]
    truth = d["true_change"][i + k] - d["desired_change"][i]  # the robot's own error then
    loop = d["error"][i]  # the bracket (4.13) acted on
    assert np.abs(truth).max() > 5e-3  # the robot does move off the desired change
    np.testing.assert_allclose(loop, truth, rtol=0.0, atol=1e-9)  # measured: 4e-15 m


def _metrics(*extra: str) -> dict:  # type: ignore[type-arg]
    return compute_metrics(_run("case2", "plant.kind=mujoco", *HARD, *extra))


@pytest.mark.parametrize("mode", ["both", "feedback"])
def test_on_the_hard_channel_the_best_loop_is_stable_and_the_robot_lags_under_1_5_s(mode: str) -> None:
    best = _metrics(f"link.mode={mode}", *BEST)
    assert best["stability"]["stable"] is True, best["stability"]["reason"]
    assert best["lag_true"]["combined"] <= 1.5  # the robot itself
    if mode == "both":  # the channel: ripple at most the ordered policy's without the layer
        ref = _metrics(f"link.mode={mode}", "link.channel.policy=ordered")  # thesis gains
        assert best["force_ripple"]["combined"] <= ref["force_ripple"]["combined"]
        assert best["lag"]["combined"] > 1.9  # the view: the round trip is a floor (docs/delay.md)
    else:  # feedback path only: the view lags the robot by T_b ~ 1 s, and meets 1.5 s too
        assert best["lag"]["combined"] <= 1.5
