"""The time-domain passivity layer on the link (docs/delay.md).

- case 2 (1 s delay) with the fast gains k3 = 2, k4 = 3: unstable without the layer (the
  verdict), stable with it, and the end-effector ends within 1 cm of where the pen asks;
- the link's energy, from both sides' cumulative counters at the same instant (the
  dampers only ever see the other side's, late), never goes below zero on seeded random
  channels: delay 0-3 s, jitter, loss 0-50 %, duplicates, both directions, both policies
  and both slave methods; observed without the dampers, the same link creates energy;
- the received energy is the max of what arrived (older or repeated messages carry none);
- ``observe`` only watches; ``off`` leaves no columns; no delay, next to nothing dissipated.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.reader import make_reader

from mmteleop.control import passivity as PV
from mmteleop.errors import ConfigError
from mmteleop.experiments.cases import case_tables
from mmteleop.experiments.run_folder import PASSIVITY_FIGURE, run_into
from mmteleop.runtime.config import run_config_from_dict
from mmteleop.runtime.session import run_session

FAST = ["master.k3=2", "master.k4=3"]
#: Rounding of the cumulative sums (J): the layer's own guarantee is exact.
TOL = 1e-9


def _config(case: str, *overrides: str):  # type: ignore[no-untyped-def]
    return run_config_from_dict(case_tables(case), list(overrides))


def topic_counts(path) -> dict[str, int]:  # type: ignore[no-untyped-def]
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    counts = summary.statistics.channel_message_counts
    return {c.topic: counts.get(i, 0) for i, c in summary.channels.items()}


def link_energy(data: dict[str, np.ndarray]) -> np.ndarray:
    """The link's own energy (n, 2) [J]: all that entered it less all that left, per channel."""
    E = data["tdpa_energy"]
    return E[:, 0:2] - E[:, 2:4] + E[:, 4:6] - E[:, 6:8]


@pytest.fixture(scope="module")
def case2_fast(tmp_path_factory):
    root = tmp_path_factory.mktemp("tdpa")
    out = {}
    for mode in ("off", "tdpa"):
        folder = root / mode
        run_into(_config("case2", *FAST, f"link.passivity={mode}"), folder)
        out[mode] = folder
    return out


def test_case2_fast_gains_unstable_without_the_layer_stable_with_it(case2_fast):
    off, on = (json.loads((case2_fast[m] / "metrics.json").read_text()) for m in ("off", "tdpa"))
    assert off["stability"]["label"].startswith("unstable"), off["stability"]
    assert on["stability"]["label"].startswith("stable"), on["stability"]


def test_case2_fast_gains_end_where_the_pen_asks(case2_fast):
    d = np.load(case2_fast["tdpa"] / "timeseries.npz")
    # the input ends back at the start, so the ee should too (world frame, true pose)
    assert np.abs(d["desired_change"][-1]).max() < 1e-12
    assert np.linalg.norm(d["ee_pos"][-1] - d["ee_pos"][0]) < 0.01
    assert (link_energy(d) >= -TOL).all()
    assert (d["tdpa_power"] >= 0).all() and d["tdpa_power"].sum() > 0  # it had to work


def test_the_run_folder_has_the_figure_and_the_topic(case2_fast):
    on, off = case2_fast["tdpa"], case2_fast["off"]
    assert (on / PASSIVITY_FIGURE).stat().st_size > 10_000
    assert not (off / PASSIVITY_FIGURE).exists()
    counts = topic_counts(on / "run.mcap")
    assert counts.get("/link/passivity", 0) == counts["/ee/pose"] > 0
    assert "/link/passivity" not in topic_counts(off / "run.mcap")
    assert "tdpa_energy" not in np.load(off / "timeseries.npz").files


def _random_channel(rng: np.random.Generator) -> list[str]:
    delay = rng.uniform(0.0, 3.0)
    return [
        f"link.channel.delay={delay:.3f}",
        f"link.channel.jitter={rng.uniform(0.0, 0.5):.3f}",
        f"link.channel.loss={rng.uniform(0.0, 0.5):.3f}",
        f"link.channel.duplicate={rng.uniform(0.0, 0.3):.3f}",
        f"link.channel.policy={rng.choice(['thesis', 'ordered'])}",
        f"link.channel.seed={int(rng.integers(1000))}",
        "link.mode=both",
        f"duration={2 * delay + 6:.3f}",
    ]


