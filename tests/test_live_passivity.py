"""The passivity layer and the predictor on the live link (docs/delay.md, docs/live.md).

Two real processes on loopback, with the delay injected on the feedback path, the
layer on (``link.passivity = "tdpa"``) and the fast gains: the slave's log and both
processes' statistics must keep the layer's books as the headless loop does
(tests/test_passivity.py): what each side received of the other's ``IN`` is at most what
the other sent, each side's outflow stays within what it received, and the link's own
energy never goes below zero. The wire's round trip of the layer's fields and the tag
over them are in the second half.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import wait_file
from test_live import Procs, finish, free_port, stop_slave  # (it skips without zenoh)

from mmteleop.channel import codec
from mmteleop.channel.auth import LOOPBACK_SECRET, TAG_SIZE, Mac, reply_mac, session_macs
from mmteleop.channel.message import Delivery, Message
from mmteleop.channel.receiver_guard import Hello, HelloReply
from mmteleop.channel.zenoh import SlaveLink, ZenohLinkConfig
from mmteleop.channel.zenoh.config import zenoh_config
from mmteleop.control.messages import MasterCommand, SlaveFeedback
from mmteleop.runtime.config import run_config_from_dict
from mmteleop.runtime.live_master import MasterOptions, MasterProcess, open_device
from mmteleop.runtime.realtime import live_link_config

#: Rounding of the cumulative sums [J] (the layer's own guarantee is exact).
TOL = 1e-9
#: The run: the thesis' fixed-base input with the fast gains k3 = 2, k4 = 3 and 0.5 s of
#: delay on the feedback path (k3 T = 1: stable, but the master commands on a stale pull).
RUN = ["--set", "master.k3=2", "--set", "master.k4=3", "--set", "link.channel.delay=0.5",
       "--set", "link.passivity=tdpa"]  # fmt: skip


@pytest.fixture
def procs(tmp_path: Path):  # type: ignore[no-untyped-def]
    ps = Procs(tmp_path, f"tcp/127.0.0.1:{free_port()}", f"tdpa{os.getpid()}")
    try:
        yield ps
    finally:
        ps.kill_all()


def test_a_live_run_with_the_layer_keeps_the_books(procs: Procs) -> None:
    tmp = procs.tmp
    slave = procs.start(
        "slave", *RUN, "--log", str(tmp / "s.npz"), "--stats", str(tmp / "s.json"),
        "--ready-file", str(tmp / "s.rdy"),
    )  # fmt: skip
    wait_file(tmp / "s.rdy", slave)
    master = procs.start(
        "master", *RUN, "--device", "scripted", "--duration", "6", "--stats", str(tmp / "m.json")
    )
    rc, err = finish(master, 120)
    assert rc == 0, err
    stop_slave(slave)
    s, m = (json.loads((tmp / f"{n}.json").read_text()) for n in ("s", "m"))
    ps, pm = s["passivity"], m["passivity"]
    assert ps["mode"] == pm["mode"] == "tdpa"

    log = dict(np.load(tmp / "s.npz"))
    IN, OUT, RECV = log["tdpa_in"], log["tdpa_out"], log["tdpa_recv"]
    assert IN.shape == OUT.shape == RECV.shape == (len(log["t"]), 2)
    # Non-trivial: the slave's spring released energy into the link (its IN), the master
    # received it and its damper took it out (its OUT), on the linear channel at least.
    assert IN[-1, 0] > 1e-3 and pm["recv"][0] > 1e-3 and pm["out"][0] > 1e-3, (ps, pm)
    # Cumulative and never decreasing: IN and OUT are sums, RECV the max of what arrived.
    for E in (IN, OUT, RECV):
        assert np.all(np.diff(E, axis=0) >= -TOL)
    # The slave's controller: what left the link at its port never exceeds what arrived.
    assert np.all(OUT <= RECV + TOL)
    # What each side received of the other's IN is at most what the other sent ...
    np.testing.assert_array_less(np.array(ps["recv"]), np.array(pm["in"]) + TOL)
    np.testing.assert_array_less(np.array(pm["recv"]), np.array(ps["in"]) + TOL)
    np.testing.assert_array_less(np.array(pm["out"]), np.array(pm["recv"]) + TOL)
    # ... so the link's own energy, all that entered it less all that left, is >= 0.
    link = np.array(pm["in"]) + np.array(ps["in"]) - np.array(pm["out"]) - np.array(ps["out"])
    assert np.all(link >= -TOL), link
    # The master's damper acted (the delay lets it command on a pull that has changed).
    assert pm["dissipated"] > 0.0, pm
    # Every command reached the slave and was used: nothing was dropped for its new bytes.
    assert s["commands"]["accepted"] == m["commands"]["sent"]
    assert sum(s["commands"]["dropped"].values()) == 0 and sum(m["feedback"]["dropped"].values()) == 0


def test_the_live_predictor_sees_the_robot_now_not_a_round_trip_ago(procs: Procs) -> None:
    # The master in this process (its prediction read every tick), the slave in its own;
    # 0.5 s of delay on the feedback path. Judged on the slave's log: the true ee at the
    # same instant (the two clocks placed by their monotonic epochs).
    tmp = procs.tmp
    sets = ["link.channel.delay=0.5", "master.predict_period=0.01"]
    slave = procs.start(
        "slave", *(a for s in sets for a in ("--set", s)), "--log", str(tmp / "s.npz"),
        "--stats", str(tmp / "s.json"), "--ready-file", str(tmp / "s.rdy"),
    )  # fmt: skip
    wait_file(tmp / "s.rdy", slave)
    config = run_config_from_dict({}, sets)
    seen: list[tuple[float, np.ndarray, np.ndarray]] = []

    def watch(k, t, fb, out, proc):  # type: ignore[no-untyped-def]
        p = proc.prediction
        if k % 10 == 0 and p is not None and fb is not None:
            seen.append((t, p[1], fb.message.payload.T_world_ee[:3, 3].copy()))

    link = live_link_config(config, "master", procs.endpoint, procs.robot)
    proc = MasterProcess(config, link, open_device("scripted", config), MasterOptions(duration=6.0), (watch,))
    m = proc.run()
    stop_slave(slave)
    s = json.loads((tmp / "s.json").read_text())
    log = dict(np.load(tmp / "s.npz"))
    t_m = np.array([x[0] for x in seen])
    pred, delayed = np.array([x[1] for x in seen]), np.array([x[2] for x in seen])
    t_s = t_m + (m["clock_epoch_monotonic"] - s["clock_epoch_monotonic"])  # on the slave's clock
    inside = (t_s > log["t"][0]) & (t_s < log["t"][-1])
    true = np.stack([np.interp(t_s, log["t"], log["ee_pos"][:, j]) for j in range(3)], axis=1)
    e_pred = np.linalg.norm(pred - true, axis=1)[inside]
    e_view = np.linalg.norm(delayed - true, axis=1)[inside]
    moving = e_view > 0.01  # while the delayed view is off by more than 1 cm
    assert inside.sum() > 200 and moving.sum() > 30, (inside.sum(), moving.sum(), m["loop"])
    # the prediction is a fraction of the delayed view's distance from the truth
    rms_pred, rms_view = (float(np.sqrt(np.mean(e[moving] ** 2))) for e in (e_pred, e_view))
    assert rms_pred < 0.25 * rms_view, (rms_pred, rms_view, m["loop"], s["loop"])
    assert m["passivity"]["mode"] == "off"


# ----------------------------------------------------------------- the wire


def test_the_layer_fields_round_trip_and_the_tag_covers_them() -> None:
    rng = np.random.default_rng(15)
    cmd = MasterCommand(rng.normal(size=6), True, 7, rng.normal(size=16))
    fb = SlaveFeedback(
        rng.normal(size=10), rng.normal(size=(4, 4)), False, 0.02, 0.5, passivity=rng.normal(size=8)
    )
    to_slave, to_master = session_macs(b"s" * 32, 7, 11, 13)
    for payload, mac, start in ((cmd, to_slave, 75), (fb, to_master, 243)):
        data = codec.encode(Message(3, 1.5, payload))
        back = codec.decode(data, type(payload)).payload
        np.testing.assert_array_equal(back.passivity, payload.passivity)  # bit for bit
        sealed = mac.seal(data)
        assert mac.open(sealed) == data
        # one flipped bit in each byte of the passivity block: the tag refuses it
        block = range(start, start + 8 * len(payload.passivity))
        assert block.stop == len(data) - (6 if payload is fb else 0)  # the block is where documented
        for i in block:
            bad = bytearray(sealed)
            bad[i] ^= 1 << (i % 8)
            assert mac.open(bytes(bad)) is None, i
        assert len(sealed) == len(data) + TAG_SIZE


def test_a_master_of_wire_version_1_is_refused_in_words_it_can_read() -> None:
    # A master of the release before the passivity blocks: its hello is version 1 (the
    # hello's layout is unchanged). The slave refuses it, in a version-1 reply that such
    # a master takes as the answer to its hello, and says why on its console.
    zenoh = pytest.importorskip("zenoh")
    events: list[tuple[str, str]] = []
    cfg = ZenohLinkConfig(robot=f"ver{os.getpid()}", endpoint=f"tcp/127.0.0.1:{free_port()}")
    session, nonce, prefix = 0x1234, 99, f"mmteleop/{cfg.robot}"
    replies: list[bytes] = []
    with SlaveLink(cfg, events=lambda kind, text: events.append((kind, text))) as slave:
        zs = zenoh.open(zenoh_config(connect=(cfg.endpoint,)))
        try:
            zs.declare_subscriber(
                f"{prefix}/control/reply/{session:016x}", lambda s: replies.append(s.payload.to_bytes())
            )
            hello = codec.encode(Message(1, 0.0, Hello(session, "old", nonce)))
            v1 = hello[:1] + b"\x01" + hello[2:]
            deadline = time.monotonic() + 20.0
            while not replies and time.monotonic() < deadline:
                zs.put(f"{prefix}/control/hello", Mac(LOOPBACK_SECRET).seal(v1))
                time.sleep(0.05)
        finally:
            zs.close()
        assert slave.lock.grants == 0 and slave.stats.dropped["schema"] >= 1
    assert replies, "no reply to a version-1 hello"
    body = reply_mac(LOOPBACK_SECRET, session, nonce).open(replies[0])
    assert body is not None and body[:2] == bytes([6, 1])  # a reply, in the master's version
    r: HelloReply = codec.decode(body[:1] + bytes([codec.VERSION]) + body[2:], HelloReply).payload
    assert (r.session, r.accepted, r.nonce) == (session, False, 0)  # 0: its hello's challenge
    assert r.reason == (
        f"master 'old' speaks wire version 1 and this slave {codec.VERSION}: run the same mmteleop "
        "version on both machines"
    )
    assert ("refused", r.reason) in events


def test_the_page_block_carries_the_prediction_and_nan_hides_the_ghost() -> None:
    from mmteleop.web.process import PREDICTION_SIZE, prediction_array, prediction_of

    p = (np.arange(10.0), np.array([1.0, 2.0, 3.0]), np.array([4.0, 5.0, 6.0]))
    a = prediction_array(p)
    assert a.shape == (PREDICTION_SIZE,)
    for x, y in zip(prediction_of(a), p, strict=True):
        np.testing.assert_array_equal(x, y)
    # no prediction (off, or not started): NaN, which Ghost.draw hides
    assert all(np.isnan(x).all() for x in prediction_of(prediction_array(None)))


def test_the_live_master_closes_its_loop_on_the_prediction_under_loop_pose_predicted() -> None:
    """``master.loop_pose = "predicted"`` live: (4.13) acts on the shadow, not the stale view.

    One in-process master, a pen held 5 cm from where the clutch closed, and a feedback
    that always shows the start pose, measured 0.5 s ago with no command in flight: the
    robot seen standing still. On that view the thesis loop keeps commanding the whole
    error, ``v = k3 e``. The loop on the prediction re-anchors the shadow on it each tick,
    so the shadow is the start plus the last 0.5 s of commands, and the loop settles where
    ``v = k3 (e - v T)``: ``v = k3 e / (1 + k3 T)``, half of it for k3 = 2, T = 0.5 s
    (the Smith predictor's closed form on this feedback).
    """
    from mmteleop.control.pen import CLUTCH_BIT, DeviceState
    from mmteleop.kinematics import MobileManipulator

    mm = MobileManipulator.default()
    fb = SlaveFeedback(mm.q_home, mm.fk(mm.q_home, "ee"), False, 0.02, 0.0)
    speeds = {}
    for loop in ("delayed", "predicted"):
        config = run_config_from_dict(
            {}, ["master.k3=2", "master.predict_period=0.001", f"master.loop_pose={loop}"]
        )
        proc = MasterProcess(config, live_link_config(config, "master"), open_device("scripted", config))
        v = []
        for k in range(1500):
            t = 1.0 + k * 0.001
            p = np.array([0.0, 0.0, 0.0]) if k == 0 else np.array([0.05, 0.0, 0.0])
            pen = DeviceState(t, p, np.eye(3), CLUTCH_BIT)
            out = proc._step(t, pen, Delivery(Message(0, t - 0.5, fb), 0.5))
            v.append(float(np.linalg.norm(out.command.twist_ee[:3])))
        speeds[loop] = np.array(v)
    d, p = speeds["delayed"], speeds["predicted"]
    assert np.all(np.isfinite(p)) and p[10] > 0.05  # both command the 5 cm error at first
    assert d[-1] == pytest.approx(d[10], rel=1e-6)  # the stale view: the whole error, still
    assert p[-1] == pytest.approx(d[-1] / (1 + 2 * 0.5), rel=0.1)
