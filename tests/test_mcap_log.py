"""The MCAP log decodes with two independent readers into the expected types, counts and
values; interrupted writers leave finished files."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from synthetic_run import synthetic_columns

from mmteleop.errors import InvalidInputError
from mmteleop.runtime.mcap import TOPICS, McapLogError, McapLogger, recover, stamp_of, write_mcap
from mmteleop.runtime.mcap.schemas import PoseStamped

NAMES = ("base_x", "base_y", "base_yaw", *(f"arm_{i}" for i in range(1, 8)))
EXPECTED_TYPES = {
    "/arm/joint_states": "sensor_msgs/msg/JointState",
    "/base/joint_states": "sensor_msgs/msg/JointState",
    "/ee/pose": "geometry_msgs/msg/PoseStamped",
    "/pen/pose": "geometry_msgs/msg/PoseStamped",
    "/master/twist": "geometry_msgs/msg/TwistStamped",
    "/slave/twist": "geometry_msgs/msg/TwistStamped",
    "/master/force": "geometry_msgs/msg/WrenchStamped",
    "/teleop/status": "mmteleop_msgs/msg/TeleopStatus",
}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    cols = synthetic_columns(duration=2.0)
    cols["bwd_age"][:10] = np.nan  # no feedback yet: NaN must survive the log
    path = tmp_path_factory.mktemp("mcap") / "run.mcap"
    counts = write_mcap(path, cols, joint_names=NAMES)
    return cols, path, counts


def read_ros2_messages(path: str) -> list:
    """(schema, channel, message, decoded) of every message, decoded by mcap-ros2-support."""
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [_Msg(s, c, d) for s, c, _, d in reader.iter_decoded_messages()]


class _Msg:
    def __init__(self, schema, channel, ros_msg):
        self.schema, self.channel, self.ros_msg = schema, channel, ros_msg


def _ros2(path: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    for m in read_ros2_messages(str(path)):
        out.setdefault(m.channel.topic, []).append(m)
    return out


def test_topics_types_and_counts_with_mcap_ros2(run):
    cols, path, counts = run
    n = cols["t"].size
    msgs = _ros2(path)
    assert set(msgs) == set(EXPECTED_TYPES)
    for topic, lst in msgs.items():
        assert lst[0].schema.name == EXPECTED_TYPES[topic]
        assert len(lst) == n == counts[topic]


def test_decoded_values_equal_the_input_with_mcap_ros2(run):
    cols, path, _ = run
    msgs = _ros2(path)
    i = 1234
    ee = msgs["/ee/pose"][i].ros_msg
    assert (ee.header.stamp.sec, ee.header.stamp.nanosec) == (1, 234_000_000)
    assert ee.header.frame_id == "world"
    np.testing.assert_array_equal(
        [ee.pose.position.x, ee.pose.position.y, ee.pose.position.z], cols["ee_pos"][i]
    )
    o = ee.pose.orientation
    w, x, y, z = cols["ee_quat"][i]  # recorder order (w, x, y, z); ROS (x, y, z, w)
    assert (o.x, o.y, o.z, o.w) == (x, y, z, w) and z != 0
    assert msgs["/pen/pose"][i].ros_msg.header.frame_id == "joystick"
    arm = msgs["/arm/joint_states"][i].ros_msg
    assert arm.name == list(NAMES[3:])
    np.testing.assert_array_equal(arm.position, cols["q"][i, 3:])
    np.testing.assert_array_equal(arm.velocity, cols["u_meas"][i, 2:])
    base = msgs["/base/joint_states"][i].ros_msg
    q, u = cols["q"][i], cols["u_meas"][i]
    np.testing.assert_allclose(base.velocity, [u[0] * np.cos(q[2]), u[0] * np.sin(q[2]), u[1]], rtol=1e-15)
    f = msgs["/master/force"][i].ros_msg.wrench
    np.testing.assert_array_equal([f.force.x, f.force.y, f.force.z], cols["force"][i])
    tw = msgs["/master/twist"][i].ros_msg.twist
    np.testing.assert_array_equal([tw.linear.x, tw.linear.y, tw.linear.z], cols["twist_master"][i, :3])
    st = msgs["/teleop/status"][i].ros_msg
    assert st.clutch is True and st.manipulability == cols["manipulability"][i]
    assert st.active_limits == int(cols["active_limits"][i])
    np.testing.assert_array_equal(st.desired_change, cols["desired_change"][i])
    assert np.isnan(msgs["/teleop/status"][3].ros_msg.bwd_age)


def test_decodes_with_rosbags(run):
    rosbags = pytest.importorskip("rosbags.highlevel")
    cols, path, _ = run
    n = cols["t"].size
    with rosbags.AnyReader([path]) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == EXPECTED_TYPES
        assert {c.topic: c.msgcount for c in reader.connections} == {k: n for k in EXPECTED_TYPES}
        conns = [c for c in reader.connections if c.topic in ("/teleop/status", "/ee/pose")]
        seen = {"/teleop/status": 0, "/ee/pose": 0}
        for conn, stamp, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            i = seen[conn.topic]
            seen[conn.topic] += 1
            assert stamp == round(cols["t"][i] * 1e9)
            if conn.topic == "/ee/pose":
                assert msg.pose.orientation.w == cols["ee_quat"][i, 0]
            elif i == 500:
                np.testing.assert_array_equal(msg.measured_change, cols["measured_change"][i])
                assert bool(msg.base_moving) == bool(cols["base_moving"][i])
        assert seen == {"/teleop/status": n, "/ee/pose": n}


def test_period_downsamples(tmp_path):
    cols = synthetic_columns(duration=1.0)
    counts = write_mcap(tmp_path / "d.mcap", cols, joint_names=NAMES, period=0.01)
    assert set(counts.values()) == {101}


def test_write_row_streams_a_subset_of_columns(tmp_path):
    cols = synthetic_columns(duration=0.1)
    with McapLogger(tmp_path / "r.mcap", joint_names=NAMES) as log:
        for i in range(cols["t"].size):
            log.write_row({"t": cols["t"][i], "force": cols["force"][i]})
    assert log.closed
    assert log.counts["/master/force"] == cols["t"].size and log.counts["/ee/pose"] == 0
    with pytest.raises(McapLogError, match="is closed"):
        log.write_row({"t": 1.0})
    (m,) = [x for x in read_ros2_messages(str(tmp_path / "r.mcap"))][-1:]
    assert m.ros_msg.wrench.force.x == cols["force"][-1, 0]


def test_bad_rows_are_refused(tmp_path):
    with McapLogger(tmp_path / "b.mcap", joint_names=NAMES) as log:
        with pytest.raises(InvalidInputError, match="argument 'force': expected 3 values per row; got 2"):
            log.write_row({"t": 0.0, "force": [1.0, 2.0]})
        with pytest.raises(InvalidInputError, match="argument 'row': expected a mapping with 't'"):
            log.write_row({"force": [1.0, 2.0, 3.0]})
    with pytest.raises(InvalidInputError, match="argument 'joint_names'"):
        McapLogger(tmp_path / "c.mcap", joint_names=("a",))


def test_a_layout_that_disagrees_with_its_schema_is_caught(tmp_path, monkeypatch):
    bad = PoseStamped.msgdef.replace(
        "float64 x\nfloat64 y\nfloat64 z\n", "float32 x\nfloat32 y\nfloat32 z\n", 1
    )
    monkeypatch.setattr(PoseStamped, "msgdef", bad)
    cols = synthetic_columns(duration=0.01)
    with pytest.raises(
        McapLogError, match="CDR layout of geometry_msgs/msg/PoseStamped on /ee/pose disagrees"
    ):
        write_mcap(tmp_path / "x.mcap", cols, joint_names=NAMES)


def test_stamp_of_run_time():
    assert stamp_of(12.345) == (12, 345_000_000)
    assert stamp_of(0.5, offset_ns=1_700_000_000_000_000_000) == (1_700_000_000, 500_000_000)


def test_full_rate_22_s_run_writes_every_message(tmp_path):
    # its speed is measured by benchmarks/bench_mcap.py, not here
    cols = synthetic_columns(duration=22.0)
    counts = write_mcap(tmp_path / "f.mcap", cols, joint_names=NAMES)
    given = [tp for tp in TOPICS if all(c in cols for c in tp.columns)]  # no passivity layer
    assert sum(counts.values()) == 8 * 22001 == len(given) * cols["t"].size


def _env() -> dict[str, str]:
    src = str(Path(__file__).parents[1] / "src")
    return {**os.environ, "PYTHONPATH": os.pathsep.join([src, os.environ.get("PYTHONPATH", "")])}


CHILD = textwrap.dedent(
    """
    import signal, sys, time
    import numpy as np
    from mmteleop.runtime.mcap import McapLogger
    signal.signal(signal.SIGTERM, lambda signum, _: sys.exit(128 + signum))  # unwind like Ctrl-C
    names = [f"j{i}" for i in range(10)]
    slow = sys.argv[2] == "slow"  # else the signal most likely lands inside a write
    with McapLogger(sys.argv[1], joint_names=names) as log:
        i = 0
        while True:
            log.write_row({"t": i * 0.001, "force": np.array([i, 0.0, 0.0])})
            i += 1
            if i == 200:
                print("ready", flush=True)
            if i > 200 and slow:
                time.sleep(0.0005)
    """
)


@pytest.mark.parametrize("pace", ["slow", "flat out"])
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_interrupted_writer_leaves_a_finished_file(tmp_path, sig, pace):
    # "flat out" lands the signal in the writer more often: before the writes moved off the
    # main thread (mcap/offthread.py) it tore a record in 2 of 30 runs, "slow" in 1 of 40.
    path = tmp_path / "i.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(path), pace], stdout=subprocess.PIPE, env=_env(), text=True
    )
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        time.sleep(0.1)
        proc.send_signal(sig)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()  # footer and summary written: finished
    assert summary is not None and summary.statistics is not None
    n = summary.statistics.message_count
    assert n >= 200
    forces = [m.ros_msg.wrench.force.x for m in read_ros2_messages(str(path))]
    assert forces == [float(i) for i in range(n)]


UNCLOSED = textwrap.dedent(
    """
    import gc, sys, threading
    import numpy as np
    from mmteleop.runtime.mcap import McapLogger
    log = McapLogger(sys.argv[1], joint_names=[f"j{i}" for i in range(10)])
    for i in range(50):
        log.write_row({"t": i * 0.001, "force": np.array([i, 0.0, 0.0])})
    if sys.argv[2] == "dropped":
        del log
        gc.collect()
        print(threading.active_count(), flush=True)
    """
)


@pytest.mark.parametrize("how", ["left open at exit", "dropped"])
def test_a_logger_never_closed_still_finishes_its_file(tmp_path, how):
    path = tmp_path / "u.mcap"
    out = subprocess.run(
        [sys.executable, "-c", UNCLOSED, str(path), how.split()[0]],
        capture_output=True,
        env=_env(),
        text=True,
        timeout=60,
        check=True,
    ).stdout
    if how == "dropped":
        assert out.strip() == "1"  # its writer thread has ended with it
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == 50


KILLED = textwrap.dedent(
    """
    import sys
    import numpy as np
    from mmteleop.runtime.mcap import McapLogger
    log = McapLogger(sys.argv[1], joint_names=[f"j{i}" for i in range(10)], chunk_size=4096)
    i = 0
    while True:
        log.write_row({"t": i * 0.001, "force": np.array([i, 0.0, 0.0])})
        i += 1
        if i == 5000:
            print("ready", flush=True)
    """
)


def test_hard_killed_writer_leaves_a_recoverable_file(tmp_path):
    path, fixed = tmp_path / "k.mcap", tmp_path / "fixed.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-c", KILLED, str(path)], stdout=subprocess.PIPE, env=_env(), text=True
    )
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        proc.kill()
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    with open(path, "rb") as f, pytest.raises(McapError):
        make_reader(f).get_summary()  # no footer: seeking readers refuse it
    counts = recover(path, fixed)
    n = counts["/master/force"]
    # Everything up to the last completed 4 KiB chunk and 8 KiB write buffer survives.
    assert n >= 4500
    forces = [m.ros_msg.wrench.force.x for m in read_ros2_messages(str(fixed))]
    assert forces == [float(i) for i in range(n)]


def test_recover_copies_a_finished_file(run, tmp_path):
    cols, path, counts = run
    assert recover(path, tmp_path / "copy.mcap") == counts
    with pytest.raises(InvalidInputError, match="argument 'out'"):
        recover(path, path)
