"""The thesis cases end to end on the kinematic plant, judged from their metrics.json."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from mmteleop.cli import main
from mmteleop.experiments.cases import CASES
from mmteleop.experiments.suite import Job, parse_cases, run_job

PLANT = "plant.kind=kinematic"


@pytest.fixture(scope="module")
def suite_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("suite")


@pytest.fixture(scope="module")
def runs(suite_dir):
    """Each predefined case once, case 3 and 6 also with ordered delivery, and one operator."""
    jobs = [Job(c, c, (PLANT,)) for c in ("case1", "case2", "case3", "case4", "case5", "case6")]
    jobs += [Job("case3_ordered", "case3", (PLANT, "link.channel.policy=ordered"))]
    jobs += [Job("case6_ordered", "case6", (PLANT, "link.channel.policy=ordered"))]
    jobs += [Job("case7_op3", "case7_op3", (PLANT,))]
    jobs += [Job("case4_thesis", "case4", (PLANT, "slave.method=thesis"))]
    return {j.name: run_job(j, suite_dir) for j in jobs}


def _saved(suite_dir, name):
    return json.loads((suite_dir / name / "metrics.json").read_text())


def test_every_case_is_stable(runs, suite_dir):
    for name in runs:
        m = _saved(suite_dir, name)
        assert m["stability"]["stable"], (name, m["stability"])


def test_case1_tracks_without_overshoot_and_small_lag(runs, suite_dir):
    m = _saved(suite_dir, "case1")
    assert m["lag"]["combined"] < 1.0  # "slightly delayed"
    assert max(m["peak_overshoot"][a] for a in "xyz") < 0.05
    assert m["steady_state_error"]["norm"] < 1e-3


def test_case2_response_is_two_to_three_seconds_late(runs, suite_dir):
    m = _saved(suite_dir, "case2")
    assert 1.5 < m["lag"]["combined"] < 3.0  # thesis: "a 2-3 seconds delay"
    assert max(m["peak_overshoot"][a] for a in "xyz") < 0.05  # "almost no overshoot"


def test_case3_ripple_and_ordered_delivery_removes_most_of_it(runs, suite_dir):
    thesis, ordered = _saved(suite_dir, "case3"), _saved(suite_dir, "case3_ordered")
    # the high-frequency, low-amplitude variance of 7.3.1 comes from out-of-order look-ups
    assert thesis["force_ripple"]["combined"] > 3 * _saved(suite_dir, "case2")["force_ripple"]["combined"]
    assert ordered["force_ripple"]["combined"] < 0.5 * thesis["force_ripple"]["combined"]
    m6, o6 = _saved(suite_dir, "case6"), _saved(suite_dir, "case6_ordered")
    assert o6["force_ripple"]["combined"] < 0.5 * m6["force_ripple"]["combined"]


@pytest.mark.parametrize("case", ["case4", "case5", "case6"])
def test_moving_base_cases_switch_smoothly_and_recover_manipulability(runs, suite_dir, case):
    m = _saved(suite_dir, case)
    assert m["base_moving_time"] > 1.0 and m["base_switches"]["count"] >= 1
    assert m["base_switches"]["max_velocity_jump"] < 0.05  # no jump of the end-effector [m/s]
    assert m["manipulability"]["final"] >= m["manipulability"]["delta_l"]  # Fig. 7.5
    assert m["steady_state_error"]["norm"] < 5e-3


def test_case7_operator_reaches_the_cylinder(runs, suite_dir):
    m = _saved(suite_dir, "case7_op3")
    task = m["task"]
    # completed: the recorded end-effector was within the stop tolerance at the
    # operator's done and to the end of the run (docs/case7.md)
    assert task["completed"], task["status"]
    assert task["completion_time"] is not None and 10.0 < task["completion_time"] < 40.0
    assert task["final_distance"] <= task["stop_tolerance"]
    assert task["reclutches"] >= 1  # the Omni's workspace is far smaller than the reach
    assert 1.0 <= task["path_ratio"] < 1.5
    assert task["base_travel"] > 0.5  # the base had to move
    op = json.loads((suite_dir / "case7_op3" / "operator.json").read_text())
    assert op["done_time"] == task["completion_time"] and op["reclutches_reported"] == task["reclutches"]


def test_report_reproduces_the_metrics_from_saved_data(runs, suite_dir, capsys):
    before = _saved(suite_dir, "case3")
    assert main(["report", str(suite_dir / "case3")]) == 0
    after = _saved(suite_dir, "case3")
    for key in ("rmse", "lag", "force_ripple", "stability", "manipulability", "steady_state_error"):
        assert after[key] == before[key]


def test_mcap_of_a_real_run_decodes_into_ros2_types(runs, suite_dir):
    from mcap_ros2.reader import read_ros2_messages

    counts: dict[str, int] = {}
    types: dict[str, str] = {}
    for msg in read_ros2_messages(str(suite_dir / "case1" / "run.mcap")):
        counts[msg.channel.topic] = counts.get(msg.channel.topic, 0) + 1
        types[msg.channel.topic] = msg.schema.name
    n = int(round(CASES["case1"]["duration"] * 1000))  # the whole run at 1 kHz (30 s with the rest tail)
    assert types["/arm/joint_states"] == "sensor_msgs/msg/JointState"
    assert types["/ee/pose"] == "geometry_msgs/msg/PoseStamped"
    assert types["/master/force"] == "geometry_msgs/msg/WrenchStamped"
    assert types["/master/twist"] == "geometry_msgs/msg/TwistStamped"
    assert counts["/arm/joint_states"] == n and counts["/ee/pose"] == n


def test_report_puts_the_two_methods_side_by_side_and_names_each_setup(runs, suite_dir):
    from mmteleop.experiments.report import method_rows, summary_rows, write_report

    rows = method_rows(runs)
    assert [r[:2] for r in rows] == [["case4", "smooth / thesis"]]
    smooth, thesis = _saved(suite_dir, "case4"), _saved(suite_dir, "case4_thesis")
    assert rows[0][2] == f"{smooth['stability']['label']} / {thesis['stability']['label']}"
    summary = {r[0]: r for r in summary_rows(runs)}
    assert summary["case2"][1:5] == ["smooth", "1", "thesis", "0.5 / 0.75"]
    assert summary["case3_ordered"][1:5] == ["smooth", "0.5+U(0,0.5)", "ordered", "0.5 / 0.75"]
    assert summary["case4_thesis"][1] == "thesis"
    report = write_report(suite_dir, runs, 1.0, "kinematic").read_text()
    assert "Slave methods side by side" in report


def test_parse_cases():
    assert parse_cases("1,3") == ["case1", "case3"]
    assert parse_cases("7") == ["case7_op1", "case7_op2", "case7_op3"]
    assert parse_cases(None) == list(CASES)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["experiments", "--cases", "9"], "mmteleop: error: configuration '--cases': unknown case '9'"),
        (["experiments", "--set", "master.k9=1"], "mmteleop: error: configuration 'master.k9': unknown key"),
        (
            ["experiments", "--set", "master.k3=abc"],
            "mmteleop: error: configuration 'master.k3': expected a finite number",
        ),
        (["experiments", "--out", "/proc/nope/x"], "mmteleop: error: configuration '--out': cannot write to"),
        (["run", "case9"], "mmteleop: error: configuration 'case': unknown case 'case9'"),
    ],
)
def test_bad_input_stops_with_one_line_before_anything_runs(argv, message, tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "mmteleop", *argv], capture_output=True, text=True, cwd=tmp_path, timeout=120
    )
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(message), r.stderr
    assert not (tmp_path / "runs").exists()  # nothing ran


def test_interrupted_run_leaves_a_readable_mcap(tmp_path):
    from mcap_ros2.reader import read_ros2_messages

    out = tmp_path / "run"
    p = subprocess.Popen(
        [sys.executable, "-m", "mmteleop", "run", "case1", "--set", "duration=600", "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.time() + 60
        # the run is written beside its folder and moved in when complete
        while not any(tmp_path.glob(".run.partial-*/config.toml")) and time.time() < deadline:
            time.sleep(0.1)
        time.sleep(2.0)
        p.send_signal(signal.SIGTERM)
        stdout, _ = p.communicate(timeout=60)
    finally:
        p.kill()
    assert p.returncode == 143
    assert "stopped by SIGTERM" in stdout and str(out / "run.mcap") in stdout
    n = sum(1 for _ in read_ros2_messages(str(out / "run.mcap"), topics=["/ee/pose"]))
    assert n > 100
    data = np.load(out / "timeseries.npz")
    assert len(data["t"]) == n


def test_a_run_whose_feedback_never_shows_motion_is_no_response():
    """Desired change moves, measured change stays 0 (the feedback never arrived): no
    response, whatever the error after the input stops; a nanometre more is judged."""
    from mmteleop.experiments.metrics import MetricsConfig, stability_verdict

    t = np.arange(0.0, 20.0, 0.001)
    d = np.zeros((t.size, 3))
    d[:, 0] = np.where(t < 12.0, 0.2 * np.sin(np.pi * t / 12.0), 0.0)
    v = stability_verdict(t, d, d, 12.0, MetricsConfig())
    assert (v.stable, v.label, v.mode) == (None, "no response", "no response")
    assert v.reason.startswith(
        "the measured change stays 0 m over the whole run while the desired change reaches 0.2 m"
    )
    m = d * (1.0 - np.exp(-t))[:, None]  # the robot follows: measured = desired, lagging
    assert stability_verdict(t, d - m, d, 12.0, MetricsConfig()).label != "no response"
