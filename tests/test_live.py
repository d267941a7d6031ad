"""Live processes: the fixed-rate loop, the CLI's errors, and slave + master over Zenoh.

The process tests start real ``python -m mmteleop slave`` / ``master`` processes on a
free loopback port and judge them by the statistics each writes about itself (and the
slave's time series). The 30 s 1 kHz zero-loss run is marked ``slow`` (select or skip it
with ``-m slow`` / ``-m "not slow"``) but runs in the normal suite.
"""

from __future__ import annotations

import argparse
import ctypes
import importlib.util
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import types
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from helpers import wait_file

pytest.importorskip("zenoh")

from mmteleop.channel.config import ChannelConfig, LinkConfig  # noqa: E402
from mmteleop.cli import main  # noqa: E402
from mmteleop.control.slave import SlaveController  # noqa: E402
from mmteleop.devices import DeviceUnavailableError  # noqa: E402
from mmteleop.errors import ConfigError  # noqa: E402
from mmteleop.runtime.clock import WallClock  # noqa: E402
from mmteleop.runtime.config import RatesConfig, RunConfig  # noqa: E402
from mmteleop.runtime.live_master import open_device  # noqa: E402
from mmteleop.runtime.realtime import FixedRateLoop, StopFlag, live_link_config  # noqa: E402

ENV = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
WATCHDOG_TIMEOUT = 0.1  # RunConfig's default [s]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# ----------------------------------------------------------------- fixed-rate loop


class VirtualClock(WallClock):
    """The real clock's bookkeeping on virtual time: waiting and work advance it.

    Only the source of time is replaced (``now``, and a wait that lets time pass up to
    its deadline); the lateness and overrun counting are WallClock's own. So the loop's
    deadline logic is judged exactly, whatever else the machine is doing.
    """

    def __init__(self) -> None:
        super().__init__()
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def wait_until(self, t: float) -> None:
        self.t = max(self.t, t)  # sleeping until t
        super().wait_until(t)


def test_loop_keeps_deadlines_catches_up_and_skips_after_a_stall() -> None:
    period = 0.002
    clock = VirtualClock()
    loop = FixedRateLoop(period, clock, max_catchup=10)
    starts: list[tuple[int, float]] = []

    def body(k: int, t: float) -> None:
        starts.append((k, t))
        if k == 20:
            clock.t += 0.007  # 3.5 periods late: caught up tick by tick
        if k == 60:
            clock.t += 0.0501  # 25 periods: more than max_catchup, skipped

    loop.run(body, lambda: False, until=0.3)
    st = loop.stats()
    ks = [k for k, _ in starts]
    # every deadline before the end (k * period < 0.3 s) was either run or skipped, none twice
    assert ks == sorted(set(ks))
    assert st.ticks + st.skipped == 150
    # the 7 ms stall: deadlines 21, 22, 23 run late (5, 3, 1 ms), back to back, none skipped
    assert ks[20:25] == [20, 21, 22, 23, 24]
    assert [t for _, t in starts[21:24]] == [0.047] * 3 and starts[24][1] == 24 * period
    # the 50.1 ms stall: at deadline 61 it is 48.1 ms late, more than 10 periods, so the
    # 24 whole periods missed are skipped and the loop goes on at deadline 85
    assert st.skipped == 24 and ks[ks.index(60) + 1] == 85
    assert st.overruns == 3 and st.worst_lateness == pytest.approx(0.005)
    assert st.body_max == pytest.approx(0.0501)
    # a tick never starts before its deadline
    assert all(t >= k * period for k, t in starts)
    assert "overruns" in st.summary("test") and st.as_dict()["ticks"] == st.ticks


