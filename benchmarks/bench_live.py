"""Timing of the live two-process link: loop rates, and how fast the slave stops a dead master.

The figures tests/test_live.py used to assert as bounds (a 1 kHz rate above 900 Hz, the
watchdog's stop within its timeout + 20 ms, the last command just before the kill) are
measured here and printed; the tests judge the same runs by state (counts, sequence
numbers, the slave's own log), which no load can change.

Two parts, each with real ``python -m mmteleop slave`` / ``master`` processes on a free
loopback port (scripted operator, default RunConfig: 1 kHz both sides, 100 ms watchdog):

- ``rates``: master and slave for ``--duration`` s: each loop's ticks, skipped deadlines,
  rate, overruns, worst lateness; feedback the master accepted per master tick.
- ``kill``: a master drives for ``--drive`` s and is killed (SIGKILL); from the slave's log
  (its clock, placed on this process' monotonic clock by ``clock_epoch_monotonic``): when
  the last command arrived relative to the kill, when the watchdog held relative to that
  command (the timeout is 100 ms; the rest is the slave's tick spacing), and when the
  commanded u was zero relative to the kill.

Run: ``./py benchmarks/bench_live.py [--duration 10] [--drive 1.0] [--repeat 3]``
(figures depend on the machine and its load: say which when you quote them).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

WATCHDOG_TIMEOUT = 0.1  # RunConfig's default [s]
ENV = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _start(role: str, endpoint: str, robot: str, *args: str) -> subprocess.Popen[str]:
    argv = [sys.executable, "-m", "mmteleop", role, "--endpoint", endpoint, "--robot", robot, *args]
    return subprocess.Popen(argv, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_file(path: Path, proc: subprocess.Popen[str], timeout: float = 60.0) -> None:
    end = time.monotonic() + timeout
    while not path.exists():
        if proc.poll() is not None or time.monotonic() > end:
            raise RuntimeError(f"{path.name} not written: {proc.communicate()[1]}")
        time.sleep(0.02)


def _stop(proc: subprocess.Popen[str]) -> None:
    proc.send_signal(signal.SIGINT)
    proc.communicate(timeout=30)


def rates(duration: float) -> None:
    """Both loops for ``duration`` s; print their counts and rates."""
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        ep, robot = f"tcp/127.0.0.1:{_free_port()}", f"bench{os.getpid()}"
        slave = _start("slave", ep, robot, "--stats", str(tmp / "s.json"), "--ready-file", str(tmp / "s.rdy"))
        try:
            _wait_file(tmp / "s.rdy", slave)
            master = _start(
                "master", ep, robot, "--device", "scripted", "--duration", str(duration),
                "--stats", str(tmp / "m.json"),
            )  # fmt: skip
            master.communicate(timeout=duration + 120)
        finally:
            _stop(slave)
        m = json.loads((tmp / "m.json").read_text())
        s = json.loads((tmp / "s.json").read_text())
    for name, lp in (("master", m["loop"]), ("slave", s["loop"])):
        print(
            f"  {name:6s} ticks {lp['ticks']:6d}  skipped {lp['skipped']:5d}  rate {lp['rate']:7.1f} Hz  "
            f"overruns {lp['overruns']:5d}  worst lateness {1000 * lp['worst_lateness']:7.2f} ms"
        )
    fb = m["feedback"]
    print(
        f"  feedback accepted per master tick {fb['accepted'] / max(m['loop']['ticks'], 1):.3f}  "
        f"(missing {fb['missing']}); commands accepted {s['commands']['accepted']} of "
        f"{m['commands']['sent']} sent"
    )


def kill(drive: float) -> tuple[float, float, float] | None:
    """Kill a driving master; return (arrival of the last command applied before the
    kill, the hold after that arrival, zero u after the kill) [ms], from the slave's log."""
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        ep, robot = f"tcp/127.0.0.1:{_free_port()}", f"bench{os.getpid()}"
        slave = _start(
            "slave", ep, robot, "--log", str(tmp / "s.npz"), "--stats", str(tmp / "s.json"),
            "--ready-file", str(tmp / "s.rdy"),
        )  # fmt: skip
        try:
            _wait_file(tmp / "s.rdy", slave)
            alice = _start("master", ep, robot, "--device", "scripted", "--ready-file", str(tmp / "a.rdy"))
            _wait_file(tmp / "a.rdy", alice)
            time.sleep(drive)  # let her drive
            alice.send_signal(signal.SIGKILL)
            t_kill = time.monotonic()
            alice.communicate(timeout=10)
            time.sleep(0.5)  # the hold, logged
        finally:
            _stop(slave)
        log = dict(np.load(tmp / "s.npz"))
    t, seq, wd, u = log["t"], log["seq"], log["watchdog"], log["u_cmd"]
    t_kill_slave = t_kill - float(log["clock_epoch_monotonic"])
    applied = np.nonzero((seq >= 0) & (wd == 0))[0]
    if applied.size == 0:
        return None  # every command arrived too old (a stalled machine): nothing to time
    last_ok = applied[-1]  # the last tick that applied a command
    first_new = int(np.argmax(seq == seq[last_ok]))  # that command's arrival
    first_hold = last_ok + 1
    speed = np.linalg.norm(u, axis=1)
    zero = np.nonzero((t > t_kill_slave) & (speed == 0.0))[0][0]
    return (
        1000 * (t_kill_slave - t[first_new]),
        1000 * (t[first_hold] - t[first_new]),
        1000 * (t[zero] - t_kill_slave),
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0, help="length of the rates run [s]")
    ap.add_argument("--drive", type=float, default=1.0, help="time the killed master drives [s]")
    ap.add_argument("--repeat", type=int, default=3, help="kills to time")
    args = ap.parse_args()
    print(f"rates: scripted master and slave for {args.duration:g} s at 1 kHz")
    rates(args.duration)
    print(f"kill: a master driving {args.drive:g} s is SIGKILLed ({args.repeat} times) [ms]")
    print(f"  {'last cmd before kill':>22s} {'hold after its arrival':>22s} {'zero u after kill':>18s}")
    for _ in range(args.repeat):
        r = kill(args.drive)
        if r is None:
            print("  the slave applied none of the master's commands (all too old): not timed")
        else:
            print(f"  {r[0]:22.1f} {r[1]:22.1f} {r[2]:18.1f}")
    print(f"  (watchdog timeout {1000 * WATCHDOG_TIMEOUT:.0f} ms)")


if __name__ == "__main__":
    main()