@pytest.mark.parametrize("seed", range(6))
def test_the_link_never_creates_energy_on_random_channels(seed):
    rng = np.random.default_rng(seed)
    case = "case2" if seed % 2 == 0 else "case5"
    method = "smooth" if seed % 3 else "thesis"
    base = ["plant.kind=kinematic", f"slave.method={method}", *FAST, *_random_channel(rng)]
    _, on = run_session(_config(case, *base, "link.passivity=tdpa"))
    E = on["tdpa_energy"]
    assert (np.diff(E, axis=0) >= 0).all()  # cumulative, per direction
    assert (link_energy(on) >= -TOL).all()


def test_without_the_dampers_the_same_link_creates_energy():
    # the observer alone on case 2 with fast gains: the energy the layer exists to stop
    observe = ["plant.kind=kinematic", "duration=20", "link.passivity=observe"]
    _, d = run_session(_config("case2", *FAST, *observe))
    assert link_energy(d).min() < -0.01
    assert (d["tdpa_power"] == 0).all()


def test_observing_changes_nothing_and_off_leaves_no_columns():
    base = ["plant.kind=kinematic", "duration=4", *FAST]
    _, off = run_session(_config("case2", *base))
    _, obs = run_session(_config("case2", *base, "link.passivity=observe"))
    assert "tdpa_energy" not in off and "tdpa_power" not in off
    for k, v in off.items():
        np.testing.assert_array_equal(obs[k], v, err_msg=k)


def test_without_delay_next_to_nothing_is_dissipated():
    # case 1: the channel is a wire but for the tick between a feedback and its use
    _, d = run_session(_config("case1", "plant.kind=kinematic", "duration=14", "link.passivity=tdpa"))
    through = d["tdpa_energy"][-1, 4]  # what the slave released into the link [J]
    dissipated = (d["tdpa_power"].sum(axis=1) * 0.001).sum()
    assert through > 0.01
    assert dissipated < 1e-3 * through


def test_received_energy_is_the_max_of_what_arrived():
    X = PV.new_state("tdpa", 0.001)
    T, anchor = np.eye(4), np.r_[0.1, 0.0, 0.0, np.eye(3).ravel()]
    applied, effort, sent = np.zeros(6), np.zeros(6), np.zeros(2)
    for recv in ([0.3, 0.1], [0.2, 0.4], [0.0, 0.0], [0.3, 0.1]):  # late, lost, repeated
        PV.slave_port(X, True, T, anchor, np.array(recv), np.zeros(2), applied, effort, sent)
    assert X[PV.X_RECV : PV.X_RECV + 2].tolist() == [0.3, 0.4]
    np.testing.assert_allclose(effort, [0.1, 0, 0, 0, 0, 0])  # the pull towards the anchor


def test_the_slave_damper_spends_no_more_than_arrived():
    # moving 1 m/s away from the anchor 0.1 m behind: 0.1 W out; 1e-5 J of budget
    X = PV.new_state("tdpa", 0.001)
    T, anchor = np.eye(4), np.r_[-0.1, 0.0, 0.0, np.eye(3).ravel()]
    v = np.array([1.0, 0, 0, 0, 0, 0])
    PV.slave_port(X, True, T, anchor, np.array([1e-5, 0.0]), np.zeros(2), v, np.zeros(6), np.zeros(2))
    assert X[PV.X_OUT] == pytest.approx(1e-5)
    np.testing.assert_allclose(v[0], 0.1)  # the twist kept 1e-5 J / (0.1 W * 1 ms)
    assert X[PV.X_DISS] == pytest.approx(1e-4 - 1e-5)


def test_an_unknown_mode_is_refused_by_name():
    with pytest.raises(ConfigError, match="passivity.*'off', 'observe', 'tdpa'"):
        _config("case2", "link.passivity=wave")