def test_loop_keeps_its_slow_ticks_with_the_cpu_they_used() -> None:
    planted: dict[int, float] = {}

    def body(k: int, t: float) -> None:
        if k in (5, 10):
            planted[k] = time.perf_counter()
        if k == 5:
            time.sleep(0.004)  # off the CPU
        if k == 10:
            c = time.thread_time()
            while time.thread_time() - c < 0.004:  # 4 ms of this thread's own CPU time
                pass

    loop = FixedRateLoop(0.001)
    loop.run(body, lambda: False, until=0.02)
    st = loop.stats()
    assert st.slow_ticks == len(st.slow) >= 2
    by_start = {k: min(st.slow, key=lambda x: abs(x.start - t0)) for k, t0 in planted.items()}
    slept, spun = by_start[5], by_start[10]
    assert abs(slept.start - planted[5]) < 1e-3 and abs(spun.start - planted[10]) < 1e-3
    assert slept.wall >= 0.004 and slept.cpu < 0.5 * slept.wall
    assert spun.cpu >= 0.004 and spun.wall >= spun.cpu - 1e-4  # the two clocks read apart
    assert all(x.wall > 0.002 for x in st.slow)
    assert st.as_dict()["slow"][0]["wall"] == st.slow[0].wall  # into the statistics JSON


def test_teleop_passes_the_link_flags_to_its_slave() -> None:
    from mmteleop.cli.live_cmd import _slave_argv

    args = argparse.Namespace(
        target=None, overrides=["link.channel.delay=0.1"], endpoint="tcp/127.0.0.1:7447", robot="r",
        tls_dir="", key_file="", zenoh_config="z.json5", low_latency=True, realtime=False,
        mlock=False, rt_priority=None,
    )  # fmt: skip
    argv = _slave_argv(args, "ready", "")
    assert argv[argv.index("--zenoh-config") + 1] == "z.json5"
    assert "--low-latency" in argv and "--realtime" not in argv
    plain = argparse.Namespace(**{**vars(args), "low_latency": False})
    assert "--low-latency" not in _slave_argv(plain, "r", "")


def test_loop_refuses_a_bad_period() -> None:
    with pytest.raises(ConfigError, match="'period'.*must be a time > 0 s, got 0.0"):
        FixedRateLoop(0.0)


def test_stop_flag_takes_sigint_and_sigterm_then_restores_the_handlers() -> None:
    before = signal.getsignal(signal.SIGINT)
    flag = StopFlag()
    with flag.installed():
        os.kill(os.getpid(), signal.SIGTERM)
        deadline = time.monotonic() + 1.0
        while not flag() and time.monotonic() < deadline:
            time.sleep(0.001)
    assert flag() and flag.signal == "SIGTERM"
    assert signal.getsignal(signal.SIGINT) is before


def test_link_configs_put_the_run_delay_on_the_right_side() -> None:
    ch = ChannelConfig(delay=0.2, jitter=0.05, loss=0.1, duplicate=0.02, seed=7)
    cfg = RunConfig(link=LinkConfig(mode="feedback", channel=ch))
    slave = live_link_config(cfg, "slave", "tcp/127.0.0.1:1234", "r2")
    master = live_link_config(cfg, "master", "tcp/127.0.0.1:1234", "r2", "alice", 3.0)
    assert not slave.inject.active  # thesis mode: the forward path is ideal
    assert (master.inject.delay, master.inject.jitter, master.inject.loss) == (0.2, 0.05, 0.1)
    assert master.inject.seed == 8  # the backward path's own seed, as headless
    assert slave.guard.future_tolerance == master.guard.future_tolerance == 0.05
    assert (master.name, master.hello_timeout, slave.robot) == ("alice", 3.0, "r2")
    both = live_link_config(RunConfig(link=LinkConfig(mode="both", channel=ch)), "slave")
    assert both.inject.delay == 0.2 and both.endpoint == "tcp/127.0.0.1:7447"


# ----------------------------------------------------------------- devices and errors


