"""The loop's fast paths give what the plain routes they replace give.

Each compiled or shortcut path of the performance work is compared with the route that
stays in the code for unusual inputs (or with an independent computation): frozen
dataclass construction, the closed-form scripted device, the compiled force clip, the
block-drawn random stream of the delay line, the order of the master's input checks,
and the recorder's single buffer.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mmteleop._frozen import maker
from mmteleop.channel import ChannelConfig, DelayLine
from mmteleop.control.master import HOLD_POSITION, MasterController
from mmteleop.control.messages import SlaveFeedback
from mmteleop.devices import (
    DeviceState,
    ScriptedDevice,
    thesis_input_fixed_base,
    thesis_input_moving_base,
)
from mmteleop.devices.state import CLUTCH_BIT, clip_force
from mmteleop.runtime.recorder import COLUMNS, OPTIONAL, Recorder


def test_maker_builds_the_same_frozen_object() -> None:
    make = maker(SlaveFeedback)
    q, T = np.arange(10.0), np.eye(4)
    a = make(q, T, True, 0.2, 0.5, "ok")
    b = SlaveFeedback(q, T, True, 0.2, 0.5, "ok")
    assert type(a) is SlaveFeedback
    assert [getattr(a, f.name) is getattr(b, f.name) for f in dataclasses.fields(b)][:4] == [True] * 4
    assert a.command_age == 0.5 and a.status == "ok" and a.extra == {}
    c = make(q, T, False, 0.1)  # defaults and a fresh default_factory value
    assert c.command_age == float("inf") and c.status == "ok" and c.extra is not make(q, T, False, 0.1).extra
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.status = "changed"  # type: ignore[misc]


def test_maker_refuses_classes_it_is_not_exact_for() -> None:
    @dataclasses.dataclass(frozen=True)
    class Checked:
        x: float

        def __post_init__(self) -> None:  # a maker would skip this
            pass

    with pytest.raises(TypeError, match="plain dataclass"):
        maker(Checked)
    with pytest.raises(TypeError, match="plain dataclass"):
        maker(int)


@pytest.mark.parametrize("inp", [thesis_input_fixed_base, thesis_input_moving_base])
@pytest.mark.parametrize("home", [None, [0.3, -0.2, 0.5, 0.1, 0.4, -0.3]])
def test_closed_form_scripted_device_matches_the_generic_path(inp, home) -> None:  # type: ignore[no-untyped-def]
    fast = ScriptedDevice(inp, home_angles=home, clutch=lambda t: t >= 0.5)
    plain = ScriptedDevice(lambda t: inp(t), home_angles=home, clutch=lambda t: t >= 0.5)
    assert fast._closed_form is not None and plain._closed_form is None
    # piece boundaries (0, 10, 12 s) and their neighbours within the velocity step
    ts = np.concatenate([np.arange(-0.02, 12.5, 0.0137), [0.0, 1e-6, 10.0, 10.0 + 1e-6, 12.0 - 1e-6, 12.0]])
    for t in ts:
        a, b = fast.read(t), plain.read(t)
        # the same libm sines and BLAS product: equal (a tolerance of round-off only in
        # case another BLAS rounds the 3x3 product differently)
        np.testing.assert_allclose(a.position, b.position, rtol=0, atol=1e-15)
        np.testing.assert_allclose(a.velocity, b.velocity, rtol=0, atol=1e-9)
        assert (a.t, a.buttons, a.joint_angles) == (b.t, b.buttons, b.joint_angles)
        np.testing.assert_array_equal(a.rotation, b.rotation)
    assert fast.read(1.0).buttons == CLUTCH_BIT and fast.read(0.1).buttons == 0


def test_compiled_force_clip_matches_clip_force() -> None:
    dev = ScriptedDevice(thesis_input_fixed_base)
    rng = np.random.default_rng(3)
    for k in range(3000):
        f = rng.normal(size=3) * rng.choice([0.1, 1.0, 3.0, 10.0])
        if k % 17 == 0:
            f[k % 3] = [np.nan, np.inf, -np.inf][k % 3]
        dev.write_force(0.0, f)
        np.testing.assert_array_equal(dev.last_force, clip_force(f, dev.max_force))
    dev.write_force(0.0, [9.0, 0.0, 0.0])  # not an array: the plain route
    np.testing.assert_allclose(dev.last_force, [dev.max_force, 0.0, 0.0])


@pytest.mark.parametrize("policy", ["thesis", "ordered"])
def test_delay_line_uses_the_seeded_stream_in_order(policy: str) -> None:
    """Loss decisions equal those of single draws: four per send, one per thesis look-up.

    3000 steps use more than 1024 uniforms, so the stream crosses block boundaries.
    """
    seed, loss = 11, 0.3
    line = DelayLine(ChannelConfig(delay=0.05, jitter=0.02, loss=loss, policy=policy, seed=seed))
    rng = np.random.default_rng(seed)
    lost = 0
    for k in range(3000):
        t = k * 0.001
        line.send(t, k)
        lost += bool(rng.random(4)[0] < loss)
        line.receive(t)
        if policy == "thesis":
            rng.random()
    assert line.stats.sent == 3000
    assert line.stats.lost == lost > 0


def test_master_checks_keep_their_order() -> None:
    """A rotation numpy cannot convert: the earlier position hold wins, else it raises."""
    ctrl = MasterController()
    bad_pos = DeviceState(t=0.0, position=np.array([np.nan, 0, 0]), rotation="x", buttons=CLUTCH_BIT)  # type: ignore[arg-type]
    assert ctrl.step(0.0, bad_pos, None).status == HOLD_POSITION
    good_pos = DeviceState(t=0.0, position=np.zeros(3), rotation="x", buttons=CLUTCH_BIT)  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        ctrl.step(0.001, good_pos, None)


def test_recorder_grows_and_keeps_rows() -> None:
    rec = Recorder(2)
    for k in range(5):
        i = rec.row()
        rec.data["t"][i, 0] = k
        rec.data["q"][i] = k + np.arange(10)
        rec.commit()
    got = rec.arrays()
    assert rec.capacity >= 5 and set(got) == set(COLUMNS) - set(OPTIONAL)  # all NaN: left out
    np.testing.assert_array_equal(got["t"], np.arange(5.0))
    np.testing.assert_array_equal(got["q"][:, 3], np.arange(5.0) + 3)
    assert np.isnan(got["force"]).all()


def test_master_feedback_q_that_does_not_convert_raises_where_it_is_reached() -> None:
    from mmteleop.channel import Delivery, Message
    from mmteleop.control.master import HOLD_FEEDBACK_POSE, MasterConfig

    ctrl = MasterController(MasterConfig(frame="base"))
    dev = DeviceState(t=0.0, position=np.zeros(3), rotation=np.eye(3), buttons=CLUTCH_BIT)
    bad_T = Delivery(
        Message(
            0,
            0.0,
            SlaveFeedback(q="x", T_world_ee=np.full((4, 4), np.nan), base_moving=False, manipulability=0.1),
        ),
        0.0,
    )  # type: ignore[arg-type]
    assert ctrl.step(0.0, dev, bad_T).status == HOLD_FEEDBACK_POSE
    good_T = Delivery(
        Message(
            1,
            0.0,
            SlaveFeedback(q="x", T_world_ee=np.eye(4), base_moving=False, manipulability=0.1),
        ),
        0.0,
    )  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        ctrl.step(0.001, dev, good_T)


@pytest.mark.parametrize("window", [1, 3, 10])
def test_master_velocity_and_force_match_the_reference_routes(window: int) -> None:
    """The compiled ring buffer and force law equal RunningVelocity and feedback_force,
    with repeated time stamps and clutch releases in the sequence."""
    from mmteleop.channel import Delivery, Message
    from mmteleop.control.force import RunningVelocity, feedback_force
    from mmteleop.control.master import MasterConfig

    cfg = MasterConfig(velocity_window=window, Km=80.0, Bm=3.0, max_force=1.0)
    ctrl, ref = MasterController(cfg), RunningVelocity(window)
    rng = np.random.default_rng(window)
    T = np.eye(4)
    T[:3, 3] = [1.0, 0.2, 0.5]
    fb = Delivery(Message(0, 0.0, SlaveFeedback(np.zeros(10), T, False, 0.1)), 0.3)
    t, p = 0.0, np.zeros(3)
    saturated = 0
    for k in range(400):
        t += 0.0 if k % 13 == 5 else 0.001  # now and then a repeated time stamp
        p = p + rng.normal(scale=0.002, size=3)
        held = k % 50 < 40
        out = ctrl.step(t, DeviceState(t=t, position=p, rotation=np.eye(3), buttons=int(held)), fb)
        np.testing.assert_allclose(out.velocity, ref.update(t, p), rtol=0, atol=1e-12)
        if held:
            F, sat = feedback_force(out.epsilon_m, out.velocity, cfg.Km, cfg.Bm, cfg.max_force)
            np.testing.assert_allclose(out.force, F, rtol=0, atol=1e-12)
            assert out.saturated == sat
            saturated += sat
        else:
            assert out.status == "clutch released" and not out.force.any()
    assert saturated > 0
