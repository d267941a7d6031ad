"""One kind of run: ``mmteleop run`` writes what ``experiments`` writes, and reruns exactly."""

from __future__ import annotations

import json

import pytest
from synthetic_run import synthetic_columns

from mmteleop.cli import main
from mmteleop.errors import ConfigError
from mmteleop.experiments.metrics import MetricsConfig
from mmteleop.experiments.report import method_rows, setup_cells
from mmteleop.experiments.report_data import build_figures
from mmteleop.experiments.run_setup import run_setup
from mmteleop.experiments.suite import Job, parse_methods, plan_jobs

RUN_FILES = {"config.toml", "timeseries.npz", "run.mcap", "metrics.json", "timing.json", "fig_tracking.png"}


@pytest.fixture(scope="module")
def case7_twice(tmp_path_factory):
    """``run case7_op2 --out A``, then ``run A/config.toml --out B`` (the saved file as it is)."""
    root = tmp_path_factory.mktemp("case7")
    a, b = root / "A", root / "B"
    assert main(["run", "case7_op2", "--out", str(a)]) == 0
    assert main(["run", str(a / "config.toml"), "--out", str(b)]) == 0
    return a, b


def test_run_writes_everything_experiments_writes(case7_twice, capsys):
    a, _ = case7_twice
    names = {p.name for p in a.iterdir()}
    assert RUN_FILES | {"operator.json", "fig_path_xy.png", "fig_pen_vs_ee.png"} <= names
    m = json.loads((a / "metrics.json").read_text())
    assert m["task"]["completion_time"] is not None  # read back from operator.json
    op = json.loads((a / "operator.json").read_text())
    assert op["operator"] == 2 and m["task"]["completion_time"] == op["done_time"]
    assert m["task"]["completed"]
    # the run ends device.end_after_done (10 s) after the operator's done, not at 120 s
    timing = json.loads((a / "timing.json").read_text())
    assert op["done_time"] + 10.0 <= timing["simulated"] < op["done_time"] + 11.5
    assert m["stability"]["label"].startswith("stable")


def test_a_saved_configuration_reproduces_the_metrics_to_the_last_digit(case7_twice):
    a, b = case7_twice
    ma, mb = (json.loads((x / "metrics.json").read_text()) for x in (a, b))
    assert ma == mb
    assert (a / "metrics.json").read_bytes() == (b / "metrics.json").read_bytes()
    # the wall time lives apart, so that metrics.json can be the same
    assert "wall_time" not in ma["run"] and "wall_time" in json.loads((a / "timing.json").read_text())


def test_run_prints_the_verdict_line_with_its_setup(tmp_path, capsys):
    out = tmp_path / "r"
    argv = ["run", "case2", "--set", "plant.kind=kinematic", "--set", "duration=14", "--out", str(out)]
    assert main([*argv, "--set", "master.k3=0.4", "--set", "link.channel.jitter=0.2"]) == 0
    first = capsys.readouterr().out.splitlines()[0]
    m = json.loads((out / "metrics.json").read_text())
    assert first.startswith(f"case2: {m['stability']['label']} [")
    assert "method smooth, k3 0.4, k4 0.75, delay 1 s + U(0, 0.2) s (feedback, thesis), kinematic" in first
    assert m["stability"]["reason"] in first
    assert RUN_FILES <= {p.name for p in out.iterdir()}
    setup = m["run"]["setup"]
    assert (setup["method"], setup["k3"], setup["delay"], setup["jitter"]) == ("smooth", 0.4, 1.0, 0.2)
    assert (setup["policy"], setup["plant"], setup["allow_base_motion"]) == ("thesis", "kinematic", False)


def test_setup_defaults_are_those_of_the_run_configuration():
    from mmteleop.runtime.config import RunConfig

    d = RunConfig()
    st = run_setup({"master": {"k3": 0.3}, "link": {"mode": "both", "channel": {"delay": 0.25}}})
    assert st["k3"] == 0.3 and st["k4"] == d.master.k4 and st["method"] == d.slave.method
    assert st["delay_mode"] == "both" and st["delay"] == 0.25 and st["jitter"] == d.link.channel.jitter
    assert setup_cells({"run": {"setup": st}})[1] == "0.25 both ways"


def test_figures_draw_markers_only_where_they_mean_something():
    cols = synthetic_columns(duration=14.0, dt=0.01)
    mcfg = MetricsConfig()

    def stop_lines(fig):
        return [ln for ax in fig.axes for ln in ax.get_lines() if list(ln.get_xdata()) == [12.0, 12.0]]

    scripted = build_figures(cols, mcfg, "case4", human=False, base_may_move=True)
    assert stop_lines(scripted["tracking"]) and stop_lines(scripted["deviation_force"])
    labels = [ln.get_label() for ln in scripted["manipulability"].axes[0].get_lines()]
    assert any(lb.startswith("delta_l") for lb in labels)
    human = build_figures(cols, mcfg, "case7_op1", human=True, cylinder=(1.9, 1.1, 0.1))
    assert not stop_lines(human["tracking"]) and not stop_lines(human["deviation_force"])
    assert {"path", "pen_vs_ee"} <= set(human)
    fixed = build_figures(cols, mcfg, "case1", base_may_move=False)
    labels = [ln.get_label() for ln in fixed["manipulability"].axes[0].get_lines()]
    assert labels == ["P_a"]


def test_methods_run_side_by_side():
    jobs = plan_jobs(["case4", "case6"], "kinematic", (), ["smooth", "thesis"])
    names = [j.name for j in jobs]
    assert names == ["case4", "case6", "case4_thesis", "case6_thesis", "case6_ordered"]
    by = {j.name: j for j in jobs}
    assert "slave.method=thesis" in by["case4_thesis"].overrides
    assert "slave.method=smooth" in by["case6_ordered"].overrides
    assert plan_jobs(["case1"]) == [Job("case1", "case1", ("plant.kind=mujoco",))]
    assert parse_methods("smooth, thesis,smooth") == ["smooth", "thesis"]
    with pytest.raises(ConfigError, match="'--methods': unknown slave method 'fast'"):
        parse_methods("smooth,fast")


def test_method_table_pairs_runs_of_one_case():
    def fake(method, label, overshoot):
        return {
            "run": {"setup": {"method": method}},
            "stability": {"label": label},
            "peak_overshoot": {"x": overshoot, "y": 0.0, "z": 0.0},
            "rmse": {"norm": 0.01},
            "manipulability": {"min": 0.03, "time_below_delta_l": 1.0},
        }

    rows = method_rows(
        {
            "case4": fake("smooth", "stable", 0.01),
            "case4_thesis": fake("thesis", "marginal", 0.2),
            "case5": fake("smooth", "stable", 0.0),
        }
    )
    assert rows == [
        [
            "case4",
            "smooth / thesis",
            "stable / marginal",
            "0.010 / 0.200",
            "0.010 / 0.010",
            "0.0300 / 0.0300",
            "1.00 / 1.00",
        ]
    ]