def test_omni_needs_the_servo_period_and_without_libhd_suggests_web(capsys) -> None:  # type: ignore[no-untyped-def]
    slow = RunConfig(rates=RatesConfig(master_period=0.002, slave_period=0.002, log_period=0.002))
    with pytest.raises(ConfigError, match=r"'rates.master_period'.*servo period 0.001 s.*got 0.002"):
        open_device("omni", slow)
    if importlib.util.find_spec("pyOpenHaptics") is None:
        with pytest.raises(DeviceUnavailableError, match="OpenHaptics"):
            open_device("omni", RunConfig())
        assert main(["master", "--device", "omni"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("mmteleop: error: device 'phantom_omni'")
        assert "--device web" in err[0]


def test_a_simulated_operator_master_watches_the_feedback_at_device_time() -> None:
    # The command line composes the observer in; the operator then acts like a twin that
    # saw the same feedback at the same device time (clock time minus the run's start),
    # and unlike one that saw nothing.
    from mmteleop.channel import Delivery, Message
    from mmteleop.cli.live_cmd import open_master_device
    from mmteleop.cli.run_cmd import resolve_config
    from mmteleop.control.messages import SlaveFeedback
    from mmteleop.kinematics import MobileManipulator
    from mmteleop.model import load_robot
    from mmteleop.runtime.live_master import MasterProcess
    from mmteleop.runtime.session import make_device

    config = resolve_config("case7_op1", [])
    device, hooks = open_master_device("scripted", config, 0)
    twin, blind = make_device(config), make_device(config)
    proc = MasterProcess(config, live_link_config(config, "master"), device, hooks=hooks)
    proc.t_device0 = 10.0
    mm = MobileManipulator(load_robot())
    fb = Delivery(Message(0, 0.0, SlaveFeedback(mm.q_home, mm.fk(mm.q_home, "ee"), False, 0.02)), 0.0)
    for k in range(0, 3000, 10):
        t = k * 0.001
        for d in (device, twin, blind):
            d.read(t)
        for hook in hooks:
            hook(k, 10.0 + t, fb, None, proc)  # type: ignore[arg-type]
        twin.observe(t, fb)
    seen, same, unseen = device.read(3.0), twin.read(3.0), blind.read(3.0)
    np.testing.assert_array_equal(seen.position, same.position)
    assert seen.clutch and not unseen.clutch


def test_web_device_missing_is_one_line() -> None:
    # a process where the page's library cannot be imported, as on an install without
    # the `live` extra (None in sys.modules makes `import viser` fail)
    program = (
        "import sys; sys.modules['viser'] = None\n"
        "from mmteleop.cli import main\n"
        f"sys.exit(main(['teleop', '--endpoint', 'tcp/127.0.0.1:{free_port()}']))\n"
    )
    r = subprocess.run([sys.executable, "-c", program], env=ENV, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and "device 'web' unavailable" in err[0] and "--device scripted" in err[0], err


def test_master_without_a_slave_says_so(capsys) -> None:  # type: ignore[no-untyped-def]
    ep = f"tcp/127.0.0.1:{free_port()}"
    argv = ["master", "--device", "scripted", "--endpoint", ep, "--connect-timeout", "0.3"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("mmteleop: error: no slave answered the hello") and ep in err


def test_slave_on_a_taken_port_says_so(capsys) -> None:  # type: ignore[no-untyped-def]
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        ep = f"tcp/127.0.0.1:{s.getsockname()[1]}"
        assert main(["slave", "--endpoint", ep, "--duration", "0.5"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith(f"mmteleop: error: cannot listen on {ep}")


def test_teleop_refuses_a_non_loopback_endpoint(capsys) -> None:  # type: ignore[no-untyped-def]
    assert main(["teleop", "--device", "scripted", "--endpoint", "tcp/10.0.0.1:7447"]) == 2
    assert "teleop runs on loopback only" in capsys.readouterr().err


# ----------------------------------------------------------------- real processes


class Procs:
    """Child processes of one test, all killed at the end whatever happens."""

    def __init__(self, tmp: Path, endpoint: str, robot: str) -> None:
        self.tmp, self.endpoint, self.robot = tmp, endpoint, robot
        self.all: list[subprocess.Popen[str]] = []

    def start(self, role: str, *args: str, name: str = "") -> subprocess.Popen[str]:
        argv = [sys.executable, "-m", "mmteleop", role, "--endpoint", self.endpoint]
        argv += ["--robot", self.robot, *args]
        if name:
            argv += ["--name", name]
        p = subprocess.Popen(argv, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.all.append(p)
        return p

    def kill_all(self) -> None:
        for p in self.all:
            if p.poll() is None:
                p.kill()
            p.communicate(timeout=10)


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[Procs]:
    ps = Procs(tmp_path, f"tcp/127.0.0.1:{free_port()}", f"live{os.getpid()}")
    try:
        yield ps
    finally:
        ps.kill_all()


def finish(proc: subprocess.Popen[str], timeout: float) -> tuple[int, str]:
    _, err = proc.communicate(timeout=timeout)
    return proc.returncode, err


def stop_slave(slave: subprocess.Popen[str]) -> str:
    slave.send_signal(signal.SIGINT)  # Ctrl-C
    rc, err = finish(slave, 15)
    assert rc == 0, err
    return err


@pytest.mark.slow
def test_two_processes_1khz_for_30s_lose_nothing(procs: Procs) -> None:
    tmp = procs.tmp
    slave = procs.start("slave", "--stats", str(tmp / "s.json"), "--ready-file", str(tmp / "s.rdy"))
    wait_file(tmp / "s.rdy", slave)
    master = procs.start("master", "--device", "scripted", "--duration", "30", "--stats", str(tmp / "m.json"))
    rc, err = finish(master, 60)
    assert rc == 0, err
    slave_err = stop_slave(slave)
    s = json.loads((tmp / "s.json").read_text())
    m = json.loads((tmp / "m.json").read_text())

    # Forward: every command the master sent was accepted, none missing or dropped.
    cmds = s["commands"]
    assert cmds["accepted"] == cmds["received"] == m["commands"]["sent"], cmds
    assert cmds["missing"] == 0 and sum(cmds["dropped"].values()) == 0, cmds
    # Backward: no feedback lost or dropped, and it flowed the whole time.
    fb = m["feedback"]
    assert fb["missing"] == 0 and sum(fb["dropped"].values()) == 0, fb
    assert 0 < fb["accepted"] == fb["received"] <= s["feedback"]["sent"], fb
    # Both loops ran on 1 kHz deadlines for the whole run; every deadline was run or, after
    # a stall of the (shared, 2-core) machine, skipped and counted; overruns reported.
    # (How fast they ran is a figure, not a check: benchmarks/bench_live.py.)
    ml, sl = m["loop"], s["loop"]
    assert ml["ticks"] + ml["skipped"] == pytest.approx(30_000, abs=3), ml
    assert isinstance(ml["overruns"], int) and isinstance(sl["overruns"], int)
    assert "overruns" in err and "overruns" in slave_err
    # The force went to the device every cycle, the clutch (held from t = 0) reached the
    # slave; the slave stopped on Ctrl-C, at rest.
    assert m["force_writes"] == ml["ticks"] and m["clutch_ticks"] > 0
    assert s["stop"]["reason"] == "SIGINT" and s["stop"]["at_rest"]


def test_killed_master_stops_the_robot_refuses_a_second_and_a_new_one_does_not_jump(
    procs: Procs,
) -> None:
    tmp = procs.tmp
    slave = procs.start(
        "slave", "--log", str(tmp / "s.npz"), "--stats", str(tmp / "s.json"),
        "--ready-file", str(tmp / "s.rdy"),
    )  # fmt: skip
    wait_file(tmp / "s.rdy", slave)
    alice = procs.start("master", "--device", "scripted", "--ready-file", str(tmp / "a.rdy"), name="alice")
    wait_file(tmp / "a.rdy", alice)

    # Bad input: a second master while alice holds the robot.
    bob = procs.start("master", "--device", "scripted", name="bob")
    rc, err = finish(bob, 30)
    errors = [line for line in err.splitlines() if line.startswith("mmteleop: error:")]
    assert rc == 2 and len(errors) == 1, err
    assert f"robot '{procs.robot}' is held by master 'alice'" in errors[0]
    assert "refused master 'bob'" in errors[0] and "try again after it disconnects" in errors[0]

    time.sleep(0.3)
    alice.send_signal(signal.SIGKILL)
    alice.wait(5)
    time.sleep(1.3)  # past the lock timeout (1 s): the robot is free again
    # carol: clutch released for her first 2 s, then the thesis input
    carol = procs.start(
        "master", "--device", "scripted", "--set", "device.clutch_from=2.0",
        "--duration", "4", "--stats", str(tmp / "c.json"), name="carol",
    )  # fmt: skip
    rc, err = finish(carol, 40)
    assert rc == 0, err
    stop_slave(slave)

    s = json.loads((tmp / "s.json").read_text())
    # alice and carol were granted the robot; bob was refused (his message is checked
    # above). On a loaded machine carol's first hello can still meet alice's lock in its
    # last milliseconds and be refused once before she retries, so refusals are >= 1.
    assert s["masters"]["grants"] == 2 and s["masters"]["refused"] >= 1, s["masters"]
    log = dict(np.load(tmp / "s.npz"))
    t, seq, u, ee, wd = log["t"], log["seq"], log["u_cmd"], log["ee_pos"], log["watchdog"]
    clutch = log["clutch"]
    speed = np.linalg.norm(u, axis=1)
    rows = np.arange(len(t))
    # Judged on the slave's own log (sequence numbers, its watchdog's hold, its u), not on
    # when things happened: the watchdog's reaction time is a figure of
    # benchmarks/bench_live.py. Carol's sequence numbers start again from 0: her first
    # command is the first one numbered below its predecessor.
    valid = np.nonzero(seq >= 0)[0]
    carol_start = valid[1:][np.diff(seq[valid]) < 0][0]
    applied = np.nonzero((rows < carol_start) & (seq >= 0) & (wd == 0))[0]
    last_ok = applied[-1]  # the last tick that applied a command of alice's
    first_new = int(np.argmax(seq == seq[last_ok]))  # that command's arrival

    # Alice was killed while driving: the last command applied had the clutch pressed (a
    # master that stops sends a released one first), and the robot was moving on it.
    assert clutch[last_ok] == 1 and speed[last_ok - 300 : last_ok + 1].max() > 1e-3
    # The slave applied it for at most one watchdog timeout after its arrival (the
    # watchdog's own clock: the tick that first saw it) ...
    assert t[last_ok] - t[first_new] <= WATCHDOG_TIMEOUT
    # ... and from the next tick it holds until carol's first command, under the one
    # hold rule (tests/test_hold_rule.py is the headless twin): each component of u moves
    # towards zero by at most its acceleration limit per slave period, reaches zero and
    # stays there (the robot does not coast and does not stop dead).
    held = slice(last_ok + 1, carol_start)
    assert carol_start > last_ok + 1 and np.all(wd[held] == 1)
    step = SlaveController().acceleration_limits * 0.001  # default slave period [s]
    braking = u[last_ok:carol_start]
    assert np.all(np.abs(np.diff(braking, axis=0)) <= step + 1e-12)
    assert np.all(np.abs(braking[1:]) <= np.abs(braking[:-1]) + 1e-15)
    # (+1: the last braking step may leave a rounding residue of ~1e-17, zeroed the next)
    n_stop = int(np.ceil(np.max(np.abs(u[last_ok]) / step))) + 1
    assert np.all(speed[last_ok + n_stop : carol_start] == 0.0)

    # Carol: nothing moves while her clutch is released ...
    pressed = np.nonzero((rows >= carol_start) & (clutch > 0))[0][0]
    idle = slice(carol_start, pressed)
    assert len(np.unique(seq[idle])) > 1  # several released commands were applied
    assert np.abs(u[idle]).max() < 1e-9
    assert np.linalg.norm(ee[idle] - ee[carol_start], axis=1).max() < 1e-5
    # ... and once pressed, the end-effector follows without a jump.
    tp = log["t_plant"]
    v = np.linalg.norm(np.diff(ee[pressed:], axis=0), axis=1) / np.diff(tp[pressed:])
    assert np.linalg.norm(ee[-1] - ee[pressed]) > 0.01
    assert v.max() < 0.3
    first = tp[pressed + 1 :] < tp[pressed] + 0.1
    assert v[first].max() < 0.05


@pytest.mark.parametrize("transport", ["normal", "low-latency"])
def test_teleop_runs_both_in_one_command(tmp_path: Path, transport: str) -> None:
    ep = f"tcp/127.0.0.1:{free_port()}"
    argv = [sys.executable, "-m", "mmteleop", "teleop", "--device", "scripted", "--duration", "2"]
    argv += ["--low-latency"] if transport == "low-latency" else []
    argv += ["--endpoint", ep, "--robot", f"tele{os.getpid()}", "--stats-dir", str(tmp_path)]
    p = subprocess.run(argv, env=ENV, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    m = json.loads((tmp_path / "master.json").read_text())
    s = json.loads((tmp_path / "slave.json").read_text())
    ml = m["loop"]
    assert s["commands"]["accepted"] == m["commands"]["sent"] == ml["ticks"] + 1  # + final
    assert ml["ticks"] + ml["skipped"] == pytest.approx(2000, abs=3) and ml["ticks"] > 0
    assert s["stop"]["reason"] == "SIGINT" and s["stop"]["at_rest"]
    assert "slave loop:" in p.stderr and "master loop:" in p.stderr


# ----------------------------------------------------------------- Phantom Omni backend


class ServoHD:
    """OpenHaptics behind pyOpenHaptics' module boundary, with its 1 kHz servo thread.

    The pen starts at the HD zero pose with the clutch held and turns joint 1 slowly;
    every servo tick records the force the device was given.
    """

    def __init__(self) -> None:
        self.forces: list[list[float]] = []
        self.ticks = 0
        self.t0 = time.monotonic()
        self._stop = threading.Event()

    def modules(self) -> dict[str, types.ModuleType]:
        fake = self
        hd = types.ModuleType("pyOpenHaptics.hd")
        hd.HD_BAD_HANDLE = 0xFFFFFFFF

        def get_transform():  # type: ignore[no-untyped-def]
            m = ((ctypes.c_double * 4) * 4)()
            for i in range(4):
                m[i][i] = 1.0
            return m

        hd.get_transform = get_transform
        hd.get_joints = lambda: (ctypes.c_double * 3)(0.2 * (time.monotonic() - fake.t0), 0.0, 0.0)
        hd.get_gimbals = lambda: (ctypes.c_double * 3)(0.0, 0.0, 0.0)
        hd.get_buttons = lambda: 1
        hd.set_force = lambda f: fake.forces.append(list(f))
        cb = types.ModuleType("pyOpenHaptics.hd_callback")
        cb.hd_callback = lambda fn: fn
        dev = types.ModuleType("pyOpenHaptics.hd_device")

        class HapticDevice:
            def __init__(self, callback, device_name="Default Device", scheduler_type="async"):  # type: ignore[no-untyped-def]
                self.id = 1
                self._thread = threading.Thread(target=fake._servo, args=(callback,), daemon=True)
                self._thread.start()

            def close(self) -> None:
                fake._stop.set()
                self._thread.join(2.0)

        dev.HapticDevice = HapticDevice
        pkg = types.ModuleType("pyOpenHaptics")
        pkg.__path__ = []  # type: ignore[attr-defined]
        pkg.hd, pkg.hd_callback, pkg.hd_device = hd, cb, dev  # type: ignore[attr-defined]
        return {"pyOpenHaptics": pkg, "pyOpenHaptics.hd": hd,
                "pyOpenHaptics.hd_callback": cb, "pyOpenHaptics.hd_device": dev}  # fmt: skip

    def _servo(self, callback) -> None:  # type: ignore[no-untyped-def]
        nxt = time.monotonic()
        while not self._stop.is_set():
            callback()
            self.ticks += 1
            nxt += 0.001
            time.sleep(max(0.0, nxt - time.monotonic()))


def test_omni_master_writes_the_force_every_cycle(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    from mmteleop.runtime.live_master import MasterOptions, MasterProcess
    from mmteleop.runtime.live_slave import SlaveOptions, SlaveProcess

    fake = ServoHD()
    for name, mod in fake.modules().items():
        monkeypatch.setitem(sys.modules, name, mod)
    config = RunConfig()
    ep, robot = f"tcp/127.0.0.1:{free_port()}", f"omni{os.getpid()}"
    slave = SlaveProcess(
        config,
        live_link_config(config, "slave", ep, robot),
        SlaveOptions(stop_timeout=0.5),
    )
    stats: dict[str, dict] = {}  # type: ignore[type-arg]
    th = threading.Thread(target=lambda: stats.setdefault("slave", slave.run()), daemon=True)
    th.start()
    try:
        device = open_device("omni", config)
        master = MasterProcess(
            config, live_link_config(config, "master", ep, robot, "omni", 10.0), device,
            MasterOptions(duration=1.5),
        )  # fmt: skip
        computed: list[np.ndarray] = []
        write = device.write_force

        def recording_write(t: float, force: np.ndarray) -> None:
            computed.append(np.asarray(force, dtype=float))
            write(t, force)

        monkeypatch.setattr(device, "write_force", recording_write)
        m = master.run()
    finally:
        slave.stop.set()
        th.join(10.0)
    # The master wrote a force every one of its ticks (plus the final zero) ...
    assert m["force_writes"] == m["loop"]["ticks"] and len(computed) == m["force_writes"] + 1
    assert 0 < m["clutch_ticks"] <= m["loop"]["ticks"]  # the button (held) reached the master
    # ... the pen moved away from the lagging end-effector, so the force grew ...
    peak = max(float(np.linalg.norm(f)) for f in computed)
    assert 0.01 < peak <= config.master.max_force + 1e-12
    # ... and the servo sent the latest one every servo cycle, zero after close.
    sent = np.array(fake.forces)
    assert len(sent) == fake.ticks > 0
    assert np.linalg.norm(sent, axis=1).max() == pytest.approx(peak, rel=0.05)
    assert stats["slave"]["commands"]["accepted"] == m["commands"]["sent"]


def test_teleop_with_the_web_device_serves_the_page(tmp_path: Path) -> None:
    # Only that the page is served and the run completes: the viser page is a generic
    # app shell whose scene arrives over its websocket, so its HTML cannot show the robot.
    # What the scene holds is tested in test_web.py (docs/testing.md).
    pytest.importorskip("viser", reason="the browser device needs the [live] extra: pip install -e '.[live]'")
    import urllib.request

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        web_port = s.getsockname()[1]
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        zport = s.getsockname()[1]
    p = subprocess.Popen(
        [sys.executable, "-m", "mmteleop", "teleop", "--device", "web", "--web-port", str(web_port),
         "--endpoint", f"tcp/127.0.0.1:{zport}", "--duration", "12"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 40
        page = None
        while time.monotonic() < deadline and page is None:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{web_port}/", timeout=2) as r:
                    page = r.read().decode()
            except OSError:
                time.sleep(0.3)
        assert page is not None and "<html" in page.lower()  # the served page, nothing more
        out, err = p.communicate(timeout=60)
    finally:
        p.kill()
    assert p.returncode == 0, err
    assert f"open http://127.0.0.1:{web_port} in a browser" in out
    assert "master: commands sent" in out + err
