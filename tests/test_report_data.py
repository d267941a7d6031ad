"""analyse_run: metrics.json, figures and MCAP from a saved run folder, reproducibly."""

from __future__ import annotations

import json
import math

import pytest
from synthetic_run import write_run

from mmteleop.errors import ConfigError, InvalidInputError
from mmteleop.experiments.report_data import FIGURES, analyse_run, metrics_config


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    return write_run(tmp_path_factory.mktemp("runs") / "case4", name="case4", duration=14.0, dt=0.002)


def test_analyse_run_writes_metrics_figures_and_mcap(run_dir):
    m = analyse_run(run_dir)
    on_disk = json.loads((run_dir / "metrics.json").read_text())
    assert on_disk == json.loads(json.dumps(m))
    for key in ("tracking", "deviation_force", "manipulability"):
        assert (run_dir / FIGURES[key]).read_bytes()[:4] == b"\x89PNG"
    assert not (run_dir / FIGURES["path"]).exists()  # scripted case: no Fig. 7.11
    assert (run_dir / "run.mcap").stat().st_size > 0
    # Thresholds come from the run's [slave] table, not the thesis defaults.
    assert m["run"]["thresholds"] == {"delta_l": 0.026, "delta_h": 0.031}
    assert m["run"]["thresholds_from_config"] is True
    assert abs(m["lag"]["combined"] - 0.7) <= 0.002
    assert m["stability"]["label"] == "stable, converging"


def test_report_reproduces_the_same_metrics(run_dir):
    first = analyse_run(run_dir, figures=False)
    again = analyse_run(run_dir, figures=False)
    assert first == again
    assert json.loads((run_dir / "metrics.json").read_text()) == json.loads(json.dumps(again))


def test_human_run_gets_path_and_pen_figures(tmp_path):
    d = write_run(tmp_path / "case7_op1", name="case7_op1", duration=3.0, dt=0.01)
    with open(d / "config.toml", "a") as f:
        f.write("\n[scene]\ncylinder = [1.0, 0.5, 0.1]\n")
    m = analyse_run(d, overrides={"input_stop": 1.0}, mcap=False)
    assert (d / FIGURES["path"]).exists() and (d / FIGURES["pen_vs_ee"]).exists()
    assert m["input_stop"] == 1.0 and "mcap" not in m["run"]["files"]


def test_missing_config_uses_thesis_thresholds(tmp_path):
    d = write_run(tmp_path / "r", duration=2.0, dt=0.01)
    (d / "config.toml").unlink()
    m = analyse_run(d, figures=False, mcap=False)
    assert m["run"]["thresholds"] == {"delta_l": 0.036, "delta_h": 0.042}
    assert m["run"]["name"] == "r"
    assert m["stability"]["stable"] is None  # 2 s run: nothing after the 12 s input stop
    assert not math.isnan(m["rmse"]["x"])


def test_bad_folder_and_bad_options_are_refused(tmp_path):
    with pytest.raises(InvalidInputError, match="expected a run folder with timeseries.npz"):
        analyse_run(tmp_path)
    with pytest.raises(ConfigError, match="configuration 'metrics.input_stp': unknown key"):
        metrics_config({"metrics": {"input_stp": 3}})
    with pytest.raises(ConfigError, match="configuration 'metrics.delta_h': must exceed delta_l"):
        metrics_config({"slave": {"delta_l": 0.05, "delta_h": 0.04}})
    d = write_run(tmp_path / "c", duration=1.0, dt=0.01)
    (d / "config.toml").write_text("name = 'c'\n[scene]\ncylinder = [1, 2]\n")
    with pytest.raises(ConfigError, match=r"configuration 'scene.cylinder': expected \[x, y, radius\]"):
        analyse_run(d)
