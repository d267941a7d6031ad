"""The watchdog's stale-command rule in whole runs: headless (run and step) and live.

Commands arrive steadily (one per master tick, so the silence timeout never trips) but
each is older than ``watchdog.max_age``: the link's delay exceeds it. The rule (DESIGN.md
"Failure", docs/testing.md): such a command is never applied, the slave commands zero
velocity, the robot stays where it is, and the reason says the command is too old. The
same run with ``max_age`` above the delay moves the robot, so the test can fail both ways.
The silence rule is held alone at the end: commands young enough, but none new.
"""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mmteleop.experiments.cases import case_tables
from mmteleop.runtime.config import run_config_from_dict
from mmteleop.runtime.session import Session

DELAY = 0.3  # forward and backward (link.mode = both) [s]
STALE = re.compile(r"command 0\.3\d\d s old \(max 0\.100 s\)")


def _config(max_age: float, *extra: str):
    return run_config_from_dict(
        case_tables("case1"),
        ["plant.kind=kinematic", "duration=1.5", "link.mode=both",
         f"link.channel.delay={DELAY}", f"watchdog.max_age={max_age}", *extra],
    )  # fmt: skip


def _run(max_age: float, stretches: bool):
    s = Session(_config(max_age))
    assert s.compiled_unsupported is None, s.compiled_unsupported
    if stretches:
        return s, s.run().arrays()
    while s.tick < s.n_ticks:
        s.step()
    return s, s.recorder.arrays()


@pytest.mark.parametrize("stretches", [False, True], ids=["step", "run"])
def test_steady_but_stale_commands_give_zero_velocity_and_say_so(stretches: bool) -> None:
    s, d = _run(0.1, stretches)
    t = d["t"]
    arrived = np.isfinite(d["fwd_age"])
    assert arrived.any() and t[arrived][0] == pytest.approx(DELAY, abs=2e-3)
    # steady: after the first arrival every slave tick has a command, DELAY old
    assert np.all(arrived[t > DELAY + 0.002])
    # exactly the configured delay: the newest message sent by t - DELAY, not an older one
    np.testing.assert_allclose(d["fwd_age"][arrived], DELAY, atol=1e-9)
    np.testing.assert_allclose(d["bwd_age"][t > 2 * DELAY], DELAY, atol=1e-9)  # past the pre-roll
    # the master did ask for motion all along (the thesis input with the clutch held)
    assert np.abs(d["twist_master"][t > 0.1]).max() > 1e-3
    # ... and none of it reached the robot
    assert np.all(d["watchdog"] == 1.0)
    assert np.all(d["twist_slave"] == 0.0) and np.all(d["u_cmd"] == 0.0)
    np.testing.assert_array_equal(d["q"], np.broadcast_to(d["q"][0], d["q"].shape))
    assert STALE.fullmatch(s.watchdog.reason), s.watchdog.reason


@pytest.mark.parametrize("stretches", [False, True], ids=["step", "run"])
def test_the_same_commands_within_max_age_move_the_robot(stretches: bool) -> None:
    s, d = _run(0.5, stretches)
    t = d["t"]
    late = t > DELAY + 0.01
    assert np.all(d["watchdog"][late] == 0.0)
    assert np.abs(d["u_cmd"][late]).max() > 1e-3
    assert np.ptp(d["q"][:, 3:], axis=0).max() > 1e-3
    assert s.watchdog.reason == "ok"


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _teleop(tmp: Path, max_age: float) -> dict:
    env = dict(os.environ)
    argv = [sys.executable, "-m", "mmteleop", "teleop", "--device", "scripted", "--duration", "1.5",
            "--endpoint", f"tcp/127.0.0.1:{_free_port()}", "--robot", f"wd{os.getpid()}_{int(max_age * 10)}",
            "--stats-dir", str(tmp), "--set", "plant.kind=kinematic",
            "--set", "link.mode=both", "--set", f"link.channel.delay={DELAY}",
            "--set", f"watchdog.max_age={max_age}"]  # fmt: skip
    p = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=90)
    assert p.returncode == 0, p.stderr
    return json.loads((tmp / "slave.json").read_text())


def test_live_slave_holds_on_steady_stale_commands_and_says_so(tmp_path: Path) -> None:
    stale = _teleop(tmp_path / "stale", 0.1)
    # they did arrive, steadily (> 50: several per watchdog timeout over the run, a count
    # a loaded machine's lost deadlines cannot take away, where 1 kHz gives ~1500)
    assert stale["commands"]["accepted"] > 50
    assert stale["applied_ticks"] == 0 and stale["hold_ticks"] > 50
    assert STALE.fullmatch(stale["watchdog"]["last_hold_reason"]), stale["watchdog"]
    fresh = _teleop(tmp_path / "fresh", 0.5)
    assert fresh["applied_ticks"] > 50


@pytest.mark.parametrize("stretches", [True, False], ids=["compiled", "step"])
def test_a_silent_master_is_held_after_exactly_the_timeout(stretches: bool) -> None:
    """The silence rule alone: ``max_age`` far above the delay, so only silence can hold.

    The forward line stops delivering at t = 1 s (its delay jumps to 100 s: the slave
    keeps the last command it had, whose age stays under ``max_age``). The slave applies
    it until ``watchdog.timeout`` has passed since that command arrived, and holds from
    then on, saying so; a watchdog that waits ten times longer fails both sides.
    """
    s = Session(_config(5.0))
    timeout = s.config.watchdog.timeout
    while s.tick < 1000:
        s.step()
    s.forward.set_delay(100.0)
    if stretches:
        s.run()
    else:
        while s.tick < s.n_ticks:
            s.step()
    d = s.recorder.arrays()
    t, hold = d["t"], d["watchdog"]
    last_arrival = 0.999  # the last tick before the delay jumped
    assert np.all(hold[(t > 0.5) & (t < last_arrival + timeout - 0.002)] == 0.0)
    assert np.all(hold[t > last_arrival + timeout + 0.002] == 1.0)
    assert s.watchdog.reason.startswith("no fresh command for ")
